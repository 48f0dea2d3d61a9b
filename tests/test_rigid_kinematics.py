"""URDF chains as CasADi expressions match SAPIEN's pinocchio FK; IK reaches poses in limits."""

import numpy as np
import pytest

from physflow.plan.rigid.ik import IKError, IKSolver, rotation_angle
from physflow.plan.rigid.kinematics import KinematicChain, panda_chain
from physflow.robots.panda import panda_urdf_path


def _spot_urdf():
    from physflow.robots import robot_description

    return robot_description("spot_arm").urdf_path


def _sapien_fk(urdf, link, joint_values: dict):
    """Pose (4,4) of ``link`` from SAPIEN's pinocchio model, root at the identity."""
    import sapien

    scene = sapien.Scene()
    robot = scene.create_urdf_loader().load(str(urdf))
    model = robot.create_pinocchio_model()
    names = [j.name for j in robot.get_active_joints()]
    qpos = np.array([joint_values.get(n, 0.0) for n in names])
    model.compute_forward_kinematics(qpos)
    links = [lk.name for lk in robot.get_links()]
    return model.get_link_pose(links.index(link)).to_transformation_matrix()


@pytest.mark.parametrize("robot", ["panda", "spot_arm"])
def test_fk_matches_sapien_pinocchio(robot):
    if robot == "panda":
        chain, urdf = panda_chain(), panda_urdf_path()
    else:
        urdf = _spot_urdf()
        chain = KinematicChain.from_urdf(urdf, "arm_tcp")
        assert chain.dof == 9 and chain.joint_names[:3] == ["root_x_joint", "root_y_joint", "root_yaw_joint"]
    rng = np.random.default_rng(0)
    lo = np.maximum(chain.lower, -3.0)
    hi = np.minimum(chain.upper, 3.0)
    for _ in range(5):
        q = rng.uniform(lo, hi)
        ours = chain.fk(q)
        ref = _sapien_fk(urdf, chain.tip_link, dict(zip(chain.joint_names, q)))
        # SAPIEN stores poses in float32: 1e-6 m is its resolution at ~1 m.
        assert np.linalg.norm(ours[:3, 3] - ref[:3, 3]) <= 1e-6
        assert np.abs(ours[:3, :3] - ref[:3, :3]).max() <= 2e-6


def test_planar_base_prepends_xy_yaw():
    chain = KinematicChain.from_urdf(panda_urdf_path(), "panda_hand_tcp", "panda_link0", planar_base=True)
    assert chain.dof == 10 and chain.base_link == "world"
    q = np.zeros(10)
    q[3:] = [0, -0.5, 0, -2.0, 0, 1.5, 0.7]
    base = panda_chain().fk(q[3:])
    q[:3] = [0.3, -0.2, np.pi / 2]
    moved = chain.fk(q)
    rz = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]])
    assert np.allclose(moved[:3, 3], rz @ base[:3, 3] + [0.3, -0.2, 0], atol=1e-12)


def test_ik_reaches_random_reachable_poses_within_limits():
    chain = panda_chain()
    ik = IKSolver(chain)
    rng = np.random.default_rng(1)
    for k in range(4):
        q_true = rng.uniform(chain.lower, chain.upper)
        target = chain.fk(q_true)
        res = ik.solve(target, seed=k)
        assert np.all(res.q >= chain.lower - 1e-12) and np.all(res.q <= chain.upper + 1e-12)
        pose = chain.fk(res.q)
        assert np.linalg.norm(pose[:3, 3] - target[:3, 3]) <= 1e-3
        assert rotation_angle(pose[:3, :3], target[:3, :3]) <= np.radians(1)


def test_ik_unreachable_pose_raises_with_reason():
    ik = IKSolver(panda_chain())
    far = np.eye(4)
    far[:3, 3] = [2.0, 0.0, 0.5]
    with pytest.raises(IKError, match="out of reach"):
        ik.solve(far, random_seeds=3)


def test_bad_inputs_raise():
    chain = panda_chain()
    with pytest.raises(KeyError, match="no link"):
        KinematicChain.from_urdf(panda_urdf_path(), "no_such_link")
    with pytest.raises(ValueError, match="q must have shape"):
        chain.fk(np.zeros(3))
    with pytest.raises(FileNotFoundError):
        KinematicChain.from_urdf("/nonexistent.urdf", "x")
