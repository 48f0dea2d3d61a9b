"""A recorded rope run for the viewer's test and screenshot, made without the task runner.

A spring-mass rope on the table is dragged by one controller point (the gripper); a Panda
standing at ManiSkill's table-scene base pose follows the controller with its TCP (IK per
frame). The run folder then holds: the initial point cloud (table + rope), three flow
candidates (the rope's own simulated particle tracks, selected, and two perturbed copies), the
simulated trajectory, and the Panda's joint trajectory with its planned TCP waypoints.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from physflow.flow.types import ObjectFlow

from .robot_trajectory import RobotTrajectory
from .run_files import ScenePointCloud, write_run

__all__ = ["PANDA_BASE_POSITION", "record_rope_drag", "panda_follow", "write_demo_rope_run"]

PANDA_BASE_POSITION = np.array([-0.615, 0.0, 0.0])  # [m] ManiSkill's TableSceneBuilder puts the Panda here
_TOP_DOWN = np.diag([1.0, -1.0, -1.0])  # TCP z axis pointing down, x along world x
_GRIPPER_CLOSED_ON_ROPE = 0.004  # [m] per finger: closed on an 8 mm rope


def record_rope_drag(*, ring_count: int, ring_size: int, frames: int, dt: float, substeps: int,
                     length: float = 0.5, device: str = "cpu"):
    """Simulate a rope (along x, centred at the origin) dragged by its first ring; returns the trajectory.

    The controller moves with ``physflow.demo_rope.drag_path`` (lift, sweep an arc, lower).
    Returns a ``SpringMassTrajectory`` of frames + 1 frames at 1 / (dt · substeps) fps.
    """
    from physflow.demo_rope import drag_path
    from physflow.sim import SimParams, Solver, SpringMassBuilder
    from physflow.sim.recording import TrajectoryRecorder

    params = SimParams(dt=dt, substeps=substeps)
    b = SpringMassBuilder()
    half = 0.5 * length
    spacing = length / (ring_count - 1)
    b.add_rope((-half, 0.0, 0.005), (half, 0.0, 0.005), tube_radius=0.004, ring_size=ring_size,
               ring_count=ring_count, spring_radius=max(0.02, 2.5 * spacing), max_neighbours=30)
    c = b.add_controller(b.positions()[:ring_size].mean(axis=0))
    b.attach_controller(c, radius=max(0.015, 1.2 * spacing))
    model = b.finalize(device, params=params)
    state, control, solver = model.state(), model.control(), Solver(model)
    recorder = TrajectoryRecorder(model, label="rope")
    recorder.record(state)
    for v in drag_path(frames, recorder.fps):
        control.set_controller_velocity(v[None])
        solver.simulate(state, control, frames=1)
        recorder.record(state)
    return recorder.trajectory()


def panda_follow(tcp_positions: np.ndarray, *, base_position=PANDA_BASE_POSITION) -> tuple[np.ndarray, np.ndarray]:
    """Panda joints whose top-down TCP follows ``tcp_positions`` (T, 3) [m, world].

    Returns (joint_positions (T, 9): 7 arm joints [rad] then two fingers [m], TCP poses (T, 4, 4)
    in the world). Each frame's IK starts from the previous solution, so the motion is smooth.
    """
    from physflow.plan.ik import IKSolver
    from physflow.plan.kinematics import PANDA_HOME, panda_chain

    chain = panda_chain()
    solver = IKSolver(chain)
    q = PANDA_HOME.copy()
    joints, poses = [], []
    for p in np.asarray(tcp_positions, dtype=np.float64):
        target = np.eye(4)
        target[:3, :3] = _TOP_DOWN
        target[:3, 3] = p - base_position
        q = solver.solve(target, seeds=q[None], random_seeds=4, position_tol=2e-3).q
        joints.append(np.concatenate([q, [_GRIPPER_CLOSED_ON_ROPE] * 2]))
        world = chain.fk(q)
        world[:3, 3] += base_position
        poses.append(world)
    return np.array(joints), np.array(poses)


def _table_cloud(rng: np.random.Generator, rope_q0: np.ndarray, *, half_size=(0.45, 0.35), count=6000):
    """Table-top points (wood colour with noise) around the rope, and the rope's initial particles."""
    xy = rng.uniform(-1.0, 1.0, size=(count, 2)) * np.asarray(half_size)
    table = np.column_stack([xy, np.zeros(count)])
    shade = rng.normal(0.0, 12.0, size=(count, 1))
    table_rgb = np.clip(np.array([176, 134, 92]) + shade, 0, 255)
    rope_rgb = np.tile([200, 60, 40], (len(rope_q0), 1))
    points = np.concatenate([table, rope_q0]).astype(np.float32)
    return ScenePointCloud(points, np.concatenate([table_rgb, rope_rgb]).astype(np.uint8))


