"""Fold a towel in half, corner onto corner: a physflow spring-mass cloth living inside the ManiSkill env.

The towel is the hidden cloth plant of the episode seed (``cloth.draw_hidden_cloth``: a 0.24 x
0.24 m sheet of 13 x 13 particles with PhysTwin's radius springs, its parameters drawn per seed
from ``cloth.RANGES``), lying flat on the table, coupled to the gripper as
``coupled_env.CoupledObjectEnv`` couples its object: each ``env.step`` advances it 1000
substeps of 5e-5 s with the gripper's 8 controller points at the robot's pinch point; closing
the gripper attaches the particles within ``grasp_radius`` (2 cm) of them, opening releases
them. The table top is its ground. No self-collision: a folded layer rests on the table through
the layer under it (PhysTwin's cloth config collides the cloth with itself; physflow's particle
collision is between objects only), which the footprint (a projection) does not see.

Drawn by one kinematic visual tile per particle (a spacing-square, two particle radii thick,
turned with the sheet's surface there; each its own segmentation id), the half that moves in
the fold in one colour, the half it folds onto in another.

Randomisation (per seed): the centre in ``CLOTH_CENTRE`` +- ``CLOTH_SPREAD`` [m], the yaw
uniform in [-pi, pi); every particle of the start and of the goal lies in ``REACH_REGION``
(both arms' reach and the camera's view). The fold line is the towel's own midline x = 0 (its
frame: ``hidden.pose``), the half at x > 0 laid over the other.

Goal (``TaskSpec.goal``): the sheet folded in half (``HiddenCloth.folded_points``: the moving
half mirrored over the fold line, one layer up). Success: both moved corners within
``CORNER_DISTANCE`` (3 cm) of the corners they fold onto, and the footprint (the sheet's
triangles projected on the table, rasterised at 1 mm: ``cloth.footprint_area``) within 60 % of
half the towel's area A: |footprint - A/2| <= 0.6 A/2 (ratio to A in [0.2, 0.8]; the flat towel,
ratio 1, fails). Metrics: ``corner_distance`` (the larger) and ``corner_distance_0/1`` [m],
``footprint_area`` [m^2], ``area_ratio``, ``grasped``.
"""

from __future__ import annotations

import numpy as np
import sapien
import torch
from scipy.spatial.transform import Rotation

from mani_skill.utils.registration import register_env

from .cloth import (HALF_COLOURS, ClothGeometry, HiddenCloth, corner_distances, draw_hidden_cloth, fold_metrics, fold_success,
                    tile_frames)
from .coupled_env import CoupledObjectEnv
from .gripper_coupling import GripperCoupling
from .spec import DeformableGoal
from .textures import stripe_texture, textured_material

CLOTH_CENTRE, CLOTH_SPREAD = (-0.085, -0.06), (0.03, 0.04)
DT = 5e-5  # s: the cloth's substep


