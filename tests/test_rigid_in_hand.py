"""After the jaws close: the object's observed shift (ICP) and the follow re-planned for it."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from test_rigid_executor import _box_observation, _lift_flow

from physflow.plan.rigid.closed_loop import split_follow
from physflow.plan.rigid.in_hand import register_clouds
from physflow.plan.types import PlanningError
from physflow.plan.rigid.executor import RigidExecutor, RigidExecutorSettings
from physflow.plan.rigid.kabsch import resample_poses


def _one_sided_box(rng, n=3000):
    """Points on the three faces of a 5 x 6 x 8 cm box a camera at +x +y +z sees."""
    half = np.array([0.025, 0.03, 0.04])
    pts = rng.uniform(-half, half, size=(n, 3))
    face = rng.integers(0, 3, n)
    pts[np.arange(n), face] = half[face]
    return pts + [0.0, -0.05, 0.04]


def test_register_clouds_recovers_a_push_from_a_partly_hidden_view():
    rng = np.random.default_rng(0)
    before = _one_sided_box(rng)
    shift = np.eye(4)
    shift[:3, :3] = Rotation.from_rotvec([0.0, 0.04, 0.02]).as_matrix()  # tipped 2.6 deg
    shift[:3, 3] = [0.004, -0.002, 0.0015]
    after = _one_sided_box(rng) @ shift[:3, :3].T + shift[:3, 3]  # resampled, not the same points
    after = after[~((after[:, 2] > 0.06) & (after[:, 1] > -0.05))]  # a finger hides a corner
    pose, rms = register_clouds(before, after)
    c = before.mean(axis=0)
    assert np.linalg.norm((pose[:3, :3] @ c + pose[:3, 3]) - (shift[:3, :3] @ c + shift[:3, 3])) < 5e-4
    assert np.degrees(Rotation.from_matrix(pose[:3, :3].T @ shift[:3, :3]).magnitude()) < 0.5
    assert rms < 1e-3


def test_register_clouds_rejects_tiny_clouds():
    with pytest.raises(ValueError, match="target must be"):
        register_clouds(np.zeros((50, 3)), np.zeros((4, 3)))


@pytest.fixture(scope="module")
def panda_plan():
    obs, mesh = _box_observation()
    executor = RigidExecutor("panda")
    return executor, obs, executor.plan(obs, _lift_flow(mesh, 0.10))


def test_replan_after_grasp_follows_the_flow_from_the_pushed_object(panda_plan):
    executor, obs, plan = panda_plan
    shift = np.eye(4)
    shift[:3, 3] = [0.004, -0.003, 0.0]  # the jaws pushed the box 5 mm
    new = executor.replan_after_grasp(plan, shift)
    names = [s.name for s in new.segments]
    assert names == ["approach", "grasp", "close", "follow", "release", "retreat"]
    for name in ("approach", "grasp", "close"):
        assert new.segment(name).q is plan.segment(name).q
    # T_ee(t) = M(t) @ shift^-1 @ G: the box is carried from where it was, not where it is now.
    assert np.allclose(new.ee_targets, plan.object_poses @ np.linalg.inv(shift) @ plan.grasp.pose)
    follow = new.segment("follow")
    assert np.allclose(follow.q[0], plan.segment("close").q[-1], atol=0.05)
    n = follow.result.q.shape[0]
    targets = np.linalg.inv(obs.robot_base) @ resample_poses(new.ee_targets, n)
    for k in (n // 2, n - 1):  # step 0 is the grasp configuration itself
        reached = executor.model.chain.fk(follow.result.q[k])
        assert np.linalg.norm(reached[:3, 3] - targets[k, :3, 3]) < 0.003
    assert np.linalg.norm(new.ee_targets[-1, :3, 3] - plan.ee_targets[-1, :3, 3]) == pytest.approx(0.005, abs=1e-9)


def test_split_follow_pauses_at_the_cut_and_replan_rest_corrects_the_remainder(panda_plan):
    executor, obs, plan = panda_plan
    split = split_follow(plan, 0.75, executor.settings.hold_steps)
    names = [s.name for s in split.segments]
    assert names == ["approach", "grasp", "close", "follow", "follow_end", "release", "retreat"]
    head, tail, whole = split.segment("follow"), split.segment("follow_end"), plan.segment("follow")
    hold = executor.settings.hold_steps
    n = len(whole.result.q)
    cut = int(round(0.75 * n))
    assert np.array_equal(head.q[:cut], whole.q[:cut]) and np.allclose(head.q[cut:], whole.q[cut - 1])
    assert len(head.q) == cut + hold and np.array_equal(tail.q, whole.q[cut:])
    error = np.eye(4)
    error[:3, 3] = [0.003, -0.002, 0.001]  # the held box sits 3.7 mm off the flow's pose
    new = executor.replan_rest(split, error)
    assert [s.name for s in new.segments] == names
    assert new.segment("follow") is head
    end = new.segment("follow_end").q[-1]
    reached = np.linalg.inv(obs.robot_base) @ np.linalg.inv(error) @ plan.ee_targets[-1]
    assert np.linalg.norm(executor.model.chain.fk(end)[:3, 3] - reached[:3, 3]) < 0.003
    # continuous with what ran: the first new step stays within one step's velocity limit
    step = np.abs(new.segment("follow_end").q[0] - head.q[-1])
    assert np.all(step <= executor.model.chain.velocity * executor.settings.control_dt * 1.001)
    with pytest.raises(PlanningError, match="not split"):
        executor.replan_rest(plan, error)


def test_replan_after_grasp_needs_the_planning_context(panda_plan):
    executor, _, plan = panda_plan
    from dataclasses import replace

    with pytest.raises(PlanningError, match="no planning context"):
        executor.replan_after_grasp(replace(plan, context=None), np.eye(4))


@pytest.mark.slow
def test_spot_jaw_push_is_seen_and_the_follow_replanned():
    # Spot's fixed jaw pushes the block on the table while closing; the runner's ICP must see
    # that push (vs the simulator's true pose) and re-plan the follow for it.
    import gymnasium as gym

    import physflow.tasks.envs  # noqa: F401  (registers the envs)
    from physflow.plan.rigid.grasp import object_points_from_depth
    from physflow.plan.types import ExecutorObservation
    from reference_flow import reference_flow
    from physflow.run.joint_plan import execute_plan
    from physflow.run.observe import executor_observation, oracle_perception
    from physflow.run.rigid import _replan_after_grasp

    env = gym.make("PhysflowInsertBlock-v1", robot_uids="spot_arm", obs_mode="none", control_mode="pd_joint_pos",
                   sensor_configs=dict(width=640, height=480))
    u = env.unwrapped
    try:
        env.reset(seed=0)
        perception = oracle_perception(env)
        seen = executor_observation(env, perception)
        pts = object_points_from_depth(seen.depth, seen.object_mask, seen.K, seen.cam_to_world)
        executor = RigidExecutor("spot_arm")
        plan = executor.plan(seen, reference_flow(u.task_spec(), pts, seed=0))
        start = u.obj.pose.to_transformation_matrix()[0].numpy()
        record = {}

        def on_phase_end(p, name):
            if name != "close":
                return None
            now = u.obj.pose.to_transformation_matrix()[0].numpy()
            record["true"] = now @ np.linalg.inv(start)
            record["plan"] = _replan_after_grasp(env, executor, p, seen, perception)
            return record["plan"]

        execute_plan(env, plan, settle_steps=1, on_phase_end=on_phase_end)
    finally:
        env.close()
    new = record["plan"]
    assert new is not None, "the push went unseen or the re-planned follow was infeasible"
    shift = np.linalg.inv(plan.object_poses[:1]) @ np.linalg.inv(new.ee_targets[:1] @ np.linalg.inv(plan.grasp.pose))
    c = pts.mean(axis=0)
    seen_shift = shift[0][:3, :3] @ c + shift[0][:3, 3] - c
    true_shift = record["true"][:3, :3] @ c + record["true"][:3, 3] - c
    assert np.linalg.norm(true_shift) > 1e-3  # the jaw did push it
    assert np.linalg.norm(seen_shift - true_shift) < 1e-3


def test_side_grasps_approach_horizontally_from_the_robot(panda_plan):
    executor, obs, plan = panda_plan
    side = executor._side_grasps(obs, plan.object_poses)
    assert side, "the box has side grasps"
    away = np.array([0.615, -0.05, 0.0])  # from the base (x = -0.615) to the box centre
    away /= np.linalg.norm(away)
    approach = side[0].pose[:3, :3] @ np.array(executor.model.gripper.approach_axis, float)
    assert approach @ away > 0.9 and abs(approach[2]) < 0.3
    top = executor.propose_grasps(obs, plan.object_poses)[0]
    assert (top.pose[:3, :3] @ np.array(executor.model.gripper.approach_axis, float))[2] < -0.9


def test_grasp_sampling_draws_more_contacts_while_none_survives(monkeypatch):
    import physflow.plan.rigid.executor as rigid_executor
    from physflow.plan.rigid.grasp import NoGraspError

    obs, _ = _box_observation()
    real, drawn = rigid_executor.sample_grasps, []

    def scarce(*args, contact_samples, seed, **kw):  # nothing survives below 800 contacts
        drawn.append((contact_samples, seed))
        if contact_samples < 800:
            raise NoGraspError("no grasp: finger collision")
        return real(*args, contact_samples=contact_samples, seed=seed, **kw)

    monkeypatch.setattr(rigid_executor, "sample_grasps", scarce)
    motion = np.tile(np.eye(4), (3, 1, 1))
    assert RigidExecutor("panda").propose_grasps(obs, motion)
    assert drawn == [(200, 0), (400, 1), (800, 2)]
    drawn.clear()
    executor = RigidExecutor("panda", RigidExecutorSettings(grasp_resamples=1))
    with pytest.raises(NoGraspError, match="finger collision"):
        executor.propose_grasps(obs, motion)
    assert drawn == [(200, 0), (400, 1)]


def test_more_grasps_fallback_tries_new_grasps_from_more_contacts_once_all_fail(monkeypatch):
    import physflow.plan.rigid.executor as rigid_executor

    obs, mesh = _box_observation()
    real, drawn = rigid_executor.sample_grasps, []

    def counted(*args, contact_samples, seed, **kw):
        drawn.append(contact_samples)
        return real(*args, contact_samples=contact_samples, seed=seed, **kw)

    monkeypatch.setattr(rigid_executor, "sample_grasps", counted)
    flow = _lift_flow(mesh, 0.10)
    executor = RigidExecutor("panda", RigidExecutorSettings(more_grasps_fallback=True))
    first = executor.propose_grasps(obs, np.tile(np.eye(4), (2, 1, 1)))
    planned = []
    real_plan = executor._plan_for_grasp

    def only_new(grasp, ctx):  # every grasp of the first draw is "unreachable"
        planned.append(grasp)
        if any(np.allclose(grasp.pose, g.pose) for g in first):
            return "unreachable"
        return real_plan(grasp, ctx)

    monkeypatch.setattr(executor, "_plan_for_grasp", only_new)
    drawn.clear()
    plan = executor.plan(obs, flow)
    assert drawn == [200, 800]  # the usual draw, then 4x the contacts
    assert not any(np.allclose(plan.grasp.pose, g.pose) for g in first)
    assert len(planned) == len(first) + 1  # the new draw leaves out the grasps already tried
    off = RigidExecutor("panda")  # without the fallback: the first draw only
    monkeypatch.setattr(off, "_plan_for_grasp", lambda grasp, ctx: "unreachable")
    with pytest.raises(PlanningError, match=f"from {len(first)} grasp candidates"):
        off.plan(obs, flow)
