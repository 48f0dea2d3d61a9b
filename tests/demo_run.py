"""A recorded rope run for the viewer's test and screenshot, made without the task runner.

The rope-straightening scenario (a curved spring-mass chain on the table, one end pulled until
taut, ``physflow.plan.deformable.rope_model``) with a Panda at ManiSkill's table-scene base pose whose
top-down TCP follows the pulling gripper (IK per frame). The run folder holds: the initial point
cloud (table + rope), three flow candidates (the rope's own simulated particle tracks, selected,
and two perturbed copies), the simulated trajectory, and the Panda's joint trajectory with its
planned TCP waypoints. It is a recording for looking at, not a planner's result.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from physflow.flow.types import ObjectFlow

from physflow.viz.robot_trajectory import RobotTrajectory
from physflow.viz.run_files import ScenePointCloud, write_run

__all__ = ["PANDA_BASE_POSITION", "record_rope_straightening", "panda_follow", "write_demo_rope_run"]

PANDA_BASE_POSITION = np.array([-0.615, 0.0, 0.0])  # [m] ManiSkill's TableSceneBuilder puts the Panda here
PULL_CENTRE = (-0.12, 0.0)  # [m] world xy of the middle of the gripper's path
_TOP_DOWN = np.diag([1.0, -1.0, -1.0])  # TCP z axis pointing down, x along world x
_GRIPPER_CLOSED_ON_ROPE = 0.004  # [m] per finger: closed on an 8 mm rope


def record_rope_straightening(*, seed: int, count: int, duration: float = 1.5):
    """The rope-straightening scenario of ``physflow.plan.deformable.rope_model``, as a trajectory.

    A chain of ``count`` particles lies on the table in a seeded curve; one end is pulled until
    the rope is taut. Returns (``SpringMassTrajectory`` whose controller is the gripper TCP,
    TCP path (T, 3) [m]).
    """
    from physflow.plan.deformable.rope_model import make_scenario
    from physflow.sim.recording import SpringMassTrajectory

    scenario = make_scenario(seed, count=count, duration=duration)
    springs = scenario.builder.finalize("cpu", params=scenario.params).spring_indices.numpy()
    tcp = np.asarray(scenario.tcp, dtype=np.float64)
    # Turn about z (the physics is the same) so the pull runs along +y, across the robot's front,
    # and shift the path's middle to PULL_CENTRE, well inside the Panda's reach.
    pull = tcp[-1, :2] - tcp[0, :2]
    angle = np.pi / 2 - np.arctan2(pull[1], pull[0])
    rot = np.array([[np.cos(angle), -np.sin(angle), 0.0], [np.sin(angle), np.cos(angle), 0.0], [0.0, 0.0, 1.0]])
    shift = np.array([*PULL_CENTRE, 0.0]) - np.append((tcp @ rot.T)[:, :2].mean(axis=0), 0.0)
    points = scenario.flow_points.astype(np.float64) @ rot.T + shift
    tcp = tcp @ rot.T + shift
    sim = SpringMassTrajectory(points, springs, scenario.flow_fps, controller_q=tcp[:, None], label="rope")
    return sim, tcp


def panda_follow(tcp_positions: np.ndarray, *, base_position=PANDA_BASE_POSITION) -> tuple[np.ndarray, np.ndarray]:
    """Panda joints whose top-down TCP follows ``tcp_positions`` (T, 3) [m, world].

    Returns (joint_positions (T, 9): 7 arm joints [rad] then two fingers [m], TCP poses (T, 4, 4)
    in the world). Each frame's IK starts from the previous solution, so the motion is smooth.
    """
    from physflow.plan.rigid.ik import IKSolver
    from physflow.plan.rigid.kinematics import panda_chain
    from physflow.robots import robot_description

    chain = panda_chain()
    solver = IKSolver(chain)
    q = robot_description("panda").home_qpos[:7].copy()
    joints, poses = [], []
    for i, p in enumerate(np.asarray(tcp_positions, dtype=np.float64)):
        target = np.eye(4)
        target[:3, :3] = _TOP_DOWN
        target[:3, 3] = p - base_position
        # Random restarts only for the first frame; later frames stay near the previous solution.
        q = solver.solve(target, seeds=q[None], random_seeds=4 if i == 0 else 0, position_tol=2e-3,
                         max_solutions=1).q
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


def write_demo_rope_run(folder, *, small: bool = True, seed: int = 0) -> Path:
    """Simulate and write the demo rope run into ``folder`` (must not hold a run yet).

    small=True: a 20-particle chain and 16 flow keypoints (a few seconds on one CPU core, for
    tests); small=False: a 40-particle chain (the MPC scenario's default) and 40 keypoints.
    Seeded: the same seed writes the same files.
    """
    from physflow.robots.panda import PANDA_ARM_JOINTS, PANDA_GRIPPER_JOINTS, panda_urdf_path

    rng = np.random.default_rng(seed)
    count = 20 if small else 40
    sim, tcp_path = record_rope_straightening(seed=seed, count=count)
    joints, tcp = panda_follow(tcp_path)
    waypoint_rows = np.unique(np.linspace(0, len(tcp) - 1, 7).round().astype(int))
    robot = RobotTrajectory(
        robot_name="panda", urdf_path=panda_urdf_path(), joint_names=PANDA_ARM_JOINTS + PANDA_GRIPPER_JOINTS,
        joint_positions=joints, fps=sim.fps, base_pose=_translation(PANDA_BASE_POSITION),
        ee_waypoints=tcp[waypoint_rows],
    )
    flows = _flow_candidates(rng, sim.particle_q, sim.fps, keypoints=16 if small else count, count=3)
    results = {"task": "straighten rope (demo recording)", "seed": seed, "particles": sim.particle_count,
               "springs": sim.spring_count, "frames": sim.frame_count}
    return write_run(folder, results=results, scene=_table_cloud(rng, sim.particle_q[0]), flows=flows,
                     selected_flow=0, sim=sim, robot=robot)


def _translation(p) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, 3] = p
    return pose
