"""The hidden rope plant: a PhysTwin-style volumetric rope whose parameters the planner never reads.

Geometry: particles fill a capsule (radius ``radius``, length ``length``, hemispherical ends)
laid along a centreline, on a jittered body-centred lattice of pitch ``spacing``: slices every
``spacing`` along the axis, a square grid of pitch ``spacing`` in each slice, odd slices offset
by half a pitch. Springs join each particle to its nearest neighbours within ``spring_radius``
(at most ``max_neighbours``), as PhysTwin builds them from a point cloud; springs longer than
the lattice pitch resist bending, so the rope has shape memory (its rest shape is the one it
was built in). The defaults give ~400 particles and ~5,000 springs, the size of PhysTwin's rope
(432 particles, ~6,100 springs).

Parameters are drawn per seed from ``RANGES``, each inside the interval PhysTwin's stage-1
search allows (``configs/real.yaml`` defaults and CMA-ES bounds: spring Y 0–1e5 N, start 3e4;
dashpot 0–200, default 100; drag 0–20 1/s, default 3; ground friction 0–2, default 0.3;
elasticity 0–1, default 0.5; object radius 0.01–0.05 m, default 0.02; neighbours 10–50,
default 30). PhysTwin fixes every particle's mass at 1 kg and so identifies Y/m; here the mass
is drawn too. Spring Y spans 3e3–5e4 N (16.7x), Y/m 1.5e3–7.1e4 (48x). Per-spring Y scatters
log-normally about the drawn global (PhysTwin's stage 2 fits Y per spring). The springs yield
in bending (``PLASTIC_RANGES``, ``yielded_rest_lengths``; PhysTwin's springs do not): strained
0.1–0.3 % beyond their slice's mean, their rest lengths creep within 30–100 ms, so the rope stays
in the shape it is laid in and a pull does not lengthen it.

This module lives in ``physflow.tasks``, which ``physflow.plan`` may not import
(docs/ARCHITECTURE.md): no planning component can read the drawn values.
Units: m, s, kg, N.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["RANGES", "PLASTIC_RANGES", "yielded_rest_lengths", "spring_slices", "RopeGeometry", "HiddenRope", "draw_hidden_values",
           "spring_builder", "DrawnPlant", "build_hidden_rope", "draw_hidden_rope", "capsule_particles", "straight_centreline", "centreline_weights"]

# name -> (low, high, log-uniform); see the module docstring for PhysTwin's intervals
RANGES: dict[str, tuple[float, float, bool]] = {
    "spring_Y": (3e3, 5e4, True),
    "spring_spread": (0.1, 0.4, False),  # std of log Y per spring about the global
    "dashpot_damping": (30.0, 200.0, True),
    "drag_damping": (0.5, 8.0, True),
    "ground_friction": (0.2, 1.2, False),
    "ground_elasticity": (0.0, 0.6, False),
    "particle_mass": (0.7, 2.0, True),  # below ~0.6 kg the stiffest draws diverge at dt 5e-5
    "spring_radius": (0.012, 0.022, False),
    "max_neighbours": (16, 32, False),
}
# drawn after RANGES (so their draws stay): the springs' plastic yield (``yielded_rest_lengths``)
PLASTIC_RANGES: dict[str, tuple[float, float, bool]] = {
    "yield_strain": (1e-3, 3e-3, True),
    "plastic_time": (0.03, 0.1, True),  # s
}
SPRING_Y_MAX = 1e5  # PhysTwin's spring_Y_max: a scattered per-spring Y is clipped to it


@dataclass(frozen=True)
class RopeGeometry:
    """Capsule and lattice: ``length`` (axis, without the caps) [m], ``radius`` of the rope
    surface [m], ``particle_radius`` [m] (the sphere each particle stands for; particles fill
    radius − particle_radius), lattice ``spacing`` [m], ``jitter`` (fraction of spacing)."""

    length: float = 0.40
    radius: float = 0.0075
    particle_radius: float = 0.0035  # spheres of neighbours (4-4.9 mm apart) overlap: a closed surface
    spacing: float = 0.004
    jitter: float = 0.1

    def __post_init__(self):
        if not (self.length > 0 and self.spacing > 0 and 0 < self.particle_radius < self.radius):
            raise ValueError(f"RopeGeometry needs length, spacing > 0 and 0 < particle_radius < radius: {self}")
        if not 0 <= self.jitter < 0.25:
            raise ValueError(f"RopeGeometry.jitter must lie in [0, 0.25), got {self.jitter}")


def straight_centreline(length: float, height: float, count: int = 2) -> np.ndarray:
    """A straight centreline along x, centred at the origin, at ``height`` [m]: (count, 3)."""
    x = np.linspace(-length / 2, length / 2, count)
    return np.c_[x, np.zeros(count), np.full(count, float(height))]


def _frames(centreline: np.ndarray, s: np.ndarray):
    """Point, tangent, horizontal normal and binormal of the centreline at arc lengths ``s``."""
    seg = np.diff(centreline, axis=0)
    cum = np.r_[0.0, np.cumsum(np.linalg.norm(seg, axis=1))]
    point = np.stack([np.interp(s, cum, centreline[:, a]) for a in range(3)], 1)
    k = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1)
    t = seg[k] / np.linalg.norm(seg[k], axis=1, keepdims=True)
    n = np.cross([0.0, 0.0, 1.0], t)
    n_len = np.linalg.norm(n, axis=1, keepdims=True)
    n = np.where(n_len > 1e-9, n / np.maximum(n_len, 1e-12), [0.0, 1.0, 0.0])  # vertical tangent: any normal
    return point, t, n, np.cross(t, n), cum[-1]


def capsule_particles(geometry: RopeGeometry, rng: np.random.Generator):
    """Lattice particles of the capsule in rope coordinates: (axial s [m] in [-r, L + r], (N,2) cross offsets [m])."""
    g = geometry
    fill = g.radius - g.particle_radius
    half = int(np.ceil(fill / g.spacing)) + 1
    grid = np.arange(-half, half + 1) * g.spacing
    axial, cross = [], []
    for k, s in enumerate(np.arange(-fill, g.length + fill + 1e-9, g.spacing)):
        shift = 0.5 * g.spacing * (k % 2)
        u, v = np.meshgrid(grid + shift, grid + shift, indexing="ij")
        u, v = u.ravel(), v.ravel()
        beyond = s - np.clip(s, 0.0, g.length)  # distance past an end, inside a cap
        keep = u**2 + v**2 + beyond**2 <= fill**2 + 1e-12
        axial.append(np.full(keep.sum(), s))
        cross.append(np.c_[u[keep], v[keep]])
    axial, cross = np.concatenate(axial), np.concatenate(cross)
    wobble = rng.uniform(-g.jitter, g.jitter, size=(len(axial), 3)) * g.spacing
    return axial + wobble[:, 0], cross + wobble[:, 1:]


def place_on(centreline: np.ndarray, axial: np.ndarray, cross: np.ndarray) -> np.ndarray:
    """World positions (N,3) of particles with rope coordinates (axial, cross) on ``centreline`` (M,3).

    Beyond the ends the tangent continues straight (the caps). The normal is horizontal, so a
    rope lying on the table keeps its cross-section upright.
    """
    centreline = np.asarray(centreline, dtype=np.float64)
    length = np.linalg.norm(np.diff(centreline, axis=0), axis=1).sum()
    s = np.clip(axial, 0.0, length)
    point, t, n, b, _ = _frames(centreline, s)
    return point + t * (axial - s)[:, None] + n * cross[:, :1] + b * cross[:, 1:]


def centreline_weights(axial: np.ndarray, length: float, count: int, pitch: float) -> np.ndarray:
    """(count, N) row-stochastic weights: row k averages the particles whose rest arc length
    ``axial`` (N,) [m] lies within ``pitch`` [m] of s_k = k·length/(count − 1), weighted
    1 − |axial − s_k| / pitch (cap particles count at the end they cap). ``weights @ positions``
    is the rope's centreline at ``count`` evenly spaced points: the lattice's slice means,
    linearly interpolated (a window of two pitches always holds a slice)."""
    s = np.linspace(0.0, float(length), int(count))
    a = np.clip(np.asarray(axial, dtype=np.float64), 0.0, float(length))
    w = np.maximum(0.0, 1.0 - np.abs(a[None, :] - s[:, None]) / float(pitch))
    total = w.sum(1, keepdims=True)
    if not (total > 0).all():
        raise ValueError(f"centreline_weights: a centreline point has no particle within {pitch} m")
    return w / total


def draw_hidden_values(seed: int, ranges: dict | None = None) -> dict:
    """The hidden parameters of seed ``seed``: one value per ``RANGES`` and ``PLASTIC_RANGES``
    entry, or per ``ranges`` entry (deterministic)."""
    rng = np.random.default_rng([int(seed), 21])
    out = {}
    for name, (lo, hi, log) in (ranges or {**RANGES, **PLASTIC_RANGES}).items():
        u = rng.uniform()
        out[name] = float(np.exp(np.log(lo) + u * (np.log(hi) - np.log(lo)))) if log else float(lo + u * (hi - lo))
    if "max_neighbours" in out:  # a count
        out["max_neighbours"] = int(round(out["max_neighbours"]))
    return out


def spring_builder(points: np.ndarray, springs: np.ndarray, stiffness: np.ndarray, mass: float,
                   positions: np.ndarray | None = None, rest: np.ndarray | None = None):
    """A ``SpringMassBuilder`` of a drawn plant: particles (mass [kg] each) at ``positions``
    (default ``points``, (N,3) [m]), springs (S,2) of Y ``stiffness`` (S,) [N] whose rest
    lengths are the distances between the particle positions ``rest`` (default ``points``)."""
    from physflow.sim import SpringMassBuilder

    b = SpringMassBuilder()
    b.add_particles(points if positions is None else positions, mass=mass)
    at_rest = points if rest is None else np.asarray(rest, dtype=np.float64)
    lengths = np.linalg.norm(at_rest[springs[:, 1]] - at_rest[springs[:, 0]], axis=1)
    for (i, j), y, r in zip(springs, stiffness, lengths):
        b.add_spring(int(i), int(j), stiffness=float(y), rest_length=float(r))
    return b


class DrawnPlant:
    """What every drawn plant (``HiddenRope``, ``cloth.HiddenCloth``, ``plush.HiddenPlush``)
    shares: its ``points`` (N,3) [m], ``springs`` (S,2), ``seed`` and drawn ``values``."""

    @property
    def particle_count(self) -> int:
        return len(self.points)

    def privileged(self) -> dict:
        """The drawn values for a run's record (an oracle's view: never for a planner)."""
        return {"seed": self.seed, **self.values, "particle_count": self.particle_count,
                "spring_count": int(len(self.springs))}


@dataclass(frozen=True)
class HiddenRope(DrawnPlant):
    """A drawn plant. points (N,3) rest positions [m]; axial (N,) arc length along the
    centreline [m] (< 0 or > length in the caps); cross (N,2) offsets from the axis [m];
    springs (S,2); stiffness (S,) Y [N]; params: the plant's ``SimParams``; values: the draws."""

    seed: int
    geometry: RopeGeometry
    values: dict
    points: np.ndarray
    axial: np.ndarray
    cross: np.ndarray
    springs: np.ndarray
    stiffness: np.ndarray
    params: object
    centreline: np.ndarray = field(repr=False)

    @property
    def particle_mass(self) -> float:
        return self.values["particle_mass"]

    def builder(self, positions: np.ndarray | None = None, rest: np.ndarray | None = None):
        """A ``SpringMassBuilder`` of the rope, particles at ``positions`` (default ``points``),
        the springs' rest lengths from the particle positions ``rest`` (N,3) (default ``points``)."""
        return spring_builder(self.points, self.springs, self.stiffness, self.particle_mass, positions, rest)

    def centreline_weights(self, count: int) -> np.ndarray:
        """(count, N) weights: ``weights @ positions`` is the centreline at ``count`` points (``centreline_weights``)."""
        return centreline_weights(self.axial, self.geometry.length, count, self.geometry.spacing)

    def placed_on(self, centreline: np.ndarray) -> np.ndarray:
        """The particles moved onto another centreline of the same length (bent, not rebuilt): (N,3)."""
        return place_on(centreline, self.axial, self.cross)



