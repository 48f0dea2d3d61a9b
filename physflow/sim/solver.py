"""``Solver``: one facade, several backends, the same ``step(state_in, state_out, control, dt)``."""

from __future__ import annotations

from typing import Callable

import numpy as np
import warp as wp

from .errors import SimulationDivergedError
from .model import Control, SpringMassModel, State

__all__ = ["Solver", "register_backend", "BACKENDS"]

BACKENDS: dict[str, Callable] = {}


def register_backend(name: str):
    """Register a backend class under ``name`` (used as ``Solver(model, backend=name)``)."""
    def deco(cls):
        BACKENDS[name] = cls
        return cls
    return deco


class Solver:
    """Steps a ``SpringMassModel`` with the chosen backend.

    Args:
        model: the model to simulate.
        backend: "warp" (per-effect Warp kernels, plus the fused CPU frame kernel); other
            backends register themselves with ``register_backend``.
        check_every: check for divergence every this many frames in ``simulate`` (0: never).
        **options: backend options, e.g. ``mode="fused" | "graph" | "eager"`` for "warp".
    """

    def __init__(self, model: SpringMassModel, *, backend: str = "warp", check_every: int = 1, **options):
        _load_builtin_backends()
        if backend not in BACKENDS:
            raise ValueError(f"unknown backend {backend!r}; choose one of {sorted(BACKENDS)}")
        self.model = model
        self.backend_name = backend
        self.backend = BACKENDS[backend](model, **options)
        self.check_every = int(check_every)
        d = model.device
        self._bad_count = wp.zeros(1, dtype=wp.int32, device=d)
        self._first_bad = wp.zeros(1, dtype=wp.int32, device=d)

    def step(self, state_in: State, state_out: State, control: Control, dt: float | None = None) -> None:
        """Advance one substep of ``dt`` [s] (default ``params.dt``) from state_in into state_out."""
        dt = self.model.params.dt if dt is None else float(dt)
        if not dt > 0:
            raise ValueError(f"dt must be > 0, got {dt!r}")
        self.backend.step(state_in, state_out, control, dt)

    def simulate(self, state: State, control: Control, frames: int = 1, substeps: int | None = None) -> State:
        """Advance ``frames`` frames of ``substeps`` substeps (default ``params.substeps``) in place.

        Checks for divergence every ``check_every`` frames and raises ``SimulationDivergedError``.
        """
        n = self.model.params.substeps if substeps is None else int(substeps)
        if n < 1 or frames < 0:
            raise ValueError(f"need substeps >= 1 and frames >= 0, got {n}, {frames}")
        for frame in range(frames):
            self.backend.simulate_frame(state, control, n)
            if self.check_every and (frame + 1) % self.check_every == 0:
                self.check(state, frame=frame)
        return state

    def check(self, state: State, *, frame: int = 0) -> None:
        """Raise ``SimulationDivergedError`` if any particle is non-finite or faster than max_speed."""
        from physflow.kernels.warp.spring_mass import check_state

        p = self.model.params
        self._bad_count.zero_()
        self._first_bad.fill_(np.iinfo(np.int32).max)
        wp.launch(check_state, dim=len(state.particle_q), device=self.model.device,
                  inputs=[state.particle_q, state.particle_qd, p.max_speed, self._bad_count, self._first_bad])
        count = int(self._bad_count.numpy()[0])
        if count == 0:
            return
        q, qd = state.particle_q.numpy(), state.particle_qd.numpy()
        speed = np.linalg.norm(qd, axis=1)
        bad = np.nonzero(~np.isfinite(q).all(1) | ~np.isfinite(qd).all(1) | (speed > p.max_speed))[0]
        n = self.model.particle_count
        first = [f"world {i // n} particle {i % n}" for i in bad[:5]]
        raise SimulationDivergedError(
            f"simulation diverged in frame {frame} (substeps {frame * p.substeps}..{(frame + 1) * p.substeps}): "
            f"{count} particle(s) non-finite or faster than max_speed={p.max_speed} m/s, first: {', '.join(first)}. "
            f"Reduce dt (now {p.dt} s) or the spring stiffness (spring_Y_max {p.spring_Y_max}, controller_Y "
            f"{p.controller_Y}); explicit integration needs dt < ~2/sqrt(k/m) with k = Y/L.",
            frame=frame, particles=[int(i) for i in bad[:100]])


_LOADED = False


def _load_builtin_backends():
    global _LOADED
    if not _LOADED:
        from .backends import warp  # noqa: F401  (registers "warp")
        # These modules import taichi / newton inside the backend constructors, so registering
        # them here costs nothing until such a backend is requested.
        from .backends import gather, newton, taichi  # noqa: F401
        _LOADED = True
