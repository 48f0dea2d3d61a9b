"""Rollout costs of the deformable MPC, as Warp kernels over all samples and steps at once.

A rollout trajectory is one flat ``wp.array(dtype=wp.vec3)`` of length H * B * N, positions
[m] of N particles in B worlds (samples) at H horizon steps, index ``(h * B + b) * N + i`` (the
solver's world-major particle layout, one block per step). Each cost returns per-(sample, step)
values (B, H) float64; the planner's cost of sample b is their sum over h.

* ``CorrespondenceCost``: NovaFlow eq. 3, C(S_t, F^t) = sum_m w_m(t) ||s_{p(m)}(t) - f_m(t)||^2
  [m^2] with time-indexed targets f_m(t) and visibility weights w_m(t) in {0, 1}.
* ``ChamferCost``: symmetric squared Chamfer distance to a goal point set G [m^2],
  mean_i min_g ||s_i - g||^2 + mean_g min_i ||s_i - g||^2, at every step or the last one only.

Per-(b, h) sums run sequentially inside one thread (no atomics), so results are bitwise
deterministic on every device.
"""

from __future__ import annotations

import numpy as np
import warp as wp

__all__ = ["CorrespondenceCost", "ChamferCost", "trajectory_array"]


@wp.kernel
def correspondence_step_kernel(
    traj: wp.array(dtype=wp.vec3),
    particle_index: wp.array(dtype=wp.int32),
    targets: wp.array(dtype=wp.vec3),
    weights: wp.array(dtype=wp.float32),
    world_count: int,
    particle_count: int,
    out: wp.array2d(dtype=wp.float32),
):
    """out[b, h] = sum_m weights[h*M+m] * |traj[(h*B+b)*N + p(m)] - targets[h*M+m]|^2 [m^2]."""
    b, h = wp.tid()
    pairs = particle_index.shape[0]
    base = (h * world_count + b) * particle_count
    acc = float(0.0)
    for m in range(pairs):
        d = traj[base + particle_index[m]] - targets[h * pairs + m]
        acc += weights[h * pairs + m] * wp.dot(d, d)
    out[b, h] = acc


@wp.kernel
def nearest_goal_kernel(
    traj: wp.array(dtype=wp.vec3),
    goal: wp.array(dtype=wp.vec3),
    world_count: int,
    particle_count: int,
    out: wp.array(dtype=wp.float32),
):
    """out[(h*B+b)*N + i] = min_g |particle i of world b at step h - goal[g]|^2 [m^2]."""
    b, h, i = wp.tid()
    idx = (h * world_count + b) * particle_count + i
    x = traj[idx]
    best = float(1.0e30)
    for g in range(goal.shape[0]):
        d = x - goal[g]
        best = wp.min(best, wp.dot(d, d))
    out[idx] = best


@wp.kernel
def nearest_particle_kernel(
    traj: wp.array(dtype=wp.vec3),
    goal: wp.array(dtype=wp.vec3),
    world_count: int,
    particle_count: int,
    out: wp.array(dtype=wp.float32),
):
    """out[(h*B+b)*G + g] = min_i |goal[g] - particle i of world b at step h|^2 [m^2]."""
    b, h, g = wp.tid()
    base = (h * world_count + b) * particle_count
    y = goal[g]
    best = float(1.0e30)
    for i in range(particle_count):
        d = traj[base + i] - y
        best = wp.min(best, wp.dot(d, d))
    out[(h * world_count + b) * goal.shape[0] + g] = best


@wp.kernel
def chamfer_reduce_kernel(
    to_goal: wp.array(dtype=wp.float32),
    to_particles: wp.array(dtype=wp.float32),
    world_count: int,
    particle_count: int,
    goal_count: int,
    out: wp.array2d(dtype=wp.float32),
):
    """out[b, h] = mean_i to_goal + mean_g to_particles of world b at step h [m^2]."""
    b, h = wp.tid()
    block = h * world_count + b
    a = float(0.0)
    for i in range(particle_count):
        a += to_goal[block * particle_count + i]
    c = float(0.0)
    for g in range(goal_count):
        c += to_particles[block * goal_count + g]
    out[b, h] = a / float(particle_count) + c / float(goal_count)


def trajectory_array(positions: np.ndarray, device: str = "cpu") -> wp.array:
    """Pack (H, B, N, 3) positions [m] into the flat vec3 trajectory layout the costs read."""
    positions = np.asarray(positions, dtype=np.float32)
    if positions.ndim != 4 or positions.shape[3] != 3:
        raise ValueError(f"trajectory positions must have shape (H, B, N, 3), got {positions.shape}")
    return wp.array(positions.reshape(-1, 3), dtype=wp.vec3, device=device)


def _check_traj(traj: wp.array, horizon: int, world_count: int, particle_count: int) -> None:
    if traj.shape[0] < horizon * world_count * particle_count:
        raise ValueError(
            f"trajectory holds {traj.shape[0]} points, fewer than horizon {horizon} x worlds "
            f"{world_count} x particles {particle_count}"
        )


