"""Antipodal grasps: geometry on synthetic clouds, and closing on a box and a cylinder in SAPIEN."""

from pathlib import Path

import numpy as np
import pytest

from physflow.plan.rigid.grasp import (
    PANDA_HAND, SPOT_GRIPPER, NoGraspError, complete_by_symmetry, estimate_normals,
    object_points_from_depth, sample_grasps,
)

EYE = np.array([0.85, -0.35, 0.45])


def _camera(eye, target, width=160, height=120, fov=0.8):
    """Pinhole K and an OpenCV cam_to_world (x right, y down, z forward) looking at target."""
    fwd = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    cam_to_world = np.eye(4)
    cam_to_world[:3, :3] = np.stack([right, down, fwd], axis=1)
    cam_to_world[:3, 3] = eye
    f = 0.5 * height / np.tan(fov / 2)
    K = np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1.0]])
    return K, cam_to_world, (height, width)


def _render_depth(mesh, K, cam_to_world, shape):
    """Exact depth (H,W) [m] and mask of a trimesh seen through a pinhole camera (ray casting)."""
    h, w = shape
    v, u = np.mgrid[0:h, 0:w]
    rays_cam = np.stack([(u + 0.5 - K[0, 2]) / K[0, 0], (v + 0.5 - K[1, 2]) / K[1, 1], np.ones_like(u, float)], -1)
    dirs = rays_cam.reshape(-1, 3) @ cam_to_world[:3, :3].T
    origins = np.broadcast_to(cam_to_world[:3, 3], dirs.shape)
    locs, ray_idx, _ = mesh.ray.intersects_location(origins, dirs / np.linalg.norm(dirs, axis=1, keepdims=True),
                                                    multiple_hits=False)
    depth = np.zeros(h * w)
    depth[ray_idx] = (locs - cam_to_world[:3, 3]) @ cam_to_world[:3, 2]
    depth = depth.reshape(h, w)
    return depth, depth > 0


def _observed_cloud(mesh):
    target = mesh.bounds.mean(axis=0)
    K, c2w, shape = _camera(EYE, target)
    depth, mask = _render_depth(mesh, K, c2w, shape)
    pts = object_points_from_depth(depth, mask, K, c2w)
    pts, nrm = estimate_normals(pts, EYE)
    return complete_by_symmetry(pts, nrm)[:2]


def _box(half, center):
    import trimesh

    m = trimesh.creation.box(extents=2 * np.asarray(half))
    m.apply_translation(center)
    return m


def _cylinder(radius, height, center):
    import trimesh

    m = trimesh.creation.cylinder(radius=radius, height=height, sections=48)
    m.apply_translation(center)
    return m


def test_depth_backprojection_is_on_the_surface():
    mesh = _box([0.025, 0.03, 0.04], [0.5, 0.0, 0.04])
    K, c2w, shape = _camera(EYE, np.array([0.5, 0, 0.04]))
    depth, mask = _render_depth(mesh, K, c2w, shape)
    pts = object_points_from_depth(depth, mask, K, c2w)
    assert len(pts) > 100
    assert np.abs(mesh.nearest.signed_distance(pts)).max() < 1e-6


def test_box_grasp_is_antipodal_across_a_face_pair():
    half = np.array([0.025, 0.03, 0.04])
    pts, nrm = _observed_cloud(_box(half, [0.5, 0.0, 0.04]))
    grasps = sample_grasps(pts, nrm, PANDA_HAND, table_height=0.0, seed=0)
    best = grasps[0]
    assert [g.score for g in grasps] == sorted([g.score for g in grasps], reverse=True)
    # Width equals one of the box's widths; the contacts' normals oppose along the closing axis.
    assert min(abs(best.width - 2 * half[0]), abs(best.width - 2 * half[1])) < 0.006
    closing = best.pose[:3, 1]  # Panda closes along TCP y
    assert abs(closing @ (best.contacts[1] - best.contacts[0])) / best.width > 0.95
    # Top-down preferred, and the fingertips stay above the table.
    assert best.pose[:3, 2] @ np.array([0, 0, -1.0]) > 0.9
    assert best.pose[2, 3] - PANDA_HAND.finger_tip > 0.0