@register_env("PhysflowFoldCloth-v1", max_episode_steps=400)
class FoldClothEnv(CoupledObjectEnv):
    TASK_ID = "PhysflowFoldCloth-v1"
    INSTRUCTION = "fold the towel in half, corner onto corner"
    OBJECT_NAME = "towel"
    OBJECT_KIND = "deformable"
    STATE_GROUP = "cloth"
    # high over the table's near side, looking down on the towel: the fold's arc (up to ~15 cm)
    # in view, the hand at its look position (up and back) above the image's top edge
    SENSOR_EYE, SENSOR_TARGET = (0.25, 0.10, 0.60), (-0.09, -0.06, 0.02)

    def __init__(self, *args, geometry: ClothGeometry = ClothGeometry(), grasp_radius: float = 0.02, **kwargs):
        """geometry: the towel's size, grid and spring search; grasp_radius [m] per controller point."""
        self.geometry, self.grasp_radius = geometry, float(grasp_radius)
        self.hidden: HiddenCloth | None = None  # drawn at each reset
        self.cloth: GripperCoupling | None = None
        super().__init__(*args, **kwargs)

    def _coupling(self):
        return self.cloth

    def _build_objects(self):
        mats = [textured_material(stripe_texture(c, tuple(0.7 * np.asarray(c)), seed=90 + k, stripes=4))
                for k, c in enumerate(HALF_COLOURS)]
        g = self.geometry
        moving = g.local_points()[:, 0] > 1e-9
        half = [g.spacing / 2, g.spacing / 2, g.particle_radius]
        self.beads = []
        for i, on_moving in enumerate(moving):
            b = self.scene.create_actor_builder()
            b.add_box_visual(half_size=half, material=mats[0 if on_moving else 1])
            b.initial_pose = sapien.Pose([0, 0, 0.5 + 0.01 * i])
            self.beads.append(b.build_kinematic(name=f"cloth_tile_{i}"))

    def _bead_poses(self, points=None):
        x = self._particles() if points is None else np.asarray(points, float)
        q = Rotation.from_matrix(tile_frames(x, self.geometry)).as_quat()  # xyzw
        return (sapien.Pose(p, [w[3], w[0], w[1], w[2]]) for p, w in zip(x, q))

    def _place_objects(self, rng, options):
        centre = np.asarray(CLOTH_CENTRE) + rng.uniform(-1, 1, 2) * np.asarray(CLOTH_SPREAD)
        yaw = float(rng.uniform(-np.pi, np.pi))
        self.hidden = draw_hidden_cloth(int(self._episode_seed[0]), centre=centre, yaw=yaw, geometry=self.geometry,
                                        ground_height=0.0)  # the table top (TaskSpec.table_height)
        self.cloth = GripperCoupling(self.hidden.builder(), self.hidden.params, dt=DT, grasp_radius=self.grasp_radius)
        self._reset_coupling(self.hidden.points)

    # ---- interfaces -----------------------------------------------------------------------
    def cloth_positions(self) -> np.ndarray:
        """(N,3) the towel's particles [m], row-major on its grid (``geometry.grid_index()``)."""
        return self._particles()

    def corner_pairs(self) -> np.ndarray:
        """(2,2) particle ids: each row a corner that moves in the fold and the corner it folds onto."""
        return self.geometry.corner_pairs()

    def cloth_held(self) -> int:
        """How many controller springs hold the towel."""
        return self.cloth.held()

    def hidden_plant(self) -> dict:
        """The towel's drawn values (``HiddenCloth.privileged``), for evaluation only."""
        return self.hidden.privileged()

    def set_cloth_particles(self, points) -> None:
        """Set the towel's particles (N,3) [m] kinematically (zero velocity, grasp kept)."""
        pts = np.asarray(points, float)
        if pts.shape != (self.cloth.particle_count, 3) or not np.isfinite(pts).all():
            raise ValueError(f"set_cloth_particles: need finite ({self.cloth.particle_count}, 3), got {pts.shape}")
        self.cloth.state.set_positions(pts)
        self.cloth.state.set_velocities(np.zeros_like(pts))
        self._update_beads()

    def _goal(self) -> DeformableGoal:
        return DeformableGoal(start_particles=self._particles(), goal_particles=self.hidden.folded_points())

    def _evaluate(self):
        m = fold_metrics(self._particles(), self.geometry)
        d = torch.tensor(m["corner_distances"], dtype=torch.float32)
        return dict(success=torch.tensor([fold_success(m)]), corner_distance=d.max()[None],
                    corner_distance_0=d[:1], corner_distance_1=d[1:],
                    footprint_area=torch.tensor([m["footprint_area"]], dtype=torch.float32),
                    area_ratio=torch.tensor([m["area_ratio"]], dtype=torch.float32),
                    grasped=torch.tensor([self.cloth.grasped]))

    def _reach_point(self) -> torch.Tensor:
        x = self._particles()
        moving = x[self.geometry.corner_pairs()[:, 0]]
        tcp = self._tcp_matrix()[:3, 3]
        return torch.tensor(moving[np.argmin(np.linalg.norm(moving - tcp, axis=1))], dtype=torch.float32)[None]

    def _goal_distance(self) -> torch.Tensor:
        return torch.tensor([corner_distances(self._particles(), self.geometry).max()], dtype=torch.float32)

    def _privileged_obs(self) -> dict:
        return dict(cloth_positions=torch.tensor(self._particles(), dtype=torch.float32).reshape(1, -1))
