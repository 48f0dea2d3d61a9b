"""FoldCloth in the runner: the towel's fold as perceived, its imagined folds, the selector's target.

The task states the fold (``physflow.tasks.cloth``): the towel in half about its own midline,
the half of ``HALF_COLOURS[0]`` laid onto the half of ``HALF_COLOURS[1]``, corner onto corner.
Perceived (:func:`perceived_fold`): the towel's sides are those of the smallest rectangle
around its known particles (the twin of its first look, ``physflow.run.plush.known_object``),
the fold line the rectangle's midline across the axis along which the camera's towel points of
the first colour lie beyond those of the second. With ``oracle.video_goal`` the imagined video
folds about the task's true line (``HiddenCloth.pose``).

The imagined fold (:func:`fold_path`, :func:`fold_motions`): the planning twin held by one
gripper at the middle of the moving edge (where the scripted fold of ``tests/test_fold_cloth.py``
grasps), carried along a half ellipse over the fold line, ``LIFT`` high, and laid down
``UNDERSHOOT`` short of the opposite edge's middle (on release the fold's bending springs push
the top layer further out), then let go. The flow loses the moving half where it turns its back
to the camera, so the MPC holds the grasped particle on that path too (:func:`fold_targets`).
The selector's target (:func:`folded_target`): the camera's towel points folded about the
perceived line, the moving half one seen thickness up. Units: m, s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

LIFT = (0.12, 0.16)  # m: the arc's top over the grasp height (uniform per candidate; the scripted fold: 0.14)
# m short of the opposite edge's middle the grasped edge is laid down (the fold springs back on
# release). This path followed exactly (LIFT's middle, the MPC's clock), seeds 0-4: 2.5 cm folds
# all 5 (corners 1.0-1.8 cm apart), 1.5, 2 and 3 cm 3 each, 0 cm 2
UNDERSHOOT = 0.025
LAY = 0.004  # m over the grasp height the grasped edge is laid down
ARC_POINTS = 33  # points of the half ellipse the path's speed profile runs along


@dataclass(frozen=True)
class Fold:
    """A fold in half: ``centre`` (2,) [m] of the towel, ``axis`` (2,) unit across the fold line
    toward the half that moves, ``half_length`` [m] along it, ``half_width`` [m] along the line."""

    centre: np.ndarray
    axis: np.ndarray
    half_length: float
    half_width: float

    def edge_middle(self, side: float) -> np.ndarray:
        """(2,) [m] the middle of the moving edge (``side`` +1) or of the one it folds onto (-1)."""
        return np.asarray(self.centre, float) + float(side) * self.half_length * np.asarray(self.axis, float)

    def corners(self) -> np.ndarray:
        """(2, 2, 2) [m]: each row (moved corner, the corner it folds onto), xy."""
        across = np.array([-self.axis[1], self.axis[0]]) * self.half_width
        return np.array([[self.edge_middle(s) + w * across for s in (1, -1)] for w in (-1, 1)])

    def folded(self, points: np.ndarray, lift: float) -> np.ndarray:
        """(M,3) [m] ``points`` (M,3) folded: those beyond the line mirrored over it, ``lift`` [m] up."""
        pts = np.array(points, float)
        s = (pts[:, :2] - self.centre) @ self.axis
        moving = s > 0
        pts[moving, :2] -= 2 * s[moving, None] * self.axis
        pts[moving, 2] += float(lift)
        return pts

    def record(self) -> dict:
        return {"centre_m": np.round(self.centre, 4).tolist(), "axis": np.round(self.axis, 4).tolist(),
                "half_length_m": round(float(self.half_length), 4), "half_width_m": round(float(self.half_width), 4),
                "corners_m": np.round(self.corners(), 4).tolist()}


def towel_colours(perception, view) -> tuple[np.ndarray, np.ndarray]:
    """(points (M,3) [m], half (M,) int: 0 nearer the moving half's colour, 1 the other's) of the
    towel as the camera sees it in ``view`` (its grounded mask)."""
    from physflow.flow.object_choice import chromaticity
    from physflow.tasks.cloth import HALF_COLOURS

    mask = perception.object_mask(view) & (view.depth > 0)
    points = view.backproject(mask)
    seen = chromaticity(view.rgb[mask].astype(np.float64) / 255.0)
    stated = chromaticity(np.asarray(HALF_COLOURS, float))
    half = np.argmin(np.linalg.norm(seen[:, None, :] - stated[None], axis=2), axis=1)
    return points, half


def perceived_fold(points: np.ndarray, towards: np.ndarray) -> Fold:
    """The fold of the towel whose particles are ``points`` (N,3) [m]: its smallest enclosing
    rectangle's midline across whichever of its axes (either sign) lies nearest ``towards`` (2,)."""
    from physflow.run.object_sensing import bounding_rectangle

    centre, axes, half = bounding_rectangle(np.asarray(points, float)[:, :2])
    scores = axes @ np.asarray(towards, float)
    k = int(np.argmax(np.abs(scores)))
    return Fold(centre, axes[k] * np.sign(scores[k] or 1.0), float(half[k]), float(half[1 - k]))


