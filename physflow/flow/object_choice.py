"""Which observed cluster is the named object: by what is stated about it, or by a user's prompt.

An :class:`ObjectDescription` is what a task (or a user) says about an object: its name, its
rough size and, optionally, its colour. :func:`choose_cluster` scores every cluster of
``physflow.flow.scene_clusters.object_clusters`` against it; :func:`cluster_at_pixel` and
:func:`cluster_in_box` take a prompt instead (a pixel or a box in the image). The chosen
cluster is lifted to a pixel mask with :func:`cluster_mask`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from physflow.flow.scene_clusters import Cluster


SHAPES = ("box", "strand")


@dataclass(frozen=True)
class ObjectDescription:
    """name; size (3,) [m] rough extents; colour (3,) RGB in [0, 1] of its surface, or None;
    size_tolerance: relative size error still counted as a match (the object's scale varies, and
    a camera sees only part of it); shape: ``box`` (size: footprint long side, short side,
    height) or ``strand``, a long thin flexible object (a rope, a cable) whose footprint depends
    on how it lies (size: its length along it, its width across, its height)."""

    name: str
    size: tuple[float, float, float]
    colour: tuple[float, float, float] | None = None
    size_tolerance: float = 0.35
    shape: str = "box"

    def __post_init__(self) -> None:
        size = np.asarray(self.size, float)
        if size.shape != (3,) or not (size > 0).all():
            raise ValueError(f"ObjectDescription({self.name!r}).size: expected 3 positive extents [m], got {self.size}")
        if self.colour is not None and (np.shape(self.colour) != (3,) or not (0 <= np.min(self.colour)
                                                                             and np.max(self.colour) <= 1)):
            raise ValueError(f"ObjectDescription({self.name!r}).colour: expected RGB in [0, 1], got {self.colour}")
        if self.shape not in SHAPES:
            raise ValueError(f"ObjectDescription({self.name!r}).shape: expected one of {SHAPES}, got {self.shape!r}")


def chromaticity(rgb: np.ndarray) -> np.ndarray:
    """(..., 3) RGB -> its chromaticity r, g, b / (r + g + b): the colour without the lighting's brightness."""
    rgb = np.asarray(rgb, float)
    return rgb / np.maximum(rgb.sum(axis=-1, keepdims=True), 1e-6)


def strand_path(points: np.ndarray, cell: float = 0.004, reach: float = 0.012) -> np.ndarray:
    """(K, 2) [m] the centres of the ``cell`` grid cells along a strand seen from above, end to
    end: the longest of the shortest paths through the cells ``points`` (N, 3) occupy, cells up
    to ``reach`` [m] apart joined (``object_clusters``' DBSCAN radius: the gaps a sparse, far
    view leaves are bridged), in the largest part so joined."""
    from scipy.sparse.csgraph import connected_components, dijkstra
    from scipy.spatial import cKDTree

    cells = np.unique(np.floor(np.asarray(points, float)[:, :2] / cell).astype(np.int64), axis=0)
    tree = cKDTree(cells.astype(float))
    graph = tree.sparse_distance_matrix(tree, max(reach / cell, 1.5), output_type="coo_matrix").tocsr()
    _, part = connected_components(graph, directed=False)

    def farthest(start: int):
        dist, before = dijkstra(graph, directed=False, indices=start, return_predecessors=True)
        dist[~np.isfinite(dist)] = -1.0
        return int(np.argmax(dist)), before

    # two sweeps: from a cell of the largest part to the farthest, from there to the farthest again
    a, _ = farthest(int(np.flatnonzero(part == np.bincount(part).argmax())[0]))
    b, before = farthest(a)
    path = [b]
    while path[-1] != a:
        path.append(int(before[path[-1]]))
    return (cells[path[::-1]] + 0.5) * cell


def strand_size(cluster: Cluster, cell: float = 0.004) -> np.ndarray:
    """(3,) [m] ``cluster`` measured as a strand: its length along it (:func:`strand_path`, plus
    one cell), its width across (the area its cells cover from above over that length), its height."""
    path = strand_path(cluster.points, cell)
    length = float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum()) + cell
    covered = len(np.unique(np.floor(cluster.points[:, :2] / cell).astype(np.int64), axis=0)) * cell**2
    return np.array([length, covered / length, cluster.top - cluster.bottom])


