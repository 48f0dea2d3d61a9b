"""Warp correspondence and Chamfer costs against NumPy references; flow-to-particle targets."""

import numpy as np
import pytest

from physflow.flow.types import ObjectFlow
from physflow.plan.deformable.correspondence import FlowInputError, build_targets, resample_flow
from physflow.plan.deformable.costs import ChamferCost, CorrespondenceCost, trajectory_array

H, B, N = 3, 4, 11


@pytest.fixture
def trajectory():
    rng = np.random.default_rng(0)
    return rng.normal(size=(H, B, N, 3)).astype(np.float32)


def test_correspondence_cost_matches_numpy(trajectory):
    rng = np.random.default_rng(1)
    index = np.array([0, 3, 3, 10], dtype=np.int32)
    targets = rng.normal(size=(H, 4, 3)).astype(np.float32)
    weights = (rng.random((H, 4)) > 0.3).astype(np.float32)
    cost = CorrespondenceCost(index).evaluate(
        trajectory_array(trajectory), targets, weights, world_count=B, particle_count=N)
    diff = trajectory[:, :, index] - targets[:, None]
    expected = np.einsum("hm,hbm->bh", weights, np.sum(diff**2, axis=-1))
    np.testing.assert_allclose(cost, expected, rtol=1e-5)
    # a perfect trajectory costs nothing
    perfect = np.repeat(trajectory[:, :1], B, axis=1)
    zero = CorrespondenceCost(np.arange(N)).evaluate(
        trajectory_array(perfect), perfect[:, 0], np.ones((H, N)), world_count=B, particle_count=N)
    assert np.all(zero == 0.0)


def test_chamfer_cost_matches_numpy(trajectory):
    goal = np.random.default_rng(2).normal(size=(7, 3)).astype(np.float32)
    cost = ChamferCost(goal).evaluate(trajectory_array(trajectory), horizon=H, world_count=B, particle_count=N)
    d2 = np.sum((trajectory[:, :, :, None] - goal) ** 2, axis=-1)  # (H, B, N, G)
    expected = (d2.min(axis=3).mean(axis=2) + d2.min(axis=2).mean(axis=2)).T
    np.testing.assert_allclose(cost, expected, rtol=1e-5)
    terminal = ChamferCost(goal, terminal_only=True).evaluate(
        trajectory_array(trajectory), horizon=H, world_count=B, particle_count=N)
    np.testing.assert_allclose(terminal[:, -1], expected[:, -1], rtol=1e-5)
    assert np.all(terminal[:, :-1] == 0)
    # Chamfer ignores ordering: a permuted copy of the goal costs nothing
    same = np.broadcast_to(goal[::-1], (1, 1, 7, 3))
    assert ChamferCost(goal).evaluate(trajectory_array(same), horizon=1, world_count=1, particle_count=7)[0, 0] == 0.0


def test_cost_shape_errors(trajectory):
    cost = CorrespondenceCost(np.array([0, 20]))
    with pytest.raises(ValueError, match="particle 20"):
        cost.evaluate(trajectory_array(trajectory), np.zeros((H, 2, 3)), np.ones((H, 2)), world_count=B, particle_count=N)
    with pytest.raises(ValueError, match="fewer than"):
        ChamferCost(np.zeros((2, 3))).evaluate(trajectory_array(trajectory), horizon=H + 1, world_count=B, particle_count=N)
    with pytest.raises(ValueError, match="NaN"):
        ChamferCost(np.array([[0.0, np.nan, 0.0]]))


def _line_flow(frames=5, count=6, fps=10.0):
    """Keypoints on a line translating along +x at 0.1 m/s, visible everywhere."""
    t = np.arange(frames) / fps
    base = np.stack([np.zeros(count), np.linspace(0, 0.1, count), np.zeros(count)], axis=1)
    points = base[None] + 0.1 * t[:, None, None] * np.array([1.0, 0, 0])
    return points.astype(np.float32), np.ones((frames, count), bool), fps


def test_resample_is_linear_interpolation():
    points, visible, fps = _line_flow()
    out, seen = resample_flow(points.astype(np.float64), visible, fps, step_seconds=0.15)
    # duration 0.4 s -> steps at 0, 0.15, 0.30, 0.45 (clamped to 0.4)
    assert out.shape == (4, 6, 3) and seen.all()
    np.testing.assert_allclose(out[:, 0, 0], [0.0, 0.015, 0.030, 0.040], atol=1e-7)
    visible[2, 1] = False  # frame 2 (0.2 s) brackets the step at 0.15; 0.30 s is frame 3 itself
    _, seen = resample_flow(points.astype(np.float64), visible, fps, step_seconds=0.15)
    assert not seen[1, 1] and seen[2, 1] and seen[3, 1]


def test_build_targets_nearest_with_cap_offsets_and_grasp():
    points, visible, fps = _line_flow()
    points[:, 5] += np.arange(5)[:, None] * np.array([0, 0, 0.02], dtype=np.float32)  # keypoint 5 lifts most
    particles = np.concatenate([points[0] + np.array([0, 0, 0.005]), [[1.0, 1.0, 1.0]]])  # 7 particles
    flow = ObjectFlow(points, visible, fps, "rope", "deformable")
    targets = build_targets(flow, particles, step_seconds=0.1, max_distance=0.01)
    np.testing.assert_array_equal(targets.particle_index, np.arange(6))
    assert targets.grasp_particle == 5
    # offset correction: targets start at the particles and move with the flow
    np.testing.assert_allclose(targets.targets[0], particles[:6], atol=1e-6)
    np.testing.assert_allclose(targets.targets[-1, 0] - targets.targets[0, 0], [0.04, 0, 0], atol=1e-6)
    window, weights = targets.window(start=3, horizon=3)
    np.testing.assert_array_equal(window[0], targets.targets[4])
    np.testing.assert_array_equal(window[2], targets.targets[4])  # held past the end
    # the cap drops keypoints farther than it
    far = particles.copy()
    far[2] += [0, 0, 0.05]
    assert 2 not in build_targets(flow, far, step_seconds=0.1, max_distance=0.01).keypoint_index


def test_bad_flow_inputs_raise_clear_errors():
    points, visible, fps = _line_flow()
    particles = points[0].astype(np.float64)
    with pytest.raises(FlowInputError, match="6 keypoints, model has 5 particles"):
        build_targets((points, visible, fps), particles[:5], step_seconds=0.1, association="identity")
    with pytest.raises(FlowInputError, match="empty"):
        build_targets((points[:, :0], visible[:, :0], fps), particles, step_seconds=0.1)
    nan = points.copy()
    nan[2, 3, 1] = np.nan
    with pytest.raises(FlowInputError, match="frame 2, keypoint 3"):
        build_targets((nan, visible, fps), particles, step_seconds=0.1)
    visible_nan = visible.copy()
    visible_nan[2, 3] = False  # NaN where not visible carries no information: accepted
    build_targets((nan, visible_nan, fps), particles, step_seconds=0.1)
    with pytest.raises(FlowInputError, match="particles contain NaN"):
        build_targets((points, visible, fps), np.full((6, 3), np.nan), step_seconds=0.1)
    with pytest.raises(FlowInputError, match="within max_distance"):
        build_targets((points, visible, fps), particles + 1.0, step_seconds=0.1)
    with pytest.raises(FlowInputError, match="visible must have shape"):
        build_targets((points, visible[:, :3], fps), particles, step_seconds=0.1)
    with pytest.raises(FlowInputError, match="grasp_particle"):
        build_targets((points, visible, fps), particles, step_seconds=0.1, grasp_particle=99)