def towel_fold(perception, view, points: np.ndarray, *, true: bool = False) -> tuple[Fold, dict]:
    """(Fold, ``conditioning`` record): the perceived fold of the towel (particles ``points``
    (N,3) [m], colours from ``view``), or with ``true`` the task's (``HiddenCloth.pose``)."""
    if true:
        u = perception.u
        pose, size = u.hidden.pose, u.geometry.size
        fold = Fold(pose[:2, 3].copy(), pose[:2, 0].copy(), size[0] / 2, size[1] / 2)
        return fold, {"frame": "observed", "goal": "the task's true fold (oracle.video_goal)", "fold": fold.record()}
    seen, half = towel_colours(perception, view)
    if (half == 0).sum() == 0 or (half == 1).sum() == 0:
        from physflow.flow.types import FlowFormatError

        raise FlowFormatError(f"the towel's two halves are not both in view ({(half == 0).sum()} / "
                              f"{(half == 1).sum()} points)")
    towards = seen[half == 0, :2].mean(axis=0) - seen[half == 1, :2].mean(axis=0)
    fold = perceived_fold(points, towards)
    return fold, {"frame": "observed", "goal": "the perceived towel folded about its midline", "fold": fold.record()}


def video_fold(perception, view, points: np.ndarray) -> tuple[Fold, dict]:
    """The fold the imagined video shows: ``towel_fold``, true with ``oracle.video_goal``."""
    return towel_fold(perception, view, points, true=perception.truths.use("video_goal"))


def grasp_index(points: np.ndarray, fold: Fold) -> int:
    """The particle of ``points`` (N,3) [m] nearest (in xy) the middle of ``fold``'s moving edge."""
    return int(np.argmin(np.linalg.norm(np.asarray(points, float)[:, :2] - fold.edge_middle(1), axis=1)))


def fold_grasp(perception, points: np.ndarray) -> tuple[int, Fold]:
    """(the particle of ``points`` the MPC holds, the fold): where the imagined fold grasps (its
    first view's fold)."""
    fold, _ = video_fold(perception, perception.first_view, points)
    return grasp_index(points, fold), fold


def fold_path(grip: np.ndarray, goal: np.ndarray, *, lift: float, frames: int) -> np.ndarray:
    """(frames, 3) [m] the pinch point's path: from ``grip`` (3,) along a half ellipse over the
    middle between it and ``goal`` (3,), ``lift`` [m] above their mean height at its top, down
    onto ``goal``; a cosine speed profile along its length, then still (``plush_video.profiled``)."""
    from physflow.run.plush_video import profiled

    grip, goal = np.asarray(grip, float), np.asarray(goal, float)
    theta = np.linspace(0.0, np.pi, ARC_POINTS)[:, None]
    arc = grip + (goal - grip) * (1 - np.cos(theta)) / 2 + np.array([0.0, 0.0, lift]) * np.sin(theta)
    return profiled(arc, frames)


