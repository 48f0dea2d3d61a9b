"""Base of the tasks whose object is a physflow spring-mass object living inside the ManiSkill env.

Each ``env.step`` first runs PhysX (robot), then advances the object by the control period
(``1 / control_freq`` s = 1000 substeps of 5e-5 s at 20 Hz) with the gripper's 8 controller
points moving to the robot's actual pinch point (``grip_matrix()``: the TCP pose moved by the
robot's ``GRIP_OFFSET``). Closing the gripper (finger opening below half) attaches the
particles within the grasp radius of the controller points; opening releases them
(``gripper_coupling.GripperCoupling``). The object is drawn by one kinematic visual actor per
bead (each its own segmentation id), posed after every step. ``get_state_dict()[STATE_GROUP]``
(and the flat ``get_state``) include the object's arrays.
"""

from __future__ import annotations

import numpy as np
import torch

from .scene_base import PhysflowTaskEnv, _to_np

# Where the closed jaws pinch a rope or a cloth, in the TCP frame [m]. The Panda's TCP is at its
# fingertips. Spot's TCP is mid-length between 9 cm jaws whose tips reach 4 cm beyond it along
# the approach (x): held top-down over the table the TCP stays >= 4.3 cm up, so an object on the
# table lies between the jaw tips, 3 cm beyond the TCP.
GRIP_OFFSET = {"panda": (0.0, 0.0, 0.0), "spot_arm": (0.03, 0.0, 0.0)}
# the coupling's arrays in the state, in the flat state's order
COUPLING_KEYS = ("positions", "velocities", "controllers", "attach_particle", "attach_rest", "spring_rest")


