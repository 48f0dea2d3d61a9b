"""Selection stage: pick the most plausible of N candidate flows (NovaFlow's rejection sampling).

A selector implements :class:`FlowSelector`: ``select(flows, request)`` returns a
:class:`Selection`, which unpacks as ``(best index, scores)``. Embedded default:
:class:`GeometricSelector`, a plausibility scorer — smoothness (no teleporting), rigidity
residual for rigid objects, penetration of the table, and agreement with the task's target
region. NovaFlow's own choice, a vision-language model looking at numbered flow images, is
:class:`physflow.flow.vlm.VLMSelector`, which falls back on this one.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Protocol, Sequence

import numpy as np

from physflow.flow.types import ObjectFlow

if TYPE_CHECKING:
    from physflow.flow.generator import FlowRequest


@dataclass(frozen=True)
class TargetRegion:
    """Where the object should end up: points (M, 3) [m] world frame, within ``radius`` [m]."""

    points: np.ndarray
    radius: float = 0.02

    def __post_init__(self) -> None:
        pts = np.asarray(self.points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0 or not np.isfinite(pts).all():
            raise ValueError(f"TargetRegion.points: expected finite (M >= 1, 3), got {pts.shape}")
        object.__setattr__(self, "points", pts)


@dataclass(frozen=True)
class PlausibilityScore:
    """Components in metres (acceleration in m/s^2) and the combined cost (dimensionless)."""

    acceleration: float
    rigidity: float
    penetration: float
    target: float
    cost: float
    plausible: bool
    reasons: tuple[str, ...]


class Selection(tuple):
    """A selector's verdict: unpacks as ``(best index, scores)``; says how it was reached.

    Attributes: ``index`` (into the flows given), ``scores`` (one :class:`PlausibilityScore`
    per flow), ``method`` (``"geometric"``, ``"perceived"`` or ``"vlm"``: who decided), ``reason`` (the VLM's own
    words, or the geometric verdict), ``fallback`` (why the VLM did not decide, or None).
    A tuple of two with attributes, as ``os.stat_result``: ``best, scores = selector.select(...)``.
    """

    def __new__(cls, index: int, scores: Sequence[PlausibilityScore], *, method: str, reason: str = "",
                fallback: str | None = None) -> "Selection":
        out = super().__new__(cls, (int(index), list(scores)))
        out.method, out.reason, out.fallback = method, reason, fallback
        return out

    @property
    def index(self) -> int:
        return self[0]

    @property
    def scores(self) -> list[PlausibilityScore]:
        return self[1]


class FlowSelector(Protocol):
    """Picks one of the candidate flows of ``request`` (the generator's selection stage)."""

    def select(self, flows: Sequence[ObjectFlow], request: "FlowRequest | None" = None) -> Selection: ...


def _kabsch(p: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Best rigid fit q ~ R p + t of points p (M, 3) onto q (M, 3): (R, t, median residual [m])."""
    pm, qm = p.mean(0), q.mean(0)
    pc, qc = p - pm, q - qm
    u, _, vt = np.linalg.svd(pc.T @ qc)
    d = np.sign(np.linalg.det(vt.T @ u.T))
    r = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    # Median, not RMS: a few tracks sliding at a silhouette must not fail a rigid motion.
    residual = float(np.median(np.linalg.norm(pc @ r.T - qc, axis=1)))
    return r, qm - r @ pm, residual


def _reference_frame(vis: np.ndarray, t: int) -> int:
    """The frame before ``t`` to test frame ``t``'s rigidity against: frame 0 while it shares at
    least half the tracks the best-sharing earlier frame does (a re-seeded flow's late tracks
    never met frame 0; a median over a few survivors is noise), else that best frame."""
    shared = (vis[:t] & vis[t]).sum(axis=1)
    best = int(np.argmax(shared))
    return 0 if shared[0] >= 0.5 * shared[best] else best


class GeometricSelector:
    """Scores flows by physical plausibility and picks the cheapest plausible one.

    Args:
        table_height: z [m] of the table surface the object must not pass through; None: the
            request's (0 when ``select`` gets no request).
        target: the target region; None: the request's (none: that term is skipped).
        max_acceleration: [m/s^2] largest median point acceleration of a plausible flow (a hand
            moving an object stays well under 1.5 g; a video that teleports it does not).
        max_rigidity: [m] largest median Kabsch residual (rigid/articulated objects only).
        max_penetration: [m] how far below the table the lowest points may go.
        max_target: [m] largest median distance of the final points beyond the target radius.
        object_points: (M, 3) [m] the object's first-frame point cloud (e.g. from the real
            depth); for rigid objects it is carried along the flow's fitted motion, so that a
            part sinking out of view into the table still counts as penetration. None: the
            request's.
        min_track_share: see :meth:`select`.
    """

    def __init__(self, table_height: float | None = None, target: TargetRegion | None = None, *,
                 max_acceleration: float = 15.0, max_rigidity: float = 0.01,
                 max_penetration: float = 0.01, max_target: float = 0.05,
                 object_points: np.ndarray | None = None, min_track_share: float = 0.4) -> None:
        self.table_height = None if table_height is None else float(table_height)
        self.target = target
        self.min_track_share = float(min_track_share)
        self.object_points = None if object_points is None else np.asarray(object_points, dtype=np.float64)
        self.limits = {"acceleration": max_acceleration, "rigidity": max_rigidity,
                       "penetration": max_penetration, "target": max_target}

    def score(self, flow: ObjectFlow) -> PlausibilityScore:
        pts, vis = flow.points.astype(np.float64), flow.visible
        acc = 0.0
        for t in range(1, flow.frame_count - 1):
            ok = vis[t - 1] & vis[t] & vis[t + 1]
            if ok.any():
                a = pts[t + 1, ok] - 2 * pts[t, ok] + pts[t - 1, ok]
                acc = max(acc, float(np.median(np.linalg.norm(a, axis=1))) * flow.fps**2)
        rigidity = 0.0
        lowest = [np.percentile(pts[t, vis[t], 2], 2) for t in range(flow.frame_count) if vis[t].any()]
        if flow.object_kind != "deformable":
            for t in range(1, flow.frame_count):
                ok = vis[0] & vis[t]
                if ok.sum() >= 3:
                    r, shift, rms = _kabsch(pts[0, ok], pts[t, ok])
                    if self.object_points is not None:
                        lowest.append(np.percentile(self.object_points @ r[2] + shift[2], 2))
                ref = _reference_frame(vis, t)  # frame 0 unless the tracks it shares died out
                ok = vis[ref] & vis[t]
                if ok.sum() >= 3:
                    rigidity = max(rigidity, _kabsch(pts[ref, ok], pts[t, ok])[2])
        table = 0.0 if self.table_height is None else self.table_height
        penetration = max(0.0, table - float(min(lowest)))
        target = 0.0
        if self.target is not None:
            from scipy.spatial import cKDTree

            last = np.nonzero(vis.any(axis=1))[0][-1]
            final = pts[last, vis[last]]
            to_target, _ = cKDTree(self.target.points).query(final)
            miss = float(np.median(to_target))
            if flow.object_kind == "deformable":
                # A shape goal must also be covered: a rope bunched up in the middle of its
                # goal line ends "on" the line without covering it. (A rigid flow's tracks are
                # a subset of the object's points and need not cover its whole target.)
                to_flow, _ = cKDTree(final).query(self.target.points)
                miss = max(miss, float(np.median(to_flow)))
            target = max(0.0, miss - self.target.radius)
        values = {"acceleration": acc, "rigidity": rigidity, "penetration": penetration, "target": target}
        reasons = tuple(f"{k} {v:.4g} > {self.limits[k]:.4g}" for k, v in values.items() if v > self.limits[k])
        cost = float(sum(v / self.limits[k] for k, v in values.items()))
        return PlausibilityScore(acc, rigidity, penetration, target, cost, not reasons, reasons)

    def for_request(self, request: "FlowRequest") -> "GeometricSelector":
        """A copy whose unset table height, target and object points are the request's."""
        out = copy.copy(self)
        if out.table_height is None:
            out.table_height = float(request.table_height)
        if out.target is None:
            out.target = request.target
        if out.object_points is None and request.object_points is not None:
            out.object_points = np.asarray(request.object_points, dtype=np.float64)
        return out

    def select(self, flows: Sequence[ObjectFlow], request: "FlowRequest | None" = None) -> Selection:
        """The lowest-cost plausible flow (lowest cost overall if none is), and all scores.

        Candidates share the first frame and its query grid, so a flow that kept fewer than
        ``min_track_share`` of the best candidate's tracks lost the object on the way (it
        jumped, vanished or was occluded) and is marked implausible.
        """
        if request is not None:
            return self.for_request(request).select(flows)
        if len(flows) == 0:
            raise ValueError("GeometricSelector.select: no candidate flows")
        scores = [self.score(f) for f in flows]
        most = max(f.point_count for f in flows)
        for i, f in enumerate(flows):
            if f.point_count < self.min_track_share * most:
                why = f"kept {f.point_count} tracks < {self.min_track_share:.0%} of {most}"
                scores[i] = replace(scores[i], plausible=False, reasons=scores[i].reasons + (why,))
        order = sorted(range(len(flows)), key=lambda i: (not scores[i].plausible, scores[i].cost))
        best, plausible = order[0], sum(s.plausible for s in scores)
        verdict = (f"lowest plausibility cost {scores[best].cost:.3g} of {len(flows)} flows "
                   f"({plausible} plausible)")
        return Selection(best, scores, method="geometric", reason=verdict)
