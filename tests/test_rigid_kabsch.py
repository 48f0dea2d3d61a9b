"""Kabsch/Umeyama/RANSAC recover known rigid motions from flows."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from physflow.plan.rigid.kabsch import DegenerateFlowError, kabsch, poses_from_flow, ransac_kabsch, translations_from_flow


def _rot_err_deg(a, b):
    return np.degrees(Rotation.from_matrix(a.T @ b).magnitude())


def _synthetic_flow(seed, n_frames=12, n_points=120, noise=0.001, outlier_frac=0.3):
    """Points on a 10 cm box moving along a random SE(3) path; outliers are random tracks."""
    rng = np.random.default_rng(seed)
    base = rng.uniform(-0.05, 0.05, size=(n_points, 3)) + np.array([0.5, 0.0, 0.1])
    rotvecs = np.linspace(0, 1, n_frames)[:, None] * rng.normal(size=3) * 0.6
    shifts = np.linspace(0, 1, n_frames)[:, None] * rng.uniform(-0.2, 0.2, size=3)
    poses = np.tile(np.eye(4), (n_frames, 1, 1))
    centre = base.mean(axis=0)
    for t in range(n_frames):
        rot = Rotation.from_rotvec(rotvecs[t]).as_matrix()
        poses[t, :3, :3] = rot
        poses[t, :3, 3] = centre + shifts[t] - rot @ centre
    pts = np.einsum("tij,kj->tki", poses[:, :3, :3], base) + poses[:, None, :3, 3]
    pts += rng.normal(scale=noise, size=pts.shape)
    outliers = rng.random(n_points) < outlier_frac
    # Outlier tracks wander on their own (e.g. tracker jumped to the background).
    walk = np.cumsum(rng.normal(scale=0.02, size=(n_frames, n_points, 3)), axis=0)
    pts[:, outliers] += walk[:, outliers]
    visible = rng.random((n_frames, n_points)) > 0.1
    visible[0] = True
    return pts, visible, poses


def test_kabsch_exact_motion_and_reflection_fix():
    rng = np.random.default_rng(1)
    src = rng.normal(size=(30, 3))
    rot = Rotation.random(random_state=2).as_matrix()
    tgt = src @ rot.T + np.array([0.1, -0.2, 0.3])
    fit = kabsch(src, tgt)
    assert np.allclose(fit.rotation, rot, atol=1e-9)
    assert np.allclose(fit.translation, [0.1, -0.2, 0.3], atol=1e-9)
    assert fit.scale == pytest.approx(1.0, abs=1e-9)
    # A mirrored target: the best proper rotation, never a reflection.
    mirrored = tgt * np.array([1.0, 1.0, -1.0])
    fit_m = kabsch(src, mirrored)
    assert np.linalg.det(fit_m.rotation) == pytest.approx(1.0)


def test_umeyama_scale_flags_depth_drift():
    rng = np.random.default_rng(3)
    src = rng.normal(size=(50, 3))
    fit = kabsch(src, 1.1 * src)
    assert fit.scale == pytest.approx(1.1, rel=1e-9)


def test_weights_ignore_zero_weight_points():
    rng = np.random.default_rng(4)
    src = rng.normal(size=(20, 3))
    tgt = src + 0.05
    tgt[:5] += 3.0
    w = np.ones(20)
    w[:5] = 0
    fit = kabsch(src, tgt, w)
    assert np.allclose(fit.translation, 0.05, atol=1e-9)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_poses_from_flow_with_noise_and_outliers(seed):
    pts, vis, truth = _synthetic_flow(seed)
    result = poses_from_flow(pts, vis, threshold=0.01, seed=seed)
    for t in range(len(truth)):
        assert _rot_err_deg(result.poses[t, :3, :3], truth[t, :3, :3]) <= 1.0
        # Translation of the object's centre (where the grasp is), not of the world origin.
        centre = pts[0, vis[0]].mean(axis=0)
        est = result.poses[t, :3, :3] @ centre + result.poses[t, :3, 3]
        ref = truth[t, :3, :3] @ centre + truth[t, :3, 3]
        assert np.linalg.norm(est - ref) <= 0.002
    assert np.all(np.abs(result.scales - 1) < 0.02)


def test_plain_kabsch_is_broken_by_outliers():
    pts, vis, truth = _synthetic_flow(0)
    plain = poses_from_flow(pts, vis, robust=False)
    errs = [_rot_err_deg(plain.poses[t, :3, :3], truth[t, :3, :3]) for t in range(len(truth))]
    assert max(errs) > 1.0  # the robust path above is what makes the test pass


def test_too_few_points_raises_naming_frame():
    pts, vis, _ = _synthetic_flow(5, outlier_frac=0.0)
    vis[4, :] = False
    vis[4, :2] = True
    with pytest.raises(DegenerateFlowError, match="frame 4"):
        poses_from_flow(pts, vis)


def test_collinear_points_raise():
    src = np.linspace(0, 1, 10)[:, None] * np.array([1.0, 2.0, 3.0])
    with pytest.raises(DegenerateFlowError, match="collinear"):
        kabsch(src, src + 0.1)
    with pytest.raises(DegenerateFlowError):
        ransac_kabsch(src, src + 0.1)
    with pytest.raises(DegenerateFlowError, match="needs >= 3"):
        kabsch(src[:2], src[:2])


def test_bridging_interpolates_missing_frame():
    pts, vis, truth = _synthetic_flow(6, outlier_frac=0.0)
    vis[5, :] = False
    result = poses_from_flow(pts, vis, bridge=True)
    assert result.bridged[5] and not result.bridged[4]
    # The path is a constant-rate screw about the centre, so the midpoint is close.
    assert _rot_err_deg(result.poses[5, :3, :3], truth[5, :3, :3]) < 1.0


def test_bridging_needs_something_to_bridge_from():
    """A flow that lost its tracks must not turn into "the object stays put" (identity poses)."""
    pts, vis, _ = _synthetic_flow(7, outlier_frac=0.0)
    few = vis.copy()
    few[:, 3:] = False  # 3 tracks: fewer than min_points on frame 0
    with pytest.raises(DegenerateFlowError, match="frame 0: only 3 points"):
        poses_from_flow(pts, few, bridge=True)
    lost = vis.copy()
    lost[1:] = False  # every later frame empty
    with pytest.raises(DegenerateFlowError, match="no frame after frame 0"):
        poses_from_flow(pts, lost, bridge=True)


def test_chaining_recovers_a_turn_no_first_frame_track_survives():
    """Three generations of tracks (frames 0-13, 9-25, 21-end), as a re-seeding tracker gives
    for an object turning its seen side away: chained fits recover every pose."""
    pts, vis, truth = _synthetic_flow(3, n_frames=36, outlier_frac=0.0)
    gen = np.arange(pts.shape[1]) % 3
    spans = [(0, 14), (9, 26), (21, 36)]
    vis[:] = False
    for g, (a, b) in enumerate(spans):
        vis[a:b, gen == g] = True
    result = poses_from_flow(pts, vis, bridge=True, chain=True, min_points=10)
    assert not result.bridged.any()
    for t in (13, 25, 35):  # 1 mm track noise, ~40 tracks a generation: two hops drift ~1 deg
        assert _rot_err_deg(result.poses[t, :3, :3], truth[t, :3, :3]) < 2.0
        centre = pts[0, vis[0]].mean(axis=0)  # where the object is: poses act about the world origin
        moved = [p[:3, :3] @ centre + p[:3, 3] for p in (result.poses[t], truth[t])]
        assert np.linalg.norm(moved[0] - moved[1]) < 0.003
    # Without chaining, the frames after the first generation died are only held/bridged.
    unchained = poses_from_flow(pts, vis, bridge=True, min_points=10)
    assert unchained.bridged[14:].all()


def test_bad_shapes_raise():
    with pytest.raises(ValueError, match=r"\(T,K,3\)"):
        poses_from_flow(np.zeros((4, 3)), np.ones((4, 3), bool))
    with pytest.raises(ValueError, match="visible"):
        poses_from_flow(np.zeros((4, 5, 3)), np.ones((4, 4), bool))


def test_noise_factor_drops_drifted_tracks_within_the_consensus_threshold():
    # 1 mm noise on 150 tracks; 25 % drifted by 6-12 mm, all inside RANSAC's 15 mm threshold,
    # biased one way: a plain refit keeps them and is pulled, the noise-scaled one drops them.
    rng = np.random.default_rng(7)
    src = rng.uniform(-0.03, 0.03, size=(150, 3))
    rot = Rotation.from_rotvec([0.0, 0.0, 0.5]).as_matrix()
    tgt = src @ rot.T + np.array([0.1, 0.2, 0.0]) + rng.normal(scale=0.001, size=src.shape)
    drifted = rng.random(150) < 0.25
    tgt[drifted] += np.array([1.0, 0.0, 0.0]) * rng.uniform(0.006, 0.012, size=(drifted.sum(), 1))
    clean = kabsch(src[~drifted], tgt[~drifted])
    plain = ransac_kabsch(src, tgt, seed=0)
    scaled = ransac_kabsch(src, tgt, noise_factor=2.5, seed=0)
    assert plain.inliers[drifted].mean() > 0.9  # the loose threshold keeps the drifted tracks
    assert scaled.inliers[drifted].mean() < 0.1 and scaled.inliers[~drifted].mean() > 0.9
    assert np.linalg.norm(scaled.translation - clean.translation) < 2e-4
    assert np.linalg.norm(plain.translation - clean.translation) > 1e-3


def test_hold_rotation_below_translates_frames_that_lost_most_tracks():
    # A box turns 30 deg about z while lifted (frames 0-8), then sinks 5 cm straight down
    # (frames 8-14) while 80 % of its tracks vanish; the survivors carry 2 mm noise.
    rng = np.random.default_rng(3)
    base = rng.uniform(-0.02, 0.02, size=(300, 3)) + np.array([0.4, 0.0, 0.05])
    n = 15
    poses = np.tile(np.eye(4), (n, 1, 1))
    centre = base.mean(axis=0)
    for t in range(n):
        a = np.radians(30) * min(t, 8) / 8
        rot = Rotation.from_rotvec([0, 0, a]).as_matrix()
        poses[t, :3, :3] = rot
        poses[t, :3, 3] = centre - rot @ centre + [0, 0, 0.05 * min(t, 8) / 8 - 0.05 * max(t - 8, 0) / 6]
    pts = np.einsum("tij,kj->tki", poses[:, :3, :3], base) + poses[:, None, :3, 3]
    pts[9:] += rng.normal(scale=0.002, size=pts[9:].shape)
    visible = np.ones((n, 300), bool)
    visible[9:, 60:] = False
    held = poses_from_flow(pts, visible, hold_rotation_below=0.5)
    # Frames 9.. keep frame 8's (exact) rotation; the median step is the true descent.
    for t in range(9, n):
        assert np.allclose(held.poses[t][:3, :3], held.poses[8][:3, :3], atol=1e-12)
    assert _rot_err_deg(held.poses[8][:3, :3], poses[8][:3, :3]) < 1e-6
    assert np.linalg.norm(held.poses[-1][:3, 3] - poses[-1][:3, 3]) < 1.5e-3
    assert np.array_equal(held.inlier_counts[9:], np.full(n - 9, 60))
    fitted = poses_from_flow(pts, visible)  # off: every frame fitted from its few noisy points
    assert _rot_err_deg(fitted.poses[-1][:3, :3], poses[-1][:3, :3]) > _rot_err_deg(
        held.poses[-1][:3, :3], poses[-1][:3, :3])


def test_translations_from_flow_slides_a_drawer_without_turning_it():
    # A drawer front's 12 tracks (a 10 x 4 cm patch) slide 15 cm along -x with 3 mm noise;
    # frame 5 shares no track with frame 0 (all lost), the rest see a changing part of them.
    rng = np.random.default_rng(4)
    n, k = 11, 12
    y, z = np.meshgrid(np.linspace(-0.05, 0.05, 4), np.linspace(0.08, 0.12, 3))
    bar = np.c_[np.full(k, 0.2), y.ravel(), z.ravel()]
    slide = np.linspace(0.0, 0.15, n)
    pts = bar[None] - slide[:, None, None] * np.array([1.0, 0.0, 0.0]) + rng.normal(scale=0.003, size=(n, k, 3))
    visible = rng.random((n, k)) < 0.6
    visible[0] = True
    visible[5] = False
    motion = translations_from_flow(np.where(visible[..., None], pts, np.nan), visible)
    assert np.allclose(motion[:, :3, :3], np.eye(3))
    assert np.allclose(motion[5], motion[4])
    for t in (1, 4, 10):
        assert np.linalg.norm(motion[t, :3, 3] - [-slide[t], 0.0, 0.0]) < 0.004
    both = visible[0] & visible[-1]
    fitted = kabsch(pts[0, both], pts[-1, both])
    assert _rot_err_deg(fitted.rotation, np.eye(3)) > 0.5  # Kabsch turns it on the noise
