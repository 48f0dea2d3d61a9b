"""Solver backends of ``physflow.sim.Solver``, each registered under its name on import.

``warp`` (per-effect kernels, the fused CPU frame kernel, the tiled GPU frame kernel), ``gather``
(Warp, springs gathered per particle: no atomics), ``taichi`` and ``newton`` (Newton's solvers with
physflow's drag and ground; ``newton_convert`` builds Newton's model from a physflow one).
``physflow.sim.Solver`` imports them when a backend is first asked for.
"""
