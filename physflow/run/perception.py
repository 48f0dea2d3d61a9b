"""What one run perceives with: its camera, its oracle switches, the grounding of the task's object.

:class:`Perception` is built once per run (after ``env.reset``) and handed to the flow request,
the video source and the executors, so every stage reads the scene through the same camera and
the same ``physflow.run.oracle.Truths``. Oracle on, each answer comes from the simulator (the
renderer's segmentation ids, the task's table height and boxes); off, from the camera's image.
"""

from __future__ import annotations

import numpy as np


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

    def observe(self):
        """A new ``RobotView`` of the scene now."""
        return self.camera.observe()

    def object_mask(self, view) -> np.ndarray:
        """(H, W) bool: the task's object in ``view``."""
        self.truths.require("grounding", "the object's mask")
        return np.isin(view.segmentation, np.asarray(self.u.task_spec().segmentation_ids))

    def table_height(self, view) -> float:
        """z [m] of the table top."""
        self.truths.require("table_height", "the table's height")
        return float(self.u.task_spec().table_height)

    def obstacles(self, view) -> tuple:
        """World AABBs ((3,) centre, (3,) half size) [m] the robot must clear."""
        self.truths.require("obstacles", "the collision world")
        return tuple((np.asarray(b.centre), np.asarray(b.half_size)) for b in self.u.task_spec().obstacles)
