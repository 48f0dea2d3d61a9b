"""FoldCloth: the footprint measure against known areas, the success rule on constructed states
(each of its two conditions failing alone), and the env: per-seed placement in reach, the state
round trip, the goal passing, and a scripted one-gripper fold with the Panda."""

import gymnasium as gym
import numpy as np
import pytest

from physflow.tasks.cloth import ClothGeometry, build_hidden_cloth, draw_hidden_cloth, fold_metrics, fold_success, \
    footprint_area
from sim_helpers import coupled_state_round_trips, deformable_resets_in_reach, panda_env, spot_held_still

GEOMETRY = ClothGeometry()


def _cloth(yaw=0.7):
    return draw_hidden_cloth(0, centre=(0.03, -0.05), yaw=yaw)


def _to_local(cloth, points):
    return (points - cloth.pose[:3, 3]) @ cloth.pose[:3, :3]


def _to_world(cloth, local):
    return local @ cloth.pose[:3, :3].T + cloth.pose[:3, 3]


def test_footprint_area_known_answers():
    g = GEOMETRY
    tri = g.triangles()
    assert len(tri) == 2 * 12 * 12
    cloth = _cloth()
    # flat (turned by the yaw), folded in half, squeezed, seen edge-on; the raster pitch is 1 mm
    assert abs(footprint_area(cloth.points, tri) - g.area) < 0.01 * g.area
    assert abs(footprint_area(cloth.folded_points(), tri) - g.area / 2) < 0.01 * g.area
    local = g.local_points()
    assert abs(footprint_area(local * [0.5, 1.0, 1.0], tri) - g.area / 2) < 0.01 * g.area
    edge_on = np.c_[local[:, 0], np.zeros(len(local)), local[:, 1]]
    assert footprint_area(edge_on, tri) == 0.0
    # one triangle of legs 3 cm and 4 cm: 6 cm^2
    one = np.array([[0.0, 0.0, 0.0], [0.03, 0.0, 0.0], [0.0, 0.04, 0.0]])
    assert abs(footprint_area(one, np.array([[0, 1, 2]])) - 6e-4) < 2e-5


def test_success_rule_on_constructed_states():
    cloth = _cloth()
    flat = fold_metrics(cloth.points, GEOMETRY)
    np.testing.assert_allclose(flat["corner_distances"], 0.24, atol=1e-9)
    assert not fold_success(flat)

    goal = fold_metrics(cloth.folded_points(), GEOMETRY)
    np.testing.assert_allclose(goal["corner_distances"], 2 * GEOMETRY.particle_radius, atol=1e-9)  # one layer up
    assert abs(goal["area_ratio"] - 0.5) < 0.01 and fold_success(goal)

    # the folded half lying 5 cm off along the fold direction: corners 5 cm apart, area still inside
    local = _to_local(cloth, cloth.folded_points())
    top = local[:, 2] > 1.5 * GEOMETRY.particle_radius
    for shift, passes in ((0.05, False), (-0.05, False), (0.02, True)):
        moved = local.copy()
        moved[top, 0] += shift
        m = fold_metrics(_to_world(cloth, moved), GEOMETRY)
        assert abs(m["corner_distances"].max() - np.hypot(abs(shift), 0.006)) < 1e-6
        assert abs(m["area_ratio"] - 0.5) <= 0.3  # the area rule alone would pass
        assert fold_success(m) == passes, (shift, m)

    # corners onto corners but bunched up to a third of the folded width: the area rule fails alone
    squeezed = fold_metrics(_to_world(cloth, local * [0.35, 1.0, 1.0]), GEOMETRY)
    assert squeezed["corner_distances"].max() < 0.03 and squeezed["area_ratio"] < 0.2
    assert not fold_success(squeezed)


def test_goal_is_the_mirrored_half_one_layer_up():
    cloth = build_hidden_cloth(_cloth().values, yaw=0.0)
    local = _to_local(cloth, cloth.folded_points())
    flat = GEOMETRY.local_points()
    ix = GEOMETRY.grid_index()
    mirror = ix[:, ::-1].ravel()  # particle (iy, ix) -> (iy, nx - 1 - ix)
    moving = flat[:, 0] > 1e-9
    np.testing.assert_allclose(local[moving, :2], flat[mirror[moving], :2], atol=1e-12)
    np.testing.assert_allclose(local[moving, 2], 2 * GEOMETRY.particle_radius, atol=1e-12)
    np.testing.assert_allclose(local[flat[:, 0] < -1e-9], flat[flat[:, 0] < -1e-9], atol=1e-12)


