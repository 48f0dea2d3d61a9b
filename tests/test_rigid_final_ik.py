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
