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
    """One view parsed without labels: the table plane, the clusters above it, the cloud they
    index (N, 3) [m] and the pixel (u, v) of each of its points (N, 2) int."""

    plane: object
    clusters: list
    pixels: np.ndarray
    points: np.ndarray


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
        # The embedded imaginer renders in the simulator's scene: where it draws the moved object in
        # the first frame is where the object is (what the first frame shows). Nothing else reads it.
        pose = getattr(self.u, "object_pose_np", None)
        self.render_anchor = pose().matrix() if spec.object_kind == "rigid" and pose is not None else None
        opening = getattr(self.u, "opening", None)  # the drawer's, likewise: where the video starts it
        self.render_opening = float(opening()[0]) if spec.object_kind == "articulated" and opening else None
        self._parsed: tuple | None = None
        self._part: tuple | None = None  # (view, its FrontPart): the last view's, as _parsed
        self.first_view = None  # the run's first RobotView (its first look)
        self._table_top: float | None = None
        self.conditioning: dict | None = None  # what the imagined videos were conditioned on (results.json)
        self.rope_sensing = None  # physflow.run.rope_sensing.PerceivedRope, from the rope's first look
        self.object_sensing = None  # physflow.run.object_sensing.PerceivedObject (the plush), from its first look
        self.twin: dict | None = None  # the rope twin's identification record (results.json twin)

    def observe(self):
        """A new ``RobotView`` of the scene now (the first one is kept as ``first_view``)."""
        view = self.camera.observe()
        if self.first_view is None:
            self.first_view = view
        return view

    def descriptions(self):
        """(object, target or None) ``ObjectDescription`` of the task (``physflow.run.targets``), or
        what the user states of their own spring-mass object (``targets.stated_objects``)."""
        from physflow.run.targets import stated_objects

        return stated_objects(self.u)

    def parse(self, view) -> SceneParse:
        """The table plane and the object clusters of ``view`` (computed once per view)."""
        from physflow.flow.scene_clusters import object_clusters, table_plane

        if self._parsed is None or self._parsed[0] is not view:  # the last view's parse is kept
            valid = view.depth > 0
            v, u = np.nonzero(valid)
            points = view.pixels_to_world(np.stack([u, v], axis=1), view.depth[v, u])
            plane = table_plane(points, seed=self.cfg.seed)
            low = self.cluster_floor()
            self._parsed = (view, SceneParse(plane, object_clusters(points, view.rgb[valid], plane, min_height=low),
                                             np.stack([u, v], axis=1), points))
        return self._parsed[1]

    def cluster_floor(self, default: float = 0.008) -> float:
        """[m] over the table where clusters begin: ``default``, or two thirds of the task's object's
        stated height where it is thinner (the towel: 4 mm; the table's points lie within ~3 mm)."""
        from physflow.run.targets import states_objects

        if not states_objects(self.u.TASK_ID):
            return default
        return min(default, 2 / 3 * float(self.descriptions()[0].size[2]))

    @property
    def is_part(self) -> bool:
        """Whether the task's object is a part of its target's cluster (the drawer of its cabinet)."""
        from physflow.run.targets import PART_OF_TARGET

        return self.u.TASK_ID in PART_OF_TARGET

    def object_cluster(self, view, near: np.ndarray | None = None, reach: float = 0.08) -> int | None:
        """Index into ``parse(view).clusters`` of the task's object, or None if there is none.
        ``near`` (3,) [m]: where it is expected (a re-observation): only clusters within
        ``reach`` [m] of it count (a held object hidden by the hand is not the board below).
        A part (``is_part``): the cluster of its target it is part of."""
        from physflow.flow.object_choice import choose_cluster

        clusters = self.parse(view).clusters
        if self.is_part:
            return self._target_index(view) if clusters else None
        index = list(range(len(clusters)))
        if near is not None:
            index = [i for i in index if np.linalg.norm(clusters[i].points.mean(axis=0) - near) <= reach]
        if not index:
            return None
        return index[choose_cluster([clusters[i] for i in index], self.descriptions()[0], near=near)[0]]

    def target_cluster(self, view):
        """The task's target object (saucer, board, pot...) in ``view``: the cluster, other than
        the object's, that best fits the target's description."""
        from physflow.flow.object_choice import choose_cluster

        if self.descriptions()[1] is None:
            from physflow.flow.types import FlowFormatError

            raise FlowFormatError(f"{self.u.TASK_ID} states no target object besides the {self.object_name}")
        return self.parse(view).clusters[self._target_index(view)]

    def _target_index(self, view) -> int:
        from physflow.flow.object_choice import choose_cluster
        from physflow.flow.types import FlowFormatError

        clusters = self.parse(view).clusters
        skip = None if self.is_part else self.object_cluster(view)
        index = [i for i in range(len(clusters)) if i != skip]
        if not index:
            raise FlowFormatError(f"no cluster besides the {self.object_name} to be the {self.descriptions()[1].name}")
        return index[choose_cluster([clusters[i] for i in index], self.descriptions()[1])[0]]

    def object_part(self, view):
        """``physflow.flow.front_part.FrontPart`` of the drawer in its perceived cabinet's cluster
        of ``view`` (``is_part``), its indices into that cluster's points."""
        from physflow.flow.front_part import front_part

        if self._part is None or self._part[0] is not view:
            parsed = self.parse(view)
            cabinet = parsed.clusters[self._target_index(view)]
            pixels = parsed.pixels[cabinet.index]
            part, body = self.descriptions()
            self._part = (view, front_part(cabinet.points, view.rgb[pixels[:, 1], pixels[:, 0]] / 255.0,
                                           parsed.plane.z, part_colour=part.colour, body_colour=body.colour))
        return self._part[1]

    def goal_plan(self, view, start: np.ndarray):
        """``physflow.run.goal_rules.RigidGoalPlan`` of the object from ``start`` (4, 4): the
        task's goal relative to the target perceived in ``view``."""
        from physflow.run.goal_rules import rigid_goal

        return rigid_goal(self.u.TASK_ID, start, self.target_cluster(view), self.parse(view).plane.z)

    def object_mask(self, view, near: np.ndarray | None = None) -> np.ndarray:
        """(H, W) bool: the task's object in ``view`` (``near``: see :meth:`object_cluster`)."""
        from physflow.flow.object_choice import cluster_mask

        if self.truths.use("grounding"):
            return np.isin(view.segmentation, np.asarray(self.u.task_spec().segmentation_ids))
        parsed = self.parse(view)
        k = self.object_cluster(view, near)
        if k is None:  # nothing there: the stages after say what that breaks
            return np.zeros(view.shape, bool)
        if self.is_part:  # the drawer: the cabinet's front (near: it is where the cabinet is)
            from dataclasses import replace

            try:
                part = self.object_part(view)
            except ValueError:  # no handle seen (the hand over it)
                return np.zeros(view.shape, bool)
            return cluster_mask(replace(parsed.clusters[k], index=parsed.clusters[k].index[part.index]),
                                parsed.pixels, view.shape)
        return cluster_mask(parsed.clusters[k], parsed.pixels, view.shape)

    def table_height(self, view) -> float:
        """z [m] of the table top."""
        if self.truths.use("table_height"):
            return float(self.u.task_spec().table_height)
        return self.parse(view).plane.z

    def table_top(self) -> float:
        """z [m] of the table top the run plans over: :meth:`table_height` of ``first_view``
        (looked at now if the run has not looked yet), the same for every later ask."""
        if self._table_top is None:
            self._table_top = self.table_height(self.first_view if self.first_view is not None else self.observe())
        return self._table_top

    def obstacles(self, view, margin: float = 0.01, table_thickness: float = 0.04) -> tuple:
        """World AABBs ((3,) centre, (3,) half size) [m] the robot must clear: without the
        ``obstacles`` oracle, the table (the extent of the plane's points the camera saw, grown
        by 2 cm, ``table_thickness`` deep) and every cluster but the object's, grown by
        ``margin``."""
        if self.truths.use("obstacles"):
            return tuple((np.asarray(b.centre), np.asarray(b.half_size)) for b in self.u.task_spec().obstacles)
        parsed = self.parse(view)
        table_pts = parsed.points[parsed.plane.inliers]
        lo, hi = table_pts[:, :2].min(axis=0) - 0.02, table_pts[:, :2].max(axis=0) + 0.02
        z = parsed.plane.z
        boxes = [(np.r_[(lo + hi) / 2, z - table_thickness / 2], np.r_[(hi - lo) / 2, table_thickness / 2])]
        # the drawer's cabinet stays, as the task's box does (the phases drop the box around the grasp)
        skip = None if self.is_part else self.object_cluster(view)
        boxes += [c.box(margin) for i, c in enumerate(parsed.clusters) if i != skip]
        return tuple(boxes)