class CoupledObjectEnv(PhysflowTaskEnv):
    """Subclasses give ``_coupling()`` (the ``GripperCoupling``, or None when the object is not
    physflow's), ``_bead_poses(points=None)`` (one ``sapien.Pose`` per actor in ``self.beads``,
    for the object's particles or the (N,3) ``points`` given), ``geometry`` (its
    ``particle_radius`` and ``spacing``) and
    ``STATE_GROUP`` (the state dict's key for the coupling's arrays)."""

    STATE_GROUP = ""
    beads: list  # the visual actors, built by the subclass's _build_objects

    def _coupling(self):
        raise NotImplementedError

    def _bead_poses(self, points=None):
        raise NotImplementedError

    # ---- the gripper ----------------------------------------------------------------------
    def _tcp_matrix(self) -> np.ndarray:
        return _to_np(self.agent.tcp.pose.to_transformation_matrix())[0].astype(np.float64)

    @property
    def grip_offset(self) -> np.ndarray:
        """(3,) the pinch point in the TCP frame [m] (``GRIP_OFFSET`` of the robot)."""
        return np.asarray(GRIP_OFFSET[self.robot_uids], dtype=np.float64)

    def grip_matrix(self) -> np.ndarray:
        """(4,4) the TCP pose moved to the pinch point: the gripper's controller cube follows it."""
        pose = self._tcp_matrix()
        pose[:3, 3] += pose[:3, :3] @ self.grip_offset
        return pose

    def _gripper_closed(self) -> bool:
        q = _to_np(self.agent.robot.get_qpos())[0]
        desc = self.robot_description()
        value = q[len(desc.qpos_joint_names) - len(desc.gripper_joint_names):].mean()
        return abs(value - desc.gripper_closed) < 0.5 * abs(desc.gripper_open - desc.gripper_closed)

    # ---- stepping -------------------------------------------------------------------------
    def _reset_coupling(self, points: np.ndarray) -> None:
        """The object at rest at ``points`` (N,3) [m], the gripper open where it is now."""
        self._coupling().reset(points, self.grip_matrix())
        self._was_closed = self._gripper_closed()
        self._update_beads()

    def _after_control_step(self):
        super()._after_control_step()
        coupling = self._coupling()
        if coupling is None:
            return
        closed = self._gripper_closed()
        if closed and not self._was_closed:
            coupling.grasp()
        elif not closed and self._was_closed:
            coupling.release()
        self._was_closed = closed
        coupling.advance(self.grip_matrix(), 1.0 / self.control_freq)
        self._update_beads()

    def _update_beads(self, points: np.ndarray | None = None):
        for bead, pose in zip(self.beads, self._bead_poses(points)):
            bead._objs[0].set_pose(pose)  # raw entity pose: ~us per bead, no tensor round-trip

    # ---- the object as the run reads it ---------------------------------------------------
    def _object_seg_ids(self):
        """The segmentation ids of the beads that draw the object."""
        return [i for b in self.beads for i in self.actor_seg_ids(b)]

    def _particles(self) -> np.ndarray:
        return self._coupling().positions().astype(np.float64)

    def object_positions(self) -> np.ndarray:
        """(N,3) the object's particles [m]."""
        return self._particles()

    def object_velocities(self) -> np.ndarray:
        """(N,3) the object's particle velocities [m/s]."""
        return self._coupling().state.velocities()[0].astype(np.float64)

    @property
    def particle_pitch(self) -> float:
        """[m] the spacing of the object's particles (its geometry's)."""
        return float(self.geometry.spacing)

    def object_held(self) -> int:
        """How many controller springs hold the object."""
        return self._coupling().held()

    def set_object_particles(self, points) -> None:
        """Draw the object's beads at ``points`` (N,3) [m] (an imagined frame); its state is untouched."""
        pts = np.asarray(points, float)
        if pts.shape != (len(self.beads), 3) or not np.isfinite(pts).all():
            raise ValueError(f"set_object_particles: need finite ({len(self.beads)}, 3) points, got {pts.shape}")
        self._update_beads(pts)

    def _sensor_occluders(self) -> list:
        """What hides the object from the depth sensors besides itself (``rope_sensors`` occluders)."""
        return []

    def object_clouds(self, sensors, *, rng: np.random.Generator, occluders=()) -> list[np.ndarray]:
        """What the depth ``sensors`` (``rope_sensors.DepthSensor``) see of the object now: one
        segmented, noisy, occluded world-frame cloud (N_i,3) [m] each (``sensor_clouds`` of its
        particles as spheres of the geometry's particle radius), ``occluders`` and the task's
        own (``_sensor_occluders``) hiding what lies behind them. A sensor's render, like the
        camera's image."""
        from .rope_sensors import sensor_clouds

        return sensor_clouds(self._particles(), sensors, particle_radius=self.geometry.particle_radius, rng=rng,
                             occluders=[*occluders, *self._sensor_occluders()])

    # ---- state ----------------------------------------------------------------------------
    def get_state_dict(self):
        """ManiSkill's state and the spring-mass object's arrays (``COUPLING_KEYS``)."""
        state = super().get_state_dict()
        coupling = self._coupling()
        if coupling is None:
            return state
        arrays = coupling.get_state()
        state[self.STATE_GROUP] = {k: torch.tensor(arrays[k], dtype=torch.float32).reshape(1, -1)
                                   for k in COUPLING_KEYS}
        return state

    def set_state_dict(self, state: dict, env_idx=None):
        state = dict(state)
        arrays = state.pop(self.STATE_GROUP, None)
        super().set_state_dict(state, env_idx)
        if arrays is not None:
            self._set_coupling_state({k: _to_np(v)[0] for k, v in arrays.items()})

    def _set_coupling_state(self, flat: dict):
        coupling = self._coupling()
        n, c = coupling.particle_count, len(coupling.offsets)
        coupling.set_state(dict(positions=flat["positions"].reshape(n, 3), velocities=flat["velocities"].reshape(n, 3),
                                controllers=flat["controllers"].reshape(c, 3),
                                attach_particle=np.round(flat["attach_particle"]).astype(np.int32),
                                attach_rest=flat["attach_rest"], spring_rest=flat["spring_rest"]))
        self._was_closed = self._gripper_closed()
        self._update_beads()

    def _coupling_sizes(self) -> list[int]:
        coupling = self._coupling()
        if coupling is None:
            return []
        arrays = coupling.get_state()
        return [arrays[k].size for k in COUPLING_KEYS]

    def _set_flat_sim_state(self, state: torch.Tensor, env_idx=None) -> None:
        """Set ManiSkill's sim state from its flat form, split as ``get_state_dict()`` lays it out."""
        nested, start = {}, 0
        for group, items in self.get_state_dict().items():
            nested[group] = {}
            for key, value in items.items():
                nested[group][key] = state[:, start:start + value.shape[-1]]
                start += value.shape[-1]
        self.set_state_dict(nested, env_idx)

    def set_state(self, state, env_idx=None):
        """Flat state (``get_state()``): the object's arrays are the last entries, in COUPLING_KEYS order."""
        state = torch.as_tensor(state)
        sizes = self._coupling_sizes()
        if not sizes:  # not physflow's object: ManiSkill's own unflattening needs a dynamic actor in the scene
            return self._set_flat_sim_state(state, env_idx)
        tail = state[:, -sum(sizes):]
        super().set_state(state[:, :-sum(sizes)], env_idx)
        parts = torch.split(tail, sizes, dim=1)
        self._set_coupling_state({k: _to_np(v)[0] for k, v in zip(COUPLING_KEYS, parts)})
