"""Build a Newton model with the same particles and springs as a physflow model.

Newton's spring force ke·(|x_j − x_i| − L)·d + kd·((v_j − v_i)·d)·d equals PhysTwin's with
ke = Y/L and kd = dashpot (unit masses). Newton has no exponential drag and uses penalty
contacts, so only the spring part maps one to one.
"""

from __future__ import annotations

import numpy as np

from physflow.sim.model import SpringMassModel

__all__ = ["to_newton_model"]


def to_newton_model(model: SpringMassModel, *, world_count: int | None = None, device=None, gravity: bool = True):
    """A ``newton.Model`` with ``world_count`` copies (default: the model's) of the object.

    Pinned particles get mass 0 (Newton keeps their velocity: at rest they stay put). Pruned
    springs (exp(log Y) <= Y_min) are left out; particle–particle contact is off
    (``particle_grid = None``); controller points are not converted.
    """
    import newton

    p = model.params
    h = model.host_arrays()
    y = np.exp(h["spring_log_stiffness"])
    keep = y > p.spring_Y_min
    ke = np.clip(y, p.spring_Y_min, p.spring_Y_max) / h["spring_rest_length"]
    g = tuple(p.gravity) if gravity else (0.0, 0.0, 0.0)
    single = newton.ModelBuilder(up_axis=newton.Axis.Z, gravity=g)
    mass = np.where(h["particle_pinned"], 0.0, h["particle_mass"])  # mass 0: Newton's pin
    for x, m in zip(model.rest_positions, mass):
        single.add_particle(tuple(map(float, x)), (0.0, 0.0, 0.0), float(m), radius=0.001)
    for (i, j), k, on in zip(h["spring_indices"], ke, keep):
        if on:
            single.add_spring(int(i), int(j), float(k), float(p.dashpot_damping), 0.0)
    builder = newton.ModelBuilder(up_axis=newton.Axis.Z, gravity=g)
    builder.replicate(single, world_count or model.world_count)
    newton_model = builder.finalize(device=device or str(model.device))
    newton_model.particle_grid = None
    # rest lengths from the physflow model, not from the (possibly deformed) positions
    rest = np.tile(h["spring_rest_length"][keep], world_count or model.world_count).astype(np.float32)
    newton_model.spring_rest_length.assign(rest)
    return newton_model
