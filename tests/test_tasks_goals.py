"""The geometric goal in each rigid task's TaskSpec satisfies its own success test, physically:
the object placed kinematically at the goal and left to PhysX (robot still) ends up successful,
while the start pose is not. Also checks the via poses and the kinematic setters."""

import gymnasium as gym
import numpy as np
import pytest

import physflow.tasks.envs  # noqa: F401  (registers the envs)
from render_device import render_device_keeper  # noqa: F401  (autouse: one render device per module)

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("task_id, settle", [
    ("PhysflowInsertBlock-v1", 30), ("PhysflowHangMug-v1", 110), ("PhysflowWaterPlant-v1", 0),
    ("PhysflowPlaceCup-v1", 30)])
def test_goal_pose_is_successful(task_id, settle):
    env = gym.make(task_id, robot_uids="panda", obs_mode="state", control_mode="pd_joint_pos")
    u = env.unwrapped
    try:
        for seed in (0, 1):
            env.reset(seed=seed)
            spec = u.task_spec()
            assert not bool(u.evaluate()["success"][0])
            assert len(spec.goal.via) >= 2 and all(v.position[2] > spec.goal.start.position[2] for v in spec.goal.via)
            g = spec.goal.goal
            u.set_object_pose(g.position + [0, 0, 0.002], g.quaternion_wxyz)
            now = u.actor_pose(u.obj)
            np.testing.assert_allclose(now.position, g.position + [0, 0, 0.002], atol=1e-6)
            hold = np.r_[u.agent.robot.get_qpos()[0, :7].numpy(), 0.04]
            for _ in range(settle):
                env.step(hold)
            info = u.evaluate()
            assert bool(info["success"][0]), {k: v.numpy() for k, v in info.items()}
    finally:
        env.close()


def test_drawer_setter_and_goal():
    env = gym.make("PhysflowOpenDrawer-v1", robot_uids="panda", obs_mode="state", control_mode="pd_joint_pos")
    u = env.unwrapped
    try:
        env.reset(seed=0)
        g = u.task_spec().goal
        np.testing.assert_allclose(np.linalg.norm(g.open_direction), 1.0, atol=1e-6)
        u.set_drawer_opening(g.goal_opening)
        moved = u.handle_position() - g.handle_position
        np.testing.assert_allclose(moved, g.goal_opening * g.open_direction, atol=1e-5)  # handle moves along the axis
        assert bool(u.evaluate()["success"][0])
        with pytest.raises(ValueError, match="not finite"):
            u.set_drawer_opening(float("nan"))
    finally:
        env.close()
