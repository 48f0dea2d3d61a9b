"""The interface shared by physflow's sampling planners (MPPI, iCEM).

A planner optimises an open-loop action sequence of ``horizon`` steps from a given state. It
knows nothing about the system: a *rollout* callable evaluates K candidate sequences at once
(K batched worlds of the spring-mass model, or vectorised NumPy dynamics for a toy problem) and
returns one cost per candidate. The loop is mjpc's ``OptimizePolicy`` / ``ActionFromPolicy``
split, with pytorch_mppi's ``command(state)`` convenience on top::

    planner.reset()
    while running:
        action = planner.command(state)   # optimise(state); action(); shift()
        state = plant.step(action)

Actions are float64 arrays ``(horizon, action_dim)``, each entry inside ``[action_low,
action_high]``; an optional ``project`` callable maps sampled sequences onto the feasible set
(e.g. keeps a gripper path inside its workspace) before they are evaluated.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

__all__ = [
    "RolloutResult",
    "PlanResult",
    "SamplingPlanner",
    "make_stepwise_rollout",
]


@dataclass
class RolloutResult:
    """What a rollout callable returns for K candidate action sequences.

    Attributes:
        costs: (K,) float64, lower is better; must be finite for at least one candidate.
        trajectory: optional ``trajectory(k) -> np.ndarray`` giving the predicted states of
            candidate k (leading axis = horizon); called at most once per rollout, before the
            next rollout overwrites the buffers it reads.
    """

    costs: np.ndarray
    trajectory: Callable[[int], np.ndarray] | None = None


RolloutFn = Callable[[Any, np.ndarray], RolloutResult]
ProjectFn = Callable[[np.ndarray], np.ndarray]


@dataclass
class PlanResult:
    """The outcome of one ``optimise`` call.

    Attributes:
        actions: (horizon, action_dim) the sequence to execute (its first row is ``action()``).
        cost: the rollout cost of ``actions`` (NaN if the executed plan, e.g. MPPI's final
            mean, was not itself rolled out).
        cost_history: (iterations,) the best cost found after each iteration.
        trajectory: predicted states along ``actions`` if the rollout provides them, else None.
        rollouts: number of candidate sequences evaluated.
    """

    actions: np.ndarray
    cost: float
    cost_history: np.ndarray
    trajectory: np.ndarray | None
    rollouts: int


def _as_bound(value, action_dim: int, name: str) -> np.ndarray:
    bound = np.broadcast_to(np.asarray(value, dtype=np.float64), (action_dim,)).copy()
    if not np.all(np.isfinite(bound)):
        raise ValueError(f"{name} must be finite, got {bound}")
    return bound


@dataclass(frozen=True, kw_only=True)
class PlannerSettings:
    """What every sampling planner (MPPI, iCEM) is tuned by.

    horizon: number of action steps planned. action_dim: size of one action. action_low,
    action_high: per-step action bounds, scalars or (action_dim,). iterations: sampling
    iterations per ``optimise`` call. num_samples: candidates per iteration (iCEM: the first
    iteration's population). seed: seed of the planner's random generator. shift_fill: what the
    warm start appends after shifting: ``"zero"`` (no motion) or ``"hold"`` (repeat the last action).
    """

    horizon: int
    action_dim: int
    action_low: object
    action_high: object
    iterations: int = 5
    num_samples: int = 32
    seed: int = 0
    shift_fill: str = "zero"


class SamplingPlanner(abc.ABC):
    """Base class: bounds, seeding, the nominal plan, its warm-start shift and the best plan.

    Args:
        rollout: ``rollout(state, actions (K, horizon, action_dim)) -> RolloutResult``.
        settings: ``PlannerSettings``.
        project: optional map of (K, horizon, action_dim) sequences onto the feasible set.
    """

    def __init__(self, rollout: RolloutFn, settings: PlannerSettings, *, project: ProjectFn | None = None) -> None:
        s = settings
        if int(s.horizon) < 1:
            raise ValueError(f"horizon must be >= 1, got {s.horizon}")
        if int(s.action_dim) < 1:
            raise ValueError(f"action_dim must be >= 1, got {s.action_dim}")
        if int(s.iterations) < 1:
            raise ValueError(f"iterations must be >= 1, got {s.iterations}")
        if s.shift_fill not in ("zero", "hold"):
            raise ValueError(f"shift_fill must be 'zero' or 'hold', got {s.shift_fill!r}")
        self.settings = s
        self.rollout = rollout
        self.horizon = int(s.horizon)
        self.action_dim = int(s.action_dim)
        self.iterations = int(s.iterations)
        self.num_samples = int(s.num_samples)
        self.action_low = _as_bound(s.action_low, self.action_dim, "action_low")
        self.action_high = _as_bound(s.action_high, self.action_dim, "action_high")
        if np.any(self.action_low > self.action_high):
            raise ValueError(f"action_low {self.action_low} exceeds action_high {self.action_high}")
        self.project = project
        self.shift_fill = s.shift_fill
        self.seed = int(s.seed)
        self.reset()

    # ----------------------------------------------------------------- interface
    def reset(self, seed: int | None = None, nominal: np.ndarray | None = None) -> None:
        """Forget all warm-start information; reseed; optionally set the initial nominal plan."""
        if seed is not None:
            self.seed = int(seed)
        self.rng = np.random.default_rng(self.seed)
        shape = (self.horizon, self.action_dim)
        if nominal is None:
            start = np.clip(np.zeros(shape), self.action_low, self.action_high)
        else:
            start = np.asarray(nominal, dtype=np.float64)
            if start.shape != shape:
                raise ValueError(f"nominal plan must have shape {shape}, got {start.shape}")
        self.nominal = self._feasible(start[None])[0]
        self._best: PlanResult | None = None
        self._reset_sampler()

    def optimise(self, state) -> PlanResult:
        """Run ``iterations`` sampling iterations from ``state``; return (and keep) the best plan."""
        best_actions, best_cost, best_traj = None, np.inf, None
        history = np.empty(self.iterations)
        evaluated = 0
        for it in range(self.iterations):
            samples = self._feasible(self._sample(it))
            result = self.rollout(state, samples)
            costs = np.asarray(result.costs, dtype=np.float64)
            if costs.shape != (samples.shape[0],):
                raise ValueError(f"rollout returned costs of shape {costs.shape}, expected ({samples.shape[0]},)")
            if not np.any(np.isfinite(costs)):
                raise FloatingPointError(f"every rollout cost is non-finite at iteration {it}")
            costs = np.where(np.isfinite(costs), costs, np.inf)
            evaluated += samples.shape[0]
            k = int(np.argmin(costs))
            if costs[k] < best_cost:
                best_cost, best_actions = float(costs[k]), samples[k].copy()
                best_traj = result.trajectory(k) if result.trajectory is not None else None
            self._update(it, samples, costs)
            history[it] = best_cost
        actions = self._executed_plan(best_actions)
        if actions is not best_actions:  # the executed plan was never rolled out as such
            best_cost, best_traj = float("nan"), None
        self._best = PlanResult(actions, best_cost, history, best_traj, evaluated)
        return self._best

    def action(self) -> np.ndarray:
        """(action_dim,) the first action of the last optimised plan."""
        if self._best is None:
            raise RuntimeError("action() called before optimise()")
        return self._best.actions[0].copy()

    def best_trajectory(self) -> np.ndarray | None:
        """Predicted states along the last optimised plan (None if the rollout gives none)."""
        if self._best is None:
            raise RuntimeError("best_trajectory() called before optimise()")
        return self._best.trajectory

    @property
    def result(self) -> PlanResult | None:
        """The last ``PlanResult`` (None before the first ``optimise``)."""
        return self._best

    def shift(self) -> None:
        """Advance the warm start by one step: the plan's tail becomes the next nominal plan."""
        base = self._best.actions if self._best is not None else self.nominal
        self.nominal = self._shifted(base)
        self._shift_sampler()

    def command(self, state) -> np.ndarray:
        """``optimise(state)``, then return the first action and shift the warm start."""
        self.optimise(state)
        action = self.action()
        self.shift()
        return action

    # ----------------------------------------------------------------- helpers
    def _feasible(self, actions: np.ndarray) -> np.ndarray:
        actions = np.clip(actions, self.action_low, self.action_high)
        if self.project is not None:
            projected = np.asarray(self.project(actions), dtype=np.float64)
            if projected.shape != actions.shape:
                raise ValueError(f"project returned shape {projected.shape}, expected {actions.shape}")
            actions = projected
        return actions

    def _shifted(self, plan: np.ndarray) -> np.ndarray:
        out = np.empty_like(plan)
        out[:-1] = plan[1:]
        out[-1] = plan[-1] if self.shift_fill == "hold" else np.clip(0.0, self.action_low, self.action_high)
        return out

    # ----------------------------------------------------------------- sampler hooks
    def _reset_sampler(self) -> None:
        """Clear sampler-specific state (called by ``reset``)."""

    def _shift_sampler(self) -> None:
        """Shift sampler-specific state by one step (called by ``shift``)."""

    def _executed_plan(self, best_actions: np.ndarray) -> np.ndarray:
        """The plan to execute after the last iteration; default: the best evaluated one."""
        return best_actions

    @abc.abstractmethod
    def _sample(self, iteration: int) -> np.ndarray:
        """(K, horizon, action_dim) candidates for this iteration (clipped afterwards)."""

    @abc.abstractmethod
    def _update(self, iteration: int, samples: np.ndarray, costs: np.ndarray) -> None:
        """Update the sampling distribution from evaluated ``samples`` and their ``costs``."""


def make_stepwise_rollout(
    dynamics: Callable[[np.ndarray, np.ndarray], np.ndarray],
    running_cost: Callable[[np.ndarray, np.ndarray, int], np.ndarray],
    terminal_cost: Callable[[np.ndarray], np.ndarray] | None = None,
) -> RolloutFn:
    """A rollout over vectorised per-step callables (pytorch_mppi style).

    Args:
        dynamics: ``dynamics(x (K, nx), u (K, nu)) -> x_next (K, nx)``.
        running_cost: ``running_cost(x_next (K, nx), u (K, nu), t) -> (K,)`` for step t.
        terminal_cost: optional ``terminal_cost(x_H (K, nx)) -> (K,)``.

    Returns:
        ``rollout(x0 (nx,), actions (K, H, nu)) -> RolloutResult`` whose ``trajectory(k)`` is
        the (H, nx) predicted state sequence of candidate k.
    """

    def rollout(x0, actions: np.ndarray) -> RolloutResult:
        count, horizon, _ = actions.shape
        x = np.broadcast_to(np.asarray(x0, dtype=np.float64), (count, np.size(x0))).copy()
        traj = np.empty((count, horizon, x.shape[1]))
        costs = np.zeros(count)
        for t in range(horizon):
            x = np.asarray(dynamics(x, actions[:, t]), dtype=np.float64)
            costs += running_cost(x, actions[:, t], t)
            traj[:, t] = x
        if terminal_cost is not None:
            costs += terminal_cost(x)
        return RolloutResult(costs, lambda k: traj[k].copy())

    return rollout
