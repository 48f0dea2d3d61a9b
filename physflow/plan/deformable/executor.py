"""The deformable executor: receding-horizon sampling MPC that makes a rope follow a 3D flow.

NovaFlow (section "Deformable Object Manipulation"): the flow F is a dense, time-indexed tracking
objective; at each MPC step the executor reads the actual particle state, samples gripper
action sequences, rolls them out in B batched worlds of the spring-mass model in one solver
call per frame, scores them with the correspondence cost sum_h sum_i ||s_i(h) - f_i(h)||^2 (or
the Chamfer distance to the final flow shape), executes the first action and replans.

Usage (pure simulation; in ManiSkill the plant is the scene's rope and gripper)::

    executor = DeformableExecutor(builder_or_identified_model, flow, config=DeformableMPCConfig())
    plant = GrippedRope(builder, worlds=1, params=..., frames_per_step=config.frames_per_step)
    log = executor.run(plant)
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from physflow.plan.deformable.cem import ICEM
from physflow.plan.deformable.correspondence import CorrespondenceTargets, build_targets
from physflow.plan.deformable.costs import ChamferCost, CorrespondenceCost
from physflow.plan.deformable.gripper import project_tcp_path
from physflow.plan.deformable.mppi import MPPI
from physflow.plan.deformable.planner import PlannerSettings, RolloutResult
from physflow.plan.deformable.rope_rollout import GrippedRope, RopeObservation
from physflow.plan.deformable.settings import DeformableMPCConfig

__all__ = ["DeformableMPCConfig", "DeformableExecutor", "ExecutionLog", "RopePlant"]


class RopePlant(Protocol):
    """What the closed loop drives: the simulated rope (``GrippedRope``) or a ManiSkill scene's."""

    def observe(self) -> RopeObservation:
        """The actual particle state and TCP now."""

    def grasp_at(self, tcp: np.ndarray) -> int:
        """Bring the gripper to ``tcp`` [m] and close it; returns the number of particles held."""

    def apply(self, action: np.ndarray) -> None:
        """Move the TCP by ``action`` (dx, dy, dz[, dyaw]) over one MPC step."""

    def release(self) -> None:
        """Open the gripper."""


@dataclass
class ExecutionLog:
    """What a closed-loop run did, step by step (S steps).

    Attributes:
        positions: (S + 1, N, 3) observed particles [m], before the first and after each step.
        tcp: (S + 1, 3) TCP positions [m].
        actions: (S, nu) executed actions.
        planned_cost: (S,) cost of the executed plan at its step.
        tracking_error: (S + 1,) mean distance [m] of the matched particles to their targets.
        step_seconds: (S,) wall time of each replanning.
        particles_held: particles the grasp holds (0: the run stopped there).
    """

    positions: list = field(default_factory=list)
    tcp: list = field(default_factory=list)
    actions: list = field(default_factory=list)
    planned_cost: list = field(default_factory=list)
    tracking_error: list = field(default_factory=list)
    step_seconds: list = field(default_factory=list)
    particles_held: int = 0

    def as_arrays(self) -> dict:
        """The per-step lists as arrays."""
        return {k: np.asarray(v) for k, v in self.__dict__.items() if isinstance(v, list)}


