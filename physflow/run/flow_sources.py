"""The config's external flow sources and its flow selector.

``flow.source: novaflow`` asks NovaFlow's generator server for the candidates
(:class:`physflow.flow.novaflow_source.NovaFlowVideoSource`), ``flow.source: artifacts`` reads
them from a folder (:class:`physflow.flow.artifacts.ArtifactVideoSource`); both start from the
run's first observation. ``flow.selector: vlm`` makes a :class:`physflow.flow.vlm.VLMSelector`
over the ``flow.vlm`` endpoint (the API key read from the environment variable it names).
"""

from __future__ import annotations

import os
from pathlib import Path

EXTERNAL_SOURCES = ("novaflow", "artifacts")


def observation_of(frame):
    """The :class:`physflow.flow.types.Observation` of a task camera frame (OpenCV intrinsics)."""
    from physflow.flow.task_video import opencv_intrinsics
    from physflow.flow.types import Observation

    return Observation(frame.rgb, opencv_intrinsics(frame.K), frame.world_to_cam)


def external_source(cfg, spec, frame, save_dir: Path | None = None):
    """The config's NovaFlow or artifact video source for the first observation ``frame``;
    ``spec`` (the task's spec) gives the default prompts. NovaFlow jobs' files go to
    ``save_dir`` when ``flow.novaflow.save`` is on."""
    f = cfg.flow
    observation = observation_of(frame)
    if f.source == "artifacts":
        from physflow.flow.artifacts import ArtifactVideoSource

        return ArtifactVideoSource(f.artifacts, observation, fps=f.fps)
    if f.source != "novaflow":
        raise ValueError(f"external_source: flow.source {f.source!r} is not one of {EXTERNAL_SOURCES}")
    from physflow.flow.novaflow_source import NovaFlowVideoSource

    n = f.novaflow
    goal = None
    if n.goal_image is not None:
        import cv2

        goal = cv2.imread(str(n.goal_image), cv2.IMREAD_COLOR)
        if goal is None:
            raise ValueError(f"flow.novaflow.goal_image: {n.goal_image} is not a readable image")
        goal = goal[..., ::-1]
    return NovaFlowVideoSource(
        n.host, n.port, observation, prompt=n.prompt or cfg.instruction or spec.instruction,
        object_prompt=n.object_prompt or spec.object_name, seeds=range(n.seed, n.seed + n.candidates),
        fps=f.fps, use_veo=n.use_veo, goal_image=goal, timeout=n.timeout, poll_interval=n.poll_interval,
        request_timeout=n.request_timeout, save_dir=save_dir if n.save else None)


def flow_selector(cfg, image_dir: Path | None = None):
    """The config's selector: geometric, or the VLM over ``flow.vlm`` (its images in
    ``image_dir/vlm``; without ``image_dir``, in a temporary folder removed after use)."""
    from physflow.flow.select import GeometricSelector

    if cfg.flow.selector == "geometric":
        return GeometricSelector()
    from physflow.flow.vlm import ChatCompletionsClient, VLMSelector

    v = cfg.flow.vlm
    key = None if v.api_key_env is None else os.environ.get(v.api_key_env)
    client = ChatCompletionsClient(v.base_url, v.model, api_key=key, timeout=v.timeout, max_tokens=v.max_tokens)
    return VLMSelector(client, None if image_dir is None else Path(image_dir) / "vlm")
