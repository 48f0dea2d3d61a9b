"""The hidden rope's plastic yield: the rest length's creep against its closed form, elastic
below the yield, and a coupling that keeps the shape it was dragged into (an elastic one
springs back) while the draws of the elastic parameters stay those of before."""

import numpy as np

from physflow.tasks.rope_coupling import RopeConfig, RopeCoupling, straightness
from physflow.tasks.volumetric_rope import (PLASTIC_RANGES, RANGES, build_hidden_rope, draw_hidden_values,
                                            straight_centreline, yielded_rest_lengths)


def test_rest_length_creeps_to_the_yield_edge_exponentially():
    """Two springs across the rope (c² < 1/4: no part of the slice's stretch) held at +10 % and
    -10 %: each rest length goes to l/(1 ± e_y) with time constant tau."""
    rest0, ey, tau, dt = 0.010, 0.002, 0.05, 0.01
    held = rest0 * np.array([1.1, 0.9])
    edge = held / (1 + np.array([ey, -ey]))
    rest = np.full(2, rest0)
    for k in range(1, 31):
        rest = yielded_rest_lengths(rest, held, ey, tau, dt, np.zeros(2, np.int64), np.full(2, 0.2))
        np.testing.assert_allclose(rest, edge + (rest0 - edge) * np.exp(-k * dt / tau), rtol=0, atol=1e-12)


def test_no_flow_within_the_yield():
    rest = np.array([0.01, 0.01, 0.01])
    lengths = rest * (1 + np.array([0.0019, -0.0019, 0.0]))
    np.testing.assert_array_equal(yielded_rest_lengths(rest, lengths, 0.002, 0.05, 1.0), rest)


def test_a_pull_does_not_yield_a_bend_does():
    """Springs of one slice at cosines c to the axis: a 5 % stretch strains each by 0.05·c² (no
    flow); a bend strains the two sides ±3 % (both flow, toward ±yield)."""
    c2 = np.array([1.0, 1.0, 0.5, 0.5, 0.0])
    rest = np.full(5, 0.01)
    slices = np.zeros(5, np.int64)
    stretched = rest * (1 + 0.05 * c2)
    np.testing.assert_allclose(yielded_rest_lengths(rest, stretched, 0.002, 0.05, 1.0, slices, c2), rest)
    bent = rest * (1 + np.array([0.03, -0.03, 0.0, 0.0, 0.0]))
    out = yielded_rest_lengths(rest, bent, 0.002, 0.05, 10.0, slices, c2)
    np.testing.assert_allclose(out[:2], bent[:2] / (1 + np.array([0.002, -0.002])))
    np.testing.assert_array_equal(out[2:], rest[2:])


def test_plastic_draws_come_after_the_elastic_ones():
    values = draw_hidden_values(7)
    elastic = draw_hidden_values(7, ranges=RANGES)
    assert {k: values[k] for k in RANGES} == elastic
    for name, (lo, hi, _) in PLASTIC_RANGES.items():
        assert lo <= values[name] <= hi


def _arc(angle: float, height: float, count: int = 2000) -> np.ndarray:
    """A 0.40 m circular arc bending by ``angle`` [rad] in the horizontal plane."""
    th = np.linspace(-angle / 2, angle / 2, count)
    return np.c_[0.40 / angle * np.sin(th), 0.40 / angle * (1 - np.cos(th)), np.full(count, height)]


def _pull_straight(values: dict) -> float:
    """A hidden rope built on an arc (its rest shape), one end drawn away from the other to 1.2
    rope lengths' distance in 2 s, released: its deviation from straight [m] (``straightness``)
    and its centreline (100, 3) [m]."""
    hidden = build_hidden_rope(values, centreline=_arc(2.0, 0.008), ground_height=0.0035)
    rope = RopeCoupling(RopeConfig(), hidden=hidden)
    weights = hidden.centreline_weights(100)
    line = weights @ hidden.points
    away = (line[-1] - line[0]) * [1.0, 1.0, 0.0]
    end, goal = line[-1], line[0] + 1.2 * 0.40 * away / np.linalg.norm(away)
    tcp = np.eye(4)
    tcp[:3, 3] = end
    rope.reset(hidden.points, tcp)
    assert rope.grasp() > 0
    for k in range(1, 41):
        tcp[:3, 3] = end + (0.5 - 0.5 * np.cos(np.pi * k / 40)) * (goal - end)
        rope.advance(tcp, 0.05)
    rope.release()
    for _ in range(10):
        rope.advance(tcp, 0.05)
    final = weights @ rope.positions()
    return straightness(final)[1], final


def test_a_yielding_rope_is_pulled_straighter_and_no_longer():
    """The same pull: the elastic rod stays bowed 2.4 cm, the yielding rope 1.8 cm, and its
    centreline keeps its 0.40 m (the yield is in bending only)."""
    values = {name: lo for name, (lo, hi, log) in RANGES.items()}
    values.update(spring_Y=2e4, particle_mass=1.0, ground_friction=0.5, spring_spread=0.0)
    elastic, _ = _pull_straight(values)
    plastic, line = _pull_straight({**values, "yield_strain": 0.001, "plastic_time": 0.05})
    print(elastic, plastic)
    assert plastic < 0.85 * elastic, (elastic, plastic)
    assert straightness(line)[0] <= 0.401  # end to end: a stretch past 0.40 m would show
