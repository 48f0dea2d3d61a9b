"""The drawer as the front of its cabinet's cluster (``physflow.flow.front_part``): a synthetic
cabinet with a known yaw, front panel and handle bar; the same seen edge-on (only the handle); the
rendered OpenDrawer scene against the renderer's labels and the task's true opening direction."""

import numpy as np
import pytest

from physflow.flow.front_part import front_part, slide_along

TABLE_Z = 0.02
WOOD, PAINT, METAL = (0.58, 0.40, 0.23), (0.25, 0.5, 0.6), (0.75, 0.75, 0.78)


def _face(u0, u1, z0, z1, step=0.005):
    """(N, 2) (lateral, z) samples of a vertical rectangle."""
    a, b = np.meshgrid(np.arange(u0, u1, step), np.arange(z0, z1, step))
    return np.stack([a.ravel(), b.ravel()], 1)


def _cabinet(yaw: float, centre=(0.15, 0.02), depth=0.30, width=0.36, height=0.13, panel=True):
    """Points, colours and a drawer label of a cabinet whose front faces -x turned by ``yaw``:
    its top plate, a side, the front (a wooden rail over a painted panel) and a bar handle 6 cm out."""
    parts, cols, label = [], [], []

    def add(local, colour, is_drawer):
        parts.append(local)
        cols.append(np.tile(colour, (len(local), 1)))
        label.append(np.full(len(local), is_drawer))

    a, b = np.meshgrid(np.arange(-depth / 2, depth / 2, 0.005), np.arange(-width / 2, width / 2, 0.005))
    add(np.c_[a.ravel(), b.ravel(), np.full(a.size, height)], WOOD, False)                 # top
    side = _face(-depth / 2, depth / 2, 0.0, height)
    add(np.c_[side[:, 0], np.full(len(side), -width / 2), side[:, 1]], WOOD, False)          # the -y side
    if panel:
        rail = _face(-width / 2, width / 2, 0.115, height)
        add(np.c_[np.full(len(rail), -depth / 2), rail[:, 0], rail[:, 1]], WOOD, False)
        face = _face(-0.165, 0.165, 0.025, 0.115)
        add(np.c_[np.full(len(face), -depth / 2), face[:, 0], face[:, 1]], PAINT, True)
    t = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    y = np.arange(-0.06, 0.06, 0.004)
    bar = np.stack([np.full(len(y) * len(t), -depth / 2 - 0.06), np.repeat(y, len(t)), np.full(len(y) * len(t), 0.095)], 1)
    bar[:, 0] += 0.008 * np.tile(np.cos(t), len(y))
    bar[:, 2] += 0.008 * np.tile(np.sin(t), len(y))
    add(bar, METAL, True)
    local = np.vstack(parts)
    c, s = np.cos(yaw), np.sin(yaw)
    world = local @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]).T + np.r_[centre, TABLE_Z]
    return world, np.vstack(cols), np.concatenate(label), np.array([-c, -s, 0.0])


@pytest.mark.parametrize("yaw", [-0.26, 0.0, 0.2])
def test_front_part_finds_the_drawer_and_the_way_it_opens(yaw):
    points, colours, drawer, out = _cabinet(yaw)
    fp = front_part(points, colours, TABLE_Z, part_colour=PAINT, body_colour=WOOD)
    assert np.degrees(np.arccos(fp.normal @ out)) < 1.0
    chosen = np.zeros(len(points), bool)
    chosen[fp.index] = True
    np.testing.assert_array_equal(chosen, drawer)  # the painted panel and the bar; the rail stays the cabinet's
    assert np.allclose(np.sort(fp.body_size), [0.30, 0.36], atol=0.01)
    assert abs(fp.body_top - (TABLE_Z + 0.13)) < 0.003


def test_front_part_seen_edge_on_is_its_handle():
    points, colours, drawer, out = _cabinet(0.1, panel=False)
    fp = front_part(points, colours, TABLE_Z, part_colour=PAINT, body_colour=WOOD)
    assert np.degrees(np.arccos(fp.normal @ out)) < 1.0
    assert set(fp.index) == set(np.flatnonzero(drawer)) == set(fp.handle)


def test_front_part_without_a_handle_says_so():
    points, colours, drawer, _ = _cabinet(0.0)
    keep = ~drawer | (points[:, 2] < TABLE_Z + 0.115)  # the bar taken away, the panel kept
    keep &= ~((np.abs(points[:, 2] - (TABLE_Z + 0.095)) < 0.01) & drawer & (points[:, 0] < 0.0 - 0.01))
    with pytest.raises(ValueError, match="no side of the cabinet's top has a handle"):
        front_part(points[keep], colours[keep], TABLE_Z)


def test_slide_along_recovers_how_far_the_drawer_came_out():
    """The drawer's first look (panel and bar) against the cabinet seen with the drawer 9 cm out:
    its panel and bar moved, its side wall now showing, the bar's middle hidden by a hand."""
    points, colours, drawer, out = _cabinet(0.15)
    first = points[drawer]
    moved = first + 0.09 * out
    moved = moved[np.abs((moved - moved.mean(axis=0)) @ np.array([-out[1], out[0], 0.0])) > 0.03]  # the hand
    side = np.linspace(0, 0.09, 19)[:, None] * out + first[first[:, 2] < TABLE_Z + 0.05][:1]  # a wall's edge
    now = np.vstack([points[~drawer], moved, side])
    assert abs(slide_along(first, now, out) - 0.09) < 0.002
    assert abs(slide_along(first, points, out)) < 0.002
    assert np.isnan(slide_along(first, np.zeros((0, 3)), out))


@pytest.mark.slow
def test_perceived_drawer_matches_the_renderers_labels():
    """On the rendered scene (tuning seeds 0-1, the Panda's first look): the drawer's points are
    the renderer's drawer-link pixels among the cabinet's cluster, and the front's normal is the
    task's opening direction within 1 degree."""
    from physflow.run.config import validate_config
    from physflow.run.look_pose import first_look
    from physflow.run.perception import Perception
    from physflow.run.runner import make_env
    from physflow.tasks.camera import read_camera

    for seed in (0, 1):
        cfg = validate_config({"task": "PhysflowOpenDrawer-v1", "robot": "panda", "seed": seed,
                               "camera": {"width": 320, "height": 240}, "oracle": {"grounding": False}})
        env = make_env(cfg)
        try:
            env.reset(seed=seed)
            perception = Perception(env, cfg)
            first_look(env, cfg, perception.truths)
            view = perception.observe()
            spec = env.unwrapped.task_spec()
            frame = read_camera(env.unwrapped, spec.camera_name)  # the renderer's labels, for the check only
            labels = np.isin(frame.segmentation, np.asarray(spec.segmentation_ids))
            assert labels.shape == view.shape
            mask = perception.object_mask(view)
            front = perception.object_part(view)
            parsed = perception.parse(view)
            cabinet = parsed.clusters[perception.object_cluster(view)]
            px = parsed.pixels[cabinet.index]
            truth = labels[px[:, 1], px[:, 0]]
            chosen = np.zeros(len(px), bool)
            chosen[front.index] = True
            assert (chosen == truth).mean() > 0.99, seed
            assert np.degrees(np.arccos(front.normal @ spec.goal.open_direction)) < 1.0, seed
            # the lifted mask lies on the drawer (the sensor's holes at its thin handle are not in it)
            assert (mask & labels).sum() / mask.sum() > 0.9, seed
        finally:
            env.close()
