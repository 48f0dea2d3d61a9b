"""The hidden volumetric rope plant: deterministic per seed, parameters spanning >= 10x in
stiffness, a filled capsule, shape memory measured against its rest shape (a neighbour-only
chain has none), stable at the stiffest draw, and out of the planner's reach."""

import numpy as np
import pytest

from physflow.sim import Solver, SpringMassBuilder
from physflow.tasks.volumetric_rope import (RANGES, RopeGeometry, build_hidden_rope, draw_hidden_rope,
                                            draw_hidden_values)


def _arc(length: float, angle: float, height: float, count: int = 200) -> np.ndarray:
    """A circular arc of ``length`` [m] bending by ``angle`` [rad] in the horizontal plane."""
    radius = length / angle
    th = np.linspace(-angle / 2, angle / 2, count)
    return np.c_[radius * np.sin(th), radius * (1 - np.cos(th)), np.full(count, height)]


def _shape_error(points: np.ndarray, reference: np.ndarray) -> float:
    """RMS distance [m] after the best rigid alignment (a floating rope may drift and turn)."""
    p, r = points - points.mean(0), reference - reference.mean(0)
    u, _, vt = np.linalg.svd(p.T @ r)
    flip = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))])
    return float(np.sqrt((np.linalg.norm(p @ (u @ flip @ vt) - r, axis=1) ** 2).mean()))


def _corner(**changes) -> dict:
    values = {name: lo for name, (lo, hi, log) in RANGES.items()}
    values.update(changes)
    return values


def test_same_seed_same_plant_and_draws_inside_ranges():
    a, b, c = draw_hidden_rope(4), draw_hidden_rope(4), draw_hidden_rope(5)
    assert a.values == b.values
    np.testing.assert_array_equal(a.points, b.points)
    np.testing.assert_array_equal(a.springs, b.springs)
    np.testing.assert_array_equal(a.stiffness, b.stiffness)
    assert a.values != c.values and not np.array_equal(a.points, c.points)
    for seed in range(40):
        values = draw_hidden_values(seed)
        for name, (lo, hi, _) in RANGES.items():
            assert lo <= values[name] <= hi, (seed, name, values[name])


def test_stiffness_spans_more_than_tenfold_over_seeds():
    lo, hi, _ = RANGES["spring_Y"]
    assert hi / lo >= 10
    draws = [draw_hidden_values(seed) for seed in range(64)]
    y = np.array([d["spring_Y"] for d in draws])
    y_per_kg = y / np.array([d["particle_mass"] for d in draws])
    assert y.max() / y.min() >= 10, (y.min(), y.max())
    assert y_per_kg.max() / y_per_kg.min() >= 10
    rope = draw_hidden_rope(0)
    # per-spring scatter stays within two sigma of the global (log space)
    spread = np.abs(np.log(rope.stiffness / rope.values["spring_Y"]))
    assert spread.max() <= 2 * rope.values["spring_spread"] + 1e-9 and spread.std() > 0


def test_particles_fill_the_capsule_and_springs_follow_phystwins_rule():
    rope = draw_hidden_rope(1)
    g = rope.geometry
    assert 150 <= rope.particle_count <= 460
    radial = np.linalg.norm(rope.cross, axis=1)
    fill = g.radius - g.particle_radius
    assert radial.max() <= fill + 2 * g.jitter * g.spacing
    # filled, not a tube: particles on the axis and at the fill radius
    assert (radial < 0.25 * fill).sum() > 50 and (radial > 0.75 * fill).sum() > 100
    # straight rest: the axis is x at the rope's radius above the ground
    np.testing.assert_allclose(np.linalg.norm(rope.points[:, 1:] - [0, g.radius], axis=1), radial, atol=1e-9)
    # every pair within spring_radius of a particle with few neighbours is a spring
    d = np.linalg.norm(rope.points[:, None] - rope.points[None], axis=2)
    counts = ((d > 0) & (d <= rope.values["spring_radius"])).sum(1)
    i = int(np.argmin(counts))
    assert counts[i] <= rope.values["max_neighbours"]
    partners = set(np.nonzero((d[i] > 0) & (d[i] <= rope.values["spring_radius"]))[0])
    have = {int(b if a == i else a) for a, b in rope.springs if i in (a, b)}
    assert partners <= have


