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

from physflow.plan.cem import ICEM
from physflow.plan.correspondence import CorrespondenceTargets, build_targets
from physflow.plan.costs import ChamferCost, CorrespondenceCost
from physflow.plan.gripper import GripperSpec, project_tcp_path
from physflow.plan.mppi import MPPI
from physflow.plan.planner import RolloutResult
from physflow.plan.rope_rollout import GrippedRope, RopeObservation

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


@dataclass(frozen=True, kw_only=True)
class DeformableMPCConfig:
    """Tuning of the deformable MPC (mjpc keeps these in settings, not in code).

    Attributes:
        planner: ``"mppi"`` or ``"icem"``.
        cost: ``"correspondence"`` (NovaFlow eq. 3) or ``"chamfer"`` (to the final flow shape).
        num_samples: K, rollouts per iteration (= batched worlds).
        iterations: sampling iterations per MPC step.
        horizon: MPC steps planned ahead.
        frames_per_step: simulator frames per MPC step.
        max_step: bound on each TCP displacement component per step [m].
        max_step_z: bound on the vertical one [m] (None: ``max_step``). A smaller vertical
            bound (and noise) keeps the TCP height from drifting where the cost barely sees it.
        yaw: plan a yaw change per step too (action = dx, dy, dz, dyaw).
        max_yaw_step: bound on the yaw change per step [rad].
        workspace_low, workspace_high: box the TCP stays in [m]; its z range is the height bound.
        noise_scale: MPPI noise sigma / iCEM initial std, as a fraction of the action bounds.
        temperature: MPPI temperature (relative to the cost spread).
        noise_kind: MPPI noise (``"white"``, ``"piecewise"``, ``"filtered"``).
        beta: iCEM noise colour.
        chamfer_terminal_only: score Chamfer on the last horizon step only.
        action_weight: weight of sum ||a||^2 [1/m^2 x cost units] (0: none).
        association, max_distance, offset_correct, grasp_particle: see ``build_targets``.
        gripper: gripper geometry.
        extra_steps: steps planned after the flow ends (holding its last frame).
        release_at_end: open the gripper after the last step.
        seed: planner seed.
    """

    planner: str = "mppi"
    cost: str = "correspondence"
    num_samples: int = 32
    iterations: int = 3
    horizon: int = 5
    frames_per_step: int = 3
    max_step: float = 0.03
    max_step_z: float | None = None
    yaw: bool = False
    max_yaw_step: float = 0.2
    workspace_low: tuple[float, float, float] = (-1.0, -1.0, 0.0)
    workspace_high: tuple[float, float, float] = (1.0, 1.0, 0.5)
    noise_scale: float = 0.5
    temperature: float = 0.1
    noise_kind: str = "filtered"
    beta: float = 2.0
    chamfer_terminal_only: bool = False
    action_weight: float = 0.0
    association: str = "nearest"
    max_distance: float = 0.02
    offset_correct: bool = True
    grasp_particle: int | None = None
    gripper: GripperSpec = field(default_factory=GripperSpec)
    extra_steps: int = 0
    release_at_end: bool = False
    seed: int = 0

    def __post_init__(self):
        if self.planner not in ("mppi", "icem"):
            raise ValueError(f"DeformableMPCConfig.planner must be 'mppi' or 'icem', got {self.planner!r}")
        if self.cost not in ("correspondence", "chamfer"):
            raise ValueError(f"DeformableMPCConfig.cost must be 'correspondence' or 'chamfer', got {self.cost!r}")
        for name in ("num_samples", "iterations", "horizon", "frames_per_step"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"DeformableMPCConfig.{name} must be >= 1, got {getattr(self, name)}")
        if not self.max_step > 0:
            raise ValueError(f"DeformableMPCConfig.max_step must be > 0, got {self.max_step}")
        if self.max_step_z is not None and not self.max_step_z > 0:
            raise ValueError(f"DeformableMPCConfig.max_step_z must be > 0 or None, got {self.max_step_z}")
        low, high = np.asarray(self.workspace_low, float), np.asarray(self.workspace_high, float)
        if low.shape != (3,) or high.shape != (3,) or np.any(low >= high):
            raise ValueError(f"DeformableMPCConfig.workspace_low {self.workspace_low} must be 3 values below "
                             f"workspace_high {self.workspace_high}")

    @property
    def action_dim(self) -> int:
        return 4 if self.yaw else 3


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
    """

    positions: list = field(default_factory=list)
    tcp: list = field(default_factory=list)
    actions: list = field(default_factory=list)
    planned_cost: list = field(default_factory=list)
    tracking_error: list = field(default_factory=list)
    step_seconds: list = field(default_factory=list)

    def as_arrays(self) -> dict:
        return {k: np.asarray(v) for k, v in self.__dict__.items()}


class DeformableExecutor:
    """Receding-horizon MPC of a grasped deformable object toward a flow.

    Args:
        model: the planning model: a ``SpringMassBuilder`` or an identified ``SpringMassModel``
            (its particles must be the object's; controllers are replaced by the gripper).
        flow: ``ObjectFlow`` or ``(points (T,K,3), visible (T,K), fps)``, metres, world frame.
        config: MPC settings.
        params: ``SimParams`` of the rollouts (default: the model's, else PhysTwin's).
        device: Warp device of the rollouts.
    """

    def __init__(self, model, flow, *, config: DeformableMPCConfig = DeformableMPCConfig(), params=None,
                 device: str = "cpu") -> None:
        self.config = config
        self.flow = flow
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
        common = dict(horizon=c.horizon, action_dim=c.action_dim, action_low=-bound, action_high=bound,
                      iterations=c.iterations, seed=c.seed, project=self._project)
        if c.planner == "mppi":
            return MPPI(self._rollout, num_samples=c.num_samples, noise_sigma=c.noise_scale * bound,
                        temperature=c.temperature, noise_kind=c.noise_kind, **common)
        elites = max(1, min(10, c.num_samples // 4))
        return ICEM(self._rollout, num_samples=c.num_samples, num_elites=elites, init_std=c.noise_scale * bound,
                    beta=c.beta, **common)

    def start(self, observation: RopeObservation) -> np.ndarray:
        """Match the flow to the observed particles at t = 0; returns the grasp TCP position [m].

        The gripper must then be closed there (``grasp``) before the first ``step``.
        """
        c = self.config
        self.targets = build_targets(self.flow, observation.positions, step_seconds=self.step_seconds,
                                     association=c.association, max_distance=c.max_distance,
                                     offset_correct=c.offset_correct, grasp_particle=c.grasp_particle)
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
    def run(self, plant: RopePlant, *, steps: int | None = None) -> ExecutionLog:
        """Closed loop on a ``RopePlant``: grasp at the flow's grasp point, then replan every
        step from the plant's actual state for ``steps`` (default: the flow's length plus
        ``extra_steps``); release at the end if configured.
        """
        grasp_tcp = self.start(plant.observe())
        plant.grasp_at(grasp_tcp)
        obs = plant.observe()
        self.grasp(obs)
        log = ExecutionLog()
        log.positions.append(obs.positions)
        log.tcp.append(obs.tcp)
        log.tracking_error.append(self.tracking_error(obs.positions, 0))
        for _ in range(self.total_steps if steps is None else int(steps)):
            start = time.perf_counter()
            action = self.step(obs)
            log.step_seconds.append(time.perf_counter() - start)
            log.planned_cost.append(self.planner.result.cost)
            plant.apply(action)
            obs = plant.observe()
            log.actions.append(action)
            log.positions.append(obs.positions)
            log.tcp.append(obs.tcp)
            log.tracking_error.append(self.tracking_error(obs.positions))
        if self.config.release_at_end:
            plant.release()
        return log