def build_hidden_rope(values: dict, *, seed: int = 0, centreline: np.ndarray | None = None,
                      geometry: RopeGeometry = RopeGeometry(), ground_height: float = 0.0) -> HiddenRope:
    """The plant with the given ``values`` (``RANGES`` names), built at rest along ``centreline``
    (M,3) [m] (default: straight along x, lying on the ground at ``ground_height``)."""
    from physflow.sim import SimParams
    from physflow.sim.objects import connect_springs

    missing = set(RANGES) - set(values)
    if missing:
        raise ValueError(f"build_hidden_rope: values lack {sorted(missing)}")
    g = geometry
    if centreline is None:
        centreline = straight_centreline(g.length, ground_height + g.radius)
    centreline = np.asarray(centreline, dtype=np.float64)
    length = np.linalg.norm(np.diff(centreline, axis=0), axis=1).sum()
    if abs(length - g.length) > 1e-6 * max(1.0, g.length):
        raise ValueError(f"centreline is {length:.4f} m long; the geometry's rope is {g.length} m")
    rng = np.random.default_rng([int(seed), 22])
    axial, cross = capsule_particles(g, rng)
    points = place_on(centreline, axial, cross)
    springs = connect_springs(points, values["spring_radius"], int(values["max_neighbours"]))
    scatter = np.clip(rng.normal(0.0, 1.0, len(springs)), -2.0, 2.0) * values["spring_spread"]  # within 2 sigma
    stiffness = np.minimum(values["spring_Y"] * np.exp(scatter), SPRING_Y_MAX)
    params = SimParams(dashpot_damping=values["dashpot_damping"], drag_damping=values["drag_damping"],
                       ground_friction=values["ground_friction"], ground_elasticity=values["ground_elasticity"],
                       ground_height=ground_height, spring_Y_max=SPRING_Y_MAX)
    return HiddenRope(int(seed), g, dict(values), points, axial, cross, springs, stiffness, params, centreline)


