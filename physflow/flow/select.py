"""Selection stage: pick the most plausible of N candidate flows (NovaFlow's rejection sampling).

Embedded default: a geometric plausibility scorer — smoothness (no teleporting), rigidity
residual for rigid objects, penetration of the table, and agreement with the task's target
region. For users with a model endpoint: :class:`VLMSelector` writes the numbered flow images,
builds the prompt and asks a :class:`VLMClient` (an interface to implement; none ships here).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Protocol, Sequence

import numpy as np

from physflow.flow.images import write_flow_images
from physflow.flow.types import ObjectFlow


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
        table_height: z [m] of the table surface the object must not pass through.
        target: the target region, or None to skip that term.
        max_acceleration: [m/s^2] largest median point acceleration of a plausible flow (a hand
            moving an object stays well under 1.5 g; a video that teleports it does not).
        max_rigidity: [m] largest median Kabsch residual (rigid/articulated objects only).
        max_penetration: [m] how far below the table the lowest points may go.
        max_target: [m] largest median distance of the final points beyond the target radius.
        object_points: (M, 3) [m] the object's first-frame point cloud (e.g. from the real
            depth); for rigid objects it is carried along the flow's fitted motion, so that a
            part sinking out of view into the table still counts as penetration.
        min_track_share: see :meth:`select`.
    """

    def __init__(self, table_height: float, target: TargetRegion | None = None, *,
                 max_acceleration: float = 15.0, max_rigidity: float = 0.01,
                 max_penetration: float = 0.01, max_target: float = 0.05,
                 object_points: np.ndarray | None = None, min_track_share: float = 0.4) -> None:
        self.table_height, self.target = float(table_height), target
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
        penetration = max(0.0, self.table_height - float(min(lowest)))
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

    def select(self, flows: Sequence[ObjectFlow]) -> tuple[int, list[PlausibilityScore]]:
        """Index of the lowest-cost plausible flow (lowest cost overall if none is), and all scores.

        Candidates share the first frame and its query grid, so a flow that kept fewer than
        ``min_track_share`` of the best candidate's tracks lost the object on the way (it
        jumped, vanished or was occluded) and is marked implausible.
        """
        if len(flows) == 0:
            raise ValueError("GeometricSelector.select: no candidate flows")
        scores = [self.score(f) for f in flows]
        most = max(f.point_count for f in flows)
        for i, f in enumerate(flows):
            if f.point_count < self.min_track_share * most:
                why = f"kept {f.point_count} tracks < {self.min_track_share:.0%} of {most}"
                scores[i] = replace(scores[i], plausible=False, reasons=scores[i].reasons + (why,))
        order = sorted(range(len(flows)), key=lambda i: (not scores[i].plausible, scores[i].cost))
        return order[0], scores


class VLMClient(Protocol):
    """A vision-language model endpoint: answers ``prompt`` about the images, as text.

    Implement this around your model's API (Gemini, GPT-4o, a local VLM); physflow ships none.
    """

    def ask(self, prompt: str, images: Sequence[Path]) -> str: ...


def build_vlm_prompt(instruction: str, candidate_count: int) -> str:
    """The rejection-sampling prompt for ``candidate_count`` numbered flow images."""
    if candidate_count < 1:
        raise ValueError(f"candidate_count: expected >= 1, got {candidate_count}")
    return (
        f"The robot's task: \"{instruction.strip()}\".\n"
        f"You see {candidate_count} images numbered #0 to #{candidate_count - 1}. Each shows the "
        "first camera frame with the planned motion of the object drawn as coloured tracks: a "
        "small dot where a point starts, a line along its path, a large dot where it ends.\n"
        "Pick the candidate whose motion accomplishes the task most plausibly: the object moves "
        "towards the right goal, stays above the table and clear of other objects, moves "
        "smoothly without jumps, and keeps its shape if it is rigid.\n"
        "Answer with the number only, in the form: CHOICE: <number>"
    )


def parse_vlm_choice(reply: str, candidate_count: int) -> int:
    """The candidate index in a VLM reply (``CHOICE: k`` or a lone number); errors if absent."""
    m = re.search(r"CHOICE:\s*#?(\d+)", reply, flags=re.IGNORECASE)
    numbers = [m.group(1)] if m else re.findall(r"#?\b(\d+)\b", reply)
    if len(numbers) != 1:
        raise ValueError(f"parse_vlm_choice: no single candidate number in the reply {reply!r}")
    k = int(numbers[0])
    if not 0 <= k < candidate_count:
        raise ValueError(f"parse_vlm_choice: candidate {k} is out of range 0..{candidate_count - 1}")
    return k


class VLMSelector:
    """Rejection sampling with a VLM: numbered flow images + instruction -> chosen index."""

    def __init__(self, client: VLMClient, instruction: str, image_dir) -> None:
        self.client, self.instruction, self.image_dir = client, instruction, Path(image_dir)

    def select(self, flows: Sequence[ObjectFlow], first_frames, intrinsics: np.ndarray,
               world_to_camera: np.ndarray) -> int:
        paths = write_flow_images(self.image_dir, first_frames, flows, intrinsics, world_to_camera,
                                  prefix="candidate")
        reply = self.client.ask(build_vlm_prompt(self.instruction, len(flows)), paths)
        return parse_vlm_choice(reply, len(flows))
