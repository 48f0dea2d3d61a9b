"""Lay the rope into a shape: StraightenRope's rope, robots and plants, a target curve as the goal.

The goal is a letter of the rope's own length lying on the table (``shape``: "U" or "S",
``physflow.tasks.rope_shapes``): legs joined by half-turns, placed per episode seed (yaw
uniform, the footprint of the start, the end's laying path and the curve redrawn until it lies
in ``REACH_REGION``: in the camera's view and both arms' reach). The target curve is what the
task states (the instruction's shape and where it is to lie, as a user's goal keyframes are):
``target_curve()`` and ``placed_shape`` read no simulator state.

Start state: the rope lies straight along the shape's first leg, from that leg's start, on
past the leg's end. One gripper can then lay it by its far end alone: each swing of the end
round to the next leg's line and pull back along it folds the rope into a half-turn that rolls
along it while table friction holds the rest (``rope_shapes.leader_path``). A curved start
would need the end to drag the whole rope first, which no fold survives.

Goal (``TaskSpec.goal``): the target curve at the particles' arc lengths (particle 0 at the
first leg's start). Success: the mean distance of ``rope_positions()`` (the centreline every
plant exposes) to the target curve <= 2 cm. Metrics: ``mean_curve_distance``,
``max_curve_distance`` [m].
"""

from __future__ import annotations

import numpy as np
import torch

from mani_skill.utils.registration import register_env

from .rope_coupling import REACH_REGION
from .rope_shapes import SWING_OUT, PlacedShape, curve_distances, draw_placement, layout
from .spec import DeformableGoal
from .straighten_rope import StraightenRopeEnv

MEAN_DISTANCE = 0.02  # m: success threshold on the centreline's mean distance to the curve
CURVE_SPACING = 0.001  # m between the target polyline's points the distances are measured to
PLACEMENT_SPREAD = (0.04, 0.06)  # m: the footprint's centre varies this much about REACH_REGION's


@register_env("PhysflowRopeToShape-v1", max_episode_steps=400)
class RopeToShapeEnv(StraightenRopeEnv):
    TASK_ID = "PhysflowRopeToShape-v1"
    INSTRUCTION = "lay the rope into the letter U"
    TAUT_PULL = 0.0  # drawing the end on after the flow would roll the last fold out of place

    def __init__(self, *args, shape: str = "U", **kwargs):
        """shape: the target letter, a key of ``physflow.tasks.rope_shapes.SHAPES`` ("U", "S")."""
        layout(shape)  # ValueError naming the known shapes
        self.shape = shape
        self.INSTRUCTION = f"lay the rope into the letter {shape}"
        self.placed_shape: PlacedShape | None = None  # the stated target, drawn at each reset
        super().__init__(*args, **kwargs)

    def _start_points(self, rng) -> np.ndarray:
        low, high = np.asarray(REACH_REGION, float)
        self.placed_shape = draw_placement(np.random.default_rng(rng.randint(2**31)), self.shape,
                                           self.rope_config.length, self._rest_height(), region=REACH_REGION,
                                           swing_out=SWING_OUT, centre=(low + high) / 2, spread=PLACEMENT_SPREAD)
        return self.placed_shape.start(self.rope_config.count)

    def target_curve(self) -> np.ndarray:
        """(M, 3) [m] the target curve, a point every ``CURVE_SPACING`` along it, at the height
        of the rope's axis lying on the table: the task's statement, not simulator state."""
        count = int(np.ceil(self.rope_config.length / CURVE_SPACING)) + 1
        return self.placed_shape.curve(count)

    def _goal(self) -> DeformableGoal:
        return DeformableGoal(start_particles=self._rope_points(),
                              goal_particles=self.placed_shape.curve(self.rope_config.count))

    def _metrics(self):
        d = curve_distances(self._rope_points(), self.target_curve())
        return torch.tensor([d.mean()], dtype=torch.float32), torch.tensor([d.max()], dtype=torch.float32)

    def _evaluate(self):
        mean, worst = self._metrics()
        return dict(success=mean <= MEAN_DISTANCE, mean_curve_distance=mean, max_curve_distance=worst,
                    grasped=self._grasped())

    def _goal_distance(self) -> torch.Tensor:
        return self._metrics()[0]
