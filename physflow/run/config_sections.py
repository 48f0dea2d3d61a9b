"""Sections of the task config that are sub-sections of others or switches: the NovaFlow server,
the VLM selector, the imagined videos' flaws, the oracle switches (``physflow.run.config``
documents every key; this module only keeps that file small)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

from pydantic import BaseModel, ConfigDict, Field


class StrictSection(BaseModel):
    # strict: "3" is not an integer, 1 is not a boolean (paths and lists are coerced per field)
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


class NovaFlowConfig(StrictSection):
    """``flow.source: novaflow``: NovaFlow's generator server (``lhy0807/NovaFlow``, ``server/``).

    host, port: where it listens (its default: 5555). candidates: jobs, one per seed ``seed``,
    ``seed + 1``, ... (NovaFlow: 8, one per GPU), submitted together. timeout [s]: from
    submission until unfinished jobs are given up. poll_interval [s]: between status rounds;
    request_timeout [s]: for one reply (a completed job's carries all its files, some 350 MB for
    41 frames: allow for the link). use_veo: Veo instead of Wan 2.1. prompt: the video
    prompt (default: ``instruction``, else the task's). object_prompt: SAM's text prompt
    (default: the task's object name). goal_image: optional PNG of the goal, sent as the last
    frame. save: keep every job's files in the run folder's ``novaflow/`` (``flow.source:
    artifacts`` reads that folder).
    """

    host: str = "localhost"
    port: int = Field(5555, ge=1, le=65535)
    timeout: float = Field(1800.0, gt=0)
    candidates: int = Field(8, ge=1, le=64)
    seed: int = Field(42, ge=0)
    use_veo: bool = False
    prompt: Optional[str] = None
    object_prompt: Optional[str] = None
    goal_image: Optional[Path] = Field(None, strict=False)
    poll_interval: float = Field(5.0, gt=0)
    request_timeout: float = Field(30.0, gt=0)
    save: bool = True


class VLMConfig(StrictSection):
    """``flow.selector: vlm``: an OpenAI-compatible chat-completions endpoint picks the flow.

    base_url: the API root (``/chat/completions`` is added). model: its model name.
    api_key_env: the environment variable holding the API key (None: send no key, e.g. a local
    server). timeout [s], max_tokens: of one request. When the model refuses, times out or
    answers nonsense, the geometric selector decides (``physflow.flow.vlm``).
    """

    base_url: str = "https://api.openai.com/v1"
    model: str = "gpt-4o"
    api_key_env: Optional[str] = "OPENAI_API_KEY"
    timeout: float = Field(60.0, gt=0)
    max_tokens: int = Field(300, ge=1, le=4096)


class VideoFlawsConfig(StrictSection):
    """Flaws of generated videos the embedded imaginer gives its natural rigid candidates, seeded
    (``physflow.flow.video_flaws``; all off by default): end_position [m] std of the end pose's
    horizontal offset per axis, end_yaw_deg [deg] std of its turn about the vertical, wobble [m]
    amplitude of a sideways shake on the way, hand: a hand-like occluder over the carried object."""

    end_position: float = Field(0.0, ge=0, le=0.1)
    end_yaw_deg: float = Field(0.0, ge=0, le=30)
    wobble: float = Field(0.0, ge=0, le=0.05)
    hand: bool = False


class OracleConfig(StrictSection):
    """Simulator truths the run may read (``physflow.run.oracle.TRUTHS`` says what each one is).

    A switch true: the run reads that truth and lists it in ``results.json`` ``privileged``;
    false: the perceived replacement runs (a switch off where none exists is a config error).
    Left out (null): the default for this task and robot, ``physflow.run.oracle.
    PERCEIVED_BY_DEFAULT`` -- off on every shipped task's path that has the perceived
    replacements, on elsewhere (a rope on the chain plant, your own rigid object). Set them true
    for the oracle ablations.
    """

    grounding: Optional[bool] = None
    robot_hidden: Optional[bool] = None
    video_robot_hidden: Optional[bool] = None
    sensor_depth: Optional[bool] = None
    video_depth: Optional[bool] = None
    video_goal: Optional[bool] = None
    selector_goal: Optional[bool] = None
    obstacles: Optional[bool] = None
    table_height: Optional[bool] = None
    handle_pose: Optional[bool] = None
    rope_particles: Optional[bool] = None
    object_particles: Optional[bool] = None
    object_at_rest: Optional[bool] = None