def test_spot_gripper_frame_uses_its_axes():
    pts, nrm = _observed_cloud(_cylinder(0.025, 0.1, [0.6, 0.1, 0.05]))
    best = sample_grasps(pts, nrm, SPOT_GRIPPER, table_height=0.0, seed=1)[0]
    assert best.width <= SPOT_GRIPPER.max_width
    assert abs(best.width - 0.05) < 0.008
    # Spot approaches along TCP x and closes along TCP z.
    assert abs(best.pose[:3, 2] @ (best.contacts[1] - best.contacts[0])) / best.width > 0.95


def test_object_wider_than_gripper_fails_with_reason():
    pts, nrm = _observed_cloud(_box([0.08, 0.08, 0.04], [0.5, 0.0, 0.04]))
    with pytest.raises(NoGraspError, match="max width 0.08"):
        sample_grasps(pts, nrm, PANDA_HAND, table_height=0.0, contact_samples=60)


def _hand_qpos(tcp_pose, opening):
    """Joint values of ManiSkill's floating Panda gripper (x, y, z, rx, ry, rz, fingers)."""
    from scipy.spatial.transform import Rotation

    rot = tcp_pose[:3, :3]
    hand = tcp_pose[:3, 3] - rot[:, 2] * 0.1034  # TCP is 0.1034 m along the hand's z
    return np.concatenate([hand, Rotation.from_matrix(rot).as_euler("XYZ"), [opening, opening]])


def _grasp_in_sapien(shape: str):
    import sapien
    from mani_skill import ASSET_DIR  # noqa: F401  (makes sure mani_skill's assets are present)

    from physflow.robots.panda import panda_urdf_path

    if shape == "box":
        half = [0.025, 0.03, 0.04]
        mesh = _box(half, [0.5, 0.0, 0.04])
    else:
        mesh = _cylinder(0.025, 0.10, [0.5, 0.0, 0.05])
    pts, nrm = _observed_cloud(mesh)
    grasp = sample_grasps(pts, nrm, PANDA_HAND, table_height=0.0, seed=0)[0]

    scene = sapien.Scene()
    scene.set_timestep(1 / 240)
    mat = sapien.physx.PhysxMaterial(1.0, 1.0, 0.0)
    scene.add_ground(0.0, material=mat)
    builder = scene.create_actor_builder()
    if shape == "box":
        builder.add_box_collision(half_size=half, material=mat)
        z = 0.04
    else:
        # SAPIEN's cylinder runs along x; rotate it upright.
        builder.add_cylinder_collision(sapien.Pose(q=[0.7071068, 0, 0.7071068, 0]), radius=0.025,
                                       half_length=0.05, material=mat)
        z = 0.05
    builder.set_mass_and_inertia(0.2, sapien.Pose(), [1e-4, 1e-4, 1e-4])
    obj = builder.build(name=shape)
    obj.set_pose(sapien.Pose([0.5, 0.0, z]))
    loader = scene.create_urdf_loader()
    loader.fix_root_link = True
    urdf = Path(panda_urdf_path()).parent / "panda_v2_gripper.urdf"
    hand = loader.load(str(urdf))
    for link in hand.get_links():
        link.disable_gravity = True
    joints = hand.get_active_joints()
    for j in joints[:6]:
        j.set_drive_property(stiffness=2e4, damping=2e3, force_limit=500)
    for j in joints[6:]:
        j.set_drive_property(stiffness=1e3, damping=1e2, force_limit=40)
    pre = grasp.pose.copy()
    pre[:3, 3] -= 0.10 * grasp.pose[:3, 2]
    hand.set_qpos(_hand_qpos(pre, 0.04))

    def drive(q, steps):
        for j, v in zip(joints, q):
            j.set_drive_target(float(v))
        for _ in range(steps):
            scene.step()

    for a in np.linspace(0, 1, 20):
        step_pose = pre.copy()
        step_pose[:3, 3] = (1 - a) * pre[:3, 3] + a * grasp.pose[:3, 3]
        drive(_hand_qpos(step_pose, 0.04), 8)
    drive(_hand_qpos(grasp.pose, 0.0), 150)
    fingers = hand.get_qpos()[6:]
    lifted = grasp.pose.copy()
    lifted[:3, 3] += [0, 0, 0.10]
    for a in np.linspace(0, 1, 20):
        step_pose = grasp.pose.copy()
        step_pose[:3, 3] = (1 - a) * grasp.pose[:3, 3] + a * lifted[:3, 3]
        drive(_hand_qpos(step_pose, 0.0), 8)
    drive(_hand_qpos(lifted, 0.0), 60)
    return grasp, fingers, obj.get_pose().p[2] - z


