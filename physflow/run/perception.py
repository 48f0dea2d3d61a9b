"""What one run perceives with: its camera, its oracle switches, the grounding of the task's object.

:class:`Perception` is built once per run (after ``env.reset``) and handed to the flow request,
the video source and the executors, so every stage reads the scene through the same camera and
the same ``physflow.run.oracle.Truths``. Oracle on, each answer comes from the simulator (the
renderer's segmentation ids, the task's table height and boxes); off, from the camera's image.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SceneParse:
    """One view parsed without labels: the table plane, the clusters above it, and the pixel
    (u, v) of every point of the cloud they index (N, 2) int."""

    plane: object
    clusters: list
    pixels: np.ndarray


class Perception:
    """The camera and the per-run answers about the scene.

    Args:
        env: the physflow task env, reset to the episode.
        cfg: the run's ``TaskConfig``.
        truths: the run's ``Truths`` (default: the config's switches).
    """

    def __init__(self, env, cfg, truths=None) -> None:
        from physflow.run.oracle import Truths
        from physflow.run.robot_camera import RobotCamera

        self.env, self.u, self.cfg = env, getattr(env, "unwrapped", env), cfg
        self.truths = Truths.from_config(cfg) if truths is None else truths
        self.camera = RobotCamera(self.u, self.truths, seed=cfg.seed)
        spec = self.u.task_spec()  # the public part: names, kind, instruction, camera
        self.object_name, self.object_kind, self.instruction = spec.object_name, spec.object_kind, spec.instruction
        self._parsed: tuple | None = None

    def observe(self):
        """A new ``RobotView`` of the scene now."""
        return self.camera.observe()

    def descriptions(self):
        """(object, target) ``ObjectDescription`` of the task (``physflow.run.targets``)."""
        from physflow.run.targets import task_objects

        return task_objects(self.u.TASK_ID)

    def parse(self, view) -> SceneParse:
        """The table plane and the object clusters of ``view`` (computed once per view)."""
        from physflow.flow.scene_clusters import object_clusters, table_plane

        if self._parsed is None or self._parsed[0] is not view:  # the last view's parse is kept
            valid = view.depth > 0
            v, u = np.nonzero(valid)
            points = view.pixels_to_world(np.stack([u, v], axis=1), view.depth[v, u])
            plane = table_plane(points, seed=self.cfg.seed)
            self._parsed = (view, SceneParse(plane, object_clusters(points, view.rgb[valid], plane),
                                             np.stack([u, v], axis=1)))
        return self._parsed[1]

    def object_cluster(self, view, near: np.ndarray | None = None) -> int:
        """Index into ``parse(view).clusters`` of the task's object (``near`` (3,) [m]: where it is
        expected, for a re-observation)."""
        from physflow.flow.object_choice import choose_cluster

        return choose_cluster(self.parse(view).clusters, self.descriptions()[0], near=near)[0]

    def object_mask(self, view, near: np.ndarray | None = None) -> np.ndarray:
        """(H, W) bool: the task's object in ``view`` (``near``: see :meth:`object_cluster`)."""
        from physflow.flow.object_choice import cluster_mask

        if self.truths.use("grounding"):
            return np.isin(view.segmentation, np.asarray(self.u.task_spec().segmentation_ids))
        parsed = self.parse(view)
        if not parsed.clusters:  # nothing above the table: the stages after say what that breaks
            return np.zeros(view.shape, bool)
        return cluster_mask(parsed.clusters[self.object_cluster(view, near)], parsed.pixels, view.shape)

    def table_height(self, view) -> float:
        """z [m] of the table top."""
        if self.truths.use("table_height"):
            return float(self.u.task_spec().table_height)
        return self.parse(view).plane.z

    def obstacles(self, view) -> tuple:
        """World AABBs ((3,) centre, (3,) half size) [m] the robot must clear."""
        self.truths.require("obstacles", "the collision world")
        return tuple((np.asarray(b.centre), np.asarray(b.half_size)) for b in self.u.task_spec().obstacles)
