"""The hidden plush plant and its bin: a PhysTwin-style spring-mass soft toy the planner never reads.

The toy (``PlushGeometry``): a procedural trimesh mesh, an ellipsoid body (semi-axes 4.5 x 3.5 x
3.5 cm: 9 cm long) with two ear spheres (1.5 cm radius) on top of its front, filled with
particles on a cubic lattice of ``spacing`` (1 cm) wherever a lattice point lies inside one of
the mesh's watertight parts (``trimesh.Trimesh.contains``): 259 particles. Springs join each
particle to its neighbours within ``spring_radius`` (1.8 pitches, at most ``max_neighbours``),
PhysTwin's radius rule (``physflow.sim.objects.connect_springs``); every spring has the drawn
``spring_Y``. Each particle stands for a sphere of ``particle_radius`` (half a pitch), so the
ground is a radius above the table and the sim's walls are the bin's walls grown by a radius.

Parameters are drawn per seed from ``RANGES`` (log-uniform where marked), as the rope's and the
towel's are, with ``draw_hidden_values``; masses are PhysTwin's order (~1 kg a particle: PhysTwin
fixes 1 kg and identifies Y/m), so the stiffest, lightest draw is stable at dt 5e-5 s.

The bin (``Bin``): an open box on the table, its floor the table, its 4 walls static axis-aligned
boxes (``SimParams.boxes``) of ``wall_thickness`` and ``height``, ``inner_half`` from the centre
to each wall's inner face. Success (``bin_success``): every particle inside the bin's inner
volume (xy within the inner faces, z below the walls' top) and the toy at rest (the fastest
particle slower than ``REST_SPEED``).

This module lives in ``physflow.tasks``, which ``physflow.plan`` may not import: no planning
component can read the drawn values. Units: m, s, kg, N.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .volumetric_rope import DrawnPlant, draw_hidden_values, spring_builder

__all__ = ["RANGES", "REST_SPEED", "PLUSH_COLOUR", "BIN_COLOUR", "bead_colours", "patterned_colours", "PlushGeometry",
           "Bin", "HiddenPlush", "plush_mesh", "plush_local_points", "build_hidden_plush", "draw_hidden_plush",
           "bin_metrics", "bin_success"]

# name -> (low, high, log-uniform)
RANGES: dict[str, tuple[float, float, bool]] = {
    "spring_Y": (2e3, 2e4, True),  # every spring [N]
    "dashpot_damping": (30.0, 200.0, True),
    "drag_damping": (1.0, 8.0, True),  # 1/s
    "ground_friction": (0.4, 1.2, False),  # the table's and the walls'
    "ground_elasticity": (0.0, 0.3, False),  # a plush barely bounces
    "particle_mass": (0.7, 2.0, True),  # kg
}
REST_SPEED = 0.05  # m/s: at rest when no particle moves faster
PLUSH_COLOUR, BIN_COLOUR = (0.85, 0.45, 0.6), (0.3, 0.55, 0.35)  # RGB in [0, 1]: what the task states of them


@dataclass(frozen=True)
class PlushGeometry:
    """body semi-axes (ax, ay, az) [m]; ear_radius [m], the ears' centres at (ear_x, +-ear_y, ear_z)
    in the body frame [m]; lattice ``spacing`` [m]; the PhysTwin spring search ``spring_radius``
    [m], ``max_neighbours``. The body frame's origin is the body's centre."""

    body: tuple[float, float, float] = (0.045, 0.035, 0.035)
    ear_radius: float = 0.015
    ear: tuple[float, float, float] = (0.02, 0.02, 0.03)
    spacing: float = 0.01
    spring_radius: float = 0.018
    max_neighbours: int = 26

    def __post_init__(self):
        if not (self.spacing > 0 and self.spring_radius > self.spacing and min(self.body) > self.spacing):
            raise ValueError(f"PlushGeometry needs body semi-axes > spacing > 0 and spring_radius > spacing: {self}")

    @property
    def particle_radius(self) -> float:
        """[m] the sphere each particle stands for: half a lattice pitch."""
        return self.spacing / 2


def plush_mesh(geometry: PlushGeometry):
    """The toy's mesh in its body frame: ellipsoid body and two ear spheres, each watertight
    (``trimesh.util.concatenate`` of the three: a mesh of three closed parts)."""
    import trimesh

    g = geometry
    body = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    body.apply_scale(g.body)
    parts = [body]
    for side in (1.0, -1.0):
        ear = trimesh.creation.icosphere(subdivisions=2, radius=g.ear_radius)
        ear.apply_translation([g.ear[0], side * g.ear[1], g.ear[2]])
        parts.append(ear)
    return trimesh.util.concatenate(parts)


def plush_local_points(geometry: PlushGeometry) -> np.ndarray:
    """(N,3) [m] the lattice points of pitch ``spacing`` (through the origin) inside the mesh's
    parts, in the body frame, sorted by (z, y, x)."""
    g = geometry
    mesh = plush_mesh(g)
    lo, hi = mesh.bounds
    axes = [np.arange(np.floor(lo[k] / g.spacing), np.ceil(hi[k] / g.spacing) + 1) * g.spacing for k in range(3)]
    z, y, x = np.meshgrid(axes[2], axes[1], axes[0], indexing="ij")
    lattice = np.c_[x.ravel(), y.ravel(), z.ravel()]
    inside = np.zeros(len(lattice), dtype=bool)
    for part in mesh.split(only_watertight=True):
        inside |= part.contains(lattice)
    return lattice[inside]


@dataclass(frozen=True)
class Bin:
    """An open bin on the table: ``centre`` (2,) [m] in xy, ``inner_half`` [m] from the centre to
    each wall's inner face, walls ``wall_thickness`` [m] thick and ``height`` [m] tall, standing
    on the table at ``table_height`` [m]."""

    centre: tuple[float, float]
    inner_half: float = 0.09
    wall_thickness: float = 0.01
    height: float = 0.09
    table_height: float = 0.0

    def walls(self, grow: float = 0.0) -> tuple:
        """The 4 walls as ``((cx, cy, cz), (hx, hy, hz))`` [m] (``SimParams.boxes``' form), each
        grown by ``grow`` [m] on every side (a particle radius: where a particle's centre meets
        the wall's face)."""
        cx, cy = self.centre
        mid = self.inner_half + self.wall_thickness / 2  # centre to each wall's mid-plane
        along = self.inner_half + self.wall_thickness  # half length: the walls meet at the corners
        hz = self.height / 2
        out = []
        for sx, sy in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            half = (self.wall_thickness / 2, along, hz) if sx else (along, self.wall_thickness / 2, hz)
            out.append(((cx + sx * mid, cy + sy * mid, self.table_height + hz), tuple(h + grow for h in half)))
        return tuple(out)

    def inside(self, points: np.ndarray) -> np.ndarray:
        """(N,) bool: each point (N,3) [m] inside the inner volume: xy within the walls' inner
        faces, z below the walls' top."""
        pts = np.asarray(points, dtype=np.float64)
        d = np.abs(pts[:, :2] - np.asarray(self.centre))
        return (d < self.inner_half).all(1) & (pts[:, 2] < self.table_height + self.height)


@dataclass(frozen=True)
class HiddenPlush(DrawnPlant):
    """A drawn plant: points (N,3) rest positions [m] (the toy at rest on the table, body frame
    turned by ``yaw`` [rad] about z); springs (S,2); stiffness (S,) Y [N]; params: its ``SimParams``
    (the bin's walls among its ``boxes``); values: the draws."""

    seed: int
    geometry: PlushGeometry
    values: dict
    points: np.ndarray
    springs: np.ndarray
    stiffness: np.ndarray
    params: object
    bin: Bin = field(repr=False)

    def builder(self, positions: np.ndarray | None = None):
        """A ``SpringMassBuilder`` of the toy at ``positions`` (default its rest ``points``)."""
        return spring_builder(self.points, self.springs, self.stiffness, self.values["particle_mass"], positions)

    def in_bin_points(self) -> np.ndarray:
        """(N,3) [m] the goal: the rest ``points`` moved in xy so their centroid is the bin's centre."""
        shift = np.asarray(self.bin.centre) - self.points[:, :2].mean(0)
        return self.points + np.r_[shift, 0.0]



def build_hidden_plush(values: dict, bin: Bin, *, seed: int = 0, centre=(0.0, 0.0), yaw: float = 0.0,
                       geometry: PlushGeometry = PlushGeometry()) -> HiddenPlush:
    """The plant with ``values`` (``RANGES`` names) resting on the table (``bin.table_height``; its
    lowest particles a particle radius above it) with its xy centroid at ``centre`` (2,) [m],
    turned by ``yaw`` [rad]; ``bin``'s walls, grown by a particle radius, are its sim boxes."""
    from physflow.sim import SimParams
    from physflow.sim.objects import connect_springs

    missing = set(RANGES) - set(values)
    if missing:
        raise ValueError(f"build_hidden_plush: values lack {sorted(missing)}")
    g = geometry
    local = plush_local_points(g)
    c, s = np.cos(yaw), np.sin(yaw)
    points = local @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]).T
    ground = bin.table_height + g.particle_radius
    points += np.r_[np.asarray(centre, float) - points[:, :2].mean(0), ground - points[:, 2].min()]
    springs = connect_springs(points, g.spring_radius, g.max_neighbours)
    stiffness = np.full(len(springs), values["spring_Y"])
    params = SimParams(dashpot_damping=values["dashpot_damping"], drag_damping=values["drag_damping"],
                       ground_friction=values["ground_friction"], ground_elasticity=values["ground_elasticity"],
                       ground_height=ground, boxes=bin.walls(grow=g.particle_radius))
    return HiddenPlush(int(seed), g, dict(values), points, springs, stiffness, params, bin)