def test_fold_targets_lay_the_grasped_edge_short_of_the_far_edge():
    """Three particles on a line across the fold line x = 0, the grasped one at x = 0.1: its own
    pair follows the imagined fold's path, over the line, laid ``UNDERSHOOT`` short of the far
    edge's middle (x = -0.1), ``LAY`` up; the flow's pairs are kept as they were."""
    from physflow.plan.deformable.correspondence import build_targets
    from physflow.run.cloth import LAY, UNDERSHOOT, Fold, fold_targets

    pts = np.array([[-0.1, 0.0, 0.003], [0.0, 0.0, 0.003], [0.1, 0.0, 0.003]])
    visible = np.ones((11, 3), bool)
    visible[4:, 2] = False
    targets = build_targets((np.repeat(pts[None], 11, axis=0), visible, 10.0), pts, step_seconds=0.1)
    done = fold_targets(targets, pts, Fold(np.zeros(2), np.array([1.0, 0.0]), 0.1, 0.1), 2, grip_height=0.012)
    np.testing.assert_array_equal(done.particle_index, [0, 1, 2, 2])
    np.testing.assert_array_equal(done.targets[:, :3], targets.targets)
    np.testing.assert_array_equal(done.weights[:, :3], targets.weights)
    np.testing.assert_allclose(done.weights[:, 3], 3.0)  # as the flow's three pairs together
    np.testing.assert_allclose(done.targets[0, 3], pts[2], atol=1e-6)
    np.testing.assert_allclose(done.targets[-1, 3], [-0.1 + UNDERSHOOT, 0.0, 0.003 + LAY], atol=1e-6)
    assert done.targets[5, 3, 2] > 0.1 and abs(done.targets[5, 3, 0]) < 0.05  # over the fold line, up the arc


@pytest.fixture(scope="module")
def env():
    yield from panda_env("PhysflowFoldCloth-v1")


def test_resets_place_the_towel_per_seed_in_reach_and_state_round_trips(env):
    u = env.unwrapped
    poses, values = [], []
    for _ in deformable_resets_in_reach(env, "PhysflowFoldCloth-v1", (0, 1, 2, 0), 169):
        poses.append(u.hidden.pose.copy())
        values.append(u.hidden_plant())
    np.testing.assert_array_equal(poses[0], poses[3])
    assert values[0] == values[3] and values[0] != values[1]
    shift = np.linalg.norm(poses[0][:3, 3] - poses[1][:3, 3])
    turn = np.arccos(np.clip(poses[0][0, 0] * poses[1][0, 0] + poses[0][1, 0] * poses[1][1, 0], -1, 1))
    assert shift > 5e-3 or turn > 0.1, (shift, turn)

    coupled_state_round_trips(env, "cloth", u.cloth_positions, u.set_cloth_particles, steps=12)
    u.set_cloth_particles(u.task_spec().goal.goal_particles)
    info = u.evaluate()
    assert bool(info["success"][0]) and abs(float(info["area_ratio"][0]) - 0.5) < 0.01


