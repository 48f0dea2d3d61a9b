"""The hidden cloth plant: a PhysTwin-style spring-mass towel whose parameters the planner never reads.

Geometry: one layer of particles on a square grid (``ClothGeometry``: 0.24 x 0.24 m at a 2 cm
pitch, 13 x 13 = 169 particles), row-major: particle ``iy * nx + ix``, ``ix`` along the cloth's
own x. Springs join each particle to its neighbours within ``spring_radius`` (2.05 pitches, at
most ``max_neighbours``), as PhysTwin builds them from a point cloud: structural (1 pitch),
shear (1.41) and bending (2 pitches, next-but-one) springs, 886 in all. A flat sheet's
in-plane springs resist bending only at second order: bending a row by an angle shortens the
chord under a next-but-one spring, which then pushes back.

Parameters are drawn per seed from ``RANGES`` (PhysTwin's cloth is fitted per spring by its
stage 2; here the structural and shear springs share ``spring_Y`` and the bending springs get
``spring_Y * bend_ratio``). A towel folds flat under its own weight, so its bending springs are
far softer than its stretch: laid exactly folded and left 2 s, a sheet of spring_Y 3e4 N,
0.7 kg particles with bending springs as stiff as the rest (ratio 1) springs open flat (corners
24 cm apart), at ratio 1e-2 it stays folded (corners 1 cm apart, the crease 3.5 cm high), at
3e-4 it lies flat folded (1.4 mm). The masses are PhysTwin's order (~1 kg a particle: PhysTwin
fixes 1 kg and identifies Y/m) so the stiffest draw is stable at dt 5e-5 s.

The fold: the half with local x > 0 is laid over the half with x < 0 about
the line x = 0, corner onto corner. ``folded_points`` is that goal: the moving half mirrored,
one layer (2 particle radii) up. ``footprint_area`` measures how much table the cloth covers:
the union of its grid triangles projected on the table, rasterised at 1 mm.

This module lives in ``physflow.tasks``, which ``physflow.plan`` may not import: no planning
component can read the drawn values. Units: m, s, kg, N.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .volumetric_rope import DrawnPlant, draw_hidden_values, spring_builder

__all__ = ["RANGES", "ClothGeometry", "HiddenCloth", "cloth_springs", "build_hidden_cloth", "draw_hidden_cloth",
           "yaw_pose", "tile_frames", "footprint_area", "corner_distances", "fold_metrics", "fold_success",
           "CORNER_DISTANCE", "AREA_TOLERANCE", "HALF_COLOURS"]

# name -> (low, high, log-uniform)
RANGES: dict[str, tuple[float, float, bool]] = {
    "spring_Y": (3e3, 3e4, True),  # structural and shear springs [N]
    "bend_ratio": (3e-4, 1e-2, True),  # bending springs' Y over spring_Y
    "dashpot_damping": (30.0, 200.0, True),
    "drag_damping": (1.0, 8.0, True),  # 1/s
    "ground_friction": (0.5, 1.2, False),  # a towel grips the table
    "ground_elasticity": (0.0, 0.3, False),
    "particle_mass": (0.7, 2.0, True),  # kg
}
CORNER_DISTANCE = 0.03  # m: each moved corner within this of the corner it folds onto
AREA_TOLERANCE = 0.6  # |footprint - A/2| <= AREA_TOLERANCE * A/2, A the cloth's area
PIXEL = 0.001  # m: the footprint raster's pitch
# the two halves' colours, RGB in [0, 1]: the half that moves (local x > 0), the half it folds
# onto; the task states them ("the blue half onto the orange one")
HALF_COLOURS = ((0.15, 0.45, 0.8), (0.95, 0.6, 0.15))


@dataclass(frozen=True)
class ClothGeometry:
    """size (sx, sy) [m] of the sheet, grid ``spacing`` [m] (divides both sides), the
    ``particle_radius`` [m] each particle stands for (the layer is two radii thick), and the
    PhysTwin spring search: ``spring_radius`` [m], ``max_neighbours``."""

    size: tuple[float, float] = (0.24, 0.24)
    spacing: float = 0.02
    particle_radius: float = 0.003
    spring_radius: float = 0.041
    max_neighbours: int = 30

    def __post_init__(self):
        if not (self.spacing > 0 and 0 < self.particle_radius < self.spacing / 2 and self.spring_radius > self.spacing):
            raise ValueError(f"ClothGeometry needs spacing > 2 particle_radius > 0 and spring_radius > spacing: {self}")
        for side in self.size:
            cells = side / self.spacing
            if not (cells >= 2 and abs(cells - round(cells)) < 1e-6):
                raise ValueError(f"ClothGeometry: side {side} m is not a whole number (>= 2) of {self.spacing} m cells")

    @property
    def shape(self) -> tuple[int, int]:
        """(ny, nx) particles per column and per row."""
        return tuple(int(round(s / self.spacing)) + 1 for s in self.size[::-1])

    @property
    def area(self) -> float:
        """The sheet's area A [m^2]."""
        return float(self.size[0] * self.size[1])

    def local_points(self) -> np.ndarray:
        """(N,3) [m] the flat grid in the cloth's frame: centred at the origin, z = 0, row-major."""
        from physflow.sim.shapes import grid_points

        ny, nx = self.shape
        sx, sy = self.size
        return grid_points((-sx / 2, -sy / 2, 0.0), self.size, (nx, ny))

    def grid_index(self) -> np.ndarray:
        """(ny, nx) particle ids."""
        ny, nx = self.shape
        return np.arange(ny * nx).reshape(ny, nx)

    def corner_pairs(self) -> np.ndarray:
        """(2, 2) ids: each row (moved corner, corner it folds onto) at the two ends of the fold line."""
        g = self.grid_index()
        return np.array([[g[0, -1], g[0, 0]], [g[-1, -1], g[-1, 0]]])

    def triangles(self) -> np.ndarray:
        """(2 (ny-1)(nx-1), 3) particle ids of the sheet's triangles, two per grid cell."""
        g = self.grid_index()
        a, b, c, d = g[:-1, :-1].ravel(), g[:-1, 1:].ravel(), g[1:, :-1].ravel(), g[1:, 1:].ravel()
        return np.concatenate([np.c_[a, b, c], np.c_[b, d, c]])


