"""Task configs: one YAML file per task and robot, validated into a typed ``TaskConfig``.

Every default lives in this file (the ``Field`` defaults below are the documentation of record).
Loading is strict: an unknown key, a wrong type (``"3"`` is not an integer), an unknown task or
robot, a key the task or its executor would ignore, a file that does not exist or a ``flow.file``
that is not a readable flow of the task's kind raises ``ConfigError`` naming the config file and
the dotted key::

    tasks/configs/rope_panda.yaml: flow.candidates: Input should be a valid integer ...

Relative input paths in a config (``goal.keyframes``, ``flow.file``) are resolved against the
folder of the config file, so a config works from any working directory; ``output_dir`` is
relative to the working directory.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal, Optional

from pydantic import Field, ValidationError, field_validator

from physflow.plan.deformable.settings import DeformableMPCConfig
from physflow.run.config_checks import flow_file_problems, inapplicable_keys, keyframes_problems
from physflow.run.config_sections import NovaFlowConfig, OracleConfig, VideoFlawsConfig, VLMConfig, StrictSection
from physflow.robots import ROBOT_UIDS
from physflow.tasks import CUSTOM_TASK_IDS, ENV_ONLY_TASK_IDS, TASK_IDS

_MPC = DeformableMPCConfig()  # the deformable section's MPC defaults are the executor's


class ConfigError(ValueError):
    """A task config is invalid; the message starts with the file and names the key."""


class CameraConfig(StrictSection):
    """Sensor camera resolution [px] (the task's base_camera; lower is faster)."""

    width: int = Field(320, ge=16, le=1920)
    height: int = Field(240, ge=16, le=1080)


class GoalConfig(StrictSection):
    """The goal the embedded video source imagines a motion to.

    keyframes: optional ``.npy`` file of (M, 4, 4) object-to-world poses the rigid motion must
    pass through (replacing the task's own via poses); None: the task's goal and via poses.
    shape: the letter ``PhysflowRopeToShape-v1`` lays the rope into (``U`` or ``S``,
    ``physflow.tasks.rope_shapes.SHAPES``); refused for any other task.
    """

    keyframes: Optional[Path] = Field(None, strict=False)
    shape: Literal["U", "S"] = "U"


class FlowConfig(StrictSection):
    """Flow generation (NovaFlow's video -> depth -> calibrate -> track -> ground -> select).

    source: ``embedded`` (imagined motions rendered in the task scene), ``file`` (an
    ``ObjectFlow`` .npz, e.g. from TAPIP3D via ``physflow.flow.io_import``), ``novaflow``
    (NovaFlow's generator server, section ``novaflow``) or ``artifacts`` (the folder
    ``artifacts``: one subfolder per candidate with the files the NovaFlow client saves,
    ``physflow.flow.artifacts``). selector: ``geometric`` (plausibility checks) or ``vlm``
    (section ``vlm``).
    candidates: natural candidate videos; implausible: extra wrong candidates the selector must
    reject (``through_table``, ``jump``, ``wrong_way``). frame_count, fps: video length
    (NovaFlow: 41 frames at 16 fps). depth_scale_error, depth_noise [m]: the embedded depth
    model's monocular errors. track_grid: LK queries per side. min_visible: fraction of frames a
    track must be visible to be kept. reseed: 0 (off) or the share of live tracks below which the
    tracker seeds a new grid on the object (a turning object); re-seeded flows keep tracks seen
    for >= 1/16 of the frames, and the rigid executor chains their poses. track_mask_motion: start
    each frame's LK search where the object's mask moved (a small object moving fast over a
    textured background; ``LucasKanadeTracker``'s ``mask_motion``). rope_motion: what the imagined rope video shows:
    ``one_end`` (one hand pulls an end until the rope lies straight: what one gripper can
    reproduce) or ``both_ends`` (both ends carried to the goal line, ``physflow.flow.rope_motion``).
    calibration: how the video's depth is anchored to the observed frame (null: ``affine``
    without the ``oracle.video_depth`` depth, ``median`` with it): ``median`` (one global
    scale, median + IRLS: enough for the ``oracle.video_depth`` depth) or ``affine`` (scale and
    shift by RANSAC + IRLS, each frame aligned to the first: what the monocular depth model's
    errors need; ``physflow.flow.calibrate.AffineDepthCalibrator``; its scale gradient is left
    out: on a table seen at an angle it trades off against the shift and misplaces lifted objects).
    flaws: a generated video's flaws in the imagined candidates (``VideoFlawsConfig``).
    With ``novaflow`` and ``artifacts``, ``fps`` is the generated videos' frame rate (Wan 2.1: 16)
    and ``candidates``, ``implausible``, ``frame_count`` and the depth and tracking keys do not
    apply (the server's models do that work).
    """

    source: Literal["embedded", "file", "novaflow", "artifacts"] = "embedded"
    file: Optional[Path] = Field(None, strict=False)
    artifacts: Optional[Path] = Field(None, strict=False)
    selector: Literal["geometric", "vlm"] = "geometric"
    novaflow: NovaFlowConfig = NovaFlowConfig()
    vlm: VLMConfig = VLMConfig()
    candidates: int = Field(3, ge=1, le=16)
    implausible: tuple[Literal["through_table", "jump", "wrong_way"], ...] = Field((), strict=False)
    frame_count: int = Field(41, ge=4, le=200)
    fps: float = Field(16.0, gt=0)
    depth_scale_error: float = Field(1.15, gt=0)
    depth_noise: float = Field(0.003, ge=0)
    track_grid: int = Field(32, ge=4, le=128)
    min_visible: float = Field(0.6, gt=0, le=1)
    reseed: float = Field(0.0, ge=0, lt=1)
    track_mask_motion: bool = False
    rope_motion: Literal["one_end", "both_ends"] = "one_end"
    calibration: Optional[Literal["median", "affine"]] = None
    flaws: VideoFlawsConfig = VideoFlawsConfig()


class RigidConfig(StrictSection):
    """Rigid / articulated executor: grasp, object-centric EE targets, trajectory tracking.

    executor: ``trajopt`` (``physflow.plan.rigid.executor.RigidExecutor``: IK + collision-aware
    trajectory optimisation of the approach, grasp, follow and retreat phases in joint space,
    run with ``pd_joint_pos`` control) or ``ee`` (the TCP targets tracked in closed loop by the
    end-effector controller, ``pd_ee_delta_pose``; see ``physflow.run.rigid``).
    trajopt_*: weights of NovaFlow's trajectory optimisation (``physflow.plan.rigid.trajopt``;
    ``trajopt`` executor only).
    release_at_end (both executors): open the gripper at the goal (False: hold the final pose
    closed, e.g. while pouring; ``trajopt`` then holds it ``settle_steps`` steps, no retreat).
    The other keys are for the ``ee`` executor (``trajopt`` uses ``RigidExecutorSettings``: a
    0.12 m pre-grasp, 60 settle steps after the retreat, rigid clouds always mirrored):
    approach_height [m]: pre-grasp offset along the approach axis. steps_per_waypoint: env
    control steps per flow frame. settle_steps: steps held after release.
    mirror_cloud: complete the camera's one-sided object cloud by mirroring it through the
    vertical axis of its top face (exact for upright boxes and cylinders; off for others).
    pose_noise_factor, pose_hold_rotation_below (both executors): how the object's motion is
    fitted to the flow (``physflow.plan.rigid.kabsch.poses_from_flow``'s ``noise_factor``: refit on
    the tracks within this many median residuals, off by default; ``hold_rotation_below``: a
    frame seeing less than this share of the first frame's tracks only translates, 0 = off).
    replan_after_grasp (``trajopt``, release_at_end): once the jaws have closed, re-plan the
    follow from the measured TCP and the object's shift seen by the camera (a fixed jaw pushes
    the object or pulls the arm by a few mm; ``physflow.run.rigid._replan_after_grasp``).
    checkpoint_at (``trajopt``, release_at_end): a fraction of the follow at which the arm
    pauses, the camera measures the held object's offset from the flow's pose and the rest is
    re-planned for it (``physflow.run.rigid._replan_rest``; None = open loop).
    side_grasp_fallback (``trajopt``): when no top-down grasp gives a feasible plan, try grasps
    approaching horizontally from the robot (a pour's end pose out of a top grip's reach).
    more_grasps_fallback (``trajopt``): when no grasp gives a feasible plan, draw grasps again
    from 4x the contacts and try the new ones (before the side grasps).
    follow_steps (``trajopt``): control steps the follow phase takes (0.05 s each), however many
    frames the flow has: more is slower, and an arm that trails its targets at speed (Spot's,
    by up to 2 cm) trails less.
    look_pose (``trajopt``): before the first observation, move the arm to a pose that keeps
    it out of the camera's view (``physflow.run.look_pose``); None: where the camera sees the
    robot (``oracle.robot_hidden`` off).
    held_object, held_object_margin [m] (``trajopt``): during the follow a rigid object is part of
    the collision model (points on the hull of its observed cloud, on the TCP), kept this far
    from the table and obstacles except where the flow itself sets it down
    (``physflow.plan.rigid.held_object``).

    A key the chosen executor ignores (``approach_height`` with ``trajopt``, ``follow_steps``
    with ``ee``, ...) is refused by ``validate_config``, naming the executor it needs.
    """

    executor: Literal["trajopt", "ee"] = "trajopt"

    trajopt_track_position: float = Field(2e4, ge=0)
    trajopt_track_rotation: float = Field(2e3, ge=0)
    trajopt_smooth: float = Field(10.0, ge=0)
    trajopt_collision: float = Field(15.0, ge=0)
    trajopt_limits: float = Field(100.0, ge=0)
    trajopt_rest: float = Field(0.1, ge=0)
    approach_height: float = Field(0.10, gt=0, le=0.4)
    steps_per_waypoint: int = Field(2, ge=1, le=20)
    settle_steps: int = Field(10, ge=0, le=200)
    release_at_end: bool = True
    mirror_cloud: bool = True
    replan_after_grasp: bool = False
    side_grasp_fallback: bool = False
    more_grasps_fallback: bool = False
    checkpoint_at: float | None = Field(None, gt=0, lt=1)
    pose_noise_factor: float | None = Field(None, gt=1)
    pose_hold_rotation_below: float = Field(0.0, ge=0, lt=1)
    follow_steps: int = Field(120, ge=10, le=1000)
    held_object: bool = True
    held_object_margin: float = Field(0.005, ge=0, le=0.05)
    look_pose: Optional[bool] = None


class DeformableConfig(StrictSection):
    """Deformable executor: sampling MPC over a spring-mass planning model of the object.

    planner, cost, num_samples, iterations, horizon, max_step [m], noise_scale, temperature:
    see ``physflow.plan.deformable.settings.DeformableMPCConfig`` (its defaults are these keys'). env_steps_per_mpc_step:
    ManiSkill control steps (1/20 s each) per MPC step; the planning model's frame is one
    control step. model_stiffness [N], model_dt [s]: the planning model's springs and substep
    (coarser than the env's rope: the MPC only needs its shape response). extra_steps: MPC
    steps after the flow ends. lift_clearance [m]: TCP height above the rope when grasping.
    align_held_end [rad]: the largest turn of the gripper about the vertical in the task's final
    taut pull, pointing the held end (held in the shape it was grasped in) along the rope (0: no turn).
    taut_pull_ends: 2: after the release, the other end is grasped and drawn out too (with
    ``release_at_end``; the end the pull never held keeps its start curl).
    twin: the perceived rope's twin (the volumetric plant without ``oracle.rope_particles``):
    ``default`` (PhysTwin's default parameters) or ``identified`` (two probes before the task,
    stiffness and ground friction fitted to the sensors' clouds of the first,
    ``physflow.run.rope_identify``; ``results.json`` ``twin`` records the fit and its held-out
    prediction error).
    plant: the env's rope: ``chain`` (a neighbour-only spring chain) or ``volumetric`` (the
    hidden PhysTwin-style rope drawn from the seed, ``physflow.tasks.volumetric_rope``; its
    drawn values go to ``results.json`` ``plant``, for evaluation only) or ``physx_chain`` (an
    articulated capsule chain in SAPIEN/PhysX, ``physflow.tasks.physx_rope``: another engine's
    rope, held by the robot's real fingers; its link count, masses and damping go to ``plant``).
    """

    planner: Literal["mppi", "icem"] = _MPC.planner
    cost: Literal["correspondence", "chamfer"] = _MPC.cost
    num_samples: int = Field(_MPC.num_samples, ge=1, le=1024)
    iterations: int = Field(_MPC.iterations, ge=1, le=20)
    horizon: int = Field(_MPC.horizon, ge=1, le=50)
    max_step: float = Field(_MPC.max_step, gt=0, le=0.2)
    noise_scale: float = Field(_MPC.noise_scale, gt=0)
    temperature: float = Field(_MPC.temperature, gt=0)
    env_steps_per_mpc_step: int = Field(2, ge=1, le=20)
    model_stiffness: float = Field(1e3, gt=0)
    model_dt: float = Field(1e-3, gt=0, le=0.01)
    twin: Literal["default", "identified"] = "default"
    extra_steps: int = Field(_MPC.extra_steps, ge=0, le=100)
    max_steps: int = Field(40, ge=1, le=1000)
    release_at_end: bool = True
    align_held_end: float = Field(1.2, ge=0, le=1.5)
    taut_pull_ends: int = Field(1, ge=1, le=2)
    plant: Literal["chain", "volumetric", "physx_chain"] = "chain"


class ExecutionConfig(StrictSection):
    """What is recorded while executing: video.mp4 of the human render camera
    (``video_size`` px square) every ``video_every`` control steps, played at ``video_fps``."""

    video: bool = True
    video_size: int = Field(256, ge=64, le=1024)
    video_every: int = Field(2, ge=1)
    video_fps: float = Field(10.0, gt=0)


class TaskConfig(StrictSection):
    """One task x robot run. See each section's class for its keys and units.

    scene_variation: the seed also moves the sensor camera (up to +-2 cm per axis, a turn of up
    to 2 deg) and scales the ambient light (0.7-1.3); the objects' poses are the seed's either
    way (``physflow.tasks.scene_base.PhysflowTaskEnv._vary_scene``).
    """

    task: str
    robot: str = "panda"
    instruction: Optional[str] = None
    seed: int = Field(0, ge=0)
    output_dir: Path = Field(Path("out/runs"), strict=False)
    camera: CameraConfig = CameraConfig()
    goal: GoalConfig = GoalConfig()
    flow: FlowConfig = FlowConfig()
    rigid: RigidConfig = RigidConfig()
    deformable: DeformableConfig = DeformableConfig()
    execution: ExecutionConfig = ExecutionConfig()
    oracle: OracleConfig = OracleConfig()
    scene_variation: bool = False
    source_file: Optional[Path] = Field(None, exclude=True, strict=False)  # set by load_config, not in YAML

    @field_validator("task")
    @classmethod
    def _known_task(cls, value: str) -> str:
        if value in ENV_ONLY_TASK_IDS:
            raise ValueError(f"{value} has no run path yet (an env for gym.make only); runnable: {', '.join(TASK_IDS)}")
        if value not in TASK_IDS + CUSTOM_TASK_IDS:
            raise ValueError(f"unknown task {value!r}; known: {', '.join(TASK_IDS)}")
        return value

    @field_validator("robot")
    @classmethod
    def _known_robot(cls, value: str) -> str:
        if value not in ROBOT_UIDS:
            raise ValueError(f"unknown robot {value!r}; known: {', '.join(ROBOT_UIDS)}")
        return value

    @property
    def name(self) -> str:
        """Short run name: ``<task without Physflow/-v1>_<robot>``."""
        return f"{self.task.removeprefix('Physflow').removesuffix('-v1')}_{self.robot}"

    def with_overrides(self, **changes) -> "TaskConfig":
        """A validated copy with top-level keys replaced (None values are ignored)."""
        data = self.model_dump(exclude_unset=True)  # only what was given: the key checks stay exact
        data.update({k: v for k, v in changes.items() if v is not None})
        return validate_config(data, self.source_file)


def _format_errors(err: ValidationError, where: str) -> str:
    lines = []
    for e in err.errors():
        key = ".".join(str(p) for p in e["loc"]) or "(top level)"
        msg = "unknown key" if e["type"] == "extra_forbidden" else e["msg"]
        lines.append(f"{where}: {key}: {msg}" + (f" (got {e['input']!r})" if e["type"] != "extra_forbidden"
                                                 and not isinstance(e.get("input"), dict) else ""))
    return "\n".join(lines)


def validate_config(data: dict, source: Optional[Path] = None) -> TaskConfig:
    """A ``TaskConfig`` from a mapping of keys (``source``: the file it came from, for messages
    and for resolving relative paths); raises ``ConfigError`` naming the key.

    Besides types and ranges it refuses keys the run would ignore (a ``rigid`` key of the other
    executor, a ``rigid`` section for the rope, a ``deformable`` one for a rigid task) and
    reads ``flow.file`` / ``goal.keyframes`` now, so a bad file fails before the env is built.
    """
    where = str(source) if source is not None else "<config>"
    try:
        cfg = TaskConfig.model_validate(data)
    except ValidationError as err:
        raise ConfigError(_format_errors(err, where)) from None
    # Absolute once, so a copy validated again (with_overrides) does not prefix the folder twice.
    base = (source.parent if source is not None else Path.cwd()).absolute()
    updates = {}
    for key, section, attr in (("goal.keyframes", "goal", "keyframes"), ("flow.file", "flow", "file")):
        path = getattr(getattr(cfg, section), attr)
        if path is None:
            continue
        full = path if path.is_absolute() else base / path
        if not full.is_file():
            raise ConfigError(f"{where}: {key}: file not found: {full}")
        updates[section] = getattr(cfg, section).model_copy(update={attr: full})
    if cfg.flow.source == "file" and cfg.flow.file is None:
        raise ConfigError(f"{where}: flow.file: required when flow.source is 'file'")
    problems = inapplicable_keys(cfg)
    if cfg.flow.source == "file" and not problems:
        problems = flow_file_problems(updates["flow"].file, cfg.task)
    if "goal" in updates and not problems:
        problems = keyframes_problems(updates["goal"].keyframes)
    if problems:
        raise ConfigError("\n".join(f"{where}: {line}" for line in problems))

    def resolve(path: Optional[Path]) -> Optional[Path]:
        return None if path is None or path.is_absolute() else base / path

    updates["flow"] = _check_external_flow(updates.get("flow", cfg.flow), where, resolve)

    from physflow.run.oracle import TRUTHS, unreplaced

    missing = unreplaced(cfg)
    if missing:
        raise ConfigError("\n".join(f"{where}: oracle.{k}: cannot be off for {cfg.task} with these settings: no "
                                     f"perceived replacement for {TRUTHS[k]}" for k in missing))
    updates["source_file"] = source
    return cfg.model_copy(update=updates)


def _check_external_flow(flow: FlowConfig, where: str, resolve) -> FlowConfig:
    """The artifact folder's layout, the goal image and the VLM's API key, checked up front."""
    import os

    from physflow.flow.artifacts import artifact_folders
    from physflow.flow.types import FlowFormatError

    if flow.source == "artifacts":
        if flow.artifacts is None:
            raise ConfigError(f"{where}: flow.artifacts: required when flow.source is 'artifacts'")
        folder = resolve(flow.artifacts) or flow.artifacts
        try:
            artifact_folders(folder)
        except FlowFormatError as err:
            raise ConfigError(f"{where}: flow.artifacts: {err}") from None
        flow = flow.model_copy(update={"artifacts": folder})
    goal = flow.novaflow.goal_image
    if goal is not None:
        goal = resolve(goal) or goal
        if not goal.is_file():
            raise ConfigError(f"{where}: flow.novaflow.goal_image: file not found: {goal}")
        flow = flow.model_copy(update={"novaflow": flow.novaflow.model_copy(update={"goal_image": goal})})
    key = flow.vlm.api_key_env
    if flow.selector == "vlm" and key is not None and not os.environ.get(key):
        raise ConfigError(f"{where}: flow.vlm.api_key_env: the environment variable {key} is not set "
                          "(set it, or api_key_env: null for an endpoint without a key)")
    return flow


def load_config(path) -> TaskConfig:
    """Read and validate one YAML task config; raises ``ConfigError`` (file + key) if invalid."""
    import yaml

    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: config file not found")
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as err:
        line = err.object[:err.start].count(b"\n") + 1
        raise ConfigError(f"{path}: not UTF-8 text (line {line}, byte {err.start}: "
                          f"{err.object[err.start:err.start + 1]!r}); save the config as UTF-8") from None
    except OSError as err:
        raise ConfigError(f"{path}: could not be read ({err.strerror})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise ConfigError(f"{path}: not valid YAML: {err}") from None
    if data is None:
        raise ConfigError(f"{path}: the file is empty; a config needs at least a task: key")
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping of keys at the top level, got {type(data).__name__}")
    if data.get("task") in CUSTOM_TASK_IDS:
        runner = dict(zip(CUSTOM_TASK_IDS, ("run_custom_rigid", "run_custom_deformable")))[data["task"]]
        raise ConfigError(f"{path}: task: {data['task']} needs a Python object; run it with "
                          f"physflow.run.custom.{runner}(obj, start=..., goal=...)")
    return validate_config(data, path)
