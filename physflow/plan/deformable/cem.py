"""Improved cross-entropy method (iCEM) over a batched rollout.

Per iteration i the sampler draws K_i = max(2 E, K_0 / gamma^i) sequences
``mean + std * coloured_noise`` (power spectral density proportional to 1/f^beta), adds the
mean itself and a fraction of the previous iteration's elites, and refits mean and std to the
E best with momentum ``mean <- alpha mean_old + (1 - alpha) mean_elites``. The kept elites and
the mean are shifted by one step between MPC steps. Defaults are iCEM's: beta 2-3, gamma 1.25,
10 elites, 30 % of them kept, momentum 0.1.
"""

from __future__ import annotations

import numpy as np

from physflow.plan.deformable.planner import PlannerSettings, RolloutFn, SamplingPlanner

__all__ = ["ICEM", "coloured_noise"]


def coloured_noise(rng: np.random.Generator, count: int, horizon: int, dim: int, beta: float) -> np.ndarray:
    """(count, horizon, dim) Gaussian noise with PSD ~ 1/f^beta along time, unit variance.

    Built in the frequency domain: amplitude f^(-beta/2) (the zero frequency gets the lowest
    non-zero one's amplitude), random complex phases, inverse real FFT, then divided by the
    exact per-step standard deviation of that construction. beta = 0 is white noise.
    """
    if horizon == 1:
        return rng.standard_normal((count, 1, dim))
    freqs = np.fft.rfftfreq(horizon)
    freqs[0] = freqs[1]
    amplitude = freqs ** (-beta / 2.0)
    nfreq = freqs.size
    real = rng.standard_normal((count, dim, nfreq))
    imag = rng.standard_normal((count, dim, nfreq))
    imag[..., 0] = 0.0
    mid = slice(1, nfreq)
    if horizon % 2 == 0:  # the Nyquist coefficient is real for even lengths
        imag[..., -1] = 0.0
        mid = slice(1, nfreq - 1)
    spectrum = amplitude * (real + 1j * imag)
    # numpy's irfft: x_t = (X_0 + 2 sum_mid Re(X_f e^{i w t}) + X_nyq (-1)^t) / H, so
    # var x_t = (A_0^2 + 4 sum_mid A_f^2 + A_nyq^2) / H^2
    power = amplitude[0] ** 2 + 4.0 * np.sum(amplitude[mid] ** 2)
    if horizon % 2 == 0:
        power += amplitude[-1] ** 2
    series = np.fft.irfft(spectrum, n=horizon, axis=-1) * horizon / np.sqrt(power)
    return np.transpose(series, (0, 2, 1))


class ICEM(SamplingPlanner):
    """iCEM with coloured noise, a shrinking population, kept elites and momentum.

    Args:
        rollout, settings, project: see ``SamplingPlanner`` (``settings.num_samples``: K_0, the
            first iteration's population).
        num_elites: E, sequences the distribution is refitted to.
        init_std: initial per-dimension std in action units, scalar or (action_dim,);
            default a quarter of the action range.
        beta: colour exponent of the noise (0 white, 2-3 smooth).
        population_decay: gamma, the population shrinks by this factor per iteration.
        keep_elite_fraction: fraction of the elites carried into the next iteration/step.
        momentum: alpha, weight of the old mean and std.
        min_std: floor of the std so the search never collapses completely.
    """

    def __init__(
        self,
        rollout: RolloutFn,
        settings: PlannerSettings,
        *,
        num_elites: int = 10,
        init_std=None,
        beta: float = 2.5,
        population_decay: float = 1.25,
        keep_elite_fraction: float = 0.3,
        momentum: float = 0.1,
        min_std: float = 1e-6,
        project=None,
    ) -> None:
        num_samples, action_dim = int(settings.num_samples), int(settings.action_dim)
        if int(num_elites) < 1:
            raise ValueError(f"num_elites must be >= 1, got {num_elites}")
        if num_samples < 2 * int(num_elites):
            raise ValueError(f"num_samples ({num_samples}) must be >= 2 * num_elites ({num_elites})")
        if population_decay < 1.0:
            raise ValueError(f"population_decay must be >= 1, got {population_decay}")
        if not 0.0 <= keep_elite_fraction <= 1.0:
            raise ValueError(f"keep_elite_fraction must lie in [0, 1], got {keep_elite_fraction}")
        if not 0.0 <= momentum < 1.0:
            raise ValueError(f"momentum must lie in [0, 1), got {momentum}")
        if beta < 0:
            raise ValueError(f"beta must be >= 0, got {beta}")
        self.num_elites = int(num_elites)
        self.beta = float(beta)
        self.population_decay = float(population_decay)
        self.keep_elite_fraction = float(keep_elite_fraction)
        self.momentum = float(momentum)
        self.min_std = float(min_std)
        low = np.broadcast_to(np.asarray(settings.action_low, dtype=np.float64), (action_dim,))
        high = np.broadcast_to(np.asarray(settings.action_high, dtype=np.float64), (action_dim,))
        std = (high - low) / 4.0 if init_std is None else init_std
        self.init_std = np.broadcast_to(np.asarray(std, dtype=np.float64), (action_dim,)).copy()
        if np.any(self.init_std <= 0) or not np.all(np.isfinite(self.init_std)):
            raise ValueError(f"init_std must be finite and > 0, got {self.init_std}")
        super().__init__(rollout, settings, project=project)

    def population(self, iteration: int) -> int:
        """K_i, the number of fresh samples drawn at ``iteration``."""
        return max(2 * self.num_elites, int(self.num_samples * self.population_decay ** (-iteration)))

    def _reset_sampler(self) -> None:
        self.std = np.broadcast_to(self.init_std, (self.horizon, self.action_dim)).copy()
        self.kept_elites = np.empty((0, self.horizon, self.action_dim))

    def _shift_sampler(self) -> None:
        self.std = np.broadcast_to(self.init_std, (self.horizon, self.action_dim)).copy()
        if len(self.kept_elites):
            self.kept_elites = np.stack([self._shifted(e) for e in self.kept_elites])

    def _sample(self, iteration: int) -> np.ndarray:
        fresh = self.population(iteration) - 1 - len(self.kept_elites)
        noise = coloured_noise(self.rng, max(fresh, 0), self.horizon, self.action_dim, self.beta)
        parts = [self.nominal[None], self.kept_elites, self.nominal[None] + self.std * noise]
        return np.concatenate(parts)

    def _update(self, iteration: int, samples: np.ndarray, costs: np.ndarray) -> None:
        order = np.argsort(costs, kind="stable")
        elites = samples[order[: self.num_elites]]
        a = self.momentum
        self.nominal = self._feasible((a * self.nominal + (1 - a) * elites.mean(axis=0))[None])[0]
        self.std = np.maximum(a * self.std + (1 - a) * elites.std(axis=0), self.min_std)
        keep = int(round(self.keep_elite_fraction * self.num_elites))
        self.kept_elites = elites[:keep].copy()
