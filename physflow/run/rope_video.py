"""The imagined rope videos of the rope task: one hand pulling the rope straight by one end.

``rope_motions`` is the planning model (``physflow.run.rope.planning_model``) under a scripted
pull (``physflow.plan.deformable.rope_model.straightening_flow``), with natural variations
(which end, how far, how high): a motion one gripper can reproduce, unlike the flow package's
both-ends motion (``flow.rope_motion: both_ends``). ``video_source`` is the config's embedded
video source (``physflow.flow.task_video``) with these motions for the rope.
"""

from __future__ import annotations

import numpy as np

from physflow.run.rope import planning_model
from physflow.tasks.rope_coupling import REACH_REGION

PULL_REGION = REACH_REGION  # xy box [m] the pulled end must end in: in the camera's view and reach
REACH = np.array([1.25, 1.4])  # rope lengths from the far end the pulled end ends at (uniform)
FLOW_OVERHANG = 0.02  # m the imagined gripper closes beyond the end: straightened, the rope then
# has no hook (held particles keep their curve; centred on the end: 2 cm hook, measured)


def pull_direction(points: np.ndarray, grasp: int, reach: float) -> tuple[np.ndarray, float]:
    """((2,) unit direction, distance [m] outside ``PULL_REGION``) to pull end ``grasp`` of the
    rope ``points`` (N,3) [m] along.

    Straight away from the far end unless that ends the pull (``reach`` rope lengths from the
    far end) outside ``PULL_REGION``: then the smallest turn (15 degree steps, up to 90) that
    ends inside, else the turn ending nearest to it.
    """
    far = points[-1] if grasp < len(points) // 2 else points[0]
    length = float(np.sum(np.linalg.norm(np.diff(points, axis=0), axis=1)))
    away = points[grasp, :2] - far[:2]
    heading = np.arctan2(away[1], away[0])
    low, high = np.asarray(PULL_REGION, float)
    best = (np.inf, None)
    for turn in sorted(np.deg2rad(np.arange(-90, 91, 15)), key=lambda a: (abs(a), a)):
        d = np.array([np.cos(heading + turn), np.sin(heading + turn)])
        goal = far[:2] + reach * length * d
        outside = float(np.linalg.norm(np.maximum(low - goal, 0) + np.maximum(goal - high, 0)))
        if outside == 0.0:
            return d, 0.0
        best = min(best, (outside, d), key=lambda b: b[0])
    return best[1], best[0]


def rope_motions(spec, cfg_flow, cfg_deform, seed: int, start: np.ndarray | None = None):
    """``CandidateMotion`` list: the planning rope pulled straight, ``cfg_flow.candidates`` variations,
    from ``start`` (N,3) [m] (default: the task's true start particles).

    The end, grasped ``FLOW_OVERHANG`` beyond it, is drawn ``REACH`` (1.25-1.4) rope lengths from
    the far end, so the whole rope is dragged and lies straight behind it (planning model on the
    task's curves, 8 seeds: deviation 2-18 mm at 1.3 lengths; at 1.0 the middle keeps its bend,
    6-7 cm), along ``pull_direction`` (in view and reach).
    Candidates alternate between the ends whose pull ends inside ``PULL_REGION`` (the nearest
    one if neither does).

    Implausible kinds are made from the first natural motion: ``through_table`` sinks it by 3 cm,
    ``jump`` skips ahead mid-way, ``wrong_way`` plays it backwards (rope curling up).
    """
    from physflow.flow.candidates import CandidateMotion
    from physflow.plan.deformable.rope_model import straightening_flow

    start = np.asarray(spec.goal.start_particles if start is None else start, float)
    ground = float(start[:, 2].min())
    builder, params = planning_model(start, cfg_deform, ground)
    rng = np.random.default_rng(seed)
    duration = (cfg_flow.frame_count - 1) / cfg_flow.fps
    motions = []
    misses = {e: pull_direction(start, e, REACH.mean())[1] for e in (0, len(start) - 1)}
    ends = [e for e, miss in misses.items() if miss == 0.0] or [min(misses, key=misses.get)]
    for i in range(cfg_flow.candidates):
        end = ends[i % len(ends)]
        lift, reach = float(rng.uniform(0.02, 0.05)), float(rng.uniform(*REACH))
        positions, _ = straightening_flow(builder, params, grasp_particle=end, duration=duration, lift=lift,
                                          reach=reach, direction=pull_direction(start, end, reach)[0],
                                          overhang=FLOW_OVERHANG)
        idx = np.round(np.linspace(0, len(positions) - 1, cfg_flow.frame_count)).astype(int)
        motions.append(CandidateMotion(f"natural-{i}", True, particles=positions[idx].astype(np.float64)))
    return motions + implausible_motions(motions[0].particles, cfg_flow.implausible, rng)


