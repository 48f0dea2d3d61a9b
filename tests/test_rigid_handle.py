"""A drawer's bar handle from one side's view: its axis and its axis point recovered (against the
bar it was sampled from), and only grasps that come from the front across the bar kept."""

import numpy as np

from physflow.plan.rigid.grasp import Grasp
from physflow.plan.rigid.handle import bar_grasps, handle_cloud


def _seen_bar(axis_yaw: float, centre=(0.1, 0.0, 0.095), radius=0.008, length=0.12, seed=0):
    """Points and outward normals of the half of a horizontal bar that faces -x (the camera's
    side, the way the drawer is pulled), behind it a patch of the drawer's front 6 cm back."""
    rng = np.random.default_rng(seed)
    axis = np.array([-np.sin(axis_yaw), np.cos(axis_yaw), 0.0])
    out = np.array([-np.cos(axis_yaw), -np.sin(axis_yaw), 0.0])
    up = np.array([0.0, 0.0, 1.0])
    t, a = np.meshgrid(np.linspace(-length / 2, length / 2, 60), np.linspace(-np.pi / 2, np.pi / 2, 15))
    normals = np.cos(a.ravel())[:, None] * out + np.sin(a.ravel())[:, None] * up
    points = np.asarray(centre) + t.ravel()[:, None] * axis + radius * normals
    points += rng.normal(scale=0.0005, size=points.shape)
    s, z = np.meshgrid(np.linspace(-0.15, 0.15, 30), np.linspace(-0.04, 0.04, 9))
    front = np.asarray(centre) - 0.06 * out + s.ravel()[:, None] * axis + z.ravel()[:, None] * up
    return (np.vstack([points, front]), np.vstack([normals, np.tile(out, (len(front), 1))]), axis, out,
            np.asarray(centre))


def test_handle_cloud_finds_the_bar_and_its_axis():
    points, normals, axis, out, centre = _seen_bar(0.2)
    part, part_normals, bar = handle_cloud(points, normals, out)
    assert np.degrees(np.arccos(abs(bar @ axis))) < 1.0
    rel = part - centre
    off_axis = rel - np.outer(rel @ axis, axis)
    assert np.abs(np.linalg.norm(off_axis, axis=1) - 0.008).max() < 0.003  # the front patch is left out
    assert np.linalg.norm(off_axis.mean(axis=0)) < 0.0015  # the mirrored back puts the centre on the axis
    assert part_normals.shape == part.shape


def _grasp(approach) -> Grasp:
    pose = np.eye(4)
    pose[:3, 2] = np.asarray(approach) / np.linalg.norm(approach)  # approach along the TCP's z
    return Grasp(pose, pose, 0.02, 1.0, np.zeros((2, 3)))


def test_only_grasps_from_the_front_across_the_bar_are_kept():
    axis, pull = np.array([0.0, 1.0, 0.0]), np.array([-1.0, 0.0, 0.0])  # the bar along y, pulled to -x
    along = _grasp([0.3, 0.8, -0.5])          # 37 deg off the bar: between the fingertips
    front = _grasp([0.8, 0.0, -0.6])          # square to it, from the front, 37 deg down
    slanted = _grasp([0.7, 0.4, -0.6])        # 64 deg off the bar, 46 deg from against the pull
    above = _grasp([-0.1, 0.0, -1.0])         # from above, a little behind
    behind = _grasp([-0.8, 0.0, -0.6])
    kept = bar_grasps([along, front, above, slanted, behind], axis, pull, (0.0, 0.0, 1.0))
    assert kept == [front, slanted]
    assert bar_grasps([above, along], axis, pull, (0.0, 0.0, 1.0)) == [above, along]  # none kept: all
