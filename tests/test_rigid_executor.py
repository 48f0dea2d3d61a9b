"""Rigid executor: plan structure on a synthetic observation, actionable failures, and full
runs in the ManiSkill task envs with the flow of each scene's reference motion (slow)."""

import numpy as np
import pytest

from physflow.plan.rigid.ik import rotation_angle
from physflow.plan.types import ExecutorObservation, PlanningError
from physflow.plan.rigid.executor import RigidExecutor
from physflow.plan.rigid.kabsch import resample_poses

BOX_HALF = np.array([0.025, 0.03, 0.04])
BOX_CENTRE = np.array([0.0, -0.05, 0.04])  # world; the Panda's base stands at x = -0.615


def _box_observation():
    """A box on the table (z = 0) seen by a pinhole camera; depth by exact ray casting."""
    import trimesh

    mesh = trimesh.creation.box(extents=2 * BOX_HALF)
    mesh.apply_translation(BOX_CENTRE)
    eye, target = np.array([0.45, 0.35, 0.45]), BOX_CENTRE
    fwd = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(fwd, [0, 0, 1.0])
    right /= np.linalg.norm(right)
    c2w = np.eye(4)
    c2w[:3, :3] = np.stack([right, np.cross(fwd, right), fwd], axis=1)
    c2w[:3, 3] = eye
    h, w, f = 120, 160, 150.0
    K = np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1.0]])
    v, u = np.mgrid[0:h, 0:w]
    rays = np.stack([(u + 0.5 - w / 2) / f, (v + 0.5 - h / 2) / f, np.ones_like(u, float)], -1).reshape(-1, 3)
    dirs = rays @ c2w[:3, :3].T
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    locs, idx, _ = mesh.ray.intersects_location(np.broadcast_to(eye, dirs.shape), dirs, multiple_hits=False)
    depth = np.zeros(h * w)
    depth[idx] = (locs - eye) @ c2w[:3, 2]
    depth = depth.reshape(h, w)
    base = np.eye(4)
    base[:3, 3] = [-0.615, 0, 0]
    from physflow.robots import robot_description

    desc = robot_description("panda")
    table = (np.array([-0.15, 0, -0.02]), np.array([0.6, 0.6, 0.02]))
    return ExecutorObservation(depth=depth, object_mask=depth > 0, K=K, cam_to_world=c2w,
                               robot_qpos=dict(zip(desc.qpos_joint_names, desc.home_qpos)), robot_base=base,
                               obstacles=(table,), table_height=0.0), mesh


def _lift_flow(mesh, lift, frames=21, shift=(0.0, 0.0)):
    from physflow.flow.types import ObjectFlow

    pts = mesh.sample(200, return_index=False) if hasattr(mesh, "sample") else mesh.vertices
    a = np.linspace(0, 1, frames)[:, None, None]
    offset = np.array([shift[0], shift[1], lift])
    points = pts[None] + a * offset
    return ObjectFlow(points.astype(np.float32), np.ones(points.shape[:2], bool), 16.0, "box", "rigid")


@pytest.fixture(scope="module")
def panda_executor():
    return RigidExecutor("panda")


def test_plan_phases_follow_the_flow(panda_executor):
    obs, mesh = _box_observation()
    plan = panda_executor.plan(obs, _lift_flow(mesh, 0.10))
    assert [s.name for s in plan.segments] == ["approach", "grasp", "close", "follow", "release", "retreat"]
    q, closed = plan.stacked()
    chain = panda_executor.model.chain
    assert np.allclose(q[0], panda_executor.model.chain_q(obs.robot_qpos))
    assert np.all(q >= chain.lower - 1e-9) and np.all(q <= chain.upper + 1e-9)
    # Continuity between phases: no jump larger than one step's velocity limit.
    assert np.all(np.abs(np.diff(q, axis=0)) <= chain.velocity * panda_executor.settings.control_dt * 1.001)
    assert closed[plan.segments[0].q.shape[0]] == 0 and plan.segment("follow").closed.all()
    # T_ee(t) = T_obj(t) · T_grasp and the follow phase reaches it: lifted 10 cm at the end.
    assert np.allclose(plan.ee_targets, plan.object_poses @ plan.grasp.pose)
    base_inv = np.linalg.inv(obs.robot_base)
    follow = plan.segment("follow")
    n = follow.result.q.shape[0]
    targets = base_inv @ resample_poses(plan.ee_targets, n)
    for k in (0, n // 2, n - 1):
        pose = chain.fk(follow.result.q[k])
        assert np.linalg.norm(pose[:3, 3] - targets[k, :3, 3]) < 0.005
        assert rotation_angle(pose[:3, :3], targets[k, :3, :3]) < np.radians(2)
    assert plan.ee_targets[-1, 2, 3] - plan.ee_targets[0, 2, 3] == pytest.approx(0.10, abs=2e-3)
    # The grasp closes across the box (one of its two horizontal widths).
    assert min(abs(plan.grasp.width - 2 * BOX_HALF[0]), abs(plan.grasp.width - 2 * BOX_HALF[1])) < 0.006


def test_unreachable_flow_fails_with_reason(panda_executor):
    obs, mesh = _box_observation()
    with pytest.raises(PlanningError, match="move the object or the robot closer"):
        panda_executor.plan(obs, _lift_flow(mesh, 0.1, shift=(1.5, 0.0)))


def test_degenerate_flow_fails_with_frame(panda_executor):
    obs, mesh = _box_observation()
    flow = _lift_flow(mesh, 0.1)
    from physflow.flow.types import ObjectFlow

    visible = flow.visible.copy()
    visible[5:] = False
    visible[5:, :2] = True
    bad = ObjectFlow(flow.points, visible, flow.fps, "box", "rigid")
    with pytest.raises(PlanningError, match="frame 5"):
        RigidExecutor("panda", panda_executor.settings.__class__(bridge_missing_frames=False)).plan(obs, bad)


def _run_task(task_id, executor, seed=0):
    import gymnasium as gym

    import physflow.tasks.envs  # noqa: F401  (registers the envs)
    from physflow.plan.rigid.grasp import object_points_from_depth
    from reference_flow import reference_flow
    from physflow.run.joint_plan import execute_plan
    from physflow.run.observe import executor_observation

    env = gym.make(task_id, robot_uids=executor.model.uid, obs_mode="none", control_mode="pd_joint_pos",
                   sensor_configs=dict(width=320, height=240))
    try:
        env.reset(seed=seed)
        obs = executor_observation(env)
        pts = object_points_from_depth(obs.depth, obs.object_mask, obs.K, obs.cam_to_world)
        flow = reference_flow(env.unwrapped.task_spec(), pts, seed=seed)
        plan = executor.plan(obs, flow)
        return execute_plan(env, plan)
    finally:
        env.close()


@pytest.mark.slow
@pytest.mark.parametrize("task_id, seed", [("PhysflowHangMug-v1", 1), ("PhysflowInsertBlock-v1", 2),
                                           ("PhysflowPlaceCup-v1", 0), ("PhysflowOpenDrawer-v1", 1)])
def test_panda_succeeds_with_reference_flow(task_id, seed, panda_executor):
    result = _run_task(task_id, panda_executor, seed)
    assert result.success, result.info