def implausible_motions(base: np.ndarray, kinds, rng: np.random.Generator) -> list:
    """``CandidateMotion`` list of the implausible ``kinds`` made from the natural rope motion
    ``base`` (T, N, 3) [m]: ``through_table`` sinks it by 3 cm, ``jump`` skips ahead mid-way,
    ``wrong_way`` plays it backwards."""
    from physflow.flow.candidates import CandidateMotion, skip_ahead

    out = []
    for kind in kinds:
        if kind == "through_table":
            sink = np.linspace(0, 0.03, len(base))[:, None, None] * np.array([0, 0, 1.0])
            out.append(CandidateMotion(kind, False, particles=base - sink))
        elif kind == "jump":
            out.append(CandidateMotion(kind, False, particles=skip_ahead(base, rng)))
        else:
            out.append(CandidateMotion(kind, False, particles=base[::-1].copy()))
    return out


def video_source(env, cfg, keyframes=None, truths=None, perception=None, view=None):
    """The embedded video source of ``physflow.flow.task_video`` for this config; for the rope
    with ``flow.rope_motion: one_end`` its motions are :func:`one_end_motions`; without the
    ``video_goal`` oracle, a rigid task's motions go to the goal stated relative to the target
    ``perception`` (the run's ``Perception``) finds in ``view`` (its first ``RobotView``;
    ``physflow.run.goal_rules.perceived_rigid_motions``). ``truths``: the run's
    ``physflow.run.oracle.Truths`` (default: the config's switches)."""
    from physflow.flow.task_video import ImaginedTaskVideoSource
    from physflow.run.oracle import Truths
    from physflow.tasks import CLOTH_TASK_ID, OBJECT_TASK_IDS

    truths = Truths.from_config(cfg) if truths is None else truths
    spec = env.unwrapped.task_spec()
    show_robot = not truths.use("video_robot_hidden")
    motions, note = None, None
    if env.unwrapped.TASK_ID in OBJECT_TASK_IDS:
        from physflow.run.cloth import cloth_video_motions
        from physflow.run.plush import plush_video_motions

        if perception is None or view is None:
            raise ValueError("video_source: PlushToBin's carries and FoldCloth's folds need the perception and "
                             "first view")
        imagine = cloth_video_motions if env.unwrapped.TASK_ID == CLOTH_TASK_ID else plush_video_motions

        def motions():
            return imagine(cfg, perception, view)
    elif spec.object_kind in ("rigid", "articulated") and not truths.use("video_goal"):
        from physflow.run.goal_rules import perceived_drawer_motions, perceived_rigid_motions

        if perception is None or view is None:
            raise ValueError("video_source: without the video_goal oracle it needs the perception and first view")

        def motions():
            if spec.object_kind == "articulated":
                return perceived_drawer_motions(cfg, perception, view)
            return perceived_rigid_motions(cfg, perception, view, keyframes)
    elif spec.object_kind != "deformable" or cfg.flow.rope_motion != "one_end":
        truths.require("video_goal", "the imagined video")
        note = {"frame": "observed", "goal": "the task's true goal (oracle.video_goal)"}
    elif getattr(env.unwrapped, "rope_plant", "chain") == "volumetric" and not truths.use("rope_particles"):
        from physflow.run.rope_sensing import rope_sensing

        if perception is None:
            raise ValueError("video_source: the perceived rope (oracle.rope_particles off) needs the perception")
        note = {"frame": "observed", "goal": f"{pull_goal(env)}, from its centreline estimated from three depth "
                                             "sensors"}

        def motions():
            return one_end_motions(env, spec, cfg, start=rope_sensing(perception).centreline())
    else:
        truths.require("rope_particles", "the imagined rope pull")
        note = {"frame": "observed", "goal": f"{pull_goal(env)}, from its true particles (oracle.rope_particles)"}

        def motions():
            return one_end_motions(env, spec, cfg, start=spec.goal.start_particles)
    if perception is not None and note is not None:  # (the perceived goal records its own)
        perception.conditioning = note
    labels = truths.switches["grounding"]  # only the oracle's grounding reads the renderer's labels

    def source(motions, overlay=None):
        return ImaginedTaskVideoSource(env, frame_count=cfg.flow.frame_count, fps=cfg.flow.fps,
                                       count=cfg.flow.candidates, implausible=tuple(cfg.flow.implausible),
                                       keyframes=keyframes, seed=cfg.seed, motions=motions, show_robot=show_robot,
                                       segmentation=labels, overlay=overlay)

    fl = cfg.flow.flaws
    if spec.object_kind != "rigid" or not (fl.end_position or fl.end_yaw_deg or fl.wobble or fl.hand):
        return source(motions)
    flawed = flawed_motions(source(motions).motions(), fl, cfg.seed)
    return source(lambda: flawed, hand_overlay(cfg.seed) if fl.hand else None)


