"""The imagined rope videos of RopeToShape: one hand laying the rope into the stated letter.

``shape_motions`` is the planning model (``physflow.run.rope.planning_model``) through the
rope's start, its far end drawn along the stated shape's laying path
(``physflow.tasks.rope_shapes.PlacedShape.leader``: a swing round to each next leg's line and
a pull back along it, the fold rolling while friction holds the rest) by one gripper
(``physflow.plan.deformable.rope_model.pulled_along``): a motion one gripper can reproduce,
which ends near the stated shape (on the planning chain over 6 placements, mean distance to
the curve 12-15 mm for the U, 19-27 mm for the S: its folds are tighter than the letter's). Natural variations: how high the end is carried. The goal is the
shape the task states (``RopeToShapeEnv.placed_shape``), not simulator state; the start is
the rope's particles or its perceived centreline, as StraightenRope's pulls.
"""

from __future__ import annotations

import numpy as np

from physflow.run.rope import planning_model
from physflow.run.rope_video import FLOW_OVERHANG, implausible_motions

LIFT = (0.01, 0.03)  # m the end is carried above the table (uniform per candidate)
RAMP = 0.1  # share of the motion over which the end rises at its start (and lowers at its end)


def leader_end(start: np.ndarray, shape) -> int:
    """The end (0 or N - 1) of the rope ``start`` (N, 3) [m] nearer the stated shape's
    laying path's start (the far end of its first leg's line): the end that is drawn."""
    first = shape.leader(0.0)[0]
    return 0 if np.linalg.norm(start[0] - first) < np.linalg.norm(start[-1] - first) else len(start) - 1


def grip_path(start: np.ndarray, shape, end: int, *, swing_out: float, lift: float, frames: int) -> np.ndarray:
    """(frames, 3) [m] the TCP positions of one laying: the shape's laying path, its start moved
    to the grasp point (``FLOW_OVERHANG`` beyond the drawn ``end`` of ``start`` (N, 3)) and the
    move faded out along the path, travelled with a cosine speed profile, the end carried
    ``lift`` m up after a ``RAMP`` rise and set down on the path's end."""
    path = shape.leader(swing_out)
    inner = start[1] if end == 0 else start[-2]
    out = start[end, :2] - inner[:2]
    grasp = np.r_[start[end, :2] + FLOW_OVERHANG * out / max(np.linalg.norm(out), 1e-9), start[end, 2]]
    arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(path[:, :2], axis=0), axis=1))]
    fade = 1.0 - arc / arc[-1]
    path = path + fade[:, None] * (grasp - path[0])
    tau = np.linspace(0.0, 1.0, frames)
    s = (0.5 - 0.5 * np.cos(np.pi * tau)) * arc[-1]
    xy = np.c_[np.interp(s, arc, path[:, 0]), np.interp(s, arc, path[:, 1])]
    up = lift * np.clip(np.minimum(tau, 1.0 - tau) / RAMP, 0.0, 1.0)
    return np.c_[xy, np.interp(s, arc, path[:, 2]) + up]


def shape_motions(shape, cfg_flow, cfg_deform, seed: int, start: np.ndarray) -> list:
    """``CandidateMotion`` list: the planning rope through ``start`` (N, 3) [m] laid into the
    stated ``shape`` (a ``PlacedShape``), ``cfg_flow.candidates`` variations of the carrying
    height, then ``cfg_flow.implausible`` kinds made from the first."""
    from physflow.flow.candidates import CandidateMotion
    from physflow.plan.deformable.rope_model import pulled_along
    from physflow.plan.deformable.rope_rollout import GrippedRope
    from physflow.tasks.rope_shapes import SWING_OUT

    start = np.asarray(start, float)
    builder, params = planning_model(start, cfg_deform, float(start[:, 2].min()))
    rng = np.random.default_rng(seed)
    duration = (cfg_flow.frame_count - 1) / cfg_flow.fps
    frames = max(2, int(round(duration / params.frame_dt))) + 1
    end = leader_end(start, shape)
    motions = []
    for i in range(cfg_flow.candidates):
        tcp = grip_path(start, shape, end, swing_out=SWING_OUT, lift=float(rng.uniform(*LIFT)), frames=frames)
        positions = pulled_along(GrippedRope(builder, worlds=1, params=params, frames_per_step=1), tcp)
        idx = np.round(np.linspace(0, len(positions) - 1, cfg_flow.frame_count)).astype(int)
        motions.append(CandidateMotion(f"natural-{i}", True, particles=positions[idx].astype(np.float64)))
    return motions + implausible_motions(motions[0].particles, cfg_flow.implausible, rng)
