"""Trajectory optimisation on scripted targets: tracking accuracy, limits, collision margins."""

import numpy as np
import pytest

from physflow.plan.rigid.collision import Obstacles, signed_distances, spheres_from_urdf
from physflow.plan.rigid.ik import IKSolver
from physflow.plan.rigid.kinematics import KinematicChain, panda_chain
from physflow.plan.rigid.trajopt import TrajectoryOptimizer
from physflow.robots import robot_description
from physflow.robots.panda import panda_urdf_path

PANDA_HOME = robot_description("panda").home_qpos[:7]

T = 50
DT = 0.1


@pytest.fixture(scope="module")
def panda():
    chain = panda_chain()
    spheres = spheres_from_urdf(panda_urdf_path(), chain,
                                offchain_joint_values={"panda_finger_joint1": 0.04, "panda_finger_joint2": 0.04})
    return chain, spheres, TrajectoryOptimizer(chain, T, dt=DT, spheres=spheres, q_rest=PANDA_HOME)


def _line_targets(start, end, rot):
    a = np.linspace(0, 1, T)[:, None]
    out = np.tile(np.eye(4), (T, 1, 1))
    out[:, :3, :3] = rot
    out[:, :3, 3] = (1 - a) * start + a * end
    return out


def _check_limits(chain, opt, q):
    assert np.all(q >= chain.lower - 1e-9) and np.all(q <= chain.upper + 1e-9)
    assert np.all(np.abs(np.diff(q, axis=0)) <= chain.velocity * DT * (1 + 1e-3))


def test_tracks_waypoints_with_table_and_obstacle(panda):
    chain, spheres, opt = panda
    top_down = np.diag([1.0, -1.0, -1.0])
    targets = _line_targets(np.array([0.45, -0.25, 0.30]), np.array([0.45, 0.25, 0.30]), top_down)
    obstacles = Obstacles().add_table(0.0).add_box([0.45, 0.0, 0.08], [0.05, 0.05, 0.08])
    ik = IKSolver(chain)
    q0 = ik.solve(targets[0], seeds=PANDA_HOME[None]).q
    res = opt.solve(targets, q0, obstacles=obstacles)
    assert res.status == "converged", res
    assert np.nanmax(res.position_error) <= 0.005
    assert np.degrees(np.nanmax(res.rotation_error)) <= 2.0
    _check_limits(chain, opt, res.q)
    # Independent check of the margin with the NumPy signed distances at every step.
    for q in res.q:
        assert signed_distances(spheres.world(chain, q), spheres.radii, obstacles).min() >= opt.margin - 1e-4
    assert res.max_constraint_violation <= 1e-4


def test_avoids_box_in_straight_line_path(panda):
    chain, spheres, opt = panda
    q_a = np.array([-1.0, 0.5, 0.0, -1.8, 0.0, 2.3, 0.8])
    q_b = np.array([1.0, 0.5, 0.0, -1.8, 0.0, 2.3, 0.8])
    mid = chain.fk(0.5 * (q_a + q_b))[:3, 3]
    obstacles = Obstacles().add_table(-0.05).add_box(mid + [0, 0, -0.03], [0.04, 0.04, 0.04])
    straight = np.linspace(q_a, q_b, T)
    assert opt.clearance(straight, obstacles) < -0.03  # the interpolation collides
    res = opt.solve(None, q_a, q_end=q_b, obstacles=obstacles)
    assert res.min_clearance >= -1e-4, res.status
    assert np.allclose(res.q[0], q_a) and np.allclose(res.q[-1], q_b)
    _check_limits(chain, opt, res.q)


def test_warm_start_and_reuse_are_consistent(panda):
    chain, _, opt = panda
    targets = _line_targets(np.array([0.4, -0.1, 0.35]), np.array([0.5, 0.1, 0.25]), np.diag([1.0, -1.0, -1.0]))
    q0 = IKSolver(chain).solve(targets[0], seeds=PANDA_HOME[None]).q
    first = opt.solve(targets, q0)
    again = opt.solve(targets, q0, q_init=first.q)
    assert again.iterations < first.iterations  # from its own optimum: 1 iteration instead of 9
    assert np.nanmax(again.position_error) <= 0.005
    # one iteration from the optimum stays on it; one from the default start is far from it
    warm = opt.solve(targets, q0, q_init=first.q, max_iterations=1, escalations=0)
    cold = opt.solve(targets, q0, max_iterations=1, escalations=0)
    assert np.abs(warm.q - first.q).max() < 1e-4  # [rad]: the optimum is met to the tolerances, not exactly
    assert np.abs(cold.q - first.q).max() > 0.05  # [rad]


def test_spot_whole_body_reaches_beyond_arm_with_base():
    from physflow.robots import robot_description

    desc = robot_description("spot_arm")
    chain = KinematicChain.from_urdf(desc.urdf_path, desc.tcp_link)
    opt = TrajectoryOptimizer(chain, 30, dt=0.2, q_rest=np.zeros(9))
    q0 = np.zeros(9)
    q0[3:] = desc.home_qpos[3:9]
    start = chain.fk(q0)
    targets = np.tile(start, (30, 1, 1))
    # 1.5 m forward and 0.5 m left: far beyond the arm alone from the start pose.
    targets[:, :3, 3] += np.linspace(0, 1, 30)[:, None] * np.array([1.5, 0.5, 0.0])
    res = opt.solve(targets, q0)
    assert np.nanmax(res.position_error) <= 0.005
    assert np.degrees(np.nanmax(res.rotation_error)) <= 2.0
    assert res.q[-1, 0] > 0.8  # the base drove forward
    assert res.max_velocity_ratio <= 1.0 + 1e-3


def test_bad_inputs_raise(panda):
    _, _, opt = panda
    with pytest.raises(ValueError, match="targets must be"):
        opt.solve(np.zeros((3, 4, 4)), PANDA_HOME)
    with pytest.raises(ValueError, match="q_start"):
        opt.solve(None, np.zeros(3))