def fold_ends(points: np.ndarray, fold: Fold, grip_height: float) -> tuple[np.ndarray, np.ndarray]:
    """(grip (3,), goal (3,)) [m] of the fold's path: over the particle of ``points`` the fold
    grasps, at ``grip_height``; ``UNDERSHOOT`` short of the opposite edge's middle, ``LAY`` higher."""
    grip = np.r_[np.asarray(points, float)[grasp_index(points, fold), :2], grip_height]
    far = fold.edge_middle(-1)
    toward = (grip[:2] - far) / max(np.linalg.norm(grip[:2] - far), 1e-9)
    return grip, np.r_[far + UNDERSHOOT * toward, grip_height + LAY]


def fold_motions(points: np.ndarray, builder, params, fold: Fold, *, grip_height: float, anchor: np.ndarray,
                 grasp_radius: float, cfg_flow, seed: int) -> list:
    """``plush_video.carry_motions``' natural folds of the twin (``builder`` at ``points`` (N,3)
    [m], ``params``) along ``fold_path`` of ``fold_ends``, each its own ``LIFT``, drawn with the
    beads at ``anchor`` (B,3)."""
    from physflow.run.plush_video import carry_motions

    rng = np.random.default_rng([int(seed), 59])
    grip, goal = fold_ends(points, fold, grip_height)

    def make_path(frames: int) -> np.ndarray:
        return fold_path(grip, goal, lift=float(rng.uniform(*LIFT)), frames=frames)

    return carry_motions(builder, params, make_path, anchor=anchor, grasp_radius=grasp_radius, cfg_flow=cfg_flow,
                         rng=rng)


def fold_targets(targets, points: np.ndarray, fold: Fold, grasp: int, *, grip_height: float):
    """The MPC's ``CorrespondenceTargets`` ``targets`` with one pair more: particle ``grasp`` of
    ``points`` (N,3) [m] (the observed particles at t = 0) on the imagined fold's own path
    (``fold_path`` of ``fold_ends`` at ``LIFT``'s middle, on the MPC's steps), weighted as all the
    flow's pairs together. The moving half's tracks end where it turns its back to the camera and
    the half under it is then covered, so the flow alone leaves the set-down free: the MPC carried
    the edge past the far edge and let it go 11 cm up (seed 0). Weighted as one particle's pairs
    (~8), it lagged the path 3 MPC steps and overshot its end by 1 cm."""
    from dataclasses import replace

    pts = np.asarray(points, float)
    steps = targets.targets.shape[0]
    grip, goal = fold_ends(pts, fold, grip_height)
    path = fold_path(grip, goal, lift=float(np.mean(LIFT)), frames=steps) + (pts[grasp] - grip)
    weight = float(len(targets.particle_index))
    return replace(targets, particle_index=np.r_[targets.particle_index, grasp].astype(np.int32),
                   keypoint_index=np.r_[targets.keypoint_index, -1].astype(np.int64),
                   targets=np.concatenate([targets.targets, path[:, None]], axis=1).astype(np.float32),
                   weights=np.c_[targets.weights, np.full(steps, weight)].astype(np.float32))


def cloth_video_motions(cfg, perception, view) -> list:
    """The embedded imaginer's ``CandidateMotion`` list for FoldCloth (``fold_motions``)."""
    from physflow.run.plush import GRIP_FLOOR, known_object, planning_model

    points, pitch, _ = known_object(perception)
    builder, params = planning_model(points, cfg.deformable, float(points[:, 2].min()), pitch, sheet=True)
    fold, perception.conditioning = video_fold(perception, view, points)
    anchor = perception.u.object_positions()  # the renderer's one read: where its tiles are drawn now
    return fold_motions(points, builder, params, fold, grip_height=perception.table_top() + GRIP_FLOOR,
                        anchor=anchor, grasp_radius=perception.u.grasp_radius, cfg_flow=cfg.flow, seed=cfg.seed)


def folded_target(view, perception, points: np.ndarray):
    """The selector's ``TargetRegion``: the towel's seen ``points`` (M,3) [m] folded about the
    perceived line (``towel_fold``), the moving half one seen thickness (their median height
    over the table) up."""
    from physflow.flow.select import TargetRegion
    from physflow.run.plush import known_object

    known, _, _ = known_object(perception)
    fold, _ = towel_fold(perception, view, known)
    thickness = float(np.median(points[:, 2])) - perception.table_top()
    return TargetRegion(fold.folded(points, max(thickness, 0.0)), radius=0.02)