def yaw_pose(centre, yaw: float, height: float) -> np.ndarray:
    """(4,4) the cloth frame in the world: rotated by ``yaw`` [rad] about z, origin at
    (centre (2,) [m], ``height`` [m])."""
    c, s = np.cos(yaw), np.sin(yaw)
    pose = np.eye(4)
    pose[:2, :2] = [[c, -s], [s, c]]
    pose[:3, 3] = [centre[0], centre[1], height]
    return pose


@dataclass(frozen=True)
class HiddenCloth(DrawnPlant):
    """A drawn plant. pose (4,4): its frame in the world; points (N,3) rest positions [m] (the
    flat grid placed by ``pose``); springs (S,2); stiffness (S,) Y [N]; params: its
    ``SimParams``; values: the draws."""

    seed: int
    geometry: ClothGeometry
    values: dict
    pose: np.ndarray
    points: np.ndarray
    springs: np.ndarray
    stiffness: np.ndarray
    params: object

    def builder(self, positions: np.ndarray | None = None):
        """A ``SpringMassBuilder`` of the cloth at ``positions`` (default its flat rest ``points``)."""
        return spring_builder(self.points, self.springs, self.stiffness, self.values["particle_mass"], positions)

    def folded_points(self) -> np.ndarray:
        """(N,3) [m] the goal: the half at local x > 0 mirrored onto the other half, one layer
        (2 particle radii) above it; particles on the fold line half a layer up."""
        local = self.geometry.local_points()
        layer = 2 * self.geometry.particle_radius
        up = np.where(local[:, 0] > 1e-9, layer, np.where(np.abs(local[:, 0]) <= 1e-9, layer / 2, 0.0))
        folded = np.c_[-np.abs(local[:, 0]), local[:, 1], up]
        return folded @ self.pose[:3, :3].T + self.pose[:3, 3]



def cloth_springs(points: np.ndarray, geometry: ClothGeometry, values: dict) -> tuple[np.ndarray, np.ndarray]:
    """(springs (S,2), stiffness (S,) Y [N]) of the sheet with rest positions ``points`` (N,3)
    [m]: PhysTwin's radius rule (``connect_springs``); springs longer than 1.5 pitches (the
    bending ones) get ``spring_Y * bend_ratio``, the rest ``spring_Y``."""
    from physflow.sim.objects import connect_springs

    springs = connect_springs(points, geometry.spring_radius, geometry.max_neighbours)
    rest = np.linalg.norm(points[springs[:, 1]] - points[springs[:, 0]], axis=1)
    stiffness = values["spring_Y"] * np.where(rest > 1.5 * geometry.spacing, values["bend_ratio"], 1.0)
    return springs, stiffness


def build_hidden_cloth(values: dict, *, seed: int = 0, centre=(0.0, 0.0), yaw: float = 0.0,
                       geometry: ClothGeometry = ClothGeometry(), ground_height: float = 0.0) -> HiddenCloth:
    """The plant with ``values`` (``RANGES`` names), lying flat at rest on the ground at
    ``ground_height`` [m] (particle centres a particle radius above it), its centre at
    ``centre`` (2,) [m], turned by ``yaw`` [rad]."""
    from physflow.sim import SimParams

    missing = set(RANGES) - set(values)
    if missing:
        raise ValueError(f"build_hidden_cloth: values lack {sorted(missing)}")
    g = geometry
    pose = yaw_pose(centre, yaw, ground_height + g.particle_radius)
    points = g.local_points() @ pose[:3, :3].T + pose[:3, 3]
    springs, stiffness = cloth_springs(points, g, values)
    params = SimParams(dashpot_damping=values["dashpot_damping"], drag_damping=values["drag_damping"],
                       ground_friction=values["ground_friction"], ground_elasticity=values["ground_elasticity"],
                       ground_height=ground_height + g.particle_radius)
    return HiddenCloth(int(seed), g, dict(values), pose, points, springs, stiffness, params)


