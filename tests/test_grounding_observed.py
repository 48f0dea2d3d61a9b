"""Grounding without the renderer's labels: the table and the objects from a point cloud with
known clusters, the task's object chosen by its description or a prompt, and its mask carried
through a synthetic video with a known motion (and a nearer occluder passing over it)."""

import numpy as np
import pytest

from physflow.flow.mask_propagation import propagate_mask
from physflow.flow.object_choice import (ObjectDescription, choose_cluster, cluster_at_pixel, cluster_in_box,
                                         cluster_mask)
from physflow.flow.scene_clusters import object_clusters, table_plane

TABLE_Z = 0.03


def _grid(x0, x1, y0, y1, step):
    xs, ys = np.meshgrid(np.arange(x0, x1, step), np.arange(y0, y1, step))
    return np.stack([xs.ravel(), ys.ravel()], 1)


def _box(centre, size, step=0.004):
    """Points on the top and the four sides of an axis-aligned box standing on the table."""
    cx, cy = centre
    sx, sy, sz = size
    top = _grid(cx - sx / 2, cx + sx / 2, cy - sy / 2, cy + sy / 2, step)
    sides = []
    for z in np.arange(TABLE_Z + 0.002, TABLE_Z + sz, step):
        for x in np.arange(cx - sx / 2, cx + sx / 2, step):
            sides += [(x, cy - sy / 2, z), (x, cy + sy / 2, z)]
        for y in np.arange(cy - sy / 2, cy + sy / 2, step):
            sides += [(cx - sx / 2, y, z), (cx + sx / 2, y, z)]
    return np.vstack([np.c_[top, np.full(len(top), TABLE_Z + sz)], np.asarray(sides)])


def _cup_seen_over_its_rim(centre, r_out=0.034, r_in=0.029, height=0.085):
    """A cup's outer front half and its inner back half: what a camera in -y sees over the rim
    (two parts with a gap at the rim, which DBSCAN alone keeps apart)."""
    pts = []
    for z in np.arange(TABLE_Z + 0.004, TABLE_Z + height, 0.004):
        for a in np.linspace(np.pi * 1.1, np.pi * 1.9, 30):
            pts.append((centre[0] + r_out * np.cos(a), centre[1] + r_out * np.sin(a), z))
        for a in np.linspace(np.pi * 0.1, np.pi * 0.9, 26):
            pts.append((centre[0] + r_in * np.cos(a), centre[1] + r_in * np.sin(a), z + 0.03))
    return np.asarray(pts)


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(0)
    table = _grid(-0.4, 0.4, -0.4, 0.4, 0.006)
    table = np.c_[table, TABLE_Z + 0.001 * rng.standard_normal(len(table))]
    floor = _grid(-1.0, 1.0, 0.45, 1.0, 0.02)
    floor = np.c_[floor, np.full(len(floor), -0.72)]
    parts = {"table": table, "floor": floor, "block": _box((-0.15, 0.1), (0.04, 0.04, 0.10)),
             "board": _box((0.12, 0.1), (0.20, 0.20, 0.05)), "cup": _cup_seen_over_its_rim((-0.1, -0.2)),
             "twin": _box((0.2, -0.22), (0.04, 0.04, 0.10))}
    colours = {"table": (0.5, 0.3, 0.15), "floor": (0.5, 0.5, 0.5), "block": (0.9, 0.75, 0.1),
               "board": (0.35, 0.6, 0.4), "cup": (0.15, 0.45, 0.85), "twin": (0.2, 0.3, 0.9)}
    pts = np.vstack(list(parts.values()))
    cols = np.vstack([np.tile(colours[k], (len(v), 1)) for k, v in parts.items()])
    labels = np.concatenate([np.full(len(v), k, object) for k, v in parts.items()])
    order = rng.permutation(len(pts))
    return pts[order], cols[order], labels[order]


def test_table_plane_is_the_largest_level_plane(scene):
    pts, _, labels = scene
    plane = table_plane(pts, seed=1)
    assert abs(plane.z - TABLE_Z) < 0.001 and plane.normal[2] > 0.999
    assert np.mean(labels[plane.inliers] == "table") > 0.97


def test_clusters_are_the_objects_and_a_split_cup_is_one(scene):
    pts, cols, labels = scene
    clusters = object_clusters(pts, cols, table_plane(pts, seed=1))
    names = [set(labels[c.index]) for c in clusters]
    assert sorted(n.pop() for n in names if len(n) == 1) == ["block", "board", "cup", "twin"]
    assert len(clusters) == 4
    size = {labels[c.index][0]: c.size for c in clusters}
    assert np.allclose(size["board"], (0.2, 0.2, 0.05), atol=0.006)
    assert np.allclose(size["block"], (0.04, 0.04, 0.10), atol=0.006)
    assert 0.06 < size["cup"][0] < 0.075 and size["cup"][2] > 0.1  # both halves: inner wall seen higher


def test_object_chosen_by_size_and_colour(scene):
    pts, cols, labels = scene
    clusters = object_clusters(pts, cols, table_plane(pts, seed=1))
    pick = lambda d: labels[clusters[choose_cluster(clusters, d)[0]].index][0]  # noqa: E731
    assert pick(ObjectDescription("board", (0.2, 0.2, 0.05))) == "board"
    # block and twin have one size: colour tells them apart
    assert pick(ObjectDescription("block", (0.04, 0.04, 0.1), (0.9, 0.75, 0.1))) == "block"
    assert pick(ObjectDescription("box", (0.04, 0.04, 0.1), (0.2, 0.3, 0.9))) == "twin"
    near_twin = clusters[choose_cluster(clusters, ObjectDescription("box", (0.04, 0.04, 0.1)),
                                        near=np.array([0.2, -0.22, 0.08]))[0]]
    assert labels[near_twin.index][0] == "twin"
    with pytest.raises(ValueError, match="no object cluster"):
        choose_cluster([], ObjectDescription("cup", (0.07, 0.07, 0.09)))


