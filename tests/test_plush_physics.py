"""The hidden plush plant's physics against known answers: the lattice and its radius springs, a
small drop onto the table that never gains energy and comes to rest, a drop over the bin that
ends wholly inside it and in no wall, and a toy thrown at a wall that does not pass it."""

import numpy as np
import pytest

from physflow.tasks.gripper_coupling import GripperCoupling
from physflow.tasks.plush import RANGES, REST_SPEED, Bin, PlushGeometry, bin_metrics, bin_success, \
    build_hidden_plush, draw_hidden_plush
from physflow.tasks.volumetric_rope import draw_hidden_values

G = 9.8
FAR = np.eye(4)
FAR[:3, 3] = [0.0, 0.0, 0.5]  # the gripper, open, well above the toy
BIN = Bin((0.0, 0.0))


def _coupling(plush):
    return GripperCoupling(plush.builder(), plush.params, dt=5e-5, grasp_radius=0.02)


def _energy(plush, x, v) -> float:
    """Kinetic + spring (1/2 (Y/L)(l - L)^2, the potential of F = Y (l/L - 1) d) + gravity [J]."""
    s, y = plush.springs, plush.stiffness
    rest = np.linalg.norm(plush.points[s[:, 1]] - plush.points[s[:, 0]], axis=1)
    length = np.linalg.norm(x[s[:, 1]] - x[s[:, 0]], axis=1)
    m = plush.values["particle_mass"]
    return float(0.5 * m * np.sum(v**2) + 0.5 * np.sum(y / rest * (length - rest) ** 2)
                 + m * G * np.sum(x[:, 2] - plush.params.ground_height))


def _inside_any_box(points, params, depth: float = 1e-5) -> np.ndarray:
    """(N,) bool: each point more than ``depth`` [m] inside some box (a particle held on a face
    sits there in float32, up to ~1e-8 m either side)."""
    lo, hi = params.box_bounds()
    return ((points[:, None] > lo[None] + depth) & (points[:, None] < hi[None] - depth)).all(2).any(1)


def test_lattice_springs_and_draws():
    g = PlushGeometry()
    a, b, c = draw_hidden_plush(3, BIN), draw_hidden_plush(3, BIN), draw_hidden_plush(4, BIN)
    assert a.values == b.values and a.values != c.values
    for seed in range(30):
        v = draw_hidden_values(seed, RANGES)
        assert all(lo <= v[k] <= hi for k, (lo, hi, _) in RANGES.items())
    # every particle lies inside the ellipsoid or an ear, and each interior one has its 6 face,
    # 12 edge and 8 corner neighbours (1, 1.41, 1.73 pitches: all within the 1.8-pitch radius)
    local = a.points - a.points.mean(0)
    rest = np.linalg.norm(a.points[a.springs[:, 1]] - a.points[a.springs[:, 0]], axis=1)
    assert rest.max() <= g.spring_radius + 1e-12 and rest.min() >= g.spacing - 1e-12
    degree = np.bincount(a.springs.ravel(), minlength=a.particle_count)
    assert degree.max() == 26
    size = a.points.max(0) - a.points.min(0)
    assert 0.07 <= size[0] <= 0.09 and 0.05 <= size[1] <= 0.07, size  # a ~9 cm toy (centres)
    assert abs(a.points[:, 2].min() - g.particle_radius) < 1e-12 and np.abs(local[:, :2].mean(0)).max() < 1e-12


def test_small_drop_settles_on_the_table_and_never_gains_energy():
    """Measured (seed 2): 293.9 J at the start, 154.4 J (the resting toy's spring and height
    energy) after 2 s, the largest frame-to-frame change -1.4e-5 J, fastest particle 1.3 mm/s."""
    plush = draw_hidden_plush(2, BIN, centre=(0.25, 0.0), yaw=0.3)
    coupling = _coupling(plush)
    start = plush.points + [0.0, 0.0, 0.03]  # 3 cm drop, spinning slowly about z
    coupling.reset(start, FAR)
    rel = start - start.mean(0)
    spin = np.c_[-rel[:, 1], rel[:, 0], np.zeros(len(rel))] * 2.0
    coupling.state.set_velocities(spin)
    energy = [_energy(plush, start, spin)]
    for _ in range(40):  # 2 s in 50 ms frames
        coupling.advance(FAR, 0.05)
        energy.append(_energy(plush, coupling.positions().astype(np.float64), coupling.state.velocities()[0]))
    energy = np.array(energy)
    rise = np.diff(energy).max()
    assert rise <= 1e-3 * energy[0], f"energy rose by {rise:.4f} J in a frame (start {energy[0]:.2f} J)"
    speed = np.linalg.norm(coupling.state.velocities()[0], axis=1).max()
    assert speed < REST_SPEED, speed
    z = coupling.positions()[:, 2]
    assert abs(z.min() - plush.params.ground_height) < 2e-3


def test_dropped_over_the_bin_it_ends_inside_and_in_no_wall():
    plush = draw_hidden_plush(1, BIN, centre=(0.03, -0.02), yaw=0.8)
    coupling = _coupling(plush)
    coupling.reset(plush.points + [0.0, 0.0, BIN.height + 0.02], FAR)  # above the walls' top
    walls = []
    for _ in range(40):
        coupling.advance(FAR, 0.05)
        walls.append(_inside_any_box(coupling.positions().astype(np.float64), plush.params).sum())
    x, v = coupling.positions().astype(np.float64), coupling.state.velocities()[0]
    m = bin_metrics(x, v, BIN)
    assert max(walls) == 0 and m["inside_fraction"] == 1.0 and bin_success(m), (walls, m)


@pytest.mark.parametrize("speed", [3.0, 6.0])
def test_thrown_at_a_wall_it_does_not_pass(speed):
    """Inside the bin, thrown at the +x wall at ``speed`` m/s: it stops at the wall. Measured
    (seed 5's values): the furthest particle reaches the face at 3 and at 6 m/s and no further;
    the same throw at 3 m/s with ``boxes=()`` carries it to x = 0.59 m."""
    values = draw_hidden_values(5, RANGES)
    plush = build_hidden_plush(values, BIN, centre=(0.0, 0.0))
    coupling = _coupling(plush)
    coupling.reset(plush.points, FAR)
    coupling.state.set_velocities(np.tile([speed, 0.0, 0.0], (plush.particle_count, 1)))
    inner = BIN.inner_half - plush.geometry.particle_radius  # where a particle centre meets the wall
    reach = []
    for _ in range(200):  # 1 s in 5 ms frames (at 6 m/s the toy hits and leaves the wall within a 50 ms frame)
        coupling.advance(FAR, 0.005)
        x = coupling.positions().astype(np.float64)
        assert not _inside_any_box(x, plush.params).any()
        reach.append(x[:, 0].max())
    # it reached the wall's face (at 1 m/s friction stops it 4.6 mm short) and never went past it
    assert inner - 1e-3 < max(reach) <= inner + 1e-4, (max(reach), inner)
    assert BIN.inside(x).all()