def match_cost(cluster: Cluster, description: ObjectDescription) -> float:
    """How badly ``cluster`` fits ``description`` (0 = exactly): the largest relative size error
    in units of the tolerance, plus the chromaticity distance in units of 0.1. A ``strand`` is
    measured along it (:func:`strand_size`), a ``box`` by its footprint."""
    want = np.asarray(description.size, float)
    if description.shape == "strand":
        have = strand_size(cluster)
    else:
        want, have = np.r_[np.sort(want[:2])[::-1], want[2]], cluster.size
    size_err = float(np.max(np.abs(np.log(np.maximum(have, 1e-3) / want)))) / np.log1p(description.size_tolerance)
    colour_err = 0.0
    if description.colour is not None:
        colour_err = float(np.linalg.norm(chromaticity(cluster.colour) - chromaticity(description.colour))) / 0.1
    return size_err + colour_err


def choose_cluster(clusters: list[Cluster], description: ObjectDescription, *,
                   near: np.ndarray | None = None, near_scale: float = 0.05) -> tuple[int, list[float]]:
    """(index of the best cluster, every cluster's cost). ``near`` (3,) [m]: where the object is
    expected (a re-observation); a cluster's cost then grows by its centre's distance over
    ``near_scale``. Raises ValueError when there is no cluster."""
    if not clusters:
        raise ValueError(f"choose_cluster: no object cluster above the table to be the {description.name}")
    costs = []
    for c in clusters:
        cost = match_cost(c, description)
        if near is not None:
            centre = np.r_[c.footprint_centre, 0.5 * (c.top + c.bottom)]
            cost += float(np.linalg.norm(centre - np.asarray(near, float))) / near_scale
        costs.append(cost)
    return int(np.argmin(costs)), costs


def _pixels_of(cluster: Cluster, pixels: np.ndarray) -> np.ndarray:
    return np.asarray(pixels)[cluster.index]


def cluster_at_pixel(clusters: list[Cluster], pixels: np.ndarray, prompt: tuple[float, float]) -> int:
    """The cluster with a point nearest the prompt pixel (u, v); ``pixels`` (N, 2) the pixel of
    each clustered point (the cloud ``object_clusters`` was given)."""
    if not clusters:
        raise ValueError("cluster_at_pixel: no object cluster above the table")
    dist = [np.min(np.linalg.norm(_pixels_of(c, pixels) - np.asarray(prompt, float), axis=1)) for c in clusters]
    return int(np.argmin(dist))


def cluster_in_box(clusters: list[Cluster], pixels: np.ndarray, box: tuple[float, float, float, float]) -> int:
    """The cluster with the most points inside the pixel box (u0, v0, u1, v1)."""
    if not clusters:
        raise ValueError("cluster_in_box: no object cluster above the table")
    u0, v0, u1, v1 = box
    counts = []
    for c in clusters:
        p = _pixels_of(c, pixels)
        counts.append(int(((p[:, 0] >= u0) & (p[:, 0] <= u1) & (p[:, 1] >= v0) & (p[:, 1] <= v1)).sum()))
    if max(counts) == 0:
        raise ValueError(f"cluster_in_box: no cluster has a point in the box {box}")
    return int(np.argmax(counts))


def cluster_mask(cluster: Cluster, pixels: np.ndarray, shape: tuple[int, int], *, close_px: int = 2) -> np.ndarray:
    """(H, W) bool mask of the cluster's pixels (``pixels`` (N, 2) int (u, v) of the clustered
    cloud), with holes up to ``close_px`` px closed (depth dropouts inside the object)."""
    import cv2

    mask = np.zeros(shape, np.uint8)
    p = _pixels_of(cluster, pixels).astype(int)
    mask[p[:, 1], p[:, 0]] = 1
    if close_px > 0:
        size = 2 * close_px + 1
        mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size)))
    return mask.astype(bool)
