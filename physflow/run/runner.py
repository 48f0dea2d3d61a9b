"""One end-to-end run: observe -> flow candidates -> select -> plan -> execute -> evaluate.

``run_task(cfg)`` makes the task's ManiSkill env, moves the arm out of the camera's view where the
camera sees it (``physflow.run.look_pose``), reads the initial observation, generates and
selects the 3D object flow (``physflow.flow.generator``, or loads ``flow.file``), executes it
(rope: sampling MPC on the env's spring-mass rope; rigid / drawer: grasp + object-centric TCP
targets, by trajectory optimisation or the EE controller: ``rigid.executor``) and evaluates the task's success. The run folder (``physflow.viz.run_files`` layout)::

    RUN_DIR/results.json   success, metrics, seconds per module, failure_class, config, look_pose, plant and twin (rope)
    RUN_DIR/images/        flow images of the candidates (candidate_<i>.png)
    RUN_DIR/video.mp4      the execution seen by the render camera
    RUN_DIR/plots/         mpc_cost.png (rope), tracking_error.png
    RUN_DIR/scene.npz, flows/candidate_XX.npz, sim.npz (rope), robot.npz  (for physflow view)

A run folder is complete or absent: everything is written into a hidden sibling folder that is
renamed into place at the very end; an interrupted run leaves only that ``.<name>.partial-<pid>``,
which the next run beside it removes once the process is gone. What may be replaced (an earlier
run, with ``force``) and what never is: ``physflow.run.folders``.
Failure classes (NovaFlow's four): ``video`` (the selected candidate is an implausible video),
``tracking`` (no flow could be extracted, or the selected one is too sparse or degenerate),
``grasp`` (the gripper holds nothing, or the object does not follow), ``execution`` (everything
else that missed).
"""

from __future__ import annotations

import json
import shutil
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np



# Python packages that ship the robots' URDFs (Spot's in physflow.robots, the Panda's in mani_skill)
ROBOT_PACKAGES = ("physflow.robots", "mani_skill")


def run_folder(cfg) -> Path:
    return Path(cfg.output_dir) / f"{cfg.name}_seed{cfg.seed}"


def make_env(cfg, **env_kwargs):
    """The config's ManiSkill env (RGB-D + segmentation, rgb render). Control: EE delta pose for
    the rope and the ``ee`` rigid executor, joint positions for the ``trajopt`` one. No reward is
    computed (nothing reads it; a dense reward reads the goal every step)."""
    import gymnasium as gym

    import physflow.tasks.envs  # noqa: F401  (registers the envs)
    from physflow.run.rigid import control_mode_for
    from physflow.tasks import OBJECT_TASK_IDS, ROPE_TASK_IDS, SHAPE_TASK_ID

    w, h = cfg.camera.width, cfg.camera.height
    if cfg.scene_variation:
        env_kwargs = dict(env_kwargs, scene_variation=True)
    rope = cfg.task in ROPE_TASK_IDS
    mode = "pd_ee_delta_pose" if rope or cfg.task in OBJECT_TASK_IDS else control_mode_for(cfg)
    if rope:
        env_kwargs = dict(env_kwargs, rope_plant=cfg.deformable.plant)
    if cfg.task == SHAPE_TASK_ID:
        env_kwargs = dict(env_kwargs, shape=cfg.goal.shape)
    return gym.make(cfg.task, **env_kwargs, robot_uids=cfg.robot, obs_mode="rgb+depth+segmentation",
                    reward_mode="none", control_mode=mode, render_mode="rgb_array",
                    sensor_configs=dict(width=w, height=h),
                    human_render_camera_configs=dict(width=cfg.execution.video_size, height=cfg.execution.video_size))


class _Timer:
    def __init__(self):
        self.seconds: dict[str, float] = {}

    @contextmanager
    def __call__(self, name: str):
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[name] = self.seconds.get(name, 0.0) + time.perf_counter() - t0


def _metrics(info: dict) -> dict:
    out = {}
    for k, v in info.items():
        if k == "success":
            continue
        arr = np.asarray(v.detach().cpu().numpy() if hasattr(v, "detach") else v).reshape(-1)
        if arr.size == 1 and np.isfinite(arr.astype(float)).all():
            out[k] = float(arr[0]) if arr.dtype.kind == "f" else (bool(arr[0]) if arr.dtype == bool else float(arr[0]))
    return out


