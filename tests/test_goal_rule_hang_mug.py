"""HangMug's goal stated relative to the perceived rack: the rack's pose from a cloud of its
visible surface (base plate, post, peg and knob, seen from the task's camera, with depth noise)
and the mug's goal and via poses against the task's own (``HangMugEnv._goal_pose`` and
``_via_poses`` on the same rack and mug poses), for rack yaws across the task's range and
beyond a quarter turn (the square plate alone cannot tell those apart)."""

import numpy as np
import pytest

from rack_cloud import rack_cluster, rz

from physflow.flow.scene_clusters import Cluster
from physflow.run.goal_rules import rack_pose, rigid_goal
from physflow.tasks.hang_mug import HangMugEnv
from physflow.tasks.rigid_base import yaw_quat
from physflow.tasks.spec import Pose


class _TaskGoal:
    """The task's own goal and via poses (``HangMugEnv``'s methods) for given rack and mug poses."""

    _rack_sapien_pose = HangMugEnv._rack_sapien_pose
    _mug_pose_for_ring = HangMugEnv._mug_pose_for_ring
    _goal_pose = HangMugEnv._goal_pose
    _via_poses = HangMugEnv._via_poses

    def __init__(self, rack: Pose, mug: Pose) -> None:
        self.rack, self.obj = rack, mug

    @staticmethod
    def actor_pose(actor: Pose) -> Pose:
        return actor


def _angle(a, b) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(a[:3, :3].T @ b[:3, :3]) - 1) / 2, -1.0, 1.0))))


YAWS = np.linspace(-np.pi / 6, np.pi / 6, 5)


@pytest.mark.parametrize("yaw", list(YAWS) + [np.pi / 2 + 0.3, -2.5, 3.0])
def test_rack_pose_from_its_points(yaw):
    xy = np.array([0.08, 0.10]) + 0.02 * np.array([np.cos(3 * yaw), np.sin(5 * yaw)])
    pose = rack_pose(rack_cluster(xy, yaw), 0.0)
    assert np.linalg.norm(pose[:2, 3] - xy) < 0.003 and abs(pose[2, 3]) < 1e-12
    assert _angle(pose, rz(yaw)) < 1.0  # the peg's quarter of the plate's four


@pytest.mark.parametrize("yaw", YAWS)
def test_goal_and_vias_are_the_tasks_own(yaw):
    xy = np.array([0.08, 0.10]) + 0.03 * np.array([np.sin(2 * yaw), -np.cos(2 * yaw)])
    mug = Pose([-0.06, -0.12, 0.0], yaw_quat(2.0 * yaw + 1.0))
    task = _TaskGoal(Pose(np.r_[xy, 0.0], yaw_quat(yaw)), mug)
    plan = rigid_goal("PhysflowHangMug-v1", mug.matrix(), rack_cluster(xy, yaw, seed=int(abs(yaw) * 100)), 0.0)
    truth = [task._goal_pose()] + task._via_poses()
    assert plan.insertion and len(plan.via) == len(truth) - 1
    for mine, theirs in zip([plan.goal] + plan.via, truth):
        assert np.linalg.norm(mine[:3, 3] - theirs.position) < 0.004
        assert _angle(mine, theirs.matrix()) < 1.0


def test_rack_without_its_peg_in_view_is_an_error():
    cluster = rack_cluster([0.08, 0.10], 0.2)
    low = cluster.points[cluster.points[:, 2] < 0.15]
    with pytest.raises(ValueError, match="peg"):
        rack_pose(Cluster(cluster.index[:len(low)], low, cluster.colour, cluster.footprint_centre,
                          cluster.footprint_size, cluster.footprint_yaw, 0.15, 0.0), 0.0)
