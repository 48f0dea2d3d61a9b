"""Imagined rope motions: the spring-mass rope pulled into its goal shape by controller points.

Two invisible controller points hold the rope's end particles and move them, lifted a little
off the table, from their start positions to their goal positions; physflow's simulator moves
the rest of the rope (springs, gravity, table friction). The recorded particle positions per
frame are the motion the video source renders.
"""

from __future__ import annotations

import numpy as np

from physflow.flow.candidates import CandidateMotion, NATURAL_PROFILES, _check_kinds, skip_ahead
from physflow.flow.motion import speed_profile

_HOLD_LENGTH = 2e-4  # [m] controller-to-end-particle spring: twice the builder's shortest (1e-4 m)


def _end_paths(start_ends: np.ndarray, goal_ends: np.ndarray, frame_count: int, lift: float,
               profile: str, lag: float) -> np.ndarray:
    """(T, 2, 3) controller positions: each end lifts by ``lift`` [m], travels, and lowers.

    ``lag`` in [0, 0.3) delays the second end by that fraction of the duration.
    """
    s = np.linspace(0.0, 1.0, frame_count)
    out = np.empty((frame_count, 2, 3))
    for e in range(2):
        delay = lag if e == 1 else 0.0
        u = np.clip((s - 0.05 - delay) / (0.85 - lag), 0.0, 1.0)
        prog = speed_profile(u, profile)
        out[:, e] = (1 - prog)[:, None] * start_ends[e] + prog[:, None] * goal_ends[e]
        out[:, e, 2] += lift * np.sin(np.pi * prog)
    return out


def simulate_pulled_rope(start: np.ndarray, controller_paths: np.ndarray, *, fps: float,
                         table_height: float, stiffness: float = 3e4, dt: float = 5e-5) -> np.ndarray:
    """Particle positions (T, N, 3) [m] of a chain rope whose end particles follow
    ``controller_paths`` (T, 2, 3), starting at rest at ``start`` (N, 3)."""
    from physflow.sim import SimParams, Solver, SpringMassBuilder

    start = np.asarray(start, dtype=np.float64)
    n = len(start)
    b = SpringMassBuilder()
    ids = b.add_particles(start)
    for i in range(n - 1):
        b.add_spring(int(ids[i]), int(ids[i + 1]), stiffness=stiffness)
    for i in range(n - 2):  # weak bending springs keep the chain from folding on itself
        b.add_spring(int(ids[i]), int(ids[i + 2]), stiffness=0.05 * stiffness)
    # Each controller rides 0.2 mm above the path its end particle should follow: a controller
    # spring needs a length; a short one (k = Y / L = 1.5e8 N/m) holds the end within microns of
    # the path, where a longer one would let the end swing about the controller.
    held = np.asarray(controller_paths, dtype=np.float64) + [0.0, 0.0, _HOLD_LENGTH]
    for e, pid in enumerate((ids[0], ids[-1])):
        c = b.add_controller(held[0, e])
        b.attach_controller(c, particles=[int(pid)])
    substeps = max(1, int(round(1.0 / (fps * dt))))
    # The particles rest at their lowest start height (the table top plus the bead radius).
    ground = max(float(start[:, 2].min()), table_height)
    params = SimParams(dt=dt, substeps=substeps, ground_height=ground,
                       ground_friction=0.5, ground_elasticity=0.0, max_speed=20.0)
    model = b.finalize(device="cpu", params=params)
    state, control = model.state(), model.control()
    solver = Solver(model, backend="warp")
    frames = [start.astype(np.float32)]
    for t in range(1, len(held)):
        control.set_controller_velocity((held[t] - held[t - 1]) * fps)
        solver.simulate(state, control, frames=1)
        state.set_controller_positions(held[t])  # remove integration drift
        frames.append(state.positions()[0].astype(np.float32))
    return np.stack(frames)


def rope_candidates(start: np.ndarray, goal: np.ndarray, frame_count: int, *, count: int,
                    implausible: tuple[str, ...] = (), table_height: float = 0.0, fps: float = 16.0,
                    seed: int = 0) -> list[CandidateMotion]:
    """Rope motions (T, N, 3): natural variations (lift, profile, end lag), then implausible.

    ``wrong_way`` pushes the ends together (the rope bunches up instead of straightening);
    ``jump`` skips ahead; ``through_table`` is skipped (the part under the table is hidden, so
    a flow cannot show it).
    """
    _check_kinds(implausible)
    start, goal = np.asarray(start, dtype=np.float64), np.asarray(goal, dtype=np.float64)
    rng = np.random.default_rng(seed)
    ends, goal_ends = start[[0, -1]], goal[[0, -1]]
    out = []
    for i in range(count):
        lift = 0.03 if i == 0 else float(rng.uniform(0.02, 0.05))
        profile = "min-jerk" if i == 0 else str(rng.choice(NATURAL_PROFILES))
        lag = 0.0 if i == 0 else float(rng.uniform(0.0, 0.2))
        paths = _end_paths(ends, goal_ends, frame_count, lift, profile, lag)
        particles = simulate_pulled_rope(start, paths, fps=fps, table_height=table_height)
        out.append(CandidateMotion(f"natural-{i}", True, particles=particles))
    for kind in implausible:
        if kind == "jump":
            paths = _end_paths(ends, goal_ends, frame_count, 0.03, "min-jerk", 0.0)
            base = simulate_pulled_rope(start, paths, fps=fps, table_height=table_height)
            out.append(CandidateMotion(kind, False, particles=skip_ahead(base, rng)))
        elif kind == "wrong_way":
            centre = start.mean(axis=0)
            squeezed = centre + 0.3 * (ends - centre)
            squeezed[:, 2] = ends[:, 2]
            paths = _end_paths(ends, squeezed, frame_count, 0.03, "min-jerk", 0.0)
            particles = simulate_pulled_rope(start, paths, fps=fps, table_height=table_height)
            out.append(CandidateMotion(kind, False, particles=particles))
    return out
