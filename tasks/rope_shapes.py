"""Target shapes for the rope: letters made of parallel legs joined by half-turns, on the table.

A shape is ``legs`` straight legs of equal length, alternately along +x and -x of its own frame
and stacked 2 ``bend_radius`` apart in +y, each joined to the next by a semicircle of
``bend_radius`` (a "U": 2 legs, one turn; an "S": 3 legs, turns on alternate sides). The legs
take what the turns leave of the rope's length, so the curve is exactly the rope's length.
Every function here is pure NumPy. Units: m, rad; the shape's frame has leg 0 starting at its
origin along +x.

Why this family: a straight rope pulled back on itself by one end folds into a half-turn that
rolls along it while friction holds the rest (the pulled strand slides, the other stays), so
each leg after the first is laid by one swing-and-pull of the end (``leader_path``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ShapeLayout:
    """legs (>= 2) straight legs joined by half-turns of ``bend_radius`` [m]."""

    legs: int
    bend_radius: float

    def leg_length(self, length: float) -> float:
        """Each leg's length [m] for a rope of ``length`` [m]; ValueError if the turns take it all."""
        leg = (length - (self.legs - 1) * np.pi * self.bend_radius) / self.legs
        if not leg > 0:
            raise ValueError(f"ShapeLayout: {self.legs - 1} turns of radius {self.bend_radius} m "
                             f"do not fit a {length} m rope")
        return float(leg)

    def leg_x(self, length: float, leg: int) -> tuple[float, float]:
        """(start x, end x) [m] of ``leg`` in the shape's frame (leg 0 from 0 to the leg length)."""
        x = self.leg_length(length)
        return (0.0, x) if leg % 2 == 0 else (x, 0.0)


# m the laying path's runs go beyond the legs' lines (``leader_path``'s ``swing_out``): on the
# planning chain the laid U's mean distance to its curve falls from 15 to 11 mm (S: 22 to 21 mm)
SWING_OUT = 0.03
SHAPES = {"U": ShapeLayout(legs=2, bend_radius=0.05), "S": ShapeLayout(legs=3, bend_radius=0.035)}


def layout(shape: str) -> ShapeLayout:
    """The ``ShapeLayout`` of ``shape`` (a key of ``SHAPES``); ValueError naming the known ones."""
    if shape not in SHAPES:
        raise ValueError(f"shape must be one of {tuple(SHAPES)}, got {shape!r}")
    return SHAPES[shape]


