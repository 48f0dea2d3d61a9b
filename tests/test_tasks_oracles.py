"""Scripted privileged oracles reach each success metric with the Panda; doing nothing does not."""

import gymnasium as gym
import numpy as np
import pytest

import physflow.tasks.envs  # noqa: F401  (registers the envs)
from render_device import render_device_keeper  # noqa: F401  (autouse: one render device per module)
import task_oracles as oracles

pytestmark = pytest.mark.slow


def _make(task_id):
    return gym.make(task_id, robot_uids="panda", obs_mode="state", control_mode="pd_ee_delta_pose",
                    reward_mode="dense")


@pytest.mark.parametrize("task_id, solver, metric", [
    ("PhysflowPlaceCup-v1", oracles.solve_place_cup, "xy_offset"),
    ("PhysflowOpenDrawer-v1", oracles.solve_open_drawer, "opening"),
    ("PhysflowStraightenRope-v1", oracles.solve_straighten_rope, "end_to_end"),
])
def test_oracle_solves_and_idle_fails(task_id, solver, metric):
    env = _make(task_id)
    try:
        env.reset(seed=3)
        hold = np.zeros(env.action_space.shape, np.float32)
        hold[-1] = 1.0  # gripper open, TCP still
        for _ in range(15):
            _, reward_idle, _, _, info = env.step(hold)
        assert not bool(info["success"][0]), "the task is solved without acting"
        env.reset(seed=3)
        info = solver(env)
        assert bool(info["success"][0]), f"oracle failed: {metric}={float(info[metric][0]):.4f}"
        reward = env.unwrapped.compute_dense_reward(None, None, env.unwrapped.evaluate())
        assert float(reward[0]) == 3.0 and float(reward_idle[0]) < 3.0
    finally:
        env.close()


def test_oracle_needs_ee_controller():
    env = gym.make("PhysflowPlaceCup-v1", robot_uids="panda", obs_mode="state", control_mode="pd_joint_pos")
    try:
        env.reset(seed=0)
        with pytest.raises(ValueError, match="pd_ee_delta_pose"):
            oracles.solve_place_cup(env)
    finally:
        env.close()