def draw_hidden_plush(seed: int, bin: Bin, *, centre=(0.0, 0.0), yaw: float = 0.0,
                      geometry: PlushGeometry = PlushGeometry()) -> HiddenPlush:
    """The plant of ``seed``: values from ``draw_hidden_values(seed, RANGES)``, built by ``build_hidden_plush``."""
    return build_hidden_plush(draw_hidden_values(seed, RANGES), bin, seed=seed, centre=centre, yaw=yaw,
                              geometry=geometry)


def patterned_colours(points: np.ndarray, colour, *, seed: int = 70, spots: int = 10, patch: float = 0.012,
                      shade: float = 0.6) -> np.ndarray:
    """(N,3) RGB in [0, 1], one per particle of ``points`` (N,3) [m]: ``colour`` with a brightness of
    its own per particle (0.8-1.2) and ``spots`` darker patches (``patch`` [m] radius, at
    ``shade``): a pattern the camera's tracks can hold on to (beads of one colour look alike, and
    the tracks slip from one to the next)."""
    local = np.asarray(points, float)
    rng = np.random.default_rng(seed)
    brightness = rng.uniform(0.8, 1.2, len(local))
    centres = local[rng.choice(len(local), min(spots, len(local)), replace=False)]
    near = np.linalg.norm(local[:, None] - centres[None], axis=2).min(axis=1) < patch
    brightness[near] *= shade
    return np.clip(np.asarray(colour)[None] * brightness[:, None], 0.0, 1.0)


