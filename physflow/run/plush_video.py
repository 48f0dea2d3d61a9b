"""The imagined videos of PlushToBin: one hand lifting the toy over the bin's wall and setting it in.

``plush_motions`` simulates the planning twin (``physflow.run.plush.planning_model``) from the
toy as the robot perceives it, held at its top by one gripper along ``carry_path``: up until the
toy's lowest point clears the bin's wall, across to above the bin's centre, down until it is just
above the bin's floor, then let go and left to settle. Natural variations: how high it is
carried and where over the bin it is set down (within ``SET_DOWN_SPREAD``). Where the bin is and
how tall its wall stands is the goal the video is conditioned on: the perceived bin (its
cluster's footprint centre and top, ``physflow.run.perception.Perception.target_cluster``), or
with ``oracle.video_goal`` the task's true bin.

The embedded renderer draws each frame in the simulator's scene with the env's own beads, one
per plant particle, moved with the twin (``skinned``: each bead follows the mean displacement of
its nearest twin particles): where it draws them in the first frame is where the toy is, its one
read of the scene (as the rigid tasks' ``Perception.render_anchor``); the motion itself comes
from the twin and the goal only. Units: m, s.
"""

from __future__ import annotations

import numpy as np

CLEARANCE = (0.02, 0.04)  # m the toy's lowest point passes over the wall (uniform per candidate)
RISE_SHARE = 0.25  # of the way across, the toy is up at its carrying height (its edge reaches the wall later)
SET_DOWN_SPREAD = 0.01  # m: where over the bin's centre it is let go (uniform in a square)
ABOVE_FLOOR = 0.01  # m the toy's lowest particle is let go above the floor
SETTLE = 0.2  # share of the video after the release: the toy at rest in the bin
GRASP_DEPTH = 0.015  # m: the pinch point below the top particle it grasps
SKIN_NEIGHBOURS = 4


def grasp_particle(points: np.ndarray) -> int:
    """The particle of ``points`` (N,3) [m] a top-down grasp holds: the highest within 2 cm (in
    xy) of the toy's xy centroid (its body, not an ear's tip off to one side)."""
    pts = np.asarray(points, float)
    near = np.linalg.norm(pts[:, :2] - pts[:, :2].mean(axis=0), axis=1) <= 0.02
    index = np.nonzero(near)[0] if near.any() else np.arange(len(pts))
    return int(index[np.argmax(pts[index, 2])])


def carry_path(start: np.ndarray, goal_xy, *, wall_top: float, floor: float, clearance: float,
               frames: int) -> np.ndarray:
    """(frames, 3) [m] the pinch point's path: from ``GRASP_DEPTH`` below the grasped top particle
    of the toy ``start`` (N,3), up until its lowest point is ``clearance`` over ``wall_top``
    (reached ``RISE_SHARE`` of the way across), across to ``goal_xy`` (2,), down until its lowest point is ``ABOVE_FLOOR`` over ``floor``,
    then still (the last ``SETTLE`` share of the frames); a cosine speed profile along the path's
    length."""
    start = np.asarray(start, float)
    top = start[grasp_particle(start)]
    grip = top - [0.0, 0.0, GRASP_DEPTH]
    hang = grip[2] - start[:, 2].min()  # the toy below the pinch point, as it rests
    high = max(wall_top + clearance + hang, grip[2])
    low = floor + ABOVE_FLOOR + hang
    up = grip[:2] + RISE_SHARE * (np.asarray(goal_xy, float) - grip[:2])
    corners = np.array([grip, [up[0], up[1], high], [goal_xy[0], goal_xy[1], high], [goal_xy[0], goal_xy[1], low]])
    return profiled(corners, frames)


def moving_frames(frames: int) -> int:
    """How many of ``frames`` move before the let-go (the last ``SETTLE`` share is still)."""
    return max(2, int(round(frames * (1.0 - SETTLE))))


def profiled(corners: np.ndarray, frames: int) -> np.ndarray:
    """(frames, 3) [m] along the polyline ``corners`` (K,3) [m] with a cosine speed profile over
    its length in the first ``moving_frames(frames)``, then still at its end."""
    corners = np.asarray(corners, float)
    arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(corners, axis=0), axis=1))]
    moving = moving_frames(frames)
    tau = np.linspace(0.0, 1.0, moving)
    s = (0.5 - 0.5 * np.cos(np.pi * tau)) * arc[-1]
    path = np.stack([np.interp(s, arc, corners[:, k]) for k in range(3)], axis=1)
    return np.concatenate([path, np.repeat(path[-1:], frames - moving, axis=0)])


