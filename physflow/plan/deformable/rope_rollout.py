"""Batched spring-mass rollouts of gripper action sequences: one world per sample, one solver.

``GrippedRope`` owns a ``SpringMassModel`` of B worlds of the object plus the 8-point gripper
(``physflow.plan.deformable.gripper``). ``rollout(observation, actions)`` copies the observed particle state
and TCP into every world, moves each world's gripper along its own TCP path, frame by frame,
and records the particle positions after every MPC step into one flat device trajectory
(H * B * N vec3, index (h * B + b) * N + i) that the costs of ``physflow.plan.deformable.costs`` read.
With B = 1 the same class is the simulated plant of a closed-loop test.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from physflow.plan.deformable.gripper import GripperSpec, gripper_builder, gripper_points

__all__ = ["RopeObservation", "GrippedRope"]


@dataclass
class RopeObservation:
    """The measured state the MPC replans from.

    Attributes:
        positions: (N, 3) particle positions [m] (from the simulator or the ManiSkill rope).
        tcp: (3,) gripper TCP position [m].
        velocities: (N, 3) particle velocities [m/s], or None for a rope at rest.
        yaw: gripper yaw about z [rad].
    """

    positions: np.ndarray
    tcp: np.ndarray
    velocities: np.ndarray | None = None
    yaw: float = 0.0


class GrippedRope:
    """B worlds of one spring-mass object held by the 8-point gripper.

    Args:
        source: a ``SpringMassBuilder`` or an (identified) ``SpringMassModel`` of the object.
        worlds: B, the number of batched worlds (MPC samples; 1 for a plant).
        params: ``SimParams`` (default: the model's, or PhysTwin's for a builder).
        device: Warp device.
        gripper: the gripper geometry and grasp radius.
        frames_per_step: simulator frames per MPC step.
        backend: solver backend name.
    """

    def __init__(self, source, *, worlds: int, params=None, device: str = "cpu", gripper: GripperSpec = GripperSpec(),
                 frames_per_step: int = 3, backend: str = "warp") -> None:
        from physflow.sim import SimParams, Solver, SpringMassModel

        if int(frames_per_step) < 1:
            raise ValueError(f"frames_per_step must be >= 1, got {frames_per_step}")
        if params is None:
            params = source.params if isinstance(source, SpringMassModel) else SimParams()
        builder, self.controllers = gripper_builder(source, gripper)
        self.gripper = gripper
        self.frames_per_step = int(frames_per_step)
        self.model = builder.finalize(device, world_count=int(worlds), params=params)
        # divergence is detected per world from the trajectory, so one bad sample cannot abort the batch
        self.solver = Solver(self.model, backend=backend, check_every=0)
        self.state = self.model.state()
        self.control = self.model.control()
        self._traj: wp.array | None = None
        self._sample = None
        self.tcp = np.zeros(3)
        self.yaw = 0.0

    @property
    def world_count(self) -> int:
        return self.model.world_count

    @property
    def particle_count(self) -> int:
        return self.model.particle_count

    @property
    def frame_dt(self) -> float:
        return self.model.params.frame_dt

    def load(self, observation: RopeObservation) -> None:
        """Put the observed particles and gripper into every world."""
        n = self.particle_count
        positions = np.asarray(observation.positions, dtype=np.float64)
        if positions.shape != (n, 3):
            raise ValueError(f"observation.positions must have shape ({n}, 3), got {positions.shape}")
        if not np.all(np.isfinite(positions)):
            raise ValueError("observation.positions contain NaN or inf")
        tcp = np.asarray(observation.tcp, dtype=np.float64)
        if tcp.shape != (3,) or not np.all(np.isfinite(tcp)):
            raise ValueError(f"observation.tcp must be 3 finite numbers, got {observation.tcp}")
        velocities = np.zeros((n, 3)) if observation.velocities is None else np.asarray(observation.velocities)
        self.state.set_positions(positions)
        self.state.set_velocities(velocities)
        self.state.set_controller_positions(gripper_points(tcp, observation.yaw, self.gripper.half_size))
        self.tcp, self.yaw = tcp.copy(), float(observation.yaw)

    def grasp(self) -> int:
        """Close the gripper on the particles near its points in the loaded state; returns the count."""
        count = 0
        for c in self.controllers:
            count += self.control.attach(self.state, controller=c, radius=self.gripper.grasp_radius,
                                         max_neighbours=self.gripper.max_neighbours)
        if count == 0:
            raise ValueError(f"grasp at TCP {self.tcp.tolist()} attached no particle within "
                             f"{self.gripper.grasp_radius} m of the gripper points")
        return count

    def release(self) -> None:
        """Open the gripper: remove every controller spring."""
        for c in self.controllers:
            self.control.detach(controller=c)

    def grasp_at(self, tcp: np.ndarray, world: int = 0) -> int:
        """Plant use: place the gripper at ``tcp`` [m] (teleport) and close it; returns the count."""
        current = self.observe(world)
        self.load(RopeObservation(current.positions, np.asarray(tcp, dtype=np.float64), current.velocities))
        return self.grasp()

    def grasped(self) -> bool:
        return any(self.control.attached_particles(c).size for c in self.controllers)

    def gripper_velocities(self, actions: np.ndarray) -> np.ndarray:
        """(B, H*F, 8, 3) controller velocities [m/s] realising per-step TCP actions (B, H, 3 or 4)."""
        frames = self.frames_per_step
        count, horizon = actions.shape[:2]
        frac = (np.arange(1, frames + 1) / frames)[None, None, :, None]  # within-step progress
        starts = np.cumsum(actions, axis=1) - actions  # TCP/yaw offsets at the start of each step
        path = (starts[:, :, None, :] + frac * actions[:, :, None, :]).reshape(count, horizon * frames, -1)
        path = np.concatenate([np.zeros((count, 1, path.shape[2])), path], axis=1)
        tcp = self.tcp + path[..., :3]
        yaw = self.yaw + (path[..., 3] if actions.shape[2] > 3 else 0.0)
        points = gripper_points(tcp, yaw, self.gripper.half_size)
        return np.diff(points, axis=1) / self.frame_dt

    def rollout(self, observation: RopeObservation, actions: np.ndarray) -> wp.array:
        """Simulate (K <= B, H, nu) actions from ``observation``; returns the trajectory buffer.

        Worlds K..B-1 repeat sample 0. Positions after MPC step h of world b sit at
        ``traj[(h * B + b) * N : ... + N]``.
        """
        count, horizon = actions.shape[:2]
        worlds, n = self.world_count, self.particle_count
        if not 1 <= count <= worlds:
            raise ValueError(f"rollout of {count} samples needs 1..{worlds} worlds")
        if count < worlds:
            actions = np.concatenate([actions, np.repeat(actions[:1], worlds - count, axis=0)])
        if self._traj is None or self._traj.shape[0] != horizon * worlds * n:
            self._traj = wp.zeros(horizon * worlds * n, dtype=wp.vec3, device=self.model.device)
            self._sample = wp.zeros(horizon * n, dtype=wp.vec3, device=self.model.device)
        self.load(observation)
        velocity = self.gripper_velocities(actions)
        for h in range(horizon):
            for f in range(self.frames_per_step):
                self.control.set_controller_velocity(velocity[:, h * self.frames_per_step + f])
                self.solver.simulate(self.state, self.control, frames=1)
            wp.copy(self._traj, self.state.particle_q, dest_offset=h * worlds * n, count=worlds * n)
        return self._traj

    def sample_trajectory(self, k: int, horizon: int) -> np.ndarray:
        """(H, N, 3) positions [m] of world k from the last rollout."""
        worlds, n = self.world_count, self.particle_count
        for h in range(horizon):
            wp.copy(self._sample, self._traj, dest_offset=h * n, src_offset=(h * worlds + k) * n, count=n)
        return self._sample.numpy().reshape(horizon, n, 3)[:horizon].astype(np.float64)

    def finite_worlds(self, horizon: int) -> np.ndarray:
        """(B,) bool: worlds whose last-step positions are finite (not diverged)."""
        start = (horizon - 1) * self.world_count * self.particle_count
        last = self._traj[start:start + self.world_count * self.particle_count].numpy()
        return np.isfinite(last.reshape(self.world_count, -1)).all(axis=1)

    # -- plant use (B = 1) ---------------------------------------------------------------------
    def apply(self, action: np.ndarray) -> None:
        """Move the gripper of every world by one MPC step ``action`` (3 or 4,) in place."""
        action = np.asarray(action, dtype=np.float64)
        velocity = self.gripper_velocities(np.broadcast_to(action, (self.world_count, 1, action.size)))
        for f in range(self.frames_per_step):
            self.control.set_controller_velocity(velocity[:, f])
            self.solver.simulate(self.state, self.control, frames=1)
        self.solver.check(self.state)
        self.tcp = self.tcp + action[:3]
        if action.size > 3:
            self.yaw += float(action[3])

    def observe(self, world: int = 0) -> RopeObservation:
        """The current state of ``world`` as an observation."""
        return RopeObservation(self.state.positions()[world].astype(np.float64), self.tcp.copy(),
                               self.state.velocities()[world].astype(np.float64), self.yaw)
