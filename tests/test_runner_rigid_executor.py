"""The runner's rigid executor choice: control mode, the config's trajopt weights reaching the
optimiser, and PlanningError's NovaFlow failure class (fast; full runs: test_runner_end_to_end)."""

import numpy as np
import pytest

from physflow.run.config import TaskConfig
from physflow.run.rigid import control_mode_for, rigid_executor


def _cfg(**rigid):
    return TaskConfig.model_validate({"task": "PhysflowPlaceCup-v1", "rigid": rigid})


def test_control_mode_follows_the_executor():
    assert control_mode_for(_cfg()) == "pd_joint_pos"
    assert control_mode_for(_cfg(executor="ee")) == "pd_ee_delta_pose"


def test_config_weights_reach_the_trajectory_optimiser():
    executor = rigid_executor("panda", _cfg(trajopt_smooth=3.5, trajopt_collision=7.0, trajopt_rest=0.2))
    opt = executor._optimizer(5, executor.model.arm_spheres)
    w = opt.weights
    assert (w.smooth, w.collision, w.rest) == (3.5, 7.0, 0.2)
    assert (w.track_position, w.track_rotation, w.limits) == (2e4, 2e3, 100.0)
    assert executor._optimizer(5, executor.model.arm_spheres) is opt  # cached per horizon


def test_degenerate_flow_is_a_tracking_failure():
    from physflow.flow.types import ObjectFlow
    from physflow.plan.types import ExecutorObservation, PlanningError

    rng = np.random.default_rng(0)
    points = np.repeat(rng.normal(size=(1, 50, 3)), 8, axis=0).astype(np.float32)
    visible = np.zeros((8, 50), bool)
    visible[:4] = True
    visible[4:, :2] = True  # two points cannot fix a pose from frame 4 on
    flow = ObjectFlow(points, visible, 8.0, "box", "rigid")
    obs = ExecutorObservation(depth=np.zeros((4, 4)), object_mask=np.zeros((4, 4), bool), K=np.eye(3),
                              cam_to_world=np.eye(4), robot_qpos={}, robot_base=np.eye(4))
    from physflow.plan.rigid.executor import RigidExecutorSettings

    executor = rigid_executor("panda", _cfg())
    executor.settings = RigidExecutorSettings(bridge_missing_frames=False)
    with pytest.raises(PlanningError) as err:
        executor.plan(obs, flow)
    assert "object motion cannot be recovered" in str(err.value)
    assert err.value.kind == "tracking"


def test_planning_error_kinds():
    from physflow.plan.types import PlanningError

    assert PlanningError("no feasible plan").kind == "execution"
    assert PlanningError("no grasp", kind="grasp").kind == "grasp"
    with pytest.raises(ValueError, match="kind must be one of"):
        PlanningError("x", kind="typo")


def test_holding_plan_keeps_the_gripper_closed_after_the_follow_phase():
    from physflow.plan.types import Plan, PlanSegment
    from physflow.run.rigid import _holding_plan

    q = np.arange(12.0).reshape(4, 3)
    segs = [PlanSegment(name, q + i, np.full(4, closed)) for i, (name, closed) in
            enumerate([("approach", False), ("follow", True), ("release", False), ("retreat", False)])]
    held = _holding_plan(Plan("panda", ["a", "b", "c"], segs, None, np.eye(4)[None], np.eye(4)[None]), 5)
    assert [s.name for s in held.segments] == ["approach", "follow", "hold"]
    hold = held.segment("hold")
    assert hold.closed.all() and hold.q.shape == (5, 3) and np.array_equal(hold.q, np.tile(q[-1] + 1, (5, 1)))


def test_closed_loop_and_pose_fit_keys_reach_the_executor():
    executor = rigid_executor("spot_arm", _cfg(pose_noise_factor=2.5, pose_hold_rotation_below=0.6,
                                                   side_grasp_fallback=True, follow_steps=200))
    st = executor.settings
    assert (st.pose_noise_factor, st.pose_hold_rotation_below, st.side_grasp_fallback, st.follow_steps) == (2.5, 0.6, True, 200)
    default = rigid_executor("panda", _cfg()).settings
    assert (default.pose_noise_factor, default.pose_hold_rotation_below, default.side_grasp_fallback,
            default.follow_steps) == (None, 0.0, False, 120)
    for bad in (dict(checkpoint_at=1.0), dict(pose_noise_factor=0.5), dict(pose_hold_rotation_below=1.0),
                dict(follow_steps=5)):
        with pytest.raises(ValueError):
            _cfg(**bad)


def test_held_object_keys_reach_the_executor():
    st = rigid_executor("panda", _cfg(held_object=False, held_object_margin=0.012)).settings
    assert (st.held_object, st.held_object_margin) == (False, 0.012)
    default = rigid_executor("panda", _cfg()).settings
    assert (default.held_object, default.held_object_margin) == (True, 0.005)
    for bad in (dict(held_object_margin=-0.001), dict(held_object_margin=0.2)):
        with pytest.raises(ValueError, match="held_object_margin"):
            _cfg(**bad)
