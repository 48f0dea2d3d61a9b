"""Straighten a rope: a physflow spring-mass rope living inside the ManiSkill env.

The rope is coupled to the gripper as ``coupled_env.CoupledObjectEnv`` couples its object:
each ``env.step`` advances it by the control period with the gripper's 8 controller points at
the robot's pinch point; closing the gripper attaches the rope particles within 2 cm of them,
opening releases them. The table top is the rope's ground. The rope is drawn by one kinematic
visual sphere per particle (each its own segmentation id, listed in
``TaskSpec.segmentation_ids``), in coloured bands.

Randomisation (per seed): a C/S-shaped planar curve (see ``rope_coupling.curve_points``),
random yaw, end-to-end <= 0.75 x length, centroid in (0.0, 0.0) +- (0.04, 0.06) m.
Goal: the straight line of the same length through the current centroid, along the current
end-to-end direction. Success: end-to-end >= 0.9 x length and every particle within 2 cm of
the line through the ends. Metrics: end_to_end [m], max_deviation [m].
State: ``get_state_dict()["rope"]`` (and the flat ``get_state``) include the rope.

``rope_plant="volumetric"``: the rope is instead the hidden PhysTwin-style volumetric rope of
the episode seed (``volumetric_rope.draw_hidden_rope``), built at rest on the episode's curve,
coupled to the gripper the same way. ``rope_positions()`` is then its centreline (``count``
points: slice means, ``HiddenRope.centreline_weights``), which the beads draw and success
judges; ``plant_particles()`` are its particles; ``hidden_plant()`` its drawn values, for
the run's record (evaluation only: no planner reads them).

``rope_plant="physx_chain"``: the rope is an articulated chain of capsules in SAPIEN/PhysX
(``physx_rope.PhysxChain``: another engine's physics), laid on the episode's curve, drawn by its
own capsules (no beads), colliding with the table and the robot. The robot's real fingers
close on a capsule and hold it by friction (no attachment springs, no drive to the TCP).
``rope_positions()`` is the chain's axis at ``count`` points, ``plant_particles()`` points along
every capsule's axis (4 per link: the sensors see them as spheres of the capsule radius, whose
union is the capsule), ``hidden_plant()`` the chain's link count, masses, damping and friction;
the articulation's state is in ManiSkill's own state dict.
"""

from __future__ import annotations

import numpy as np
import sapien
import torch

from mani_skill.utils.registration import register_env

from .coupled_env import CoupledObjectEnv
from .rope_coupling import BAND_COLOURS, RopeConfig, RopeCoupling, curve_points, straightness
from .rope_sensors import sensor_clouds
from .spec import DeformableGoal
from .physx_rope import PhysxChain, PhysxChainConfig
from .volumetric_rope import RopeGeometry, draw_hidden_rope
from .textures import speckle_texture, stripe_texture, textured_material

ROPE_REGION = ((0.0, 0.0), (0.04, 0.06))
END_RATIO, MAX_DEVIATION = 0.9, 0.02
BAND = 6  # beads per colour band
ROPE_PLANTS = ("chain", "volumetric", "physx_chain")
PLACEMENT_MARGIN = 5e-4  # m the volumetric rope is laid above the table: its jittered lowest particles clear it


