"""The flow's final TCP pose by IK: direct, or continued along the path for a far turn."""

import numpy as np

from physflow.plan.rigid.executor import RigidExecutor


def test_final_ik_reaches_the_end_of_a_long_turn():
    ex = RigidExecutor("panda")
    chain = ex.model.chain
    q0 = ex.model.rest.copy()
    q1 = q0 + np.array([0.6, 0.3, -0.4, 0.5, 1.2, -0.6, 1.5])  # a pour-like wrist turn
    q1 = np.clip(q1, chain.lower + 0.05, chain.upper - 0.05)
    ee = np.stack([chain.fk(q) for q in np.linspace(q0, q1, 30)])
    lo, hi = ex.model.ik_bounds(q0)
    q = ex._final_ik(ee, q0, (lo, hi))
    reached = chain.fk(q)
    assert np.linalg.norm(reached[:3, 3] - ee[-1][:3, 3]) < 2e-3
    cos = (np.trace(reached[:3, :3].T @ ee[-1][:3, :3]) - 1) / 2
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))) < 1.0
    assert np.all(q >= chain.lower - 1e-9) and np.all(q <= chain.upper + 1e-9)


def test_path_initialisation_passes_through_ik_of_the_keyframes():
    from physflow.plan.rigid.ik import IKError
    from physflow.plan.rigid.path_ik import path_initialisation

    ex = RigidExecutor("panda")
    chain = ex.model.chain
    q0 = ex.model.rest.copy()
    q1 = np.clip(q0 + np.array([0.6, 0.3, -0.4, 0.5, 1.2, -0.6, 1.5]), chain.lower + 0.05, chain.upper - 0.05)
    ee = np.stack([chain.fk(q) for q in np.linspace(q0, q1, 31)])
    init = path_initialisation(ex._solve_ik, ee, q0, q1, keyframes=4)
    assert init.shape == (31, 7) and np.allclose(init[0], q0) and np.allclose(init[-1], q1)
    for k in (6, 12, 18, 24):  # the keyframes: on the path, not on the joint-space line
        assert np.linalg.norm(chain.fk(init[k])[:3, 3] - ee[k, :3, 3]) < 2e-3
    # between two knots the joints move linearly
    assert np.allclose(init[7:12], np.linspace(init[6], init[12], 7)[1:-1])

    def unreachable(*args, **kw):
        raise IKError("out of reach")

    assert np.allclose(path_initialisation(unreachable, ee, q0, q1), np.linspace(q0, q1, 31))
