"""The goals stated relative to the target give the tasks' own goal and via poses when the
target is where the simulator has it (known answer: each task's ``task_spec().goal``; HangMug's
rack, whose pose comes from its points, as a cloud of its surface at its true pose: to mm)."""

from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest

from rack_cloud import rack_cluster

import physflow.tasks.envs  # noqa: F401
from physflow.run.goal_rules import RULES, perceived_pose, rigid_goal
from physflow.tasks.objects import SAUCER

pytestmark = pytest.mark.slow


def _target(u, task_id):
    if task_id == "PhysflowHangMug-v1":
        pose = u.actor_pose(u.rack)
        q = pose.quaternion_wxyz
        return rack_cluster(pose.position[:2], float(2 * np.arctan2(q[3], q[0])))
    actor = {"PhysflowPlaceCup-v1": "saucer", "PhysflowInsertBlock-v1": "board", "PhysflowWaterPlant-v1": "pot"}[task_id]
    pose = u.actor_pose(getattr(u, actor))
    q = pose.quaternion_wxyz
    top = SAUCER["height"] if actor == "saucer" else None
    return SimpleNamespace(footprint_centre=pose.position[:2], footprint_yaw=float(2 * np.arctan2(q[3], q[0])), top=top)


def _close(mine, theirs, task_id):
    """Equal poses; HangMug's (the rack's pose fitted to its noisy points): within 4 mm and 1 deg."""
    if task_id != "PhysflowHangMug-v1":
        assert np.allclose(mine, theirs, atol=1e-5)
        return
    turn = np.arccos(np.clip((np.trace(mine[:3, :3].T @ theirs[:3, :3]) - 1) / 2, -1.0, 1.0))
    assert np.linalg.norm(mine[:3, 3] - theirs[:3, 3]) < 0.004 and np.degrees(turn) < 1.0


@pytest.mark.parametrize("task_id", sorted(RULES))
def test_rule_reproduces_the_tasks_goal(task_id):
    env = gym.make(task_id, robot_uids="panda", obs_mode="state")
    try:
        for seed in (0, 1, 2):
            env.reset(seed=seed)
            u = env.unwrapped
            goal = u.task_spec().goal
            plan = rigid_goal(task_id, goal.start.matrix(), _target(u, task_id), 0.0)
            assert len(plan.via) == len(goal.via) and plan.insertion == goal.insertion
            for mine, theirs in zip([plan.goal] + plan.via, [goal.goal] + list(goal.via)):
                _close(mine, theirs.matrix(), task_id)
    finally:
        env.close()


def test_perceived_pose_stands_on_the_table():
    cluster = SimpleNamespace(footprint_centre=np.array([0.1, -0.2]), footprint_yaw=np.pi / 2)
    pose = perceived_pose(cluster, 0.01)
    assert np.allclose(pose[:3, 3], [0.1, -0.2, 0.01]) and np.allclose(pose[:3, 0], [0, 1, 0], atol=1e-12)
    with pytest.raises(KeyError, match="states no goal"):
        rigid_goal("PhysflowOpenDrawer-v1", np.eye(4), cluster, 0.0)