def _flow_candidates(rng: np.random.Generator, q: np.ndarray, fps: float, *, keypoints: int, count: int):
    """The rope's particle tracks on ``keypoints`` particles (candidate 0) and perturbed copies.

    A perturbed copy rotates the displacement from the first frame about z by ±(15..35)° and
    scales it by 0.7..1.2, plus 3 mm noise; 5 % of its entries are marked not visible.
    """
    idx = np.linspace(0, q.shape[1] - 1, keypoints).round().astype(int)
    track = q[:, idx].astype(np.float64)
    flows = [ObjectFlow(track, np.ones(track.shape[:2], bool), fps, "rope", "deformable", source="simulated")]
    for k in range(1, count):
        angle = np.radians(rng.uniform(15, 35)) * (1 if k % 2 else -1)
        rot = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]])
        disp = (track - track[:1]) @ rot.T * rng.uniform(0.7, 1.2)
        points = track[:1] + disp + rng.normal(0.0, 0.003, size=track.shape)
        points[..., 2] = np.maximum(points[..., 2], 0.0)
        visible = rng.random(track.shape[:2]) > 0.05
        flows.append(ObjectFlow(points, visible, fps, "rope", "deformable", source=f"perturbed copy {k}"))
    return flows


def write_demo_rope_run(folder, *, small: bool = True, seed: int = 0, frames: int | None = None) -> Path:
    """Simulate and write the demo rope run into ``folder`` (must not hold a run yet).

    small=True: a 20-ring × 4 rope, 30 frames of 160 substeps of 0.25 ms (a few seconds on one CPU core, for
    tests); small=False: the PhysTwin-sized reference rope (432 particles), 60 frames of PhysTwin's
    667 substeps of 50 µs. Seeded: the same seed writes the same files.
    """
    from physflow.robots.panda import PANDA_ARM_JOINTS, PANDA_GRIPPER_JOINTS, panda_urdf_path

    rng = np.random.default_rng(seed)
    if small:
        sim = record_rope_drag(ring_count=20, ring_size=4, frames=frames or 30, dt=2.5e-4, substeps=160)
    else:
        sim = record_rope_drag(ring_count=72, ring_size=6, frames=frames or 60, dt=5e-5, substeps=667)
    joints, tcp = panda_follow(sim.controller_q[:, 0])
    waypoint_rows = np.unique(np.linspace(0, len(tcp) - 1, 7).round().astype(int))
    robot = RobotTrajectory(
        robot_name="panda", urdf_path=panda_urdf_path(), joint_names=PANDA_ARM_JOINTS + PANDA_GRIPPER_JOINTS,
        joint_positions=joints, fps=sim.fps, base_pose=_translation(PANDA_BASE_POSITION),
        ee_waypoints=tcp[waypoint_rows],
    )
    flows = _flow_candidates(rng, sim.particle_q, sim.fps, keypoints=24 if small else 48, count=3)
    results = {"task": "straighten_rope (demo recording)", "seed": seed, "particles": sim.particle_count,
               "springs": sim.spring_count, "frames": sim.frame_count}
    return write_run(folder, results=results, scene=_table_cloud(rng, sim.particle_q[0]), flows=flows,
                     selected_flow=0, sim=sim, robot=robot)


def _translation(p) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, 3] = p
    return pose