def test_prompt_and_mask_lift_to_the_cluster_pixels():
    # an image whose pixels see a table and two boxes: pixel (u, v) <-> point index
    h, w = 60, 80
    v, u = np.mgrid[0:h, 0:w]
    pts = np.c_[u.ravel() * 0.005, v.ravel() * 0.005, np.full(h * w, TABLE_Z)]
    a = (u >= 10) & (u < 20) & (v >= 10) & (v < 25)
    b = (u >= 50) & (u < 70) & (v >= 30) & (v < 40)
    pts[a.ravel(), 2] += 0.05
    pts[b.ravel(), 2] += 0.03
    pixels = np.c_[u.ravel(), v.ravel()]
    cols = np.full((h * w, 3), 0.5)
    clusters = object_clusters(pts, cols, table_plane(pts), min_points=20)
    assert len(clusters) == 2
    k = cluster_at_pixel(clusters, pixels, (60, 35))
    assert np.array_equal(cluster_mask(clusters[k], pixels, (h, w)), b)
    assert np.array_equal(cluster_mask(clusters[cluster_in_box(clusters, pixels, (5, 5, 30, 30))], pixels, (h, w)), a)


def _texture(rng, h, w, cell):
    coarse = rng.integers(20, 235, size=(h // cell + 1, w // cell + 1, 3))
    img = np.kron(coarse, np.ones((cell, cell, 1)))[:h, :w] + rng.integers(-20, 21, size=(h, w, 1))
    return np.clip(img, 0, 255).astype(np.uint8)


def _video(occluder: bool):
    """A 32 x 24 px textured card turning (1.5 deg/frame) and sliding (2, 1 px/frame) over a
    textured wall; its true masks; a nearer disc crossing it in frames 8-18 if ``occluder``."""
    import cv2

    rng = np.random.default_rng(3)
    h, w, t_count = 120, 160, 28
    wall, card, hand = _texture(rng, h, w, 7), _texture(rng, 24, 32, 4), _texture(rng, h, w, 5)
    card = cv2.GaussianBlur(card, (3, 3), 0.8)
    v, u = np.mgrid[0:h, 0:w]
    rgb, depth, truth = [], [], []
    for t in range(t_count):
        a, cx, cy = np.deg2rad(1.5 * t), 50.3 + 2.0 * t, 50.4 + 1.0 * t
        x = np.cos(a) * (u - cx) + np.sin(a) * (v - cy)
        y = -np.sin(a) * (u - cx) + np.cos(a) * (v - cy)
        on = (np.abs(x) < 16) & (np.abs(y) < 12)
        img, z = wall.copy(), np.full((h, w), 1.0, np.float32)
        drawn = cv2.remap(card, (x + 16).astype(np.float32), (y + 12).astype(np.float32), cv2.INTER_LINEAR)
        img[on] = drawn[on]  # sampled bilinearly, as a renderer filters a texture
        z[on] = 0.8
        seen = on.copy()
        if occluder and 8 <= t <= 18:
            disc = (u - (20 + 8 * (t - 8))) ** 2 + (v - (60 + 1.0 * t)) ** 2 < 12**2
            img[disc], z[disc] = hand[disc], 0.6
            seen &= ~disc
        rgb.append(img), depth.append(z), truth.append(seen)
    return np.stack(rgb), np.stack(depth), np.stack(truth)


def _iou(a, b):
    return (a & b).sum() / max((a | b).sum(), 1)


def test_mask_follows_a_moving_turning_card():
    rgb, depth, truth = _video(occluder=False)
    masks = propagate_mask(rgb, truth[0], depth * 1.3 + 0.2)  # an uncalibrated depth will do
    ious = [_iou(m, g) for m, g in zip(masks, truth)]
    assert min(ious) > 0.85, np.round(ious, 2)


def test_a_nearer_occluder_is_left_out_and_the_mask_recovers_behind_it():
    rgb, depth, truth = _video(occluder=True)
    masks = propagate_mask(rgb, truth[0], depth)
    ious = np.array([_iou(m, g) for m, g in zip(masks, truth)])
    assert ious.min() > 0.75 and ious[-5:].min() > 0.85, np.round(ious, 2)
    blind = propagate_mask(rgb, truth[0], None)  # without depth the disc is taken for the card
    hand = np.stack([~g & m for g, m in zip(truth, blind)])[8:19].sum()
    assert hand > 3 * np.stack([~g & m for g, m in zip(truth, masks)])[8:19].sum()


def test_cluster_boxes_are_the_objects_boxes(scene):
    pts, cols, labels = scene
    clusters = object_clusters(pts, cols, table_plane(pts, seed=1))
    board = next(c for c in clusters if labels[c.index][0] == "board")
    centre, half = board.box(margin=0.01)
    assert np.allclose(centre, (0.12, 0.1, TABLE_Z + 0.025), atol=0.004)
    assert np.allclose(half, (0.11, 0.11, 0.035), atol=0.004)  # the board's half size + 1 cm