def _scripted_edge_fold(env, *, undershoot: float = 0.035, lift: float = 0.14, grasp_height: float = 0.012,
                        on_step=None):
    """One gripper folds the towel by the middle of its moving edge: down onto it, close, up
    and over the fold line along an arc (``lift`` m high at the line), down to ``undershoot`` m
    short of the opposite edge's middle (on release the fold's bending springs push the top
    layer that much further out: measured 3.4 cm on seed 0), open, up. ``on_step(env)`` runs
    after every control step. Returns the driver."""
    from physflow.plan.rigid.ee import top_down_rotation
    from physflow.run.plants import TcpDriver

    u = env.unwrapped
    g = u.geometry
    rows = g.grid_index()[g.shape[0] // 2]
    x = u.cloth_positions()
    src, dst = x[rows[-1]], x[rows[0]]
    dst = dst - undershoot * (dst - src) / np.linalg.norm(dst - src)
    d = TcpDriver(env, max_step=0.01, on_step=on_step)
    rot = top_down_rotation(np.array([1.0, 0.0]), u.robot_uids)
    d.move(np.r_[src[:2], grasp_height + 0.05], rot, steps=120, tol=0.005)
    d.move(np.r_[src[:2], grasp_height], rot, steps=60, tol=0.003)
    d.set_gripper(True, steps=6)
    assert u.cloth_held() > 0
    mid = (src + dst) / 2
    for p in (np.r_[src[:2], lift / 2], np.r_[mid[:2], lift], np.r_[dst[:2], 0.04], np.r_[dst[:2], grasp_height + 0.004]):
        d.move(p, rot, steps=100, tol=0.006)
    d.hold(10)
    d.set_gripper(False, steps=8)
    d.move(d.tcp()[:3, 3] + [0, 0, 0.06], rot, steps=30, tol=0.01)
    d.hold(20)  # 1 s to settle
    return d


@pytest.mark.slow
def test_scripted_one_gripper_fold_by_the_edge_middle(env):
    """The Panda folds the towel of seed 0 with a single grasp at the middle of the moving edge:
    the towel's in-plane springs carry the whole half, so both corner pairs come over. Measured
    (this script, the 3.5 cm undershoot tuned on seed 0), corner distances and area ratio:
    seed 0 1.2 / 1.2 cm, 0.47; seed 1 3.5 / 3.6 cm, 0.44 (fails: its moved corners end short
    and up to 2 cm above the table); seed 2 2.7 / 2.8 cm; seed 3 1.9 / 2.2 cm; seed 4 1.3 /
    1.2 cm: 4 of 5 succeed. Grasping one moving corner instead (2.5 cm undershoot) ends 2.9 /
    2.0 cm on seed 0; without the undershoot 4.2 / 2.4 cm; a second grasp of the other moved
    corner then made it worse (5.7 / 7.4 cm: with no self-collision the layers coincide, so
    that grasp also takes the corner under it)."""
    u = env.unwrapped
    env.reset(seed=0)
    start = u.evaluate()
    assert float(start["corner_distance"][0]) > 0.23 and not bool(start["success"][0])
    _scripted_edge_fold(env)
    info = u.evaluate()
    assert not bool(info["grasped"][0])
    for k in (0, 1):
        assert float(info[f"corner_distance_{k}"][0]) < 0.03, info
    assert abs(float(info["area_ratio"][0]) - 0.5) < 0.1 and bool(info["success"][0]), info


@pytest.mark.render
@pytest.mark.slow
def test_camera_sees_both_halves_flat_and_only_the_top_one_folded():
    """The tiles render where the particles are (back-projected depth), turned with the sheet:
    flat, both halves show; in the goal state the moving half covers most of the other."""
    import physflow.tasks.envs  # noqa: F401
    from physflow.tasks.camera import read_camera

    env = gym.make("PhysflowFoldCloth-v1", robot_uids="panda", obs_mode="rgb+depth+segmentation",
                   sensor_configs=dict(width=160, height=120))
    u = env.unwrapped
    try:
        obs, _ = env.reset(seed=0)
        spec = u.task_spec()
        ids = np.asarray(spec.segmentation_ids)
        moving = GEOMETRY.local_points()[:, 0] > 1e-9

        def seen(frame):
            return (np.isin(frame.segmentation, ids[moving]).sum(), np.isin(frame.segmentation, ids[~moving]).sum())

        frame = read_camera(obs, "base_camera")
        top, bottom = seen(frame)
        assert top > 100 and bottom > 100, (top, bottom)
        pts = frame.backproject(np.isin(frame.segmentation, ids))
        from scipy.spatial import cKDTree

        # every seen pixel lies on a tile: within a tile's half diagonal (1.4 cm) of a particle
        assert cKDTree(spec.goal.start_particles).query(pts)[0].max() < 0.02
        assert np.abs(pts[:, 2]).max() < 0.02  # a thin sheet on the table
        u.set_cloth_particles(spec.goal.goal_particles)
        top_folded, bottom_folded = seen(read_camera(env, "base_camera"))
        # measured 702 / 480 pixels flat, 397 / 134 folded (the fold line's column stays in view)
        assert bottom_folded < 0.4 * bottom and top_folded > 2 * bottom_folded, (top_folded, bottom_folded)
    finally:
        env.close()


def test_spot_env_resets_and_holds_the_towel_at_rest():
    def check(u):
        assert np.abs(u.cloth_positions() - u.hidden.points).max() < 1e-5
        assert u.task_spec().robot_uid == "spot_arm" and not bool(u.evaluate()["success"][0])

    spot_held_still("PhysflowFoldCloth-v1", 3, check)
