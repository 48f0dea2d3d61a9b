"""``PhysflowCustomDeformable-v1``: a physflow ManiSkill scene with your own spring-mass object.

The shared physflow scene (table, cameras, Panda or Spot) with one
``physflow.sim.objects.DeformableObject`` (``deformable_from_mesh`` / ``deformable_from_points``)
resting on the table: its particles turned by ``start``'s yaw about z, their xy centroid at
``start``'s (x, y) (+- ``jitter`` per seed), the lowest a particle radius over the table. It lives
inside the env as PlushToBin's toy does (``coupled_env.CoupledObjectEnv``): its own springs and
masses, the ``physics`` given (``SimParams`` damping, friction and elasticity; PhysTwin's
defaults where left out), 1000 substeps of 5e-5 s an env step, grasped through the gripper's
controller points. One kinematic sphere bead per particle draws it, in ``colour`` with a
brightness of its own per bead and darker spots (the tracker's texture).

Goal: the object at rest with its xy centroid at ``goal`` = (x, y) [m] (``TaskSpec.goal``: its
particles moved there). Success: the centroid within ``tolerance`` [m] of the goal and the
fastest particle below ``REST_SPEED``. Metrics: ``centroid_distance`` [m], ``max_speed`` [m/s],
``grasped``.

What the run's grounding takes the user to state of the object (``physflow.run.targets.custom_objects``):
its name, its footprint and height at rest (from ``custom_object``) and ``colour``. It runs from Python, with the object:
``physflow.run.custom.run_custom_deformable``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import sapien
import torch

from mani_skill.utils.registration import register_env

from physflow.tasks import CUSTOM_DEFORMABLE_TASK_ID

from .coupled_env import CoupledObjectEnv
from .gripper_coupling import GripperCoupling
from .plush import REST_SPEED, patterned_colours
from .rope_coupling import REACH_REGION
from .spec import DeformableGoal

DT = 5e-5  # s: the object's substep (the other coupled objects')
BEAD_SHARE = 0.6  # of the particles' median spacing: the radius each particle stands for
# PhysTwin's configs/real.yaml defaults, where ``physics`` leaves a value out
DEFAULT_PHYSICS = dict(dashpot_damping=100.0, drag_damping=3.0, ground_friction=0.5, ground_elasticity=0.1)


@dataclass(frozen=True)
class CustomGeometry:
    """spacing [m]: the particles' median spacing (``lattice_pitch``); particle_radius [m]: the
    sphere each particle stands for (the beads, the sensors' surface)."""

    spacing: float
    particle_radius: float


def lattice_pitch(points: np.ndarray) -> float:
    """[m] the median distance from each particle of ``points`` (N,3) to its nearest other one."""
    from scipy.spatial import cKDTree

    dist, _ = cKDTree(points).query(points, k=2)
    return float(np.median(dist[:, 1]))


def placed_points(local: np.ndarray, xy, yaw: float, ground: float) -> np.ndarray:
    """(N,3) [m] ``local`` (N,3) turned by ``yaw`` [rad] about z, its xy centroid at ``xy``, its
    lowest point at ``ground`` [m]."""
    c, s = np.cos(yaw), np.sin(yaw)
    pts = np.asarray(local, float) @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]).T
    return pts + np.r_[np.asarray(xy, float) - pts[:, :2].mean(0), ground - pts[:, 2].min()]


def goal_metrics(points: np.ndarray, velocities: np.ndarray, goal_xy) -> dict:
    """centroid_distance [m] from the xy centroid of ``points`` (N,3) to ``goal_xy`` (2,), and
    max_speed [m/s] of ``velocities`` (N,3)."""
    pts = np.asarray(points, float)
    return dict(centroid_distance=float(np.linalg.norm(pts[:, :2].mean(0) - np.asarray(goal_xy, float))),
                max_speed=float(np.linalg.norm(np.asarray(velocities, float), axis=1).max()))


def goal_success(metrics: dict, tolerance: float) -> bool:
    """The centroid within ``tolerance`` [m] of the goal, every particle slower than ``REST_SPEED``."""
    return bool(metrics["centroid_distance"] <= tolerance and metrics["max_speed"] < REST_SPEED)


