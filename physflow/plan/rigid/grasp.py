"""Antipodal grasp proposals on an object's point cloud, without a network (Dex-Net/GPD style).

Pipeline: object points (from depth + mask + intrinsics) → voxel downsample → open3d normals
oriented towards the camera → optional symmetry completion of the unseen side (the cloud is
mirrored through the vertical axis of its top face; one camera sees at most half an object) →
contact pairs: a surface point p, a closing direction d inside the friction cone of −n(p), the
opposite contact q on the line p + s·d whose normal lies in the cone of +d → approach
directions sampled around d → finger-volume, palm, closing-region and table checks → scored.

Grasp frame (world): TCP at the midpoint of the contacts (on a contact for a fixed-jaw
gripper), ``approach`` a (unit, the direction
the gripper moves in), ``closing`` d (unit, finger motion), mapped onto each gripper's own TCP
axes by ``GripperModel``. Poses are (4,4) TCP → world; ``pose_in_object`` is relative to the
object frame (the cloud centroid, world-aligned) so that T_ee(t) = T_obj(t) · T_grasp.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from physflow.plan.rigid.grasp_collision import JawBoxes, feasible_approaches


class NoGraspError(RuntimeError):
    """No candidate passed the checks; the message says which check rejected most."""


@dataclass(frozen=True)
class SwingingJaw:
    """A jaw that pivots onto the fixed one, in TCP (approach a, closing d) coordinates [m, rad].

    pivot (a, d); the jaw is a slab ``length`` long from the pivot, between ``face`` and ``back``
    (signed offsets from its centre line; the face, the negative one, meets the object) and
    opened by ``open_angle`` (0 = closed, parallel to the approach axis).
    """

    pivot: tuple[float, float]
    length: float
    face: float
    back: float
    open_angle: float


@dataclass(frozen=True)
class GripperModel:
    """Parallel-jaw geometry in the TCP frame [m].

    approach_axis / closing_axis: the TCP-frame unit axes the gripper approaches along and the
    fingers close along. Fingers span ``finger_depth`` behind the TCP to ``finger_tip`` ahead of
    it along the approach, ``finger_thickness`` along closing, ``finger_breadth`` across; the
    palm is a box of ``palm_depth`` × (2·palm_half_width) × (2·palm_half_breadth) behind them.
    """

    name: str
    max_width: float
    approach_axis: tuple[float, float, float]
    closing_axis: tuple[float, float, float]
    finger_depth: float
    finger_tip: float
    finger_thickness: float
    finger_breadth: float
    palm_depth: float
    palm_half_width: float
    palm_half_breadth: float
    fixed_jaw: bool = False
    open_jaw_segment: tuple | None = None  # ((a0, d0), (a1, d1)) TCP coords of a swinging open jaw
    open_jaw_radius: float = 0.0
    swing: "SwingingJaw | None" = None

    @property
    def opening_centre(self) -> float:
        """Where the open jaws' midpoint lies along the closing axis from the TCP [m]: 0 for
        symmetric fingers; for a fixed jaw at the TCP (Spot) half the opening."""
        return self.max_width / 2 if self.fixed_jaw else 0.0

    def tcp_pose(self, center: np.ndarray, approach: np.ndarray, closing: np.ndarray) -> np.ndarray:
        """(4,4) TCP pose whose approach/closing axes point along the given world directions."""
        u, v = np.array(self.approach_axis, float), np.array(self.closing_axis, float)
        local = np.stack([u, v, np.cross(u, v)], axis=1)
        world = np.stack([approach, closing, np.cross(approach, closing)], axis=1)
        out = np.eye(4)
        out[:3, :3] = world @ local.T
        out[:3, 3] = center
        return out


# Franka hand: fingers from 0.0584 to ~0.113 m below the hand frame, TCP at 0.1034 (URDF).
PANDA_HAND = GripperModel("panda_hand", 0.08, (0, 0, 1), (0, 1, 0), finger_depth=0.045, finger_tip=0.01,
                          finger_thickness=0.02, finger_breadth=0.022, palm_depth=0.06,
                          palm_half_width=0.105, palm_half_breadth=0.035)
# Spot's jaws (robots/spot_urdf.py): 0.09 m long ahead of the wrist, TCP at mid-length, closing
# about the wrist's y axis onto the fixed lower jaw (at TCP z ≈ 0, the moving one opens to +z);
# ~0.07 m usable opening at the TCP.
SPOT_GRIPPER = GripperModel("spot_gripper", 0.085, (1, 0, 0), (0, 0, 1), finger_depth=0.05, finger_tip=0.04,
                            finger_thickness=0.02, finger_breadth=0.04, palm_depth=0.06,
                            palm_half_width=0.035, palm_half_breadth=0.035, fixed_jaw=True,
                            # pivot (0.11745, 0.01482) in the wrist, 0.09 m jaw opened by 1.2 rad
                            open_jaw_segment=((-0.0476, 0.0148), (-0.0150, 0.0987)), open_jaw_radius=0.015,
                            swing=SwingingJaw(pivot=(-0.04755, 0.01482), length=0.09, face=-0.0128, back=0.0072,
                                              open_angle=1.2))


@dataclass(frozen=True)
class Grasp:
    """pose (4,4) TCP → world; pose_in_object (4,4) TCP → object frame; width [m] between
    the contacts; score (higher is better); contacts (2,3) world [m]."""

    pose: np.ndarray
    pose_in_object: np.ndarray
    width: float
    score: float
    contacts: np.ndarray


def check_cloud(points, name: str) -> np.ndarray:
    """``points`` as a float (N >= 1, 3) array of finite values; else ValueError naming ``name``
    (an empty cloud, a wrong shape, or the rows holding NaN / inf)."""
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"{name}: expected an (N, 3) array of points [m], got shape {pts.shape}")
    if len(pts) == 0:
        raise ValueError(f"{name}: the cloud is empty (0 points)")
    bad = ~np.isfinite(pts).all(axis=1)
    if bad.any():
        raise ValueError(f"{name}: {int(bad.sum())} of {len(pts)} points are not finite (first at row "
                         f"{int(np.argmax(bad))}: {pts[np.argmax(bad)].tolist()})")
    return pts


def object_points_from_depth(depth: np.ndarray, mask: np.ndarray, K: np.ndarray,
                             cam_to_world: np.ndarray) -> np.ndarray:
    """World points (M,3) [m] of masked pixels with depth > 0. depth (H,W) [m] along the
    optical axis, K (3,3) pixels, cam_to_world (4,4) in OpenCV convention (z forward)."""
    depth = np.asarray(depth, dtype=np.float64)
    if depth.ndim != 2 or mask.shape != depth.shape:
        raise ValueError(f"depth (H,W) and mask must match; got {depth.shape} and {np.shape(mask)}")
    v, u = np.nonzero((depth > 0) & mask)
    if len(v) == 0:
        raise NoGraspError("the object mask has no pixels with valid depth: is the object in view?")
    z = depth[v, u]
    cam = np.stack([(u + 0.5 - K[0, 2]) * z / K[0, 0], (v + 0.5 - K[1, 2]) * z / K[1, 1], z], axis=1)
    return cam @ cam_to_world[:3, :3].T + cam_to_world[:3, 3]


def estimate_normals(points: np.ndarray, camera_position: np.ndarray, *, voxel: float = 0.004,
                     neighbours: int = 20) -> tuple[np.ndarray, np.ndarray]:
    """Voxel-downsampled points (M,3) and outward unit normals (M,3) facing the camera.

    ``points`` (N >= 1, 3) [m] must be finite and ``camera_position`` (3,) too (ValueError)."""
    import open3d as o3d

    points = check_cloud(points, "estimate_normals: points")
    camera = np.asarray(camera_position, dtype=np.float64)
    if camera.shape != (3,) or not np.isfinite(camera).all():
        raise ValueError(f"estimate_normals: camera_position must be 3 finite numbers [m], got {camera.tolist()}")
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    cloud = cloud.voxel_down_sample(voxel)
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(neighbours))
    cloud.orient_normals_towards_camera_location(camera)
    return np.asarray(cloud.points), np.asarray(cloud.normals)


def complete_by_symmetry(points: np.ndarray, normals: np.ndarray, *, top_band: float = 0.01):
    """Add the mirror image of the cloud through the vertical axis of its top face's centre.

    Returns (points, normals, axis_xy). Exact for boxes and cylinders standing upright, the
    shapes of physflow's rigid tasks; the unseen side of other shapes is only approximated.
    """
    points = check_cloud(points, "complete_by_symmetry: points")
    normals = check_cloud(normals, "complete_by_symmetry: normals")
    if normals.shape != points.shape:
        raise ValueError(f"complete_by_symmetry: normals {normals.shape} must match points {points.shape}")
    top = points[:, 2] >= points[:, 2].max() - top_band
    lo, hi = points[top, :2].min(axis=0), points[top, :2].max(axis=0)
    axis = 0.5 * (lo + hi)
    mirrored = points.copy()
    mirrored[:, :2] = 2 * axis - points[:, :2]
    m_normals = normals.copy()
    m_normals[:, :2] *= -1
    return np.vstack([points, mirrored]), np.vstack([normals, m_normals]), axis


def _perpendicular(d: np.ndarray) -> np.ndarray:
    helper = np.array([0.0, 0.0, 1.0]) if abs(d[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    p = np.cross(d, helper)
    return p / np.linalg.norm(p)


def sample_grasps(
    points: np.ndarray,
    normals: np.ndarray,
    gripper: GripperModel,
    *,
    table_height: float | None = None,
    table_clearance: float = 0.01,
    friction: float = 0.5,
    preferred_approach: np.ndarray = (0.0, 0.0, -1.0),
    contact_samples: int = 200,
    approach_samples: int = 12,
    min_points_between: int = 10,
    max_grasps: int = 20,
    seed: int = 0,
) -> list[Grasp]:
    """Antipodal grasps on a cloud with outward normals (world frame [m]), best first.

    friction: Coulomb μ; the cone half-angle is atan μ. preferred_approach: world direction the
    approach should follow (default top-down). Raises NoGraspError naming the dominant rejection,
    ValueError for an empty cloud, NaN / inf points or normals, or mismatched shapes.
    """
    from scipy.spatial import cKDTree

    pts = check_cloud(points, "sample_grasps: points")
    nrm = check_cloud(normals, "sample_grasps: normals")
    if nrm.shape != pts.shape:
        raise ValueError(f"sample_grasps: points and normals must both be (N,3); got {pts.shape}, {nrm.shape}")
    if len(pts) < min_points_between:
        raise NoGraspError(f"only {len(pts)} object points; need >= {min_points_between}")
    pref = np.asarray(preferred_approach, dtype=float)
    pref /= np.linalg.norm(pref)
    cone = np.arctan(friction)
    cos_cone = np.cos(cone)
    rng = np.random.default_rng(seed)
    tree = cKDTree(pts)
    centroid = pts.mean(axis=0)
    extent = np.linalg.norm(pts.max(axis=0) - pts.min(axis=0))
    g = gripper
    w_open = g.max_width
    jaws = JawBoxes.of(g)
    rejects = {"no antipodal contact": 0, "too wide": 0, "finger collision": 0, "palm collision": 0,
               "table collision": 0, "too few points between fingers": 0, "swinging jaw hits elsewhere": 0}
    found: list[Grasp] = []
    for i in rng.choice(len(pts), size=min(contact_samples, len(pts)), replace=False):
        p, n = pts[i], nrm[i]
        # Closing direction into the object, tilted inside the friction cone.
        tilt = rng.uniform(0, 0.5 * cone)
        perp = _perpendicular(n)
        phi = rng.uniform(0, 2 * np.pi)
        perp = np.cos(phi) * perp + np.sin(phi) * np.cross(n, perp)
        d = -np.cos(tilt) * n + np.sin(tilt) * perp
        near = tree.query_ball_point(p + d * (w_open / 2), r=w_open / 2 + 0.005)
        rel = pts[near] - p
        s = rel @ d
        off = np.linalg.norm(rel - s[:, None] * d, axis=1)
        ok = (s > 0.004) & (s <= w_open) & (off < 0.004) & (nrm[near] @ d > cos_cone)
        if not np.any(ok):
            rejects["no antipodal contact"] += 1
            continue
        for j in {int(np.argmin(np.where(ok, s, np.inf))), int(np.argmax(np.where(ok, s, -np.inf)))}:
            width = float(s[j])
            q = pts[near][j]
            if width > w_open - 0.01:
                rejects["too wide"] += 1
                continue
            axis_d = _refined_axis((q - p) / np.linalg.norm(q - p), p, q, pts, nrm, tree, cos_cone)
            antipodal = min(-(n @ axis_d), nrm[near][j] @ axis_d)
            b0 = _perpendicular(axis_d)
            b1 = np.cross(axis_d, b0)
            angles = np.linspace(0, 2 * np.pi, approach_samples, endpoint=False)
            approaches = np.cos(angles)[:, None] * b0 + np.sin(angles)[:, None] * b1  # (A,3)
            frames = np.stack([approaches, np.broadcast_to(axis_d, approaches.shape),
                               np.cross(approaches, axis_d)], axis=2)  # (A,3,3), columns a, d, b
            # The TCP. A fixed jaw's face sits 4 mm off its contact so it does not scrape the
            # surface; on a concave contact (inside a mug's rim) a flat jaw rests on the patch's
            # edges, further off: 7 and 10 mm are tried when 4 mm collides.
            for standoff in (0.004, 0.007, 0.010) if g.fixed_jaw else (None,):
                center = p - standoff * axis_d if g.fixed_jaw else 0.5 * (p + q)
                # Only points within the gripper's reach of the centre can collide with it.
                local_pts = pts[tree.query_ball_point(center, r=jaws.reach)] - center
                ok = feasible_approaches(jaws, np.einsum("mk,akc->amc", local_pts, frames), center, frames,
                                         far_contact=(q - center) @ axis_d, table_height=table_height,
                                         table_clearance=table_clearance, min_points_between=min_points_between,
                                         rejects=rejects)
                for a in approaches[ok]:
                    score = (1.0 * float(a @ pref) + 0.5 * antipodal
                             - 2.0 * np.linalg.norm(0.5 * (p + q) - centroid) / max(extent, 1e-6)
                             + 0.2 * (1 - width / w_open))
                    pose = g.tcp_pose(center, a, axis_d)
                    obj = np.eye(4)
                    obj[:3, 3] = centroid
                    found.append(Grasp(pose, np.linalg.inv(obj) @ pose, width, float(score), np.stack([p, q])))
                if ok.any():
                    break
    if not found:
        worst = max(rejects, key=rejects.get)
        raise NoGraspError(f"no grasp for the {g.name} (max width {g.max_width} m) on {len(pts)} points; "
                           f"most candidates failed '{worst}' ({rejects})")
    found.sort(key=lambda gr: -gr.score)
    return _non_duplicate(found, max_grasps)


def _refined_axis(axis_d, p, q, pts, nrm, tree, cos_cone, radius: float = 0.006, coherence: float = 0.95):
    """The closing axis along the mean normals of the two contact patches (within ``radius`` m).

    Parallel jaws turn the object until its faces lie flat on the pads, so a closing axis off the
    surface normal yaws the object in the hand by that angle; on a thin wall (a mug's rim) the
    chord p→q between two noisy points is a poor estimate of that normal. A patch whose normals
    disagree (mean resultant length < ``coherence``: an edge or corner) keeps the chord.
    """
    means = []
    for c in (p, q):
        n = nrm[tree.query_ball_point(c, r=radius)]
        mean = n.sum(axis=0) / max(len(n), 1)
        if np.linalg.norm(mean) < coherence:
            return axis_d
        means.append(mean / np.linalg.norm(mean))
    patch = means[1] - means[0]
    if np.linalg.norm(patch) < 1e-6:
        return axis_d
    patch /= np.linalg.norm(patch)
    return patch if patch @ axis_d > cos_cone else axis_d


def _non_duplicate(grasps: list[Grasp], count: int) -> list[Grasp]:
    """Keep the best of grasps closer than 1 cm and 15° apart."""
    kept: list[Grasp] = []
    for gr in grasps:
        if all(np.linalg.norm(gr.pose[:3, 3] - k.pose[:3, 3]) > 0.01
               or np.trace(gr.pose[:3, :3].T @ k.pose[:3, :3]) < 1 + 2 * np.cos(np.radians(15)) for k in kept):
            kept.append(gr)
        if len(kept) >= count:
            break
    return kept
