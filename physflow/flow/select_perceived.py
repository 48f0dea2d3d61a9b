"""Selection without the true goal: plausibility and consistency with the perceived target.

:class:`PerceivedSelector` scores each candidate flow with what a robot can check from its own
observation: the physical plausibility terms of ``physflow.flow.select.GeometricSelector``
(smoothness, rigidity, no table penetration), three more (the flow starts where the object was
seen, moves it, and ends at rest), and task consistency: its final points lie in the target
region the request carries, which the run builds from the *perceived* target object (the
saucer, the board's hole, the pot, grounded on the observed point cloud), never from the
simulator's goal pose. A candidate that carries the object the wrong way ends far from that
region and is rejected without any goal pose.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np

from physflow.flow.select import GeometricSelector, PlausibilityScore, Selection
from physflow.flow.types import ObjectFlow


@dataclass(frozen=True)
class PerceivedScore(PlausibilityScore):
    """The plausibility components plus start offset [m] (the flow's first points from the
    observed object), travel [m] (how far its median point moves) and end speed [m/s]."""

    start: float = 0.0
    travel: float = 0.0
    end_speed: float = 0.0


class PerceivedSelector:
    """Picks the cheapest plausible candidate flow for a ``FlowRequest`` (``select(flows, request)``).

    Args:
        max_start: [m] largest median distance of the first frame's points from the observed
            object cloud (``request.object_points``).
        min_travel: [m] smallest distance the flow's median point must move.
        max_end_speed: [m/s] largest median point speed over the last ``end_steps`` frame steps
            (a video that ends mid-carry; above the calibrated depth's flicker, ~0.04 m/s).
        geometric: keyword arguments of ``GeometricSelector`` (its limits).
    """

    def __init__(self, *, max_start: float = 0.02, min_travel: float = 0.02, max_end_speed: float = 0.1,
                 end_steps: int = 1, **geometric) -> None:
        self.max_start, self.min_travel, self.max_end_speed = float(max_start), float(min_travel), float(max_end_speed)
        self.end_steps, self.geometric = int(end_steps), geometric

    def _base(self, request) -> GeometricSelector:
        return GeometricSelector(request.table_height, request.target, object_points=request.object_points,
                                 **self.geometric)

    def score(self, flow: ObjectFlow, request) -> PerceivedScore:
        from scipy.spatial import cKDTree

        base = self._base(request).score(flow)
        pts, vis = flow.points.astype(np.float64), flow.visible
        seen = np.nonzero(vis.any(axis=1))[0]
        first, last = seen[0], seen[-1]
        start = 0.0
        if request.object_points is not None and len(request.object_points):
            start = float(np.median(cKDTree(request.object_points).query(pts[first, vis[first]])[0]))
        both = vis[first] & vis[last]
        travel = float(np.linalg.norm(np.median(pts[last, both] - pts[first, both], axis=0))) if both.any() else 0.0
        speeds = []
        for t in range(max(first + 1, last - self.end_steps + 1), last + 1):
            ok = vis[t] & vis[t - 1]
            if ok.any():
                speeds.append(float(np.median(np.linalg.norm(pts[t, ok] - pts[t - 1, ok], axis=1))) * flow.fps)
        end_speed = max(speeds, default=0.0)
        reasons = list(base.reasons)
        if start > self.max_start:
            reasons.append(f"start {start:.4g} > {self.max_start:.4g}")
        if travel < self.min_travel:
            reasons.append(f"travel {travel:.4g} < {self.min_travel:.4g}")
        if end_speed > self.max_end_speed:
            reasons.append(f"end_speed {end_speed:.4g} > {self.max_end_speed:.4g}")
        cost = base.cost + start / self.max_start + end_speed / self.max_end_speed \
            + max(0.0, self.min_travel - travel) / self.min_travel
        return PerceivedScore(base.acceleration, base.rigidity, base.penetration, base.target, float(cost),
                              not reasons, tuple(reasons), start, travel, end_speed)

    def select(self, flows: Sequence[ObjectFlow], request) -> Selection:
        """Index of the lowest-cost plausible flow (lowest cost overall if none is), and all scores.
        A flow that kept fewer tracks than ``GeometricSelector``'s ``min_track_share`` of the
        best candidate's lost the object on the way and is implausible."""
        if len(flows) == 0:
            raise ValueError("PerceivedSelector.select: no candidate flows")
        scores = [self.score(f, request) for f in flows]
        share = self._base(request).min_track_share
        most = max(f.point_count for f in flows)
        for i, f in enumerate(flows):
            if f.point_count < share * most:
                why = f"kept {f.point_count} tracks < {share:.0%} of {most}"
                scores[i] = replace(scores[i], plausible=False, reasons=scores[i].reasons + (why,))
        order = sorted(range(len(flows)), key=lambda i: (not scores[i].plausible, scores[i].cost))
        best = int(order[0])
        verdict = "plausible" if scores[best].plausible else "least implausible"
        return Selection(best, scores, method="perceived", reason=f"{verdict}, lowest cost {scores[best].cost:.3g}")
