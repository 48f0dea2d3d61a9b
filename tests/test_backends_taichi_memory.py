"""Making and dropping Taichi solvers does not grow the process: each backend frees its arrays."""

import gc

import numpy as np
import pytest

from physflow.sim import SimParams, Solver, SpringMassBuilder

MODES = ("lanes", "gather", "eager")


def _resident_mb() -> float:
    """Resident set size of this process [MB] (Linux /proc)."""
    import os

    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6


@pytest.mark.skipif(not __import__("os").path.exists("/proc/self/statm"), reason="needs Linux /proc")
def test_dropped_taichi_solvers_free_their_arrays():
    worlds = 64
    builder = SpringMassBuilder()
    builder.add_chain((0, 0, 0.1), (0.4, 0, 0.1), 432)
    model = builder.finalize("cpu", world_count=worlds, params=SimParams(substeps=2))
    for mode in MODES:  # warm Taichi's memory pools before measuring
        Solver(model, backend="taichi", mode=mode)
    gc.collect()
    before = _resident_mb()
    rounds = 30
    for _ in range(rounds):
        for mode in MODES:
            Solver(model, backend="taichi", mode=mode)
    gc.collect()
    growth = _resident_mb() - before
    # each solver holds >= 10 (B·N, 3) float32 arrays: kept alive, 90 solvers would hold ~300 MB
    held = 10 * worlds * model.particle_count * 3 * 4 / 1e6 * rounds * len(MODES)
    assert held > 250
    assert growth < 0.1 * held, f"the process grew {growth:.0f} MB for {rounds * len(MODES)} dropped solvers"
    state = model.state()  # the live ones still work after the others were freed
    Solver(model, backend="taichi", mode="gather").simulate(state, model.control(), frames=1)
    assert np.isfinite(state.positions()).all()
