"""The trajectory optimiser's terms against finite differences, spheres attached to the TCP (a
held object) kept clear of an obstacle, and the IPOPT reference solving the same problem."""

import numpy as np
import pytest

from physflow.plan.rigid.collision import Obstacles, RobotSpheres
from physflow.plan.rigid.kinematics import panda_chain
from physflow.plan.rigid.robot_models import robot_model
from physflow.plan.rigid.trajopt import TrajectoryOptimizer
from physflow.plan.rigid.trajopt_reference import ReferenceTrajectorySolver

TOP_DOWN = np.diag([1.0, -1.0, -1.0])


def _line(start, end, count, rot=TOP_DOWN):
    a = np.linspace(0, 1, count)[:, None]
    out = np.tile(np.eye(4), (count, 1, 1))
    out[:, :3, :3] = rot
    out[:, :3, 3] = (1 - a) * np.asarray(start) + a * np.asarray(end)
    return out


def _box_sdf(p, centre, half):
    """Signed distance [m] of points p (N,3) to an axis-aligned box (independent of the planner)."""
    e = np.abs(p - centre) - half
    return np.linalg.norm(np.maximum(e, 0), axis=1) + np.minimum(e.max(axis=1), 0)


@pytest.fixture(scope="module")
def panda():
    return robot_model("panda")


def test_gradient_matches_finite_differences(panda):
    horizon = 8
    opt = TrajectoryOptimizer(panda.chain, horizon, dt=0.1, spheres=panda.arm_spheres, q_rest=panda.rest)
    rng = np.random.default_rng(1)
    q0 = panda.rest
    Q = np.clip(q0 + np.cumsum(rng.normal(scale=0.08, size=(horizon, 7)), axis=0), panda.chain.lower, panda.chain.upper)
    targets = np.stack([panda.chain.fk(q) for q in Q[::-1]])  # far from Q: every term is active
    tip = panda.chain.fk(Q[3])[:3, 3]
    obstacles = Obstacles().add_table(0.05).add_box(tip + [0.02, 0, 0], [0.05, 0.04, 0.03])
    obstacles.spheres.append((tip + [0, 0.05, 0], 0.04))
    held = RobotSpheres((panda.chain.tip_link,) * 3, np.array([[0, 0, 0.05], [0.02, 0, 0.08], [0, 0.03, 0.1]]),
                        np.array([0.0, 0.01, 0.02]))
    problem = opt.problem(targets, q0, q_init=Q, obstacles=obstacles, attached=held, attached_margins=0.02 * np.ones(3))
    cost, grad, _, kin = opt._evaluate(Q, problem, 15.0, 100.0)
    assert opt.terms.distances(kin, problem, opt._radii(problem)).min() < -0.01  # collisions are active
    h, numeric = 1e-6, np.zeros_like(Q)
    for t in range(horizon):
        for j in range(7):
            dq = np.zeros_like(Q)
            dq[t, j] = h
            numeric[t, j] = (opt._evaluate(Q + dq, problem, 15.0, 100.0)[0]
                             - opt._evaluate(Q - dq, problem, 15.0, 100.0)[0]) / (2 * h)
    assert np.allclose(grad, numeric, rtol=1e-4, atol=1e-3 * np.abs(numeric).max())


def test_gauss_newton_matrix_is_the_hessian_at_a_zero_residual(panda):
    # At exact tracking the Gauss–Newton matrix of the tracking, smooth and rest terms (the last
    # two quadratic) equals the Hessian, the rotation block being 2·w_R·A·Aᵀ: finite differences.
    horizon = 4
    opt = TrajectoryOptimizer(panda.chain, horizon, dt=0.5, q_rest=panda.rest)
    Q = np.linspace(panda.rest, panda.rest + 0.2, horizon)
    targets = np.stack([panda.chain.fk(q) for q in Q])
    problem = opt.problem(targets, Q[0], q_init=Q)
    _, _, band, _ = opt._evaluate(Q, problem, 0.0, 0.0)
    n, size = 7, horizon * 7
    dense = np.zeros((size, size))
    for d in range(band.shape[0]):
        idx = np.arange(size - d)
        dense[idx + d, idx] = band[d, : size - d]
    dense = np.tril(dense) + np.tril(dense, -1).T
    h, numeric = 1e-5, np.zeros((size, size))
    for i in range(size):
        dq = np.zeros(size)
        dq[i] = h
        plus = opt._evaluate(Q + dq.reshape(horizon, n), problem, 0.0, 0.0)[1].ravel()
        minus = opt._evaluate(Q - dq.reshape(horizon, n), problem, 0.0, 0.0)[1].ravel()
        numeric[:, i] = (plus - minus) / (2 * h)
    assert np.allclose(dense, numeric, rtol=1e-3, atol=1e-4 * np.abs(dense).max())