@register_env("PhysflowStraightenRope-v1", max_episode_steps=400)
class StraightenRopeEnv(CoupledObjectEnv):
    TASK_ID = "PhysflowStraightenRope-v1"
    INSTRUCTION = "straighten the rope"
    OBJECT_NAME = "rope"
    OBJECT_KIND = "deformable"
    STATE_GROUP = "rope"
    TAUT_PULL = 0.05  # m the held end is drawn on along the rope after the flow (the dragged rope's bow)
    # the target shape the task states (RopeToShape's ``rope_shapes.PlacedShape``); None: the goal
    # is the rope's own shape straightened
    placed_shape = None

    def __init__(self, *args, rope_config: RopeConfig = RopeConfig(), rope_plant: str = "chain",
                 chain_config: PhysxChainConfig | None = None, **kwargs):
        """chain_config: the ``physx_chain`` plant's settings (default: the task rope's length)."""
        if rope_plant not in ROPE_PLANTS:
            raise ValueError(f"rope_plant must be one of {ROPE_PLANTS}, got {rope_plant!r}")
        self.rope_config, self.rope_plant = rope_config, rope_plant
        self.geometry = RopeGeometry(length=rope_config.length)
        self.hidden, self._centreline = None, None
        self.chain_config = chain_config or PhysxChainConfig(length=rope_config.length)
        self.chain: PhysxChain | None = None  # built in _build_objects for the physx plant
        # the spring-mass rope (the volumetric plant replaces it at each reset); none for physx
        self.rope = None if rope_plant == "physx_chain" else RopeCoupling(rope_config)
        super().__init__(*args, **kwargs)

    def _build_objects(self):
        mats = [textured_material(stripe_texture(c, tuple(0.6 * np.asarray(c)), seed=70 + k, stripes=6))
                for k, c in enumerate(BAND_COLOURS)]
        self.beads = []
        if self.rope_plant == "physx_chain":  # the capsules draw themselves
            self.chain = PhysxChain(self.scene, self.chain_config, materials=mats)
            return
        mats.append(textured_material(speckle_texture((0.1, 0.1, 0.1), seed=79)))  # dark end markers
        n = self.rope_config.count
        for i in range(n):
            b = self.scene.create_actor_builder()
            mat = mats[-1] if i in (0, n - 1) else mats[(i // BAND) % 4]
            radius = self.geometry.radius if self.rope_plant == "volumetric" else self.rope_config.radius
            b.add_sphere_visual(radius=radius, material=mat)
            b.initial_pose = sapien.Pose([0, 0, 0.5 + 0.01 * i])
            self.beads.append(b.build_kinematic(name=f"rope_bead_{i}"))

    def _coupling(self):
        return self.rope

    def _bead_poses(self, points=None):
        return (sapien.Pose(p) for p in (self._rope_points() if points is None else points))

    def _start_points(self, rng) -> np.ndarray:
        """(count, 3) [m] the episode's start curve for the episode ``rng`` (its z is replaced
        by ``_rest_height``)."""
        centre = np.asarray(ROPE_REGION[0]) + rng.uniform(-1, 1, 2) * np.asarray(ROPE_REGION[1])
        return curve_points(np.random.default_rng(rng.randint(2**31)), self.rope_config, centre)

    def _rest_height(self) -> float:
        """z [m] of the rope's axis lying on the table top (z = 0, ``TaskSpec.table_height``) as
        each plant is laid there: the chain's particle radius, the capsules' or the volumetric
        rope's radius plus its placement margin."""
        if self.chain is not None:
            return self.chain_config.radius + self.chain_config.placement_margin
        if self.rope_plant == "volumetric":
            return self.geometry.radius + PLACEMENT_MARGIN
        return self.rope_config.ground_height

    def _place_objects(self, rng, options):
        pts = self._start_points(rng)
        pts[:, 2] = self._rest_height()
        if self.chain is not None:
            self.chain.place(pts)
            return
        if self.rope_plant == "volumetric":
            table = 0.0  # the table top (TaskSpec.table_height)
            # at rest on the curve (its rest shape); particle centres stay a sphere radius above the table
            self.hidden = draw_hidden_rope(int(self._episode_seed[0]), centreline=pts, geometry=self.geometry,
                                           ground_height=table + self.geometry.particle_radius)
            self.rope = RopeCoupling(self.rope_config, hidden=self.hidden)
            self._centreline = self.hidden.centreline_weights(self.rope_config.count)
            pts = self.hidden.points
        self._reset_coupling(pts)

    # ---- interfaces -----------------------------------------------------------------------
    def rope_positions(self) -> np.ndarray:
        """(count,3) the rope's points [m], 0 and count-1 the ends: the chain's particles, or
        the volumetric plant's centreline."""
        return self._rope_points()

    def _rope_points(self) -> np.ndarray:
        # the env's own reads (beads, goal, evaluation) go here, not through the public accessor
        if self.chain is not None:
            return self.chain.axis_points(self.rope_config.count)
        if self._centreline is None:
            return self.rope.positions().copy()
        return self._centreline @ self.rope.positions().astype(np.float64)

    def plant_particles(self) -> np.ndarray:
        """(N,3) every particle of the plant [m] (the chain's, or the volumetric rope's; for
        physx, 4 points per capsule along its axis and the far end)."""
        if self.chain is not None:
            return self.chain.axis_points(4 * self.chain_config.link_count + 1)
        return self.rope.positions().copy()

    def rope_velocities(self) -> np.ndarray:
        """(count,3) velocities [m/s] of the ``rope_positions()`` points."""
        if self.chain is not None:
            return self.chain.axis_velocities(self.rope_config.count)
        v = self.rope.state.velocities()[0].astype(np.float64)
        return v if self._centreline is None else self._centreline @ v

    def rope_held(self) -> int:
        """How much of the rope the gripper holds: attached particles (spring-mass plants) or
        capsules touched by two gripper links (physx)."""
        if self.chain is not None:
            return len(self.chain.held_links(self.scene.get_contacts(), self._gripper_entities()))
        return self.rope.held()

    def _gripper_entities(self) -> set:
        """The entities of the gripper's jaws: the links its joints move, and the link they hang
        from (Spot's fixed jaw; the Panda's hand, which two fingers outnumber)."""
        joints = self.agent.robot.active_joints_map
        out = set()
        for name in self.robot_description().gripper_joint_names:
            joint = joints[name]._objs[0]
            out |= {joint.child_link.entity, joint.parent_link.entity}
        return out

    def rope_clouds(self, sensors, *, rng: np.random.Generator, occluders=()) -> list[np.ndarray]:
        """What the depth ``sensors`` (``rope_sensors.DepthSensor``) see of the rope now: one
        segmented, noisy, occluded world-frame cloud (N_i,3) [m] each (``sensor_clouds`` of the
        plant's particles as spheres; the physx chain's axis points as spheres of the capsule
        radius: their union is the capsules). A sensor's render, like the camera's image."""
        if self.chain is not None:
            return sensor_clouds(self.plant_particles(), sensors, particle_radius=self.chain_config.radius, rng=rng,
                                 occluders=occluders)
        radius = self.geometry.particle_radius if self.hidden is not None else self.rope_config.radius
        return sensor_clouds(self.rope.positions(), sensors, particle_radius=radius, rng=rng, occluders=occluders)

    def hidden_plant(self) -> dict | None:
        """The volumetric plant's drawn values (``HiddenRope.privileged``) or the physx chain's
        (``PhysxChain.privileged``) for evaluation; None for the chain."""
        if self.chain is not None:
            return self.chain.privileged()
        return None if self.hidden is None else self.hidden.privileged()

    def set_rope_particles(self, points) -> None:
        """Set the rope's points (count,3) kinematically (zero velocity, grasp kept); the
        volumetric plant is laid along them (``HiddenRope.placed_on``)."""
        pts = np.asarray(points, float)
        if pts.shape != (self.rope_config.count, 3) or not np.isfinite(pts).all():
            raise ValueError(f"set_rope_particles: need finite ({self.rope_config.count}, 3), got {pts.shape}")
        if self.chain is not None:  # the chain laid along them (its length kept), at rest
            self.chain.place(pts)
            return
        if self.hidden is not None:
            pts = self.hidden.placed_on(pts)
        self.rope.state.set_positions(pts)
        self.rope.state.set_velocities(np.zeros_like(pts))
        self._update_beads()

    def _goal(self) -> DeformableGoal:
        pts = self._rope_points()
        d = pts[-1] - pts[0]
        d[2] = 0.0
        u = d / np.linalg.norm(d) if np.linalg.norm(d) > 1e-6 else np.array([1.0, 0, 0])
        s = np.arange(len(pts)) * self.rope_config.spacing - self.rope_config.length / 2
        centre = pts.mean(0)
        goal = np.c_[centre[:2] + s[:, None] * u[:2], np.full(len(pts), self.rope_config.ground_height)]
        return DeformableGoal(start_particles=pts, goal_particles=goal)

    def _object_seg_ids(self):
        if self.chain is not None:
            return self.chain.seg_ids()
        return super()._object_seg_ids()

    def _metrics(self):
        e2e, dev = straightness(self._rope_points())
        return torch.tensor([e2e], dtype=torch.float32), torch.tensor([dev], dtype=torch.float32)

    def _evaluate(self):
        e2e, dev = self._metrics()
        success = (e2e >= END_RATIO * self.rope_config.length) & (dev <= MAX_DEVIATION)
        return dict(success=success, end_to_end=e2e, max_deviation=dev, grasped=self._grasped())

    def _grasped(self) -> torch.Tensor:
        """(1,) bool: the gripper holds the rope (capsules between the jaws for physx)."""
        return torch.tensor([self.rope_held() > 0 if self.chain is not None else self.rope.grasped])

    def _reach_point(self) -> torch.Tensor:
        pts = self._rope_points()
        tcp = self._tcp_matrix()[:3, 3]
        end = pts[0] if np.linalg.norm(pts[0] - tcp) < np.linalg.norm(pts[-1] - tcp) else pts[-1]
        return torch.tensor(end, dtype=torch.float32)[None]

    def _goal_distance(self) -> torch.Tensor:
        e2e, dev = self._metrics()
        return torch.clamp(self.rope_config.length - e2e, min=0) + dev

    def _privileged_obs(self) -> dict:
        return dict(rope_positions=torch.tensor(self._rope_points(), dtype=torch.float32).reshape(1, -1))
