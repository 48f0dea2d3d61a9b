"""PlushToBin, FoldCloth and a custom spring-mass object in the runner: the object's twin, the look position, the closed-loop MPC in the env.

The object (the plush toy, the towel) as the planner knows it: without ``oracle.object_particles``,
the twin of its first look through the env's three depth sensors
(``physflow.run.object_sensing.PerceivedObject``; the towel: a sheet), re-estimated from their
clouds at every MPC step; with it, the plant's true particles. The
planning model is a spring-mass twin on those particles (PhysTwin's radius springs of the
config's ``model_stiffness``, PhysTwin's default damping and friction, substep ``model_dt``);
the imagined carries are ``physflow.run.plush_video``'s, the imagined folds
``physflow.run.cloth``'s. The MPC holds the toy at its top (the towel: where its fold grasps,
``physflow.run.cloth.fold_grasp``, that particle also held to the fold's path: ``fold_targets``)
from the flow's first frame to its last, then the gripper opens, rises and waits ``SETTLE_STEPS``
control steps (with ``oracle.object_at_rest``: until the plant's fastest particle is below the
task's rest speed, at most as long).
Units: m, s.
"""

from __future__ import annotations

import numpy as np

from physflow.robots import CONTROL_DT
from physflow.run.plants import GripperPlant

GRIP_FLOOR = 0.012  # m: the pinch point stays this far above the table
LIFT_MARGIN = 0.03  # m the pinch point may rise above the flow's highest point
SETTLE_STEPS = 40  # control steps (2 s) the released toy is given to come to rest
APPROACH = 0.08  # m above the grasp the gripper comes down from


CUSTOM_LIFT = 0.04  # m over the table a custom object's carry clears (plus plush_video.CLEARANCE)
LOOK_SHIFT = (-0.35, 0.0, 0.28)  # m: the gripper's look position from where it stands at the start: up and back


def take_look_position(env) -> dict:
    """Move the gripper up and back, toward the robot (``LOOK_SHIFT`` in the robot's frame from
    where the gripper stands: the robot's own state, nothing of the scene) before the first look:
    at home both robots' hands stand over the middle of the table, by the bin, and the imagined
    carry would pass behind them (the towel's fold likewise). Returns the ``results.json`` ``look_pose`` record."""
    from physflow.plan.rigid.ee import top_down_rotation
    from physflow.run.plants import TcpDriver

    u = env.unwrapped
    base = u.robot_base_pose().matrix()
    grip = u.grip_matrix()[:3, 3] + base[:3, :3] @ np.asarray(LOOK_SHIFT)
    rotation = top_down_rotation(np.array([1.0, 0.0]), u.robot_uids)
    driver = TcpDriver(env)
    error = driver.move(grip - rotation @ u.grip_offset, rotation, steps=80, tol=0.01)
    return {"kind": "gripper position", "grip_m": np.round(u.grip_matrix()[:3, 3], 4).tolist(),
            "position_error_m": round(float(error), 4)}


def planning_model(points: np.ndarray, cfg, ground: float, pitch: float, sheet: bool = False):
    """(builder, SimParams) of the planning twin on ``points`` (N,3) [m] (a lattice of ``pitch``;
    ``sheet``: one layer, ``sheet_twin``'s springs) for ``DeformableConfig`` ``cfg``, over a
    ground at ``ground`` [m]."""
    from physflow.run.object_sensing import TWIN_VALUES, twin_params, twin_springs

    values = dict(TWIN_VALUES, spring_Y=cfg.model_stiffness)
    builder, _, _ = twin_springs(points, pitch, values, sheet)
    substeps = max(1, int(round(CONTROL_DT / cfg.model_dt)))
    params = twin_params(values, ground).replace(dt=CONTROL_DT / substeps, substeps=substeps, controller_Y=1e3)
    return builder, params