def _released(builder, params, frames: int, every: int):
    model = builder.finalize("cpu", params=params)
    state, control, solver = model.state(), model.control(), Solver(model)
    out = []
    for _ in range(frames // every):
        solver.simulate(state, control, frames=every)
        out.append(state.positions()[0])
    return out


@pytest.mark.parametrize("values, bound", [
    (_corner(spring_Y=3e3, particle_mass=2.0, dashpot_damping=100.0, drag_damping=3.0), 0.85),  # softest
    (_corner(spring_Y=3e4, particle_mass=1.0, spring_radius=0.02, max_neighbours=30, dashpot_damping=100.0,
             drag_damping=3.0), 0.3),  # PhysTwin's defaults
])
def test_bent_rope_returns_toward_its_rest_shape_unlike_a_chain(values, bound):
    rope = build_hidden_rope(values, seed=3)
    free = rope.params.replace(gravity=(0.0, 0.0, 0.0), ground_height=-10.0)  # no floor, no weight
    bent = rope.placed_on(_arc(rope.geometry.length, np.pi, 0.5))
    start = _shape_error(bent, rope.points)
    assert start > 0.04
    errors = [_shape_error(p, rope.points) for p in _released(rope.builder(bent), free, 30, 5)]
    assert errors[-1] < bound * start, (start, errors)  # measured: 0.74 (softest), 0.22 (defaults)
    # a neighbour-only chain on the same arc, at its rest spacing, feels no force: it stays bent
    curve = _arc(rope.geometry.length, np.pi, 0.5, count=60)
    step = np.linalg.norm(curve[1] - curve[0])
    chain = SpringMassBuilder()
    chain.add_chain((0, 0, 0), (step * 59, 0, 0), 60, stiffness=values["spring_Y"], bending=False)
    straight = chain.positions().copy()
    chain_bent = SpringMassBuilder()
    ids = chain_bent.add_particles(curve, mass=values["particle_mass"])
    for k in range(59):
        chain_bent.add_spring(ids[k], ids[k + 1], stiffness=values["spring_Y"], rest_length=step)
    chain_start = _shape_error(curve, straight)
    chain_end = _shape_error(_released(chain_bent, free, 30, 30)[-1], straight)
    assert chain_end > 0.98 * chain_start, (chain_start, chain_end)


def test_stiffest_lightest_draw_is_stable_at_phystwins_step():
    values = _corner(spring_Y=RANGES["spring_Y"][1], spring_spread=RANGES["spring_spread"][1],
                     particle_mass=RANGES["particle_mass"][0], spring_radius=RANGES["spring_radius"][1],
                     max_neighbours=RANGES["max_neighbours"][1], dashpot_damping=RANGES["dashpot_damping"][1])
    rope = build_hidden_rope(values, seed=1, geometry=RopeGeometry())
    kicked = rope.points + np.c_[np.zeros((rope.particle_count, 2)), 0.02 * np.abs(np.sin(10 * rope.points[:, 0]))]
    final = _released(rope.builder(kicked), rope.params, 6, 6)[-1]  # Solver.simulate raises on divergence
    assert np.isfinite(final).all() and final[:, 2].min() > -0.002


def test_no_planning_module_can_import_the_plant():
    import ast
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    for path in sorted((root / "physflow" / "plan").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([node.module or ""] if isinstance(node, ast.ImportFrom) else
                     [a.name for a in node.names] if isinstance(node, ast.Import) else [])
            assert not any(n.startswith("physflow.tasks") for n in names), path