@register_env(CUSTOM_DEFORMABLE_TASK_ID, max_episode_steps=400)
class CustomDeformableEnv(CoupledObjectEnv):
    TASK_ID = CUSTOM_DEFORMABLE_TASK_ID
    INSTRUCTION = "move the object onto the goal"
    OBJECT_NAME = "object"
    OBJECT_KIND = "deformable"
    STATE_GROUP = "custom_object"

    def __init__(self, *args, custom_object=None, start=(-0.12, -0.12, 0.0), goal=(-0.05, 0.12),
                 physics: dict | None = None, tolerance: float = 0.03, jitter: float = 0.01,
                 colour=(0.3, 0.55, 0.85), grasp_radius: float = 0.02, **kwargs):
        """See the module docstring; start = (x, y, yaw) [m, rad], goal = (x, y) [m]."""
        from physflow.sim.objects import DeformableObject

        tid = CUSTOM_DEFORMABLE_TASK_ID
        if not isinstance(custom_object, DeformableObject):
            raise ValueError(f"{tid} needs custom_object=<physflow.sim.objects.DeformableObject>, "
                             f"got {type(custom_object).__name__}")
        if len(start) != 3 or len(goal) != 2:
            raise ValueError(f"{tid}: start must be (x, y, yaw), goal (x, y); got {start}, {goal}")
        unknown = set(physics or {}) - set(DEFAULT_PHYSICS)
        if unknown:
            raise ValueError(f"{tid}: physics: unknown keys {sorted(unknown)}; known: {sorted(DEFAULT_PHYSICS)}")
        self.custom = custom_object
        self.start, self.goal_xy = tuple(map(float, start)), np.asarray(goal, float)
        self.physics = dict(DEFAULT_PHYSICS, **(physics or {}))
        self.tolerance, self.jitter, self.colour = float(tolerance), float(jitter), tuple(colour)
        self.grasp_radius = float(grasp_radius)
        spacing = lattice_pitch(custom_object.particles)
        # a mesh's thinned samples lie irregularly: beads of 0.6 of their spacing close the gaps between them
        self.geometry = CustomGeometry(spacing, BEAD_SHARE * spacing)
        self.OBJECT_NAME = custom_object.name
        self.coupling: GripperCoupling | None = None
        self.rest_points: np.ndarray | None = None
        self._check_reach()
        super().__init__(*args, **kwargs)

    def _check_reach(self) -> None:
        """Every particle at the start and at the goal (any yaw) lies in ``REACH_REGION``."""
        low, high = np.asarray(REACH_REGION)
        local = self.custom.particles[:, :2] - self.custom.particles[:, :2].mean(0)
        reach = float(np.linalg.norm(local, axis=1).max()) + self.jitter
        for name, xy in (("start", self.start[:2]), ("goal", self.goal_xy)):
            xy = np.asarray(xy, float)
            if ((xy - reach < low) | (xy + reach > high)).any():
                raise ValueError(f"{CUSTOM_DEFORMABLE_TASK_ID}: {name} ({xy[0]:g}, {xy[1]:g}) puts the object "
                                 f"(radius {reach:.3f} m) outside the reach region x in [{low[0]:g}, {high[0]:g}], "
                                 f"y in [{low[1]:g}, {high[1]:g}] m")

    def _coupling(self):
        return self.coupling

    def _build_objects(self):
        self.beads = []
        colours = patterned_colours(self.custom.particles, self.colour, seed=70, patch=2 * self.geometry.spacing)
        for i, colour in enumerate(colours):
            b = self.scene.create_actor_builder()
            mat = sapien.render.RenderMaterial(base_color=[*colour, 1.0], roughness=0.9)
            b.add_sphere_visual(radius=self.geometry.particle_radius, material=mat)
            b.initial_pose = sapien.Pose([0, 0, 0.5 + 0.01 * i])
            self.beads.append(b.build_kinematic(name=f"{self.custom.name}_bead_{i}"))

    def _bead_poses(self, points=None):
        return (sapien.Pose(p) for p in (self._particles() if points is None else points))

    def _place_objects(self, rng, options):
        from physflow.sim import SimParams
        from physflow.sim.objects import build_spring_mass

        xy = np.asarray(self.start[:2]) + rng.uniform(-1, 1, 2) * self.jitter
        ground = self.geometry.particle_radius  # the table top is z = 0
        self.rest_points = placed_points(self.custom.particles, xy, self.start[2], ground)
        params = SimParams(ground_height=ground, **self.physics)
        obj = self.custom  # a builder of its own: the coupling adds its controllers to the one it is given
        builder = build_spring_mass(obj.name, obj.particles, obj.springs, obj.stiffness).builder
        self.coupling = GripperCoupling(builder, params, dt=DT, grasp_radius=self.grasp_radius)
        self._reset_coupling(self.rest_points)

    # ---- interfaces -----------------------------------------------------------------------
    def _goal(self) -> DeformableGoal:
        shift = self.goal_xy - self.rest_points[:, :2].mean(0)
        return DeformableGoal(start_particles=self._particles(), goal_particles=self.rest_points + np.r_[shift, 0.0])

    def _metrics(self) -> dict:
        return goal_metrics(self._particles(), self.object_velocities(), self.goal_xy)

    def _evaluate(self):
        m = self._metrics()
        return dict(success=torch.tensor([goal_success(m, self.tolerance)]),
                    centroid_distance=torch.tensor([m["centroid_distance"]], dtype=torch.float32),
                    max_speed=torch.tensor([m["max_speed"]], dtype=torch.float32),
                    grasped=torch.tensor([self.coupling.grasped]))

    def _reach_point(self) -> torch.Tensor:
        x = self._particles()
        return torch.tensor(x[np.argmax(x[:, 2])], dtype=torch.float32)[None]

    def _goal_distance(self) -> torch.Tensor:
        return torch.tensor([self._metrics()["centroid_distance"]], dtype=torch.float32)

    def _privileged_obs(self) -> dict:
        return dict(object_positions=torch.tensor(self._particles(), dtype=torch.float32).reshape(1, -1))
