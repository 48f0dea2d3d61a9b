"""What the executors read from a physflow task env: camera, task spec and robot state.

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


def executor_observation(env, truths=None) -> ExecutorObservation:
    """Read a physflow task env now: the sensor camera (robot hidden), task spec, robot state.

    truths: the run's ``physflow.run.oracle.Truths``; this reads ``robot_hidden``,
    ``sensor_depth``, ``grounding``, ``obstacles`` and ``table_height``. None: every truth (tests and benchmarks of the
    executors on true observations).
    """
    from physflow.tasks.camera import read_camera

    if truths is not None:
        for name in ("robot_hidden", "sensor_depth", "grounding", "obstacles", "table_height"):
            truths.require(name, "the executor's observation")
    u = getattr(env, "unwrapped", env)
    spec = u.task_spec()
    u.set_robot_visible(False)
    try:
        frame = read_camera(env, spec.camera_name)
    finally:
        u.set_robot_visible(True)
    desc = u.robot_description()
    mask = np.isin(frame.segmentation, spec.segmentation_ids)
    return ExecutorObservation(
        depth=frame.depth.astype(np.float64), object_mask=mask, K=frame.K, cam_to_world=frame.cam_to_world,
        robot_qpos=dict(zip(desc.qpos_joint_names, robot_qpos(env).tolist())),
        robot_base=u.robot_base_pose().matrix(),
        obstacles=tuple((np.asarray(b.centre), np.asarray(b.half_size)) for b in spec.obstacles),
        table_height=float(spec.table_height),
        object_kind="articulated" if spec.object_kind == "articulated" else "rigid",
    )