def yielded_rest_lengths(rest: np.ndarray, lengths: np.ndarray, yield_strain: float, plastic_time: float,
                         dt: float, slices: np.ndarray | None = None, axial_cos2: np.ndarray | None = None) -> np.ndarray:
    """The springs' rest lengths [m] after ``dt`` [s] of plastic flow at current ``lengths`` [m].

    Each spring's strain e splits into its slice's stretch, m·c² (m: the slice's mean of e/c²
    over springs running mostly along the rope, c² ≥ 1/4; c: the cosine between the spring and
    the rope's axis at rest, ``axial_cos2`` = c²), and the rest, d = e − m·c² (bending, twist,
    shear). A spring with |d| > ``yield_strain`` lets its rest length creep, with time constant
    ``plastic_time`` [s], toward the length at which |d| is the yield strain. So the rope bends
    plastically (it stays in the shape it is laid in, as a rope's sliding fibres let it) but a
    pull does not lengthen it; below the yield it is elastic (its shape memory). A purely
    elastic lattice is a rod bowed to the curve it was built in: a pull slides it rather than
    straightens it.

    slices: (S,) int, each spring's slice along the rope (None: one slice); axial_cos2: (S,)
    (None: ones). Held at a fixed length l, a rest length L0 past the yield goes to
    L* = l/(1 + m·c² ± e_y) as L* + (L0 − L*)·exp(−t/plastic_time).
    """
    rest = np.asarray(rest, dtype=np.float64)
    lengths = np.asarray(lengths, dtype=np.float64)
    strain = lengths / rest - 1.0
    slices = np.zeros(len(rest), np.int64) if slices is None else np.asarray(slices, np.int64)
    c2 = np.ones(len(rest)) if axial_cos2 is None else np.asarray(axial_cos2, dtype=np.float64)
    along = c2 >= 0.25
    count = np.bincount(slices[along], minlength=slices.max() + 1)
    total = np.bincount(slices[along], strain[along] / c2[along], minlength=slices.max() + 1)
    stretch = c2 * (total / np.maximum(count, 1))[slices]
    departure = strain - stretch
    edge = lengths / (1.0 + stretch + np.sign(departure) * yield_strain)  # the rest length at the yield
    flow = 1.0 - np.exp(-float(dt) / float(plastic_time))
    return np.where(np.abs(departure) > yield_strain, rest + flow * (edge - rest), rest)


