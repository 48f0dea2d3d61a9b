"""The hidden cloth plant's physics against known answers: PhysTwin's radius springs on the grid
(counted in closed form), a sheet hanging from its top edge against an independent static
solution of the same spring model (energy minimised by SciPy) and the closed-form support force,
a flat sheet at rest on the table, and a dropped sheet that never gains energy."""

import numpy as np
import pytest

from physflow.kernels import reference
from physflow.sim import SimParams, Solver
from physflow.tasks.cloth import RANGES, ClothGeometry, build_hidden_cloth, cloth_springs, draw_hidden_cloth
from physflow.tasks.gripper_coupling import GripperCoupling
from physflow.tasks.volumetric_rope import draw_hidden_values, spring_builder

G = 9.8
FAR = np.eye(4)
FAR[:3, 3] = [0.0, 0.0, 0.5]  # the gripper, open, well above the cloth


def _values(**changes) -> dict:
    values = {name: np.sqrt(lo * hi) if log else (lo + hi) / 2 for name, (lo, hi, log) in RANGES.items()}
    values.update(changes)
    return values


def _energy(x, v, springs, stiffness, rest, mass, ground) -> float:
    """Kinetic + spring (1/2 (Y/L)(l - L)^2: the potential of F = Y (l/L - 1) d) + gravity [J]."""
    length = np.linalg.norm(x[springs[:, 1]] - x[springs[:, 0]], axis=1)
    spring = 0.5 * np.sum(stiffness / rest * (length - rest) ** 2)
    return float(0.5 * mass * np.sum(v**2) + spring + mass * G * np.sum(x[:, 2] - ground))


def test_draws_are_deterministic_inside_the_ranges_and_springs_follow_the_radius_rule():
    a, b, c = draw_hidden_cloth(3), draw_hidden_cloth(3), draw_hidden_cloth(4)
    assert a.values == b.values and a.values != c.values
    np.testing.assert_array_equal(a.stiffness, b.stiffness)
    for seed in range(40):
        values = draw_hidden_values(seed, RANGES)
        assert all(lo <= values[k] <= hi for k, (lo, hi, _) in RANGES.items()), (seed, values)
    g = ClothGeometry()
    ny, nx = g.shape
    assert (ny, nx) == (13, 13) and a.particle_count == 169
    rest = np.linalg.norm(a.points[a.springs[:, 1]] - a.points[a.springs[:, 0]], axis=1)
    kinds = {k: int(np.isclose(rest, k * g.spacing).sum()) for k in (1.0, np.sqrt(2), 2.0)}
    # structural, shear, bending springs of an n x n grid: 2n(n-1), 2(n-1)^2, 2n(n-2)
    assert kinds == {1.0: 2 * nx * (nx - 1), np.sqrt(2): 2 * (nx - 1) ** 2, 2.0: 2 * nx * (nx - 2)}
    assert sum(kinds.values()) == len(a.springs) == 886
    bend = np.isclose(rest, 2 * g.spacing)
    np.testing.assert_allclose(a.stiffness[bend], a.values["spring_Y"] * a.values["bend_ratio"])
    np.testing.assert_allclose(a.stiffness[~bend], a.values["spring_Y"])


def _static_hang(points, springs, stiffness, rest, mass, pinned):
    """The free particles' positions minimising spring + gravity energy (SciPy, float64)."""
    from scipy.optimize import minimize

    free = ~pinned
    x0 = points.copy()

    def energy(flat):
        x = x0.copy()
        x[free] = flat.reshape(-1, 3)
        dx = x[springs[:, 1]] - x[springs[:, 0]]
        length = np.linalg.norm(dx, axis=1)
        k = stiffness / rest
        grad = np.zeros_like(x)
        f = (k * (length - rest) / length)[:, None] * dx  # dE/dx_j
        np.add.at(grad, springs[:, 1], f)
        np.add.at(grad, springs[:, 0], -f)
        grad[:, 2] += mass * G
        return 0.5 * np.sum(k * (length - rest) ** 2) + mass * G * x[:, 2].sum(), grad[free].ravel()

    out = minimize(energy, x0[free].ravel(), jac=True, method="L-BFGS-B", options=dict(maxiter=20000, gtol=1e-10))
    x = x0.copy()
    x[free] = out.x.reshape(-1, 3)
    return x


