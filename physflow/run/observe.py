"""What the executors read from a physflow task env: camera, object, obstacles and robot state.

The env-facing side of ``physflow.plan.types.ExecutorObservation``: executors take the
observation, never the env.
"""

from __future__ import annotations

import numpy as np

from physflow.plan.types import ExecutorObservation


def _np(x) -> np.ndarray:
    return x.detach().cpu().numpy() if hasattr(x, "detach") else np.asarray(x)


def robot_qpos(env) -> np.ndarray:
    """(n,) the robot's joint values now, in ``robot_description().qpos_joint_names`` order."""
    u = getattr(env, "unwrapped", env)
    return _np(u.agent.robot.get_qpos())[0]


def tcp_pose(env) -> np.ndarray:
    """(4,4) world pose of the robot's TCP now."""
    u = getattr(env, "unwrapped", env)
    return _np(u.agent.tcp.pose.to_transformation_matrix())[0].astype(np.float64)


def oracle_perception(env):
    """A ``physflow.run.perception.Perception`` of ``env`` with every oracle switch on (tests and
    benchmarks of the executors on true observations)."""
    from physflow.run.config import validate_config
    from physflow.run.oracle import TRUTHS
    from physflow.run.perception import Perception

    u = getattr(env, "unwrapped", env)
    cfg = validate_config({"task": u.TASK_ID, "robot": u.robot_uids, "oracle": dict.fromkeys(TRUTHS, True)})
    return Perception(u, cfg)


def executor_observation(env, perception=None, near: np.ndarray | None = None) -> ExecutorObservation:
    """Read a physflow task env now: the robot's camera, the object's mask, the collision world,
    the table and the robot's joints, as ``perception`` (the run's ``physflow.run.perception.
    Perception``) gives them. None: every oracle on (tests and benchmarks of the executors on
    true observations). near: (3,) [m] where the object is expected (a re-observation)."""
    u = getattr(env, "unwrapped", env)
    if perception is None:
        perception = oracle_perception(u)
    view = perception.observe()
    desc = u.robot_description()
    return ExecutorObservation(
        depth=view.depth.astype(np.float64), object_mask=perception.object_mask(view, near), K=view.K,
        cam_to_world=view.cam_to_world, robot_qpos=dict(zip(desc.qpos_joint_names, robot_qpos(env).tolist())),
        robot_base=u.robot_base_pose().matrix(), obstacles=perception.obstacles(view),
        table_height=perception.table_height(view),
        object_kind="articulated" if perception.object_kind == "articulated" else "rigid",
    )