def spring_slices(hidden: "HiddenRope", width: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(slices (S,) int, axial_cos2 (S,)) of ``hidden``'s springs for ``yielded_rest_lengths``: the
    slice of each spring's midpoint arc length in bins of ``width`` [m] (default two lattice
    pitches), and its squared cosine to the rope's axis at rest (its arc-length extent over its
    rest length)."""
    width = 2.0 * hidden.geometry.spacing if width is None else float(width)
    i, j = hidden.springs[:, 0], hidden.springs[:, 1]
    mid = 0.5 * (hidden.axial[i] + hidden.axial[j])
    rest = np.linalg.norm(hidden.points[j] - hidden.points[i], axis=1)
    c2 = np.clip((hidden.axial[j] - hidden.axial[i]) / np.maximum(rest, 1e-12), -1.0, 1.0) ** 2
    return np.floor((mid - mid.min()) / width).astype(np.int64), c2


def draw_hidden_rope(seed: int, *, centreline: np.ndarray | None = None, geometry: RopeGeometry = RopeGeometry(),
                     ground_height: float = 0.0) -> HiddenRope:
    """The plant of ``seed``: values from ``draw_hidden_values(seed)``, built by ``build_hidden_rope``."""
    return build_hidden_rope(draw_hidden_values(seed), seed=seed, centreline=centreline, geometry=geometry,
                             ground_height=ground_height)