def pull_goal(env) -> str:
    """What the rope task's one-end motions end in, for ``results.json`` ``conditioning``."""
    shape = env.unwrapped.placed_shape
    if shape is None:
        return "one end pulled until the rope lies straight"
    return f"one end laid along the stated letter {shape.name}"


def one_end_motions(env, spec, cfg, *, start: np.ndarray) -> list:
    """The rope task's one-hand motions from ``start`` (N, 3) [m] (``spec``: the episode's
    ``TaskSpec``): pulled straight (:func:`rope_motions`), or laid into the shape the task
    states (``physflow.run.rope_shape_video.shape_motions``)."""
    shape = env.unwrapped.placed_shape
    if shape is None:
        return rope_motions(spec, cfg.flow, cfg.deformable, cfg.seed, start=start)
    from physflow.run.rope_shape_video import shape_motions

    return shape_motions(shape, cfg.flow, cfg.deformable, cfg.seed, start)


def flawed_motions(motions, flaws, seed: int) -> list:
    """The natural rigid candidates of ``motions`` with a generated video's flaws (``flaws``: a
    ``VideoFlawsConfig``; ``physflow.flow.video_flaws.flawed_poses``), each seeded apart; the
    implausible ones as they are."""
    from dataclasses import replace

    from physflow.flow.video_flaws import flawed_poses

    out = []
    for i, m in enumerate(motions):
        if m.plausible and m.object_poses is not None:
            rng = np.random.default_rng([seed, 7919, i])
            m = replace(m, object_poses=flawed_poses(m.object_poses, rng, end_position=flaws.end_position,
                                                     end_yaw=np.deg2rad(flaws.end_yaw_deg), wobble=flaws.wobble))
        out.append(m)
    return out


def hand_overlay(seed: int):
    """``ImaginedTaskVideoSource`` overlay: a hand painted over the carried object (seeded)."""
    from physflow.flow.video_flaws import paint_hand

    def overlay(video, motion):
        if motion.object_poses is None:
            return video
        return paint_hand(video, motion.object_poses, np.random.default_rng([seed, 104729, len(motion.label)]))

    return overlay