def carried(builder, params, path: np.ndarray, release_at: int, grasp_radius: float) -> np.ndarray:
    """(T, N, 3) [m] the twin of ``builder`` grasped at ``path[0]`` and drawn along ``path`` (T,3),
    one model frame per entry, let go at frame ``release_at``."""
    from physflow.plan.deformable.gripper import GripperSpec
    from physflow.plan.deformable.rope_rollout import GrippedRope

    plant = GrippedRope(builder, worlds=1, params=params, frames_per_step=1,
                        gripper=GripperSpec(half_size=0.01, grasp_radius=grasp_radius))
    plant.grasp_at(np.asarray(path[0], float))
    out = [plant.observe().positions]
    for t, delta in enumerate(np.diff(path, axis=0), start=1):
        if t == release_at:
            plant.release()
        plant.apply(delta)
        out.append(plant.observe().positions)
    return np.asarray(out)


def skinned(anchor: np.ndarray, twin: np.ndarray, k: int = SKIN_NEIGHBOURS) -> np.ndarray:
    """(T, B, 3) [m] beads at ``anchor`` (B,3) moved with the twin's motion ``twin`` (T,N,3): each
    by the inverse-distance mean displacement of its ``k`` nearest twin particles at t = 0."""
    from scipy.spatial import cKDTree

    anchor, twin = np.asarray(anchor, float), np.asarray(twin, float)
    k = min(int(k), twin.shape[1])
    dist, idx = cKDTree(twin[0]).query(anchor, k=k)
    dist, idx = dist.reshape(len(anchor), k), idx.reshape(len(anchor), k)
    w = 1.0 / np.maximum(dist, 1e-4)
    w /= w.sum(axis=1, keepdims=True)
    moved = twin - twin[:1]
    return anchor[None] + np.einsum("bk,tbkd->tbd", w, moved[:, idx])


def carry_motions(builder, params, make_path, *, anchor: np.ndarray, grasp_radius: float, cfg_flow,
                  rng: np.random.Generator) -> list:
    """``CandidateMotion`` list: ``cfg_flow.candidates`` natural motions of the twin (``builder``,
    ``params`` its planning ``SimParams``) held along ``make_path(frames)`` ((frames, 3) [m], one
    model frame each, drawing its variation from ``rng``), let go after ``moving_frames(frames)``,
    drawn with the beads at ``anchor`` (B,3) (``skinned``); then ``cfg_flow.implausible`` kinds
    made from the first (``physflow.run.rope_video.implausible_motions``)."""
    from physflow.flow.candidates import CandidateMotion
    from physflow.run.rope_video import implausible_motions

    duration = (cfg_flow.frame_count - 1) / cfg_flow.fps
    frames = max(2, int(round(duration / params.frame_dt))) + 1
    idx = np.round(np.linspace(0, frames - 1, cfg_flow.frame_count)).astype(int)
    motions = []
    for i in range(cfg_flow.candidates):
        twin = carried(builder, params, make_path(frames), moving_frames(frames), grasp_radius)
        motions.append(CandidateMotion(f"natural-{i}", True, particles=skinned(anchor, twin[idx])))
    return motions + implausible_motions(motions[0].particles, cfg_flow.implausible, rng)


def plush_motions(start: np.ndarray, builder, params, goal_xy, *, wall_top: float, floor: float, anchor: np.ndarray,
                  grasp_radius: float, cfg_flow, seed: int) -> list:
    """``carry_motions``' natural carries of the twin (``builder`` at ``start`` (N,3) [m],
    ``params`` its planning ``SimParams``) into the bin at ``goal_xy`` (2,) [m] whose wall stands
    up to ``wall_top`` [m] on the floor ``floor`` [m], drawn with the beads at ``anchor`` (B,3)."""
    rng = np.random.default_rng([int(seed), 53])

    def make_path(frames: int) -> np.ndarray:
        goal = np.asarray(goal_xy, float) + rng.uniform(-SET_DOWN_SPREAD, SET_DOWN_SPREAD, 2)
        return carry_path(start, goal, wall_top=wall_top, floor=floor, clearance=float(rng.uniform(*CLEARANCE)),
                          frames=frames)

    return carry_motions(builder, params, make_path, anchor=anchor, grasp_radius=grasp_radius, cfg_flow=cfg_flow,
                         rng=rng)