def test_sheet_hanging_from_its_top_edge_matches_the_static_solution_and_carries_its_weight():
    g = ClothGeometry()
    values = _values(spring_Y=3e3, particle_mass=2.0, bend_ratio=1e-2)  # softest per kg: a 5 mm sag
    local = g.local_points()
    points = np.c_[local[:, 0], np.zeros(len(local)), 0.5 - local[:, 1] - g.size[1] / 2]  # hanging in xz, top z = 0.5
    springs, stiffness = cloth_springs(points, g, values)
    rest = np.linalg.norm(points[springs[:, 1]] - points[springs[:, 0]], axis=1)
    pinned = np.isclose(points[:, 2], 0.5)  # the top row
    b = spring_builder(points, springs, stiffness, values["particle_mass"])
    b.pin(np.nonzero(pinned)[0])
    params = SimParams(dt=5e-5, substeps=1000, dashpot_damping=200.0, drag_damping=8.0, ground_height=-1.0)
    model = b.finalize("cpu", params=params)
    state, control = model.state(), model.control()
    Solver(model).simulate(state, control, frames=50)  # 2.5 s: the stretch modes settle (drag e^-20)
    x = state.positions()[0].astype(np.float64)

    static = _static_hang(points, springs, stiffness, rest, values["particle_mass"], pinned)
    sag = points[:, 2].min() - static[:, 2].min()
    assert sag > 3e-3, f"the bottom edge sags {sag * 1e3:.2f} mm: too stiff a test"
    err = np.abs(x - static).max()  # measured 0.014 mm; a reference 10 % stiffer is 0.63 mm off
    assert err < 1e-4, f"dynamic equilibrium {err * 1e3:.3f} mm off the static solution (sag {sag * 1e3:.2f} mm)"
    assert np.abs(x[:, 1]).max() < 1e-6  # stays in its plane
    # closed form: the pinned row's springs carry the weight of every free particle
    f = np.zeros_like(x)
    reference.eval_springs(x, np.zeros_like(x), springs, rest, stiffness, 0.0, len(x), f)
    support = -f[pinned, 2].sum()
    weight = (~pinned).sum() * values["particle_mass"] * G
    assert abs(support - weight) < 1e-3 * weight, (support, weight)


@pytest.mark.parametrize("values", [
    _values(),
    # the stiffest, lightest, least damped corner of the ranges
    _values(spring_Y=RANGES["spring_Y"][1], bend_ratio=RANGES["bend_ratio"][1],
            particle_mass=RANGES["particle_mass"][0], dashpot_damping=RANGES["dashpot_damping"][0],
            drag_damping=RANGES["drag_damping"][0], ground_elasticity=RANGES["ground_elasticity"][1]),
])
def test_flat_cloth_on_the_table_stays_at_rest(values):
    cloth = build_hidden_cloth(values, centre=(0.05, -0.02), yaw=0.4)
    coupling = GripperCoupling(cloth.builder(), cloth.params, dt=5e-5, grasp_radius=0.02)
    coupling.reset(cloth.points, FAR)
    for _ in range(20):  # 1 s
        coupling.advance(FAR, 0.05)
    drift = np.abs(coupling.positions() - cloth.points).max()
    speed = np.linalg.norm(coupling.state.velocities()[0], axis=1).max()
    assert drift < 1e-5 and speed < 1e-3, (drift, speed)


def test_dropped_cloth_settles_on_the_table_and_never_gains_energy():
    cloth = draw_hidden_cloth(2, centre=(0.0, 0.0), yaw=0.0)
    coupling = GripperCoupling(cloth.builder(), cloth.params, dt=5e-5, grasp_radius=0.02)
    g, ground = cloth.geometry, cloth.params.ground_height
    local = g.local_points()
    # dropped from 6-10 cm, bent (its springs off their rest lengths) and spinning slowly
    start = cloth.points + np.c_[np.zeros((len(local), 2)), 0.06 + 0.04 * np.cos(np.pi * local[:, 0] / g.size[0])]
    coupling.reset(start, FAR)
    spin = np.c_[-local[:, 1], local[:, 0], np.zeros(len(local))] * 2.0  # 2 rad/s about z
    coupling.state.set_velocities(spin)
    springs, stiffness = cloth.springs, cloth.stiffness
    rest = np.linalg.norm(cloth.points[springs[:, 1]] - cloth.points[springs[:, 0]], axis=1)
    mass = cloth.values["particle_mass"]
    energy = [_energy(start, spin, springs, stiffness, rest, mass, ground)]
    for _ in range(40):  # 2 s in 50 ms frames
        coupling.advance(FAR, 0.05)
        energy.append(_energy(coupling.positions().astype(np.float64), coupling.state.velocities()[0], springs,
                              stiffness, rest, mass, ground))
    energy = np.array(energy)
    rise = np.diff(energy).max()
    # measured: 378 J -> 0.003 J, no frame rising; undamped with e = 1 the same drop gains ~1 J a frame
    assert rise <= 1e-3 * energy[0], f"energy rose by {rise:.4f} J in a frame (start {energy[0]:.3f} J)"
    z = coupling.positions()[:, 2]
    assert np.abs(z - ground).max() < 2e-3, "the cloth did not come to lie on the table"
    assert energy[-1] < 0.05 * energy[0]


@pytest.mark.parametrize("bend_ratio, opens", [(1.0, True), (RANGES["bend_ratio"][1], False)])
def test_bending_springs_unfold_a_stiff_sheet_but_not_a_towel(bend_ratio, opens):
    """Laid exactly folded and left 2 s: with bending springs as stiff as the rest the crease
    springs open (measured: corners 24 cm apart, flat again); at the stiffest drawn ratio the
    towel stays folded (measured: corners 1 cm apart). Without the bending springs nothing would
    open a fold."""
    from physflow.tasks.cloth import fold_metrics

    cloth = build_hidden_cloth(_values(spring_Y=3e4, particle_mass=0.7, bend_ratio=bend_ratio, dashpot_damping=100.0,
                                       drag_damping=3.0, ground_friction=0.8, ground_elasticity=0.0))
    coupling = GripperCoupling(cloth.builder(), cloth.params, dt=5e-5, grasp_radius=0.02)
    coupling.reset(cloth.folded_points(), FAR)
    for _ in range(40):
        coupling.advance(FAR, 0.05)
    corners = fold_metrics(coupling.positions(), cloth.geometry)["corner_distances"].max()
    assert (corners > 0.15) if opens else (corners < 0.02), corners