def is_sheet(perception) -> bool:
    """Whether the run's object is a thin sheet (FoldCloth's towel)."""
    from physflow.tasks import CLOTH_TASK_ID

    return perception.u.TASK_ID == CLOTH_TASK_ID


def object_sensing(perception):
    """The run's ``PerceivedObject`` (made at the first call: the first look; ``perception``
    keeps it)."""
    from physflow.run.object_sensing import PerceivedObject

    if perception.object_sensing is None:
        perception.object_sensing = PerceivedObject(perception.u, table_height=perception.table_top(),
                                                    seed=perception.cfg.seed, sheet=is_sheet(perception))
    return perception.object_sensing


def known_object(perception):
    """(points (N,3) [m], lattice pitch [m], PerceivedObject or None): the object's particles as
    the run may know them: the sensors' estimate, or the plant's (``oracle.object_particles``)."""
    if perception.truths.use("object_particles"):
        u = perception.u
        return u.object_positions(), u.particle_pitch, None
    sensed = object_sensing(perception)
    return sensed.positions.copy(), sensed.pitch, sensed


def bin_goal(perception, view) -> tuple[np.ndarray, float, dict]:
    """(bin centre (2,) [m], its wall's top [m], the ``conditioning`` record): the perceived bin,
    or the task's (``oracle.video_goal``)."""
    if perception.truths.use("video_goal"):
        b = perception.u.bin_box
        return (np.asarray(b.centre, float), b.table_height + b.height,
                {"frame": "observed", "goal": "the task's true bin (oracle.video_goal)"})
    target = perception.target_cluster(view)
    return (np.asarray(target.footprint_centre, float), float(target.top),
            {"frame": "observed", "goal": "in the perceived bin",
             "target": {"footprint_centre_m": np.round(target.footprint_centre, 4).tolist(),
                        "footprint_size_m": np.round(target.footprint_size, 4).tolist(),
                        "top_m": round(float(target.top), 4)}})


def user_goal(perception, points: np.ndarray) -> tuple[np.ndarray, float, dict]:
    """(the pinch point's goal (2,) [m], the height its carry clears [m], the ``conditioning``
    record) of a custom object (``points`` (N,3) [m] as the run knows it): the goal position the
    user gave (the env's ``goal_xy``, an input, not a state) under the object's xy centroid,
    carried ``CUSTOM_LIFT`` over the table."""
    from physflow.run.plush_video import grasp_particle

    goal = np.asarray(perception.u.goal_xy, float)
    grip = points[grasp_particle(points), :2]
    return (goal + grip - points[:, :2].mean(axis=0), perception.table_top() + CUSTOM_LIFT,
            {"frame": "observed", "goal": "the user's goal position", "goal_xy_m": np.round(goal, 4).tolist()})


def plush_video_motions(cfg, perception, view) -> list:
    """The embedded imaginer's ``CandidateMotion`` list for PlushToBin and a custom object
    (``physflow.run.plush_video``)."""
    from physflow.run.plush_video import plush_motions
    from physflow.tasks import CUSTOM_DEFORMABLE_TASK_ID

    points, pitch, _ = known_object(perception)
    table = perception.table_top()
    builder, params = planning_model(points, cfg.deformable, float(points[:, 2].min()), pitch)
    if perception.u.TASK_ID == CUSTOM_DEFORMABLE_TASK_ID:
        centre, wall_top, perception.conditioning = user_goal(perception, points)
    else:
        centre, wall_top, perception.conditioning = bin_goal(perception, view)
    anchor = perception.u.object_positions()  # the renderer's one read: where its beads are drawn now
    return plush_motions(points, builder, params, centre, wall_top=wall_top, floor=table, anchor=anchor,
                         grasp_radius=perception.u.grasp_radius, cfg_flow=cfg.flow, seed=cfg.seed)