def test_attached_spheres_keep_a_held_point_clear_of_a_box(panda):
    horizon = 40
    opt = TrajectoryOptimizer(panda.chain, horizon, dt=0.1, spheres=panda.arm_spheres, q_rest=panda.rest)
    targets = _line([0.45, -0.2, 0.25], [0.45, 0.2, 0.25], horizon)
    q0 = opt._ik_solver().solve(targets[0], seeds=panda.rest[None]).q
    # A point 12 cm below the TCP (along its approach axis) would pass 5 mm deep through the box.
    held = RobotSpheres((panda.chain.tip_link,), np.array([[0.0, 0.0, 0.12]]), np.zeros(1))
    centre, half = np.array([0.45, 0.0, 0.0675]), np.array([0.05, 0.03, 0.0675])
    obstacles = Obstacles().add_box(centre, half)

    def held_clearance(q):
        points = np.array([(panda.chain.fk(qt) @ [0, 0, 0.12, 1.0])[:3] for qt in q])
        return _box_sdf(points, centre, half).min()

    free = opt.solve(targets, q0, obstacles=obstacles)
    assert free.within(0.002, np.radians(1))
    assert held_clearance(free.q) < -0.004
    carried = opt.solve(targets, q0, obstacles=obstacles, attached=held, attached_margins=np.full(1, 0.002))
    assert carried.min_clearance >= -1e-4 and held_clearance(carried.q) >= 0.002 - 2e-4
    assert np.nanmax(carried.position_error) < 0.01 and carried.max_velocity_ratio <= 1 + 1e-3
    with pytest.raises(ValueError, match="tip link"):
        opt.solve(targets, q0, obstacles=obstacles,
                  attached=RobotSpheres(("panda_link3",), np.zeros((1, 3)), np.zeros(1)))


def test_reference_solves_the_same_problem_and_labels_an_unreachable_line(panda):
    horizon = 20
    opt = TrajectoryOptimizer(panda.chain, horizon, dt=0.1, spheres=panda.arm_spheres, q_rest=panda.rest)
    ref = ReferenceTrajectorySolver(opt)
    targets = _line([0.4, -0.1, 0.35], [0.5, 0.1, 0.25], horizon)
    q0 = opt._ik_solver().solve(targets[0], seeds=panda.rest[None]).q
    obstacles = Obstacles().add_table(0.0)
    lm = opt.solve(targets, q0, obstacles=obstacles, tolerance=1e-9)
    ip = ref.solve(targets, q0, q_init=lm.q, obstacles=obstacles)
    assert ip.status == "converged" and ip.within(0.005, np.radians(2)) and lm.within(0.005, np.radians(2))
    # Both at the optimum of one cost: the same trajectory and cost (no constraint binds here).
    assert ip.cost == pytest.approx(lm.cost, rel=1e-3)
    assert np.abs(ip.q - lm.q).max() < 5e-3
    far = _line([0.4, -0.1, 0.35], [1.6, 0.1, 0.35], horizon)  # 1.2 m beyond the arm's reach
    assert not ref.solve(far, q0, q_init=np.tile(q0, (horizon, 1)), obstacles=obstacles).within(0.005, np.radians(2))


def test_margins_shapes_and_unchecked_pairs():
    chain = panda_chain()
    spheres = RobotSpheres(("panda_hand",), np.zeros((1, 3)), np.array([0.05]))
    opt = TrajectoryOptimizer(chain, 5, dt=0.1, spheres=spheres)
    q = np.tile(np.array([0.0, 0.3, 0.0, -2.0, 0.0, 2.3, 0.8]), (5, 1))
    hand = chain.fk(q[0], "panda_hand")[:3, 3]
    obstacles = Obstacles().add_box(hand, [0.02, 0.02, 0.02]).add_box(hand + [1.0, 0, 0], [0.02] * 3)
    assert opt.clearance(q, obstacles) < -0.05  # the hand's sphere sits in the first box
    margins = np.full((5, 1, 2), 0.01)
    margins[:, :, 0] = -np.inf  # the first box unchecked: only the far one counts
    problem = opt.problem(None, q[0], q_init=q, obstacles=obstacles, sphere_margins=margins)
    d = opt.terms.distances(opt.terms.kinematics(q, problem.attached), problem, opt._radii(problem))
    assert np.isinf(d[..., 0]).all() and d[..., 1].min() == pytest.approx(1.0 - 0.02 - 0.05 - 0.01, abs=1e-9)
    with pytest.raises(ValueError, match="sphere_margins must be"):
        opt.problem(None, q[0], q_init=q, obstacles=obstacles, sphere_margins=np.zeros((5, 2)))


def test_tracking_tolerances_trade_rotation_for_position_beside_a_box(panda):
    # A 15 cm line with a box beside it (the benchmark's first Panda case): keeping the hand's
    # margin, least squares ends 6.5 mm off the path; with tolerances the steps still beyond 5 mm
    # get a higher position weight and the hand turns within its 2 deg instead (IPOPT: 4.9 mm).
    q0 = np.array([0.03771906632801799, 0.3530676227113336, 0.1921267951329846, -1.9320253733477089,
                   -0.16070081194833327, 2.46467300666519, 1.1765981769364895])
    start = panda.chain.fk(q0)
    targets = np.tile(start, (50, 1, 1))
    targets[:, :3, 3] += np.linspace(0, 1, 50)[:, None] * np.array(
        [0.09939819644678827, -0.07385853579418286, -0.13280872160224683])
    obstacles = (Obstacles().add_box([start[0, 3], start[1, 3], -0.02], [0.5, 0.5, 0.02])
                 .add_box([0.6015191603384711, -0.018129183315558642, 0.15816608011512331], [0.03] * 3))
    opt = TrajectoryOptimizer(panda.chain, 50, dt=0.05, spheres=panda.spheres, q_rest=panda.rest)
    q_end = opt._ik_solver().solve(targets[-1], seeds=q0[None], max_solutions=1).q
    init = np.linspace(q0, q_end, 50)
    plain = opt.solve(targets, q0, q_init=init, obstacles=obstacles)
    assert plain.max_constraint_violation <= 1e-3 and np.nanmax(plain.position_error) > 0.006
    tol = opt.solve(targets, q0, q_init=init, obstacles=obstacles, position_tolerance=0.005,
                    rotation_tolerance=np.radians(2))
    assert tol.within(0.005, np.radians(2))
    assert np.degrees(np.nanmax(tol.rotation_error)) > 3 * np.degrees(np.nanmax(plain.rotation_error))
