"""Model-predictive path integral control (MPPI) over a batched rollout.

Each iteration perturbs the nominal plan U (horizon, nu) with K-1 noise sequences (sample 0 is
U itself), evaluates them, and moves U to the softmax-weighted mean

    w_k = exp(-(S_k - min S) / (lambda * (max S - min S))),   U <- sum_k w_k V_k / sum_k w_k

The temperature ``lambda`` is relative to the cost spread of the iteration, so one value works
for costs in m^2 and in m alike. The noise scale decays as sigma / (iteration + 1)^decay
(PhysTwin-MPC: decay 1), and its time structure is one of

* ``"white"``: independent per step;
* ``"piecewise"``: held constant over ``segments`` equal parts of the horizon, the parts'
  increments summed cumulatively (PhysTwin-MPC's smooth paths);
* ``"filtered"``: a first-order low-pass (AR(1)) sequence with unit stationary variance.
"""

from __future__ import annotations

import numpy as np

from physflow.plan.deformable.planner import PlannerSettings, RolloutFn, SamplingPlanner

__all__ = ["MPPI", "smooth_noise"]

NOISE_KINDS = ("white", "piecewise", "filtered")


def smooth_noise(
    rng: np.random.Generator,
    count: int,
    horizon: int,
    dim: int,
    *,
    kind: str = "piecewise",
    segments: int = 4,
    filter_coefficient: float = 0.7,
) -> np.ndarray:
    """(count, horizon, dim) zero-mean noise of per-step standard deviation about 1.

    ``piecewise``: segment increments e_s ~ N(0, 1/segments) summed over segments, so the last
    segment has unit variance; ``filtered``: n_t = a n_{t-1} + sqrt(1 - a^2) eps_t.
    """
    if kind not in NOISE_KINDS:
        raise ValueError(f"noise kind must be one of {NOISE_KINDS}, got {kind!r}")
    if kind == "white":
        return rng.standard_normal((count, horizon, dim))
    if kind == "piecewise":
        segments = max(1, min(int(segments), horizon))
        increments = rng.standard_normal((count, segments, dim)) / np.sqrt(segments)
        walk = np.cumsum(increments, axis=1)
        owner = (np.arange(horizon) * segments) // horizon  # segment of each step
        return walk[:, owner]
    a = float(filter_coefficient)
    if not 0.0 <= a < 1.0:
        raise ValueError(f"filter_coefficient must lie in [0, 1), got {a}")
    eps = rng.standard_normal((count, horizon, dim))
    out = np.empty_like(eps)
    out[:, 0] = eps[:, 0]
    gain = np.sqrt(1.0 - a * a)
    for t in range(1, horizon):
        out[:, t] = a * out[:, t - 1] + gain * eps[:, t]
    return out


class MPPI(SamplingPlanner):
    """MPPI with smooth decaying noise and a shifted warm start.

    Args:
        rollout, settings, project: see ``SamplingPlanner`` (``settings.num_samples``: K,
            candidates per iteration, including the nominal plan).
        noise_sigma: per-dimension noise scale in action units, scalar or (action_dim,).
        temperature: lambda relative to the iteration's cost spread (pytorch_mppi: ~1e-2
            on raw costs; here 0.05-0.2 on the normalised spread).
        noise_decay: exponent of the 1/(iteration+1) decay of ``noise_sigma``.
        noise_kind, segments, filter_coefficient: see ``smooth_noise``.
        execute: ``"best"`` executes the best evaluated sequence; ``"mean"`` the final
            weighted mean (classic MPPI; its predicted trajectory is then not available).
    """

    def __init__(
        self,
        rollout: RolloutFn,
        settings: PlannerSettings,
        *,
        noise_sigma=1.0,
        temperature: float = 0.1,
        noise_decay: float = 1.0,
        noise_kind: str = "piecewise",
        segments: int = 4,
        filter_coefficient: float = 0.7,
        execute: str = "best",
        project=None,
    ) -> None:
        if int(settings.num_samples) < 2:
            raise ValueError(f"num_samples must be >= 2, got {settings.num_samples}")
        if not temperature > 0:
            raise ValueError(f"temperature must be > 0, got {temperature}")
        if execute not in ("best", "mean"):
            raise ValueError(f"execute must be 'best' or 'mean', got {execute!r}")
        if noise_kind not in NOISE_KINDS:
            raise ValueError(f"noise_kind must be one of {NOISE_KINDS}, got {noise_kind!r}")
        self.noise_sigma = np.broadcast_to(np.asarray(noise_sigma, dtype=np.float64),
                                           (int(settings.action_dim),)).copy()
        if np.any(self.noise_sigma < 0) or not np.all(np.isfinite(self.noise_sigma)):
            raise ValueError(f"noise_sigma must be finite and >= 0, got {self.noise_sigma}")
        self.temperature = float(temperature)
        self.noise_decay = float(noise_decay)
        self.noise_kind = noise_kind
        self.segments = int(segments)
        self.filter_coefficient = float(filter_coefficient)
        self.execute = execute
        super().__init__(rollout, settings, project=project)

    def _sample(self, iteration: int) -> np.ndarray:
        sigma = self.noise_sigma / (iteration + 1.0) ** self.noise_decay
        noise = smooth_noise(
            self.rng, self.num_samples - 1, self.horizon, self.action_dim,
            kind=self.noise_kind, segments=self.segments, filter_coefficient=self.filter_coefficient,
        )
        return np.concatenate([self.nominal[None], self.nominal[None] + sigma * noise])

    def _update(self, iteration: int, samples: np.ndarray, costs: np.ndarray) -> None:
        self.nominal = self._feasible(mppi_weighted_mean(samples, costs, self.temperature)[None])[0]

    def _executed_plan(self, best_actions: np.ndarray) -> np.ndarray:
        return self.nominal.copy() if self.execute == "mean" else best_actions


def mppi_weighted_mean(samples: np.ndarray, costs: np.ndarray, temperature: float) -> np.ndarray:
    """Softmax-weighted mean of (K, H, nu) ``samples``; costs (K,), inf allowed (weight 0)."""
    finite = np.isfinite(costs)
    low = costs[finite].min()
    spread = max(costs[finite].max() - low, 1e-12)
    weights = np.zeros_like(costs)
    weights[finite] = np.exp(-(costs[finite] - low) / (temperature * spread))
    weights /= weights.sum()
    return np.tensordot(weights, samples, axes=1)
