"""The normalised global parameters that stage 1 (CMA-ES) searches.

Each ``ParamRange`` maps a unit coordinate u in [0, 1] to a physical value, linearly or in log
space (for scale parameters such as stiffness and damping). Names are ``SimParams`` fields, plus
``spring_Y`` (one stiffness Y [N] for every object spring) and the topology parameters
``object_radius`` [m] and ``object_max_neighbours`` (springs rebuilt from the point cloud, which
needs a ``rebuild`` callable in ``identify``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from physflow.sim.params import SimParams

__all__ = ["ParamRange", "ParamSpace", "StiffnessRegions", "DEFAULT_RANGES", "TOPOLOGY_PARAMS", "GLOBAL_STIFFNESS"]

GLOBAL_STIFFNESS = "spring_Y"
TOPOLOGY_PARAMS = ("object_radius", "object_max_neighbours")
_SIM_FIELDS = ("dashpot_damping", "drag_damping", "ground_elasticity", "ground_friction", "object_elasticity",
               "object_friction", "collision_dist", "controller_Y")
_INTEGER = ("object_max_neighbours",)


@dataclass(frozen=True)
class ParamRange:
    """Bounds of one searched parameter.

    Attributes:
        name: ``spring_Y``, a ``SimParams`` field, or a topology parameter.
        low, high: physical bounds (low < high; low > 0 when ``log``).
        log: map u to exp(lerp(log low, log high, u)) instead of lerp(low, high, u).
    """

    name: str
    low: float
    high: float
    log: bool = False

    def __post_init__(self):
        known = (GLOBAL_STIFFNESS, *_SIM_FIELDS, *TOPOLOGY_PARAMS)
        if self.name not in known:
            raise ValueError(f"ParamRange.name {self.name!r} is not searchable; choose one of {known}")
        if not (math.isfinite(self.low) and math.isfinite(self.high) and self.low < self.high):
            raise ValueError(f"ParamRange {self.name}: need finite low < high, got [{self.low}, {self.high}]")
        if self.log and self.low <= 0:
            raise ValueError(f"ParamRange {self.name}: a log range needs low > 0, got {self.low}")

    def to_value(self, u: float) -> float:
        u = min(max(float(u), 0.0), 1.0)
        if self.log:
            value = math.exp(math.log(self.low) + u * (math.log(self.high) - math.log(self.low)))
        else:
            value = self.low + u * (self.high - self.low)
        return float(round(value)) if self.name in _INTEGER else value

    def to_unit(self, value: float) -> float:
        if not (self.low <= value <= self.high):
            raise ValueError(f"{self.name} = {value!r} lies outside its search range [{self.low}, {self.high}]")
        if self.log:
            return (math.log(value) - math.log(self.low)) / (math.log(self.high) - math.log(self.low))
        return (value - self.low) / (self.high - self.low)


# Stiffness and drag span decades and are searched in log space. The dashpot is linear: its effect
# saturates at small values, and a log range would make that plateau a trap for CMA-ES.
DEFAULT_RANGES = {
    GLOBAL_STIFFNESS: ParamRange(GLOBAL_STIFFNESS, 1e2, 1e5, log=True),
    "dashpot_damping": ParamRange("dashpot_damping", 0.0, 500.0),
    "drag_damping": ParamRange("drag_damping", 0.01, 20.0, log=True),
    "ground_elasticity": ParamRange("ground_elasticity", 0.0, 1.0),
    "ground_friction": ParamRange("ground_friction", 0.0, 2.0),
    "object_elasticity": ParamRange("object_elasticity", 0.0, 1.0),
    "object_friction": ParamRange("object_friction", 0.0, 2.0),
    "collision_dist": ParamRange("collision_dist", 0.005, 0.05),
    "controller_Y": ParamRange("controller_Y", 1e2, 1e5, log=True),
    "object_radius": ParamRange("object_radius", 0.005, 0.05),
    "object_max_neighbours": ParamRange("object_max_neighbours", 4, 50),
}


class ParamSpace:
    """An ordered set of searched globals with their unit-cube mapping.

    Args:
        ranges: ``ParamRange``s or names (a name takes its ``DEFAULT_RANGES`` entry).
    """

    def __init__(self, ranges):
        self.ranges: list[ParamRange] = [DEFAULT_RANGES[r] if isinstance(r, str) else r for r in ranges]
        names = [r.name for r in self.ranges]
        if not names:
            raise ValueError("ParamSpace needs at least one parameter")
        if len(set(names)) != len(names):
            raise ValueError(f"ParamSpace has duplicate parameters: {names}")
        self.names = names

    def __len__(self) -> int:
        return len(self.ranges)

    @property
    def has_topology(self) -> bool:
        return any(n in TOPOLOGY_PARAMS for n in self.names)

    def to_values(self, u) -> dict[str, float]:
        """Physical values of a unit vector (D,); coordinates outside [0, 1] are clipped."""
        u = np.asarray(u, dtype=np.float64).ravel()
        if u.shape != (len(self),):
            raise ValueError(f"expected {len(self)} unit coordinates for {self.names}, got shape {u.shape}")
        return {r.name: r.to_value(x) for r, x in zip(self.ranges, u)}

    def to_unit(self, values: dict[str, float]) -> np.ndarray:
        """Unit vector (D,) of physical ``values`` (every searched name must be present)."""
        missing = [n for n in self.names if n not in values]
        if missing:
            raise ValueError(f"initial values lack {missing} (searched: {self.names})")
        return np.array([r.to_unit(float(values[r.name])) for r in self.ranges])

    @staticmethod
    def sim_params(base: SimParams, values: dict[str, float]) -> SimParams:
        """``base`` with the ``SimParams`` fields among ``values`` replaced."""
        fields = {f.name for f in dataclasses.fields(SimParams)}
        return base.replace(**{k: float(v) for k, v in values.items() if k in fields})


class StiffnessRegions:
    """A coarse stiffness field that stage 1 searches with the globals: one log-offset per region.

    The springs are grouped into ``count`` regions by k-means on their rest midpoints; CMA-ES gets
    one extra unit coordinate per region, mapped to a log-stiffness offset in ±ln(``span``). The
    offsets are centred (spring-count weighted), so ``spring_Y`` stays the geometric mean. One
    global Y cannot represent an object whose parts differ in stiffness, and stage 1 then trades
    stiffness against the dashpot; a few regions remove that bias before stage 2 refines per spring.

    Args:
        rest_positions: (N, 3) [m]; spring_indices: (S, 2) particle pairs.
        count: regions (>= 2, at most S); seed: k-means seed; span: largest factor per region.
    """

    def __init__(self, rest_positions, spring_indices, count: int, *, seed: int = 0, span: float = 8.0):
        from scipy.cluster.vq import kmeans2

        ij = np.asarray(spring_indices, dtype=np.int64).reshape(-1, 2)
        if not (2 <= int(count) <= len(ij)):
            raise ValueError(f"stiffness regions: need 2 <= count <= spring count {len(ij)}, got {count}")
        if not (math.isfinite(span) and span > 1.0):
            raise ValueError(f"stiffness regions: span must be a finite factor > 1, got {span!r}")
        pos = np.asarray(rest_positions, dtype=np.float64)
        mid = 0.5 * (pos[ij[:, 0]] + pos[ij[:, 1]])
        _, label = kmeans2(mid, int(count), seed=int(seed), minit="++")
        used = np.unique(label)  # k-means may leave a cluster empty: renumber the used ones
        self.label = np.searchsorted(used, label)
        self.count = len(used)
        self.sizes = np.bincount(self.label, minlength=self.count).astype(np.float64)
        self.log_span = math.log(span)

    def offsets(self, unit) -> np.ndarray:
        """Per-spring log-stiffness offsets (S,) of region unit coordinates (count,) in [0, 1]."""
        u = np.clip(np.asarray(unit, dtype=np.float64).ravel(), 0.0, 1.0)
        if u.shape != (self.count,):
            raise ValueError(f"expected {self.count} region coordinates, got shape {u.shape}")
        rho = (2.0 * u - 1.0) * self.log_span
        rho -= float(self.sizes @ rho) / float(self.sizes.sum())
        return rho[self.label]