class ManiSkillObjectPlant(GripperPlant):
    """A coupled task's robot and object (the plush toy, the towel) as a ``RopePlant``: ``observe`` reads
    the sensors' estimate (``perceived``, a ``PerceivedObject``) or the env's particles;
    ``grasp_at`` comes down from above onto the given point, top-down, and closes."""

    def __init__(self, env, *, perceived=None, **kwargs) -> None:
        from physflow.plan.rigid.ee import top_down_rotation

        super().__init__(env, perceived=perceived, **kwargs)
        self.rotation = top_down_rotation(np.array([1.0, 0.0]), self.u.robot_uids)

    def _points(self) -> tuple[np.ndarray, np.ndarray]:
        if self.perceived is None:
            return self.u.object_positions(), self.u.object_velocities()
        self.perceived.update(self.driver.closed)
        return self.perceived.positions.copy(), self.perceived.velocities.copy()

    def observe(self):
        from physflow.plan.deformable.rope_rollout import RopeObservation

        points, velocities = self._points()
        return RopeObservation(points, self.grip_point(), velocities, 0.0)

    def grasp_at(self, tcp) -> int:
        from physflow.run.plush_video import GRASP_DEPTH

        grip = np.asarray(tcp, float) - [0.0, 0.0, GRASP_DEPTH]
        grip[2] = max(grip[2], self.table_height + GRIP_FLOOR)
        return self._close_at(grip, APPROACH, self.u.object_held)

    def settle(self, steps: int, at_rest=None) -> int:
        """Wait up to ``steps`` control steps (``at_rest``: a callable that ends the wait when
        True); returns the steps waited."""
        for k in range(int(steps)):
            if at_rest is not None and at_rest():
                return k
            self.driver.hold(1)
        return int(steps)


def execute_object(env, flow, cfg, perception, *, on_step=None, progress=None):
    """Closed-loop MPC of the env's object (the toy, the towel) toward ``flow``, then the release;
    returns (ExecutionLog, plant)."""
    from physflow.plan.deformable.correspondence import flow_arrays
    from physflow.plan.deformable.executor import DeformableExecutor
    from physflow.run.plush_video import grasp_particle
    from physflow.run.rope import mpc_config
    from physflow.tasks.plush import REST_SPEED

    u = env.unwrapped
    d = cfg.deformable
    points, pitch, sensed = known_object(perception)
    table = perception.table_top()
    plant = ManiSkillObjectPlant(env, env_steps=d.env_steps_per_mpc_step, on_step=on_step, perceived=sensed,
                                 table_height=table)
    sheet = is_sheet(perception)
    builder, params = planning_model(points, d, float(points[:, 2].min()), pitch, sheet)
    seen, visible, _ = flow_arrays(flow)
    # the toy is carried up over the wall at the flow's pace: no tighter vertical bound
    mpc = mpc_config(cfg, table, seen[visible], u.grasp_radius, grip_floor=GRIP_FLOOR, lift_margin=LIFT_MARGIN,
                     min_top=0.05, max_step_z=None)
    complete = None
    if sheet:
        from physflow.run.cloth import fold_grasp, fold_targets

        grasp, fold = fold_grasp(perception, points)

        def complete(targets):  # the flow loses the folded towel: the fold's own targets there
            return fold_targets(targets, points, fold, grasp, grip_height=table + GRIP_FLOOR)
    else:
        grasp = grasp_particle(points)
    executor = DeformableExecutor(builder, flow, config=mpc, params=params, complete=complete)
    executor.start(plant.observe())  # the flow matched to the object: its length in MPC steps
    log = executor.run(plant, steps=min(executor.total_steps, d.max_steps), grasp_particle=grasp, progress=progress)
    if log.particles_held == 0:
        return log, plant
    plant.release()
    at_rest = None
    if perception.truths.use("object_at_rest"):
        def at_rest():
            return float(np.linalg.norm(u.object_velocities(), axis=1).max()) < REST_SPEED
    plant.settled_steps = plant.settle(SETTLE_STEPS, at_rest)
    return log, plant
