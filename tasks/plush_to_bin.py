"""Put a plush toy in a bin: a physflow spring-mass soft toy and an open bin on the table in the ManiSkill env.

The toy is the hidden plush plant of the episode seed (``plush.draw_hidden_plush``: a 9 cm
ellipsoid body with two ears, 259 particles on a 1 cm lattice with PhysTwin's radius springs,
its parameters drawn per seed from ``plush.RANGES``), resting on the table, coupled to the
gripper as ``coupled_env.CoupledObjectEnv`` couples its object: each ``env.step`` advances it
1000 substeps of 5e-5 s with the gripper's 8 controller points at the robot's pinch point;
closing the gripper attaches the particles within ``grasp_radius`` (2 cm) of them, opening
releases them. The table top is its ground; the bin's 4 walls are its ``SimParams.boxes``.

The bin (``plush.Bin``: 18 x 18 cm inside, walls 1 cm thick and 9 cm tall, its floor the table)
is also one static SAPIEN actor of 4 visual + collision boxes at the same place, so the robot
collides with its walls and the sensor camera sees them. The toy is drawn by one kinematic
sphere bead per particle (a particle radius, each its own segmentation id) in ``PLUSH_COLOUR``
with its own brightness and darker spots (``plush.bead_colours``);
``set_object_particles`` draws the beads elsewhere (an imagined frame) and ``object_clouds``
gives what depth sensors see of the toy (the bin's walls hide what lies behind them). The
sensor camera stands higher and nearer than the scene's default: the toy is carried up to ~20 cm.

Randomisation (per seed): the bin's centre in ``BIN_CENTRE`` +- ``BIN_SPREAD`` [m]; the toy's
centroid ``PLUSH_DISTANCE`` (0.22 m) from it in a uniform direction, redrawn until every
particle lies in ``REACH_REGION`` (both arms' reach and the camera's view); the toy's yaw
uniform in [-pi, pi).

Goal (``TaskSpec.goal``): the toy at rest in the bin (``HiddenPlush.in_bin_points``: its rest
particles moved so their xy centroid is the bin's centre). Success (``plush.bin_success``):
every particle inside the bin's inner volume and the fastest particle below ``REST_SPEED``
(5 cm/s). Metrics: ``inside_fraction``, ``max_speed`` [m/s], ``centroid_distance`` [m] (the
toy's xy centroid to the bin's centre), ``grasped``.
"""

from __future__ import annotations

import numpy as np
import sapien
import torch

from mani_skill.utils.registration import register_env

from .coupled_env import CoupledObjectEnv
from .gripper_coupling import GripperCoupling
from .plush import BIN_COLOUR, Bin, HiddenPlush, PlushGeometry, bead_colours, bin_metrics, bin_success, draw_hidden_plush
from .rope_coupling import REACH_REGION
from .rope_sensors import BoxOccluder
from .spec import Box, DeformableGoal
from .textures import speckle_texture, textured_material

BIN_CENTRE, BIN_SPREAD = (-0.06, 0.0), (0.04, 0.08)  # m
PLUSH_DISTANCE = 0.22  # m: the toy's centroid to the bin's centre at the start
DT = 5e-5  # s: the toy's substep
PLACE_TRIES = 64


