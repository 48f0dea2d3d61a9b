"""Every task x robot: create, reset two seeds, step, render RGB-D + segmentation, spec geometry.

One env per (task, robot) at a reduced sensor resolution (128x96) to keep CPU rendering short.
"""

import gymnasium as gym
import numpy as np
import pytest

import physflow.tasks.envs  # noqa: F401  (registers the envs)
from render_device import render_device_keeper  # noqa: F401  (autouse: one render device per module)
from physflow.robots import robot_description
from physflow.tasks import TASK_IDS
from physflow.tasks.camera import read_camera

W, H = 128, 96
pytestmark = [pytest.mark.render, pytest.mark.slow]


def _object_reference(spec):
    """A world point on the task object (m) and a radius within which its pixels must lie."""
    g = spec.goal
    if spec.object_kind == "rigid":
        return g.start.position + [0, 0, 0.04], 0.09
    if spec.object_kind == "articulated":
        return g.handle_position, 0.25
    return g.start_particles.mean(0), 0.25


def _start_signature(spec):
    g = spec.goal
    if spec.object_kind == "rigid":
        return np.r_[g.start.position, g.start.quaternion_wxyz]
    if spec.object_kind == "articulated":
        return g.handle_position
    return g.start_particles.ravel()


def _hold_action(env):
    """pd_joint_pos action holding the current joints (Panda: 7 arm + 1 gripper)."""
    u = env.unwrapped
    q = u.agent.robot.get_qpos()[0].numpy()
    return q if u.robot_uids == "spot_arm" else np.r_[q[:7], q[7]]


@pytest.mark.parametrize("robot", ["panda", "spot_arm"])
@pytest.mark.parametrize("task_id", TASK_IDS)
def test_task_env(task_id, robot):
    env = gym.make(task_id, robot_uids=robot, obs_mode="rgb+depth+segmentation", control_mode="pd_joint_pos",
                   render_mode="rgb_array", sensor_configs=dict(width=W, height=H))
    u = env.unwrapped
    try:
        obs, _ = env.reset(seed=0)
        spec0 = u.task_spec()
        assert spec0.task_id == task_id and spec0.robot_uid == robot
        env.reset(seed=1)
        sig1 = _start_signature(u.task_spec())
        obs, _ = env.reset(seed=0)
        np.testing.assert_allclose(_start_signature(u.task_spec()), _start_signature(spec0), atol=1e-6)
        assert np.abs(sig1 - _start_signature(spec0)).max() > 1e-3, "seeds 0 and 1 gave the same placement"

        obs, reward, terminated, truncated, info = env.step(_hold_action(env))
        assert set(obs) >= {"agent", "extra", "sensor_param", "sensor_data"}
        assert obs["extra"]["tcp_pose"].shape == (1, 7)
        img = obs["sensor_data"]["base_camera"]
        assert img["rgb"].shape == (1, H, W, 3) and img["depth"].shape == (1, H, W, 1)
        assert img["segmentation"].shape == (1, H, W, 1)
        assert not bool(info["success"][0]) and reward.shape == (1,)

        frame = read_camera(obs, "base_camera")
        assert frame.rgb.dtype == np.uint8 and frame.depth.dtype == np.float32 and frame.K.shape == (3, 3)
        mask = np.isin(frame.segmentation, spec0.segmentation_ids)
        assert mask.sum() > 5, "the task object is not visible in the sensor camera"
        centre, radius = _object_reference(u.task_spec())
        pts = frame.backproject(mask)
        assert np.linalg.norm(np.median(pts, 0) - centre) < radius  # K, depth and pose agree
        assert frame.depth[frame.depth > 0].max() < 10.0

        desc = robot_description(robot)
        assert [j.name for j in u.agent.robot.get_active_joints()] == list(desc.qpos_joint_names)
        robot_ids = {int(o.entity.per_scene_id) for link in u.agent.robot.links for o in link._objs}
        u.set_robot_visible(False)
        hidden = read_camera(env, "base_camera")
        assert not np.isin(hidden.segmentation, list(robot_ids)).any()
        u.set_robot_visible(True)
        assert env.render().shape == (1, 512, 512, 3)
    finally:
        env.close()