def draw_hidden_cloth(seed: int, *, centre=(0.0, 0.0), yaw: float = 0.0, geometry: ClothGeometry = ClothGeometry(),
                      ground_height: float = 0.0) -> HiddenCloth:
    """The plant of ``seed``: values from ``draw_hidden_values(seed, RANGES)``, built by ``build_hidden_cloth``."""
    return build_hidden_cloth(draw_hidden_values(seed, RANGES), seed=seed, centre=centre, yaw=yaw,
                              geometry=geometry, ground_height=ground_height)


def tile_frames(points: np.ndarray, geometry: ClothGeometry) -> np.ndarray:
    """(N,3,3) rotations of the sheet's surface at each particle of ``points`` (N,3): columns the
    grid's x direction (central differences, one-sided at the edges), the normal's cross with it,
    and the normal (x direction cross y direction). Where the two directions are parallel (a
    crease seen edge-on) the frame is the identity."""
    ny, nx = geometry.shape
    x = np.asarray(points, dtype=np.float64).reshape(ny, nx, 3)
    along_x = np.gradient(x, axis=1).reshape(-1, 3)
    normal = np.cross(along_x, np.gradient(x, axis=0).reshape(-1, 3))  # perpendicular to along_x
    n_len = np.linalg.norm(normal, axis=1, keepdims=True)
    ok = n_len > 1e-12
    normal = np.where(ok, normal / np.maximum(n_len, 1e-12), [0.0, 0.0, 1.0])
    e1 = np.where(ok, along_x / np.maximum(np.linalg.norm(along_x, axis=1, keepdims=True), 1e-12), [1.0, 0.0, 0.0])
    return np.stack([e1, np.cross(normal, e1), normal], axis=2)


def footprint_area(points: np.ndarray, triangles: np.ndarray, pixel: float = PIXEL) -> float:
    """The table area [m^2] the sheet covers: the union of its ``triangles`` (T,3) with corners
    ``points`` (N,3) projected on the xy plane, counted as the ``pixel``-sized [m] cells whose
    centres lie in some triangle. Layers over each other count once, so a sheet folded in half
    covers half its flat area; a triangle seen edge-on covers nothing."""
    xy = np.asarray(points, dtype=np.float64)[:, :2]
    tri = xy[np.asarray(triangles)]  # (T, 3, 2)
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    det = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    flat = np.abs(det) < 1e-12
    det = np.where(flat, 1.0, det)
    lo = xy.min(0) - pixel
    start = np.floor((tri.min(1) - lo) / pixel).astype(int)  # (T, 2) each triangle's first cell
    window = int((np.ceil((tri.max(1) - lo) / pixel).astype(int) - start).max()) + 1  # cells per side
    cols = start[:, :1] + np.arange(window)  # (T, W)
    rows = start[:, 1:] + np.arange(window)
    px = (lo[0] + (cols + 0.5) * pixel)[:, None, :] - c[:, 0, None, None]  # (T, 1, W) from corner c
    py = (lo[1] + (rows + 0.5) * pixel)[:, :, None] - c[:, 1, None, None]  # (T, W, 1)
    # barycentric coordinates of the cell centres
    u = ((b[:, 1] - c[:, 1])[:, None, None] * px + (c[:, 0] - b[:, 0])[:, None, None] * py) / det[:, None, None]
    v = ((c[:, 1] - a[:, 1])[:, None, None] * px + (a[:, 0] - c[:, 0])[:, None, None] * py) / det[:, None, None]
    t, r, q = np.nonzero((u >= 0) & (v >= 0) & (u + v <= 1) & ~flat[:, None, None])
    covered = np.zeros((rows.max() + 1, cols.max() + 1), dtype=bool)  # (along y, along x)
    covered[rows[t, r], cols[t, q]] = True
    return float(covered.sum() * pixel**2)


def corner_distances(points: np.ndarray, geometry: ClothGeometry) -> np.ndarray:
    """(2,) [m] between each moved corner of particles (N,3) and the corner it folds onto."""
    pts = np.asarray(points, dtype=np.float64)
    pairs = geometry.corner_pairs()
    return np.linalg.norm(pts[pairs[:, 0]] - pts[pairs[:, 1]], axis=1)


def fold_metrics(points: np.ndarray, geometry: ClothGeometry) -> dict:
    """corner_distances (2,) [m] between each moved corner and the corner it folds onto,
    footprint_area [m^2] and area_ratio (footprint over the flat area A) of particles (N,3)."""
    area = footprint_area(points, geometry.triangles())
    return dict(corner_distances=corner_distances(points, geometry), footprint_area=area,
                area_ratio=area / geometry.area)


def fold_success(metrics: dict) -> bool:
    """Both corner pairs within ``CORNER_DISTANCE`` and |area_ratio - 1/2| <= AREA_TOLERANCE / 2
    (the footprint within 60 % of half the cloth's area: a flat cloth, ratio 1, fails)."""
    return bool(metrics["corner_distances"].max() <= CORNER_DISTANCE
                and abs(metrics["area_ratio"] - 0.5) <= AREA_TOLERANCE * 0.5)