def _say(enabled: bool, text: str) -> None:
    """A progress line on stderr (the env's setup shows no bar)."""
    if enabled:
        print(f"physflow: {text}", file=sys.stderr, flush=True)


def _bar(enabled: bool, total: int, desc: str):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, disable=not enabled, leave=False, dynamic_ncols=True)


def flow_generator(cfg, source, image_dir: Path | None = None, truths=None, object_mask=None):
    """The config's :class:`physflow.flow.generator.FlowGenerator` over a video ``source``;
    ``truths``: the run's ``physflow.run.oracle.Truths`` (default: the config's switches);
    ``object_mask``: (H, W) bool the object on the observed first frame, which the grounding
    carries through each video when the ``grounding`` oracle is off."""
    from physflow.flow.calibrate import AffineDepthCalibrator, MedianScaleCalibrator
    from physflow.flow.depth import MonocularDepthModel, NoisyRenderedDepth
    from physflow.flow.generator import FlowGenerator
    from physflow.flow.ground import SegmentationGrounder
    from physflow.flow.mask_propagation import PropagatedMaskGrounder
    from physflow.flow.track import LucasKanadeTracker
    from physflow.run.flow_sources import flow_selector
    from physflow.run.oracle import Truths
    from physflow.tasks import TASK_OBJECT_KINDS

    truths = Truths.from_config(cfg) if truths is None else truths
    f = cfg.flow
    if truths.use("video_depth"):
        depth = NoisyRenderedDepth(f.depth_scale_error, f.depth_noise, seed=cfg.seed)
    else:
        depth = MonocularDepthModel(seed=cfg.seed)
    calibration = f.calibration or ("median" if truths.switches["video_depth"] else "affine")
    calibrator = (MedianScaleCalibrator() if calibration == "median"
                  else AffineDepthCalibrator(spatial=False, seed=cfg.seed))
    if truths.use("grounding"):
        grounder = SegmentationGrounder()
    elif object_mask is None:
        raise ValueError("flow_generator: grounding without the oracle needs the observed object_mask")
    else:
        deformable = TASK_OBJECT_KINDS.get(cfg.task) == "deformable"  # the rope: carried by its own points
        grounder = PropagatedMaskGrounder(object_mask, depth=depth, deformable=deformable)
    if f.selector == "vlm" or truths.switches["selector_goal"]:
        selector = flow_selector(cfg, image_dir)  # geometric (its target from the request) or the VLM
    else:  # plausibility and the perceived target, never the true goal
        from physflow.flow.select_perceived import PerceivedSelector

        selector = PerceivedSelector()
    return FlowGenerator(source, depth=depth, calibrator=calibrator,
                         tracker=LucasKanadeTracker(grid=f.track_grid, reseed=f.reseed, mask_motion=f.track_mask_motion),
                         grounder=grounder, selector=selector, min_visible=f.min_visible,
                         min_track_frames=max(3, f.frame_count // 16) if f.reseed > 0 else None,
                         image_dir=image_dir)


def _generate_flow(env, cfg, frame, perception, image_dir: Path, timer: _Timer, show: bool, keyframes=None):
    """(FlowResult or None, selected flow or None, failure class or None, message)."""
    from physflow.flow.novaflow_client import NovaFlowError
    from physflow.flow.types import FlowFormatError, ObjectFlow
    from physflow.run.flow_request import flow_request
    from physflow.run.flow_sources import EXTERNAL_SOURCES, external_source
    from physflow.run.rope_video import video_source

    if cfg.flow.source == "file":
        with timer("flow_load"):
            flow = ObjectFlow.load(cfg.flow.file)
        return None, flow, None, f"flow from {cfg.flow.file}"
    if keyframes is None and cfg.goal.keyframes is not None:
        keyframes = np.load(cfg.goal.keyframes)
    try:  # without the oracles, an observation with no object or target in it ends here
        request = flow_request(frame, perception)
        if cfg.flow.source not in EXTERNAL_SOURCES:
            source = video_source(env, cfg, keyframes, perception.truths, perception, frame)
    except FlowFormatError as err:
        return None, None, "tracking", str(err)
    if cfg.flow.source in EXTERNAL_SOURCES:  # the run folder keeps the NovaFlow jobs' files
        source, total = external_source(cfg, env.unwrapped.task_spec(), frame, image_dir.parent / "novaflow"), None
    else:
        total = cfg.flow.candidates + len(cfg.flow.implausible)
    bar = _bar(show, total, "flow candidates")
    mask = None if perception.truths.switches["grounding"] else perception.object_mask(frame)
    generator = flow_generator(cfg, source, image_dir, perception.truths, object_mask=mask)
    try:
        result = generator.generate(request, on_candidate=lambda _: bar.update(1))
    except NovaFlowError as err:  # timeouts, server errors, malformed outputs: no usable video
        return None, None, "video", str(err)
    except FlowFormatError as err:
        return None, None, "tracking", str(err)
    finally:
        bar.close()
        for k, v in generator.seconds.items():
            timer.seconds[f"flow_{k}"] = timer.seconds.get(f"flow_{k}", 0.0) + v
    failure, message = selection_failure(result)
    return result, result.flow, failure, message


def selection_failure(result) -> tuple[str | None, str]:
    """(failure class or None, message) of a FlowResult's selected candidate: ``video`` for an
    implausible video (selection was fooled). A natural candidate that misses a plausibility
    check is still executed: the selector picked the least implausible one (a rope flow that kept
    fewer tracks still guides the MPC; a rigid flow too sparse for Kabsch fails as ``tracking``
    in the executor)."""
    chosen = result.candidates[result.selected]
    if chosen.plausible is False:
        return "video", f"selected candidate {chosen.label} is an implausible video"
    return None, f"selected candidate #{result.selected} ({chosen.label})"


def candidate_records(result) -> list[dict]:
    """results.json's ``candidates``: per flow candidate, in generation order, the video
    generator's own label (``video_label_plausible``: False for a deliberately implausible
    video, None if unknown) beside the selector's verdict (``selected``, ``selector_plausible``,
    ``selector_checks``: the plausibility checks it failed, [] if none; ``score``: its cost,
    lower is better), ``error`` for a candidate that yielded no flow, and ``flow_index``: its
    file in ``flows/`` (None without a flow). [] for a flow file."""
    if result is None:
        return []
    usable = [i for i, c in enumerate(result.candidates) if c.flow is not None]
    return [{"index": i, "label": c.label, "video_label_plausible": c.plausible, "selected": i == result.selected,
             "selector_plausible": None if c.score is None else bool(c.score.plausible),
             "selector_checks": None if c.score is None else list(c.score.reasons),
             "score": None if c.score is None else float(c.score.cost), "error": c.error,
             "flow_index": usable.index(i) if i in usable else None}
            for i, c in enumerate(result.candidates)]


def _scene_cloud(frame, max_points: int = 20000, seed: int = 0):
    from physflow.viz.run_files import ScenePointCloud

    valid = frame.depth > 0
    pts = frame.backproject(valid).astype(np.float32)
    cols = frame.rgb[valid].astype(np.uint8)
    if len(pts) > max_points:
        keep = np.random.default_rng(seed).choice(len(pts), max_points, replace=False)
        pts, cols = pts[keep], cols[keep]
    return ScenePointCloud(pts, cols) if len(pts) else None


def _execute(env, flow, cfg, perception, recorder, timer, show):
    """(execution details dict, plot series dict, failure class or None, message)."""
    kind = perception.object_kind
    if kind == "deformable":
        from physflow.run.plush import execute_object
        from physflow.run.rope import execute_rope
        from physflow.tasks import OBJECT_TASK_IDS

        bar = _bar(show, cfg.deformable.max_steps, "MPC steps")
        execute = execute_object if cfg.task in OBJECT_TASK_IDS else execute_rope
        with timer("execute"):
            log, plant = execute(env, flow, cfg, perception, on_step=recorder,
                                 progress=lambda k, n: (setattr(bar, "total", n), bar.update(1)))
        bar.close()
        held = log.particles_held
        if held == 0:
            return {"particles_held": 0}, {}, "grasp", f"the gripper closed on no {perception.object_name} particle"
        arr = log.as_arrays()
        detail = {"particles_held": held, "mpc_steps": int(len(arr["actions"])),
                  "mpc_seconds_per_step": float(np.mean(arr["step_seconds"])) if len(arr["step_seconds"]) else 0.0,
                  "final_tracking_error_m": float(arr["tracking_error"][-1]),
                  "mean_tcp_error_m": float(np.mean(plant.tcp_error)) if plant.tcp_error else 0.0}
        if hasattr(plant, "settled_steps"):
            detail["settle_steps"] = plant.settled_steps
        if getattr(plant, "perceived", None) is not None:
            detail["twin_steps_diverged"] = plant.perceived.diverged
        steps = np.arange(len(arr["planned_cost"]))
        plots = {"mpc_cost": {"planned cost": (steps, arr["planned_cost"])},
                 "tracking_error": {"rope to flow [m]": (np.arange(len(arr["tracking_error"])), arr["tracking_error"]),
                                    "TCP to command [m]": (np.arange(1, len(plant.tcp_error) + 1), plant.tcp_error)}}
        return detail, plots, None, "MPC finished"
    from physflow.run.rigid import execute_rigid

    bar = _bar(show, flow.frame_count, "tracking waypoints")
    with timer("execute"):
        ex = execute_rigid(env, flow, cfg, perception, on_step=recorder,
                           progress=lambda k, n: (setattr(bar, "total", n), bar.update(1)))
    bar.close()
    detail = {"grasp_found": ex.grasp is not None, "object_lag_m": None if np.isnan(ex.object_lag) else ex.object_lag,
              "mean_tracking_error_m": float(np.mean(ex.tracking_error)) if ex.tracking_error else None,
              "replanned_after": list(ex.replans)}
    plots = {"tracking_error": {"TCP to target [m]": (np.arange(len(ex.tracking_error)), ex.tracking_error)}}
    if ex.grasp is not None:
        detail["ee_targets"] = ex.ee_targets
    return detail, plots, ex.failure, ex.message or "executed"


def run_task(cfg, *, out_dir: Path | None = None, show_progress: bool = True, env_kwargs: dict | None = None,
             keyframes=None, force: bool = False) -> tuple[dict, Path]:
    """Run ``cfg`` (a ``TaskConfig``) end to end; returns (results dict, run folder).

    out_dir: the run folder (default ``run_folder(cfg)``); an earlier run there is replaced only
    with ``force``, and a folder physflow did not write is never touched
    (``physflow.run.folders``: ``RunFolderError``, raised before the env is built).
    env_kwargs: extra ``gym.make`` arguments (a custom task's object); keyframes: (M,4,4)
    object poses for the embedded video source, overriding ``goal.keyframes``.
    """
    from physflow.run.folders import (RunFolderError, check_run_folder, clean_stale_partials, partial_folder,
                                      swap_into_place)
    from physflow.run.look_pose import first_look
    from physflow.run.oracle import Truths
    from physflow.run.outputs import StepRecorder, plot_series, write_video
    from physflow.run.perception import Perception

    final = Path(out_dir) if out_dir is not None else run_folder(cfg)
    check_run_folder(final, force=force)
    tmp = partial_folder(final)
    try:
        final.parent.mkdir(parents=True, exist_ok=True)
        clean_stale_partials(final.parent)
        (tmp / "images").mkdir(parents=True)
        (tmp / "plots").mkdir()
    except OSError as err:
        shutil.rmtree(tmp, ignore_errors=True)
        raise RunFolderError(f"{final}: cannot be written ({err.strerror}: {err.filename})") from None
    timer = _Timer()
    truths = Truths.from_config(cfg)
    env = None
    try:
        _say(show_progress, f"building the {cfg.task} scene with the {cfg.robot} (30-45 s on a CPU) ...")
        with timer("setup"):
            env = make_env(cfg, **(env_kwargs or {}))
            env.reset(seed=cfg.seed)
        _say(show_progress, f"scene ready in {timer.seconds['setup']:.1f} s")
        u = env.unwrapped
        with timer("look_pose"):  # the arm out of the camera's view before the first look
            look = first_look(env, cfg, truths)
        with timer("observe"):
            perception = Perception(env, cfg, truths)
            frame = perception.observe()
        if perception.object_kind == "deformable" and cfg.deformable.twin == "identified":
            from physflow.run.rope import identify_before_task

            with timer("identify"):  # the witness: the plant's centreline, for the record's held-out score only
                identify_before_task(env, cfg, perception, witness=u.rope_positions)
                frame = perception.observe()  # the rope as the probes left it
        recorder = StepRecorder(cfg.execution.video, cfg.execution.video_every)
        flow_result, flow, failure, message = _generate_flow(env, cfg, frame, perception, tmp / "images", timer,
                                                               show_progress, keyframes)
        detail, plots = {}, {}
        if flow is not None and failure in (None, "video"):
            detail, plots, exec_failure, exec_message = _execute(env, flow, cfg, perception, recorder, timer,
                                                                 show_progress)
            if failure is None:
                failure, message = exec_failure, exec_message
        with timer("evaluate"):
            info = u.evaluate()
            success = bool(np.asarray(info["success"].cpu() if hasattr(info["success"], "cpu") else info["success"]).any())
            metrics = _metrics(info)
        if success:
            failure = None
        elif failure is None:
            failure = "execution"
        ee_targets = detail.pop("ee_targets", None)
        with timer("write"):
            for name, series in plots.items():
                plot_series(tmp / "plots" / f"{name}.png", series, title=name.replace("_", " "),
                            xlabel="step", ylabel="cost" if name == "mpc_cost" else "m", log=name == "mpc_cost")
            video = write_video(tmp / "video.mp4", recorder.frames, cfg.execution.video_fps)
            flows = [c.flow for c in flow_result.candidates if c.flow is not None] if flow_result else (
                [flow] if flow is not None else [])
            selected = None
            if flow_result is not None:
                usable = [i for i, c in enumerate(flow_result.candidates) if c.flow is not None]
                selected = usable.index(flow_result.selected)
            elif flows:
                selected = 0
            results = {
                "task": cfg.task, "robot": cfg.robot, "seed": cfg.seed, "success": success,
                "failure_class": failure, "message": message, "metrics": metrics, "execution": detail,
                "seconds": {k: round(v, 3) for k, v in timer.seconds.items()},
                "candidates": candidate_records(flow_result),
                "selection": None if flow_result is None else flow_result.selection,
                "video": "video.mp4" if video else None, "config": json.loads(cfg.model_dump_json()),
                "privileged": truths.used, "conditioning": perception.conditioning,
                "look_pose": look,
            }
            if hasattr(u, "hidden_plant"):  # the rope's or the toy's plant: for evaluation only, no planner reads it
                results["plant"] = {"kind": getattr(u, "rope_plant", u.STATE_GROUP), **(u.hidden_plant() or {})}
            if perception.twin is not None:
                results["twin"] = perception.twin
            _write_viewer_files(tmp, results, flows, selected, frame, recorder, u, cfg, ee_targets)
        results["seconds"]["write"] = round(timer.seconds["write"], 3)
        results["seconds"]["total"] = round(sum(v for k, v in timer.seconds.items()), 3)
        _rewrite_results(tmp, results)
        swap_into_place(tmp, final, force=force)
        return results, final
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    finally:
        if env is not None:
            env.close()


def _write_viewer_files(tmp, results, flows, selected, frame, recorder, u, cfg, ee_targets):
    from physflow.viz.robot_trajectory import RobotTrajectory, package_urdf_path
    from physflow.viz.run_files import write_run

    sim = None
    if recorder.particles:
        from physflow.sim.recording import SpringMassTrajectory

        q = np.stack(recorder.particles)
        springs = np.stack([np.arange(q.shape[1] - 1), np.arange(1, q.shape[1])], 1).astype(np.int32)
        sim = SpringMassTrajectory(q, springs, fps=20.0, label="rope")
    robot = None
    if recorder.qpos:
        desc = u.robot_description()
        urdf = package_urdf_path(desc.urdf_path, ROBOT_PACKAGES)  # a run folder that works on another machine
        robot = RobotTrajectory(cfg.robot, urdf, tuple(desc.qpos_joint_names), np.stack(recorder.qpos),
                                20.0, u.robot_base_pose().matrix(),
                                np.zeros((0, 4, 4)) if ee_targets is None else np.asarray(ee_targets))
    write_run(tmp, results=results, scene=_scene_cloud(frame, seed=cfg.seed), flows=flows, selected_flow=selected,
              sim=sim, robot=robot)


def _rewrite_results(folder: Path, results: dict) -> None:
    """Replace results.json (adds the write/total seconds) atomically, keeping the viewer's keys."""
    from physflow.files import write_text_atomic

    path = folder / "results.json"
    merged = dict(json.loads(path.read_text()), **results)
    write_text_atomic(path, json.dumps(merged, indent=2, sort_keys=True) + "\n")