@register_env("PhysflowPlushToBin-v1", max_episode_steps=400)
class PlushToBinEnv(CoupledObjectEnv):
    TASK_ID = "PhysflowPlushToBin-v1"
    INSTRUCTION = "put the plush toy in the bin"
    OBJECT_NAME = "plush toy"
    OBJECT_KIND = "deformable"
    STATE_GROUP = "plush"
    # higher than the scene's default: the toy is carried up to ~20 cm over the table
    SENSOR_EYE, SENSOR_TARGET = (0.30, 0.15, 0.62), (-0.10, 0.0, 0.05)

    def __init__(self, *args, geometry: PlushGeometry = PlushGeometry(), grasp_radius: float = 0.02, **kwargs):
        """geometry: the toy's shape, lattice and spring search; grasp_radius [m] per controller point."""
        self.geometry, self.grasp_radius = geometry, float(grasp_radius)
        self.hidden: HiddenPlush | None = None  # drawn at each reset
        self.plush: GripperCoupling | None = None
        self.bin_box = Bin(BIN_CENTRE)
        super().__init__(*args, **kwargs)

    def _coupling(self):
        return self.plush

    def _build_objects(self):
        self.beads = []
        for i, colour in enumerate(bead_colours(self.geometry)):
            b = self.scene.create_actor_builder()
            mat = sapien.render.RenderMaterial(base_color=[*colour, 1.0], roughness=0.9)
            b.add_sphere_visual(radius=self.geometry.particle_radius, material=mat)
            b.initial_pose = sapien.Pose([0, 0, 0.5 + 0.01 * i])
            self.beads.append(b.build_kinematic(name=f"plush_bead_{i}"))
        wall_mat = textured_material(speckle_texture(BIN_COLOUR, 71, dots=200))
        b = self.scene.create_actor_builder()
        for centre, half in Bin((0.0, 0.0)).walls():  # in the bin's frame: the actor is posed per episode
            b.add_box_collision(sapien.Pose(centre), list(half))
            b.add_box_visual(sapien.Pose(centre), list(half), material=wall_mat)
        b.initial_pose = sapien.Pose([*BIN_CENTRE, 0.0])
        self.bin_actor = b.build_kinematic(name="bin")

    def _bead_poses(self, points=None):
        return (sapien.Pose(p) for p in (self._particles() if points is None else points))

    def _place_objects(self, rng, options):
        low, high = np.asarray(REACH_REGION)
        centre = np.asarray(BIN_CENTRE) + rng.uniform(-1, 1, 2) * np.asarray(BIN_SPREAD)
        self.bin_box = Bin(tuple(centre))
        seed = int(self._episode_seed[0])
        for _ in range(PLACE_TRIES):
            angle, yaw = rng.uniform(-np.pi, np.pi, 2)
            toy = centre + PLUSH_DISTANCE * np.array([np.cos(angle), np.sin(angle)])
            hidden = draw_hidden_plush(seed, self.bin_box, centre=toy, yaw=float(yaw), geometry=self.geometry)
            xy = hidden.points[:, :2]
            if ((xy >= low) & (xy <= high)).all():
                break
        else:
            raise RuntimeError(f"PlushToBin: no toy placement in REACH_REGION in {PLACE_TRIES} draws")
        self.hidden = hidden
        self._set_actor_pose(self.bin_actor, [*centre, self.bin_box.table_height], [1.0, 0.0, 0.0, 0.0])
        self.plush = GripperCoupling(hidden.builder(), hidden.params, dt=DT, grasp_radius=self.grasp_radius)
        self._reset_coupling(hidden.points)

    # ---- interfaces -----------------------------------------------------------------------
    def plush_positions(self) -> np.ndarray:
        """(N,3) the toy's particles [m]."""
        return self._particles()

    def plush_velocities(self) -> np.ndarray:
        """(N,3) the toy's particle velocities [m/s]."""
        return self.plush.state.velocities()[0].astype(np.float64)

    def plush_held(self) -> int:
        """How many controller springs hold the toy."""
        return self.plush.held()

    def hidden_plant(self) -> dict:
        """The toy's drawn values (``HiddenPlush.privileged``), for evaluation only."""
        return self.hidden.privileged()

    def set_plush_particles(self, points, velocities=None) -> None:
        """Set the toy's particles (N,3) [m] and velocities (N,3) [m/s] (default zero) kinematically (grasp kept)."""
        pts = np.asarray(points, float)
        vel = np.zeros_like(pts) if velocities is None else np.asarray(velocities, float)
        n = self.plush.particle_count
        if pts.shape != (n, 3) or vel.shape != (n, 3) or not (np.isfinite(pts).all() and np.isfinite(vel).all()):
            raise ValueError(f"set_plush_particles: need finite ({n}, 3) points and velocities, got {pts.shape}, "
                             f"{vel.shape}")
        self.plush.state.set_positions(pts)
        self.plush.state.set_velocities(vel)
        self._update_beads()

    def _sensor_occluders(self) -> list:
        return [BoxOccluder(c, h) for c, h in self.bin_box.walls()]  # the bin's walls

    def _goal(self) -> DeformableGoal:
        return DeformableGoal(start_particles=self._particles(), goal_particles=self.hidden.in_bin_points())

    def _task_obstacles(self) -> list[Box]:
        return [Box(f"bin_wall_{k}", c, h) for k, (c, h) in enumerate(self.bin_box.walls())]

    def _metrics(self) -> dict:
        return bin_metrics(self._particles(), self.plush_velocities(), self.bin_box)

    def _evaluate(self):
        m = self._metrics()
        return dict(success=torch.tensor([bin_success(m)]),
                    **{k: torch.tensor([m[k]], dtype=torch.float32) for k in
                       ("inside_fraction", "max_speed", "centroid_distance")},
                    grasped=torch.tensor([self.plush.grasped]))

    def _reach_point(self) -> torch.Tensor:
        x = self._particles()
        return torch.tensor(x[np.argmax(x[:, 2])], dtype=torch.float32)[None]  # the toy's top

    def _goal_distance(self) -> torch.Tensor:
        return torch.tensor([self._metrics()["centroid_distance"]], dtype=torch.float32)

    def _privileged_obs(self) -> dict:
        return dict(plush_positions=torch.tensor(self._particles(), dtype=torch.float32).reshape(1, -1))