@pytest.mark.parametrize("shape", ["box", "cylinder"])
def test_chosen_grasp_closes_on_object_and_lifts_it(shape):
    grasp, fingers, rise = _grasp_in_sapien(shape)
    # The fingers stopped on the object (opening ≈ contact width), not closed on air.
    assert abs(fingers.sum() - grasp.width) < 0.008, (fingers, grasp.width)
    assert rise > 0.08


def test_swinging_jaw_first_contact_is_the_farthest_point_on_its_arc():
    from physflow.plan.rigid.grasp_collision import swing_first_contact as _swing_first_contact

    jaw = SPOT_GRIPPER.swing
    # (approach, closing, breadth) in TCP coordinates: two points on the jaw's sweep at one depth;
    # closing from its open angle, the jaw meets the one farther from the fixed jaw first.
    pts = np.array([[[0.0, 0.05, 0.0], [0.0, 0.03, 0.0]]])
    assert _swing_first_contact(pts, jaw, 0.02)[0] == pytest.approx(0.05)
    # beyond the jaw's length from the pivot, or beside it across: never touched
    pivot = np.array(jaw.pivot)
    far = pivot + 1.3 * jaw.length * np.array([1.0, 0.1])
    out = np.array([[[far[0], far[1], 0.0], [0.0, 0.04, 0.05]]])
    assert np.isinf(_swing_first_contact(out, jaw, 0.02)[0])


def _open_cup(r_out: float, r_in: float):
    import trimesh

    outer = trimesh.creation.cylinder(radius=r_out, height=0.085, sections=48)
    inner = trimesh.creation.cylinder(radius=r_in, height=0.085, sections=48)
    inner.apply_translation([0, 0, 0.008])
    if not trimesh.boolean.engines_available:
        pytest.skip("no trimesh boolean engine")
    cup = outer.difference(inner)
    cup.apply_translation([0.5, 0.0, 0.0425])
    return cup


def test_spot_grasps_enclose_a_cup_it_spans_and_take_the_rim_of_one_it_cannot():
    """Spot's opening (0.085 m at the jaw tip) takes the whole 68 mm cup: those grasps rank first.
    The 80 mm mug is too wide: its grasps are on the rim, the fixed jaw inside (the swinging one
    outside, where it sweeps over nothing), standing off the concave inner wall so that the flat
    jaw's edges clear it (a 4 cm jaw in a 34 mm radius: 6.5 mm sagitta)."""
    pts, nrm = _observed_cloud(_open_cup(0.034, 0.029))
    grasps = sample_grasps(pts, nrm, SPOT_GRIPPER, table_height=0.0, seed=0)
    assert all(g.width > 0.06 for g in grasps[:5]), [round(g.width, 3) for g in grasps]
    pts, nrm = _observed_cloud(_open_cup(0.040, 0.034))
    grasps = sample_grasps(pts, nrm, SPOT_GRIPPER, table_height=0.0, seed=0)
    assert grasps and all(g.width < 0.01 for g in grasps), [round(g.width, 3) for g in grasps]
    for g in grasps:
        radii = np.linalg.norm(g.contacts[:, :2] - [0.5, 0.0], axis=1)
        assert radii[0] == pytest.approx(0.034, abs=0.003) and radii[1] == pytest.approx(0.040, abs=0.003)
        tcp_radius = np.linalg.norm(g.pose[:2, 3] - [0.5, 0.0])
        assert tcp_radius < 0.034 - 0.006  # the fixed jaw stands off the inner wall
        approach = g.pose[:3, :3] @ np.array(SPOT_GRIPPER.approach_axis, float)
        assert approach[2] < -0.9  # from above, over the rim