class CorrespondenceCost:
    """NovaFlow's correspondence cost between tracked particles and time-indexed flow targets.

    Args:
        particle_index: (M,) int, the model particle p(m) matched to each flow keypoint m.
        device: Warp device of the trajectories it reads.
    """

    name = "correspondence"

    def __init__(self, particle_index: np.ndarray, *, device: str = "cpu") -> None:
        index = np.asarray(particle_index)
        if index.ndim != 1 or index.size == 0:
            raise ValueError(f"particle_index must be a non-empty 1-D array, got shape {index.shape}")
        if np.any(index < 0):
            raise ValueError("particle_index holds negative particle ids")
        self.device = device
        self.pair_count = int(index.size)
        self.max_particle = int(index.max())
        self.particle_index = wp.array(index.astype(np.int32), dtype=wp.int32, device=device)
        self._out: wp.array | None = None

    def evaluate(
        self,
        traj: wp.array,
        targets: np.ndarray,
        weights: np.ndarray,
        *,
        world_count: int,
        particle_count: int,
    ) -> np.ndarray:
        """(B, H) float64 cost per sample and step for targets (H, M, 3) [m], weights (H, M)."""
        targets = np.asarray(targets, dtype=np.float32)
        weights = np.asarray(weights, dtype=np.float32)
        horizon = targets.shape[0]
        if targets.shape != (horizon, self.pair_count, 3) or weights.shape != (horizon, self.pair_count):
            raise ValueError(
                f"targets {targets.shape} / weights {weights.shape} must be (H, {self.pair_count}, 3) / (H, {self.pair_count})"
            )
        if self.max_particle >= particle_count:
            raise ValueError(f"particle_index refers to particle {self.max_particle}, model has {particle_count}")
        _check_traj(traj, horizon, world_count, particle_count)
        if self._out is None or self._out.shape != (world_count, horizon):
            self._out = wp.zeros((world_count, horizon), dtype=wp.float32, device=self.device)
        wp.launch(
            correspondence_step_kernel, dim=(world_count, horizon),
            inputs=[
                traj, self.particle_index,
                wp.array(targets.reshape(-1, 3), dtype=wp.vec3, device=self.device),
                wp.array(weights.reshape(-1), dtype=wp.float32, device=self.device),
                world_count, particle_count,
            ],
            outputs=[self._out], device=self.device,
        )
        return self._out.numpy().astype(np.float64)


class ChamferCost:
    """Symmetric squared Chamfer distance of every sample's particles to one goal point set.

    Args:
        goal_points: (G, 3) [m] the goal shape.
        terminal_only: if True only the last horizon step is scored (others get 0).
        device: Warp device of the trajectories it reads.
    """

    name = "chamfer"

    def __init__(self, goal_points: np.ndarray, *, terminal_only: bool = False, device: str = "cpu") -> None:
        goal = np.asarray(goal_points, dtype=np.float32)
        if goal.ndim != 2 or goal.shape[1] != 3 or goal.shape[0] == 0:
            raise ValueError(f"goal_points must have shape (G, 3) with G >= 1, got {goal.shape}")
        if not np.all(np.isfinite(goal)):
            raise ValueError("goal_points contain NaN or inf")
        self.device = device
        self.terminal_only = bool(terminal_only)
        self.goal = wp.array(goal, dtype=wp.vec3, device=device)
        self._buffers: dict[tuple, tuple] = {}

    def evaluate(self, traj: wp.array, *, horizon: int, world_count: int, particle_count: int) -> np.ndarray:
        """(B, H) float64 Chamfer cost per sample and step [m^2]."""
        _check_traj(traj, horizon, world_count, particle_count)
        key = (horizon, world_count, particle_count)
        if key not in self._buffers:
            goal_count = self.goal.shape[0]
            self._buffers = {key: (
                wp.zeros(horizon * world_count * particle_count, dtype=wp.float32, device=self.device),
                wp.zeros(horizon * world_count * goal_count, dtype=wp.float32, device=self.device),
                wp.zeros((world_count, horizon), dtype=wp.float32, device=self.device),
            )}
        to_goal, to_particles, out = self._buffers[key]
        dims = (world_count, horizon)
        args = [traj, self.goal, world_count, particle_count]
        wp.launch(nearest_goal_kernel, dim=dims + (particle_count,), inputs=args, outputs=[to_goal], device=self.device)
        wp.launch(nearest_particle_kernel, dim=dims + (self.goal.shape[0],), inputs=args, outputs=[to_particles], device=self.device)
        wp.launch(
            chamfer_reduce_kernel, dim=dims,
            inputs=[to_goal, to_particles, world_count, particle_count, self.goal.shape[0]],
            outputs=[out], device=self.device,
        )
        costs = out.numpy().astype(np.float64)
        if self.terminal_only:
            costs[:, :-1] = 0.0
        return costs