def shape_curve(shape: ShapeLayout, length: float, count: int) -> np.ndarray:
    """(count, 2) [m] points of the shape at even arc lengths 0 .. ``length`` (the first at
    the start of leg 0, the last at the end of the last leg), in the shape's frame."""
    leg = shape.leg_length(length)
    r = shape.bend_radius
    turn = np.pi * r
    s = np.linspace(0.0, length, count)
    period = leg + turn
    k = np.minimum((s // period).astype(int), shape.legs - 1)  # the leg (and the turn after it)
    along = s - k * period
    heading = np.where(k % 2 == 0, 1.0, -1.0)
    x0 = np.where(k % 2 == 0, 0.0, leg)
    y0 = 2 * r * k
    on_leg = along <= leg
    out = np.c_[x0 + heading * np.minimum(along, leg), y0]
    # on the turn after leg k: a half circle about (leg end x, y0 + r), turning towards +y
    phi = (along - leg) / r
    bend = np.c_[x0 + heading * (leg + r * np.sin(phi)), y0 + r - r * np.cos(phi)]
    return np.where(on_leg[:, None], out, bend)


def start_line(length: float, count: int) -> np.ndarray:
    """(count, 2) [m] the rope's start in the shape's frame: straight along leg 0, from its start."""
    return np.c_[np.linspace(0.0, length, count), np.zeros(count)]


def leader_path(shape: ShapeLayout, length: float, *, swing_out: float = 0.0,
                samples_per_m: float = 400.0) -> np.ndarray:
    """(P, 2) [m] where the rope's far end (the start line's last point) is drawn, in the
    shape's frame: for each turn, a half turn towards +y (the fold), then straight back along
    the next leg to where that leg's fold leaves the rest of the rope: the last leg's end, or,
    before it, that leg's end plus the rope the later legs and turns take (the fold of a
    pulled-back strand rolls along it at half the end's speed, so the end lays out the rope of
    every later leg before it turns again). ``swing_out`` [m]: the straight runs go that much
    further out in +y (a chain without bending stiffness, pulled back, lies on the diagonal
    from its fold to the end: the wider run keeps the leg near its line); the path ends on the
    last leg's end."""
    leg, r = shape.leg_length(length), shape.bend_radius
    pieces = [np.array([[length, 0.0]])]
    for j in range(shape.legs - 1):
        here = pieces[-1][-1]
        heading = 1.0 if j % 2 == 0 else -1.0
        rise = 2 * r * (j + 1) + swing_out - here[1]  # to this run's line
        phi = np.linspace(0.0, np.pi, max(8, int(np.pi * rise / 2 * samples_per_m)))
        pieces.append(np.c_[here[0] + heading * rise / 2 * np.sin(phi), here[1] + rise / 2 * (1 - np.cos(phi))])
        later = (shape.legs - 2 - j) * (leg + np.pi * r)
        goal_x = shape.leg_x(length, j + 1)[1] - heading * later
        run = abs(pieces[-1][-1][0] - goal_x)
        x = np.linspace(pieces[-1][-1][0], goal_x, max(2, int(run * samples_per_m)))
        pieces.append(np.c_[x, np.full(len(x), pieces[-1][-1][1])])
    if swing_out:
        end = pieces[-1][-1]
        y = np.linspace(end[1], end[1] - swing_out, max(2, int(swing_out * samples_per_m)))
        pieces.append(np.c_[np.full(len(y), end[0]), y])
    return np.vstack(pieces)


def placed(points: np.ndarray, yaw: float, origin, z: float) -> np.ndarray:
    """(N, 3) [m] shape-frame ``points`` (N, 2) turned by ``yaw`` [rad] about z, moved to
    ``origin`` (2,) [m], at height ``z`` [m]."""
    c, s = np.cos(yaw), np.sin(yaw)
    xy = np.asarray(points, float) @ np.array([[c, s], [-s, c]]) + np.asarray(origin, float)
    return np.c_[xy, np.full(len(xy), float(z))]


def curve_distances(points: np.ndarray, curve: np.ndarray) -> np.ndarray:
    """(N,) [m] each of ``points`` (N, 3)'s distance to the polyline ``curve`` (M >= 2, 3)."""
    p = np.asarray(points, float)[:, None, :]
    a, b = np.asarray(curve, float)[:-1], np.asarray(curve, float)[1:]
    ab = b - a
    t = np.clip(((p - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-18), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[..., None] * ab), axis=-1).min(axis=1)


@dataclass(frozen=True)
class PlacedShape:
    """A shape laid on the table: ``name`` (a key of ``SHAPES``), the rope's ``length`` [m],
    the shape frame's ``yaw`` [rad] and ``origin`` (2,) [m] (leg 0's start), the curve's height
    ``z`` [m] (the rope's axis at rest on the table)."""

    name: str
    length: float
    yaw: float
    origin: tuple[float, float]
    z: float

    @property
    def layout(self) -> ShapeLayout:
        return layout(self.name)

    def _world(self, points: np.ndarray) -> np.ndarray:
        return placed(points, self.yaw, self.origin, self.z)

    def curve(self, count: int) -> np.ndarray:
        """(count, 3) [m] the target curve at even arc lengths, from leg 0's start to the last leg's end."""
        return self._world(shape_curve(self.layout, self.length, count))

    def start(self, count: int) -> np.ndarray:
        """(count, 3) [m] the rope's start: straight along leg 0 from its start (``start_line``)."""
        return self._world(start_line(self.length, count))

    def leader(self, swing_out: float) -> np.ndarray:
        """(P, 3) [m] the far end's laying path (``leader_path``), at the curve's height."""
        return self._world(leader_path(self.layout, self.length, swing_out=swing_out))


def draw_placement(rng: np.random.Generator, name: str, length: float, z: float, *, region, swing_out: float,
                   centre, spread, tries: int = 200) -> PlacedShape:
    """A ``PlacedShape`` for the episode ``rng``: yaw uniform, its footprint's centre (the start
    line, the far end's laying path and the curve) ``centre`` (2,) +- ``spread`` (2,) [m],
    redrawn until the footprint lies inside ``region`` ((low xy), (high xy)) [m]; after
    ``tries`` draws, the one least outside it."""
    low, high = np.asarray(region, float)
    probe = PlacedShape(name, length, 0.0, (0.0, 0.0), z)
    local = np.vstack([probe.start(50), probe.leader(swing_out), probe.curve(200)])[:, :2]
    middle = (local.min(0) + local.max(0)) / 2
    best = (np.inf, None)
    for _ in range(tries):
        yaw = float(rng.uniform(-np.pi, np.pi))
        at = np.asarray(centre, float) + rng.uniform(-1, 1, 2) * np.asarray(spread, float)
        origin = at - placed(middle[None], yaw, (0.0, 0.0), 0.0)[0, :2]
        xy = placed(local, yaw, origin, 0.0)[:, :2]
        outside = float(np.linalg.norm(np.maximum(low - xy, 0) + np.maximum(xy - high, 0), axis=1).max())
        shape = PlacedShape(name, length, yaw, (float(origin[0]), float(origin[1])), z)
        if outside == 0.0:
            return shape
        best = min(best, (outside, shape), key=lambda b: b[0])
    return best[1]
