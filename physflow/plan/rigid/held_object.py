"""The held object as collision geometry: points on the convex hull of its perceived cloud, as
zero-radius spheres on the TCP link, so the follow keeps the object (not only the arm) clear of
the table and obstacles.

The points are drawn from the hull's vertices and points sampled on its faces: first its
support points in 26 directions about the cloud's principal axes (a box's corners, edges and
faces: where a flat obstacle touches first), then by farthest-point sampling. The hull
contains the object, so no point lies inside it; between the points a face is represented
only to the sampling's spacing, which the
margin (``RigidExecutorSettings.held_object_margin``) partly covers.

During the follow the object starts on its support and may end in contact with its goal (set
down on the table, in the board's hole, on the peg): the flow puts it there on purpose. So
``held_margins`` leaves the obstacles it touches unchecked over the leading and trailing
stretches of steps where the object, carried exactly along the flow, is closer than the
margin to one (as the arm's spheres skip the goal boxes; "not deeper than the flow" is no
constraint inside a box, whose nearest face flips); everywhere else the full margin holds, so
a flow that carries the object through an obstacle on the way is avoided, or reported as not
trackable.
"""

from __future__ import annotations

import numpy as np

from physflow.plan.rigid.collision import Obstacles, RobotSpheres
from physflow.plan.rigid.packed_obstacles import PackedObstacles


def observed_cloud(obs) -> np.ndarray:
    """The object's points (N,3) world in an ``ExecutorObservation``, symmetry-completed (the
    hidden back mirrored, as the grasp sampler sees it)."""
    from physflow.plan.rigid.grasp import complete_by_symmetry, object_points_from_depth

    pts = object_points_from_depth(obs.depth, obs.object_mask, obs.K, obs.cam_to_world)
    return complete_by_symmetry(pts, np.zeros_like(pts))[0]


def cloud_box(points: np.ndarray, transform: np.ndarray):
    """The world AABB of ``points`` (N,3) as a box (centre, rotation, half extents ≥ 5 mm) in the
    frame ``transform`` (4,4) maps world points into."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    centre = transform[:3, :3] @ (0.5 * (lo + hi)) + transform[:3, 3]
    return centre, transform[:3, :3], np.maximum(0.5 * (hi - lo), 0.005)


def held_object_points(points: np.ndarray, *, count: int = 32, seed: int = 0) -> np.ndarray:
    """``count`` points (count,3) [m] on the hull of ``points`` (N,3) [m], in their frame (the
    choice does not depend on it). Raises ValueError on a cloud that spans no volume (fewer than
    4 points, or flat)."""
    from scipy.spatial import ConvexHull, QhullError

    local = np.asarray(points, float).reshape(-1, 3)
    if len(local) < 4:
        raise ValueError(f"held_object_points: need >= 4 object points; got {len(local)}")
    try:
        hull = ConvexHull(local)
    except QhullError as err:
        raise ValueError(f"held_object_points: the object cloud spans no volume ({len(local)} points)") from err
    # Points on the hull's faces, area-weighted (uniform barycentric draws).
    tri = local[hull.simplices]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    rng = np.random.default_rng(seed)
    face = rng.choice(len(tri), size=1000, p=area / area.sum())
    u, v = rng.random((2, 1000))
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    on_faces = tri[face, 0] + u[:, None] * (tri[face, 1] - tri[face, 0]) + v[:, None] * (tri[face, 2] - tri[face, 0])
    cand = np.vstack([local[hull.vertices], on_faces])
    # First the hull's support points in 26 directions about the cloud's principal axes (a box's
    # corners, edge and face extremes: where a flat obstacle meets it first), then the points
    # farthest from those chosen.
    centred = local - local.mean(axis=0)
    axes = np.linalg.svd(centred, full_matrices=False)[2]
    grid = np.array([d for d in np.ndindex(3, 3, 3) if d != (1, 1, 1)], float) - 1.0
    chosen = list(dict.fromkeys(np.argmax(cand @ (grid @ axes).T, axis=0).tolist()))[:count]
    dist = np.linalg.norm(cand[:, None] - cand[chosen][None], axis=-1).min(axis=1)
    while len(chosen) < min(count, len(cand)):
        chosen.append(int(np.argmax(dist)))
        dist = np.minimum(dist, np.linalg.norm(cand - cand[chosen[-1]], axis=1))
    return cand[chosen]


def held_object_spheres(points: np.ndarray, grasp_pose: np.ndarray, tip_link: str) -> RobotSpheres:
    """The held object's points (K,3) [m], world (``held_object_points``), as zero-radius spheres
    on ``tip_link`` for the TCP at ``grasp_pose`` (4,4) world: centres in the TCP frame."""
    inv = np.linalg.inv(np.asarray(grasp_pose, float))
    centres = np.asarray(points, float) @ inv[:3, :3].T + inv[:3, 3]
    return RobotSpheres(tuple([tip_link] * len(centres)), centres, np.zeros(len(centres)))


def held_margins(spheres: RobotSpheres, targets: np.ndarray, obstacles: Obstacles, *, margin: float) -> np.ndarray:
    """(T,A,O) margins [m] of the held spheres for a follow along TCP ``targets`` (T,4,4), base
    frame (see the module docstring): ``margin``, and −inf (unchecked) for an obstacle the
    object, carried exactly along the flow, is within ``margin`` of during the leading and the
    trailing steps at which it is within ``margin`` of any."""
    targets = np.asarray(targets, float)
    packed = PackedObstacles(obstacles)
    T = len(targets)
    out = np.full((T, len(spheres), len(packed)), float(margin))
    if not len(packed) or not len(spheres):
        return out
    centres = np.einsum("tij,aj->tai", targets[:, :3, :3], spheres.centers) + targets[:, None, :3, 3]
    touching = (packed.distances(centres) - spheres.radii[None, :, None]).min(axis=1) < margin  # (T,O)
    near = touching.any(axis=1)
    lead = T if near.all() else int(np.argmin(near))
    trail = 0 if near.all() else int(np.argmin(near[::-1]))
    for steps in (slice(0, lead), slice(T - trail, T)):
        out[steps] = np.where(touching[steps][:, None, :], -np.inf, margin)
    return out


def moved_in_hand(spheres: RobotSpheres, transform: np.ndarray) -> RobotSpheres:
    """The held spheres after the object moved by ``transform`` (4,4) in the TCP frame (a grasp
    that pushed it, an in-hand slip seen at a checkpoint)."""
    transform = np.asarray(transform, float)
    centres = spheres.centers @ transform[:3, :3].T + transform[:3, 3]
    return RobotSpheres(spheres.links, centres, spheres.radii)