def bead_colours(geometry: PlushGeometry = PlushGeometry(), seed: int = 70, spots: int = 10) -> np.ndarray:
    """(N,3) RGB in [0, 1] of the toy's beads, one per particle of ``plush_local_points``
    (``patterned_colours`` of the toy's colour: 1.2 cm spots)."""
    return patterned_colours(plush_local_points(geometry), PLUSH_COLOUR, seed=seed, spots=spots)


def bin_metrics(points: np.ndarray, velocities: np.ndarray, bin: Bin) -> dict:
    """inside_fraction (of particles (N,3) [m] inside ``bin.inside``), max_speed [m/s] of
    ``velocities`` (N,3), centroid_distance [m] from the particles' xy centroid to the bin's centre."""
    pts = np.asarray(points, dtype=np.float64)
    return dict(inside_fraction=float(bin.inside(pts).mean()),
                max_speed=float(np.linalg.norm(np.asarray(velocities, dtype=np.float64), axis=1).max()),
                centroid_distance=float(np.linalg.norm(pts[:, :2].mean(0) - np.asarray(bin.centre))))


def bin_success(metrics: dict) -> bool:
    """Every particle inside the bin and the fastest slower than ``REST_SPEED``."""
    return bool(metrics["inside_fraction"] == 1.0 and metrics["max_speed"] < REST_SPEED)