class DeformableExecutor:
    """Receding-horizon MPC of a grasped deformable object toward a flow.

    Args:
        model: the planning model: a ``SpringMassBuilder`` or an identified ``SpringMassModel``
            (its particles must be the object's; controllers are replaced by the gripper).
        flow: ``ObjectFlow`` or ``(points (T,K,3), visible (T,K), fps)``, metres, world frame.
        config: MPC settings.
        params: ``SimParams`` of the rollouts (default: the model's, else PhysTwin's).
        device: Warp device of the rollouts.
        complete: optional callable ``CorrespondenceTargets -> CorrespondenceTargets`` applied to
            the matched targets at each ``start`` (a task's own targets where the flow has none).
    """

    def __init__(self, model, flow, *, config: DeformableMPCConfig = DeformableMPCConfig(), params=None,
                 device: str = "cpu", complete=None) -> None:
        self.config = config
        self.flow = flow
        self.complete = complete
        self.rope = GrippedRope(model, worlds=config.num_samples, params=params, device=device,
                                gripper=config.gripper, frames_per_step=config.frames_per_step)
        self.step_seconds = config.frames_per_step * self.rope.frame_dt
        self.targets: CorrespondenceTargets | None = None
        self.step_index = 0
        self._observation: RopeObservation | None = None
        self.planner = self._make_planner()

    # -- set-up ----------------------------------------------------------------------------------
    def _make_planner(self):
        c = self.config
        bound = np.full(c.action_dim, c.max_step)
        if c.max_step_z is not None:
            bound[2] = c.max_step_z
        if c.yaw:
            bound[3] = c.max_yaw_step
        settings = PlannerSettings(horizon=c.horizon, action_dim=c.action_dim, action_low=-bound, action_high=bound,
                                   iterations=c.iterations, num_samples=c.num_samples, seed=c.seed)
        if c.planner == "mppi":
            return MPPI(self._rollout, settings, noise_sigma=c.noise_scale * bound, temperature=c.temperature,
                        noise_kind=c.noise_kind, project=self._project)
        elites = max(1, min(10, c.num_samples // 4))
        return ICEM(self._rollout, settings, num_elites=elites, init_std=c.noise_scale * bound, beta=c.beta,
                    project=self._project)

    def start(self, observation: RopeObservation, *, grasp_particle: int | None = None) -> np.ndarray:
        """Match the flow to the observed particles at t = 0; returns the grasp TCP position [m].

        grasp_particle: the particle to hold (default: the config's, else ``build_targets``'
        choice). The gripper must then be closed there (``grasp``) before the first ``step``.
        """
        c = self.config
        grasp_particle = c.grasp_particle if grasp_particle is None else int(grasp_particle)
        self.targets = build_targets(self.flow, observation.positions, step_seconds=self.step_seconds,
                                     association=c.association, max_distance=c.max_distance,
                                     offset_correct=c.offset_correct, grasp_particle=grasp_particle)
        if self.complete is not None:
            self.targets = self.complete(self.targets)
        if c.cost == "correspondence":
            self.cost = CorrespondenceCost(self.targets.particle_index, device=str(self.rope.model.device))
        else:
            self.cost = ChamferCost(self.targets.goal_points(), terminal_only=c.chamfer_terminal_only,
                                    device=str(self.rope.model.device))
        self.step_index = 0
        self.planner.reset()
        return np.asarray(observation.positions, dtype=np.float64)[self.targets.grasp_particle].copy()

    def grasp(self, observation: RopeObservation) -> None:
        """Close the rollout gripper at the observed TCP (the plant closes its own there too)."""
        self.rope.load(observation)
        self.rope.grasp()

    @property
    def total_steps(self) -> int:
        if self.targets is None:
            raise RuntimeError("call start() first")
        return self.targets.step_count + self.config.extra_steps

    @property
    def done(self) -> bool:
        return self.step_index >= self.total_steps

    # -- one MPC step ------------------------------------------------------------------------------
    def _project(self, actions: np.ndarray) -> np.ndarray:
        c = self.config
        tcp = self._observation.tcp if self._observation is not None else np.zeros(3)
        return project_tcp_path(actions, tcp, np.asarray(c.workspace_low, float), np.asarray(c.workspace_high, float))

    def _rollout(self, observation: RopeObservation, actions: np.ndarray) -> RolloutResult:
        count, horizon = actions.shape[:2]
        traj = self.rope.rollout(observation, actions)
        shape = dict(world_count=self.rope.world_count, particle_count=self.rope.particle_count)
        if self.config.cost == "correspondence":
            targets, weights = self.targets.window(self.step_index, horizon)
            per_step = self.cost.evaluate(traj, targets, weights, **shape)
        else:
            per_step = self.cost.evaluate(traj, horizon=horizon, **shape)
        costs = per_step[:count].sum(axis=1)
        if self.config.action_weight:
            costs += self.config.action_weight * np.sum(actions**2, axis=(1, 2))
        costs[~self.rope.finite_worlds(horizon)[:count]] = np.inf
        return RolloutResult(costs, lambda k: self.rope.sample_trajectory(k, horizon))

    def step(self, observation: RopeObservation) -> np.ndarray:
        """Replan from the measured ``observation``; returns the action to apply now (nu,)."""
        if self.targets is None:
            raise RuntimeError("call start() and grasp() before step()")
        if not self.rope.grasped():
            raise RuntimeError("the rollout gripper holds nothing: call grasp() first")
        self._observation = observation
        action = self.planner.command(observation)
        self.step_index += 1
        return action

    def tracking_error(self, positions: np.ndarray, step: int | None = None) -> float:
        """Mean distance [m] of the matched particles to their targets at ``step`` (default: now)."""
        t = self.targets
        s = min(self.step_index if step is None else step, t.step_count)
        seen = t.weights[s] > 0
        diff = np.asarray(positions)[t.particle_index[seen]] - t.targets[s][seen]
        return float(np.linalg.norm(diff, axis=1).mean())

    # -- closed loop -------------------------------------------------------------------------------
    def run(self, plant: RopePlant, *, steps: int | None = None, grasp_particle: int | None = None,
            progress=None) -> ExecutionLog:
        """Closed loop on a ``RopePlant``: grasp at the flow's grasp point (or ``grasp_particle``),
        then replan every step from the plant's actual state for ``steps`` (default: the flow's
        length plus ``extra_steps``); release at the end if configured. A grasp that holds no
        particle ends the run at once (``log.particles_held`` 0). progress: an optional callable
        ``(done_steps, total_steps)``.
        """
        grasp_tcp = self.start(plant.observe(), grasp_particle=grasp_particle)
        log = ExecutionLog()
        log.particles_held = int(plant.grasp_at(grasp_tcp))
        if log.particles_held == 0:
            return log
        obs = plant.observe()
        self.grasp(obs)
        log.positions.append(obs.positions)
        log.tcp.append(obs.tcp)
        log.tracking_error.append(self.tracking_error(obs.positions, 0))
        total = self.total_steps if steps is None else int(steps)
        for k in range(total):
            start = time.perf_counter()
            action = self.step(obs)
            log.step_seconds.append(time.perf_counter() - start)
            log.planned_cost.append(float(self.planner.result.cost))
            plant.apply(action)
            obs = plant.observe()
            log.actions.append(action)
            log.positions.append(obs.positions)
            log.tcp.append(obs.tcp)
            log.tracking_error.append(self.tracking_error(obs.positions))
            if progress is not None:
                progress(k + 1, total)
        if self.config.release_at_end:
            plant.release()
        return log
