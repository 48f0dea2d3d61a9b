"""Spot with arm: generated URDF, FK against SAPIEN's pinocchio and closed form, EE reaching."""

import gymnasium as gym
import numpy as np
import pytest

import physflow.tasks.envs  # noqa: F401  (registers the envs)
from physflow.robots import robot_description
from physflow.robots.spot_urdf import (
    ARM_JOINTS, BASE_JOINTS, GRIPPER_JOINT, STAND_HEIGHT, TCP_IN_WR1, spot_urdf_text, write_spot_urdfs,
)


@pytest.fixture(scope="module")
def env():
    e = gym.make("PhysflowPlaceCup-v1", robot_uids="spot_arm", obs_mode="state", control_mode="pd_ee_delta_pose")
    e.reset(seed=0)
    yield e
    e.close()


def _yourdfpy_tcp(urdf_path, names, q):
    import yourdfpy

    urdf = yourdfpy.URDF.load(urdf_path, build_scene_graph=True, load_meshes=False)
    urdf.update_cfg(dict(zip(names, q)))
    return urdf.get_transform("arm_tcp", "root")


def test_generated_urdf_is_committed_and_deterministic(tmp_path):
    full, ik = write_spot_urdfs(str(tmp_path))
    assert open(full).read() == spot_urdf_text(True)
    assert open(ik).read() == spot_urdf_text(False)
    committed = robot_description("spot_arm").urdf_path
    assert open(committed).read() == spot_urdf_text(True)


def test_fk_closed_form_at_zero():
    """All joints zero: TCP = body height + shoulder + upper arm + forearm + wrist-to-TCP offsets."""
    desc = robot_description("spot_arm")
    T = _yourdfpy_tcp(desc.urdf_path, desc.qpos_joint_names, np.zeros(len(desc.qpos_joint_names)))
    expected = [0.292 + 0.3385 + 0.4033 + TCP_IN_WR1[0], 0.0, STAND_HEIGHT + 0.188 + 0.075]
    np.testing.assert_allclose(T[:3, 3], expected, atol=1e-9)
    np.testing.assert_allclose(T[:3, :3], np.eye(3), atol=1e-9)


def test_fk_urdf_equals_pinocchio_and_sim(env):
    u = env.unwrapped
    robot = u.agent.robot
    desc = robot_description("spot_arm")
    names = [j.name for j in robot.get_active_joints()]
    assert names == list(BASE_JOINTS + ARM_JOINTS + (GRIPPER_JOINT,)) == list(desc.qpos_joint_names)
    limits = robot.get_qlimits()[0].numpy()
    pin = robot._objs[0].create_pinocchio_model()
    link_names = [link.name for link in robot.get_links()]
    tcp_index = link_names.index("arm_tcp")
    rng = np.random.default_rng(0)
    root = robot.pose.to_transformation_matrix()[0].numpy()
    for _ in range(4):
        lo, hi = np.maximum(limits[:, 0], -1.0), np.minimum(limits[:, 1], 1.0)
        q = rng.uniform(lo, hi)
        T_urdf = _yourdfpy_tcp(desc.urdf_path, names, q)
        pin.compute_forward_kinematics(q)
        T_pin = pin.get_link_pose(tcp_index).to_transformation_matrix()
        np.testing.assert_allclose(T_pin, T_urdf, atol=1e-5)
        robot.set_qpos(q[None].astype(np.float32))
        T_sim = u.agent.tcp.pose.to_transformation_matrix()[0].numpy()
        np.testing.assert_allclose(np.linalg.inv(root) @ T_sim, T_urdf, atol=1e-4)
    for name, key in u.agent.keyframes.items():
        assert np.all(key.qpos >= limits[:, 0] - 1e-9) and np.all(key.qpos <= limits[:, 1] + 1e-9), name


def test_arm_reaches_target_with_ee_controller(env):
    u = env.unwrapped
    env.reset(seed=0)
    assert env.action_space.shape == (10,)  # arm 6 + gripper 1 + base 3
    start = u.agent.tcp.pose.p[0].numpy()
    target = start + np.array([0.10, 0.06, -0.12])
    body0 = u.agent.body_link.pose.p[0].numpy()
    for _ in range(60):
        dp = np.clip((target - u.agent.tcp.pose.p[0].numpy()) / 0.1, -1, 1)
        env.step(np.r_[dp, 0, 0, 0, -1.2, 0, 0, 0].astype(np.float32))
    assert np.linalg.norm(u.agent.tcp.pose.p[0].numpy() - target) < 0.005
    np.testing.assert_allclose(u.agent.body_link.pose.p[0].numpy(), body0, atol=2e-3)  # base held
