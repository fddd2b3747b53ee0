"""The cross-entropy method (CEM) on a task: sample plans, keep the elites, refit a Gaussian to them.

Each iteration draws K plans from N(μ, diag σ²) over the knots (`mppi.planner`), costs them and refits the
mean and variance to the E = max(2, ⌈elite_fraction·K⌉) cheapest, smoothed with the previous ones (mbrl-lib's α):

.. math:: μ ← α μ + (1 − α)\\,\\mathrm{mean}(\\text{elites}),\\qquad
          σ² ← α σ² + (1 − α)\\,\\mathrm{var}(\\text{elites}),\\qquad σ ≥ σ_{min}

A decision starts from σ = noise_std and the shifted mean of the last one, and acts on the final mean
(hydrax's CEM). The elite fraction is traced (`CEMParams`): the elites are weights 1/E on the E cheapest
samples by rank, so E may vary inside a sweep without a new compilation. iCEM (`mppi.icem`) adds coloured
noise and elites kept across iterations.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax.numpy as jnp
from jax import Array, lax

from mppi.planner import PlannerState, SamplingConfig, SamplingPlanner, std_params


@dataclasses.dataclass(frozen=True)
class CEMConfig(SamplingConfig):
    """`SamplingConfig` and the defaults of the traced elite_fraction in (0, 1] (E = ceil(fraction·K) elites,
    at least 2) and smoothing α in [0, 1); min_std: floor of σ (action units, ≥ 0)."""

    elite_fraction: float = 0.125
    smoothing: float = 0.0
    min_std: float = 1e-3

    def __post_init__(self):
        super().__post_init__()
        if not (0.0 < float(self.elite_fraction) <= 1.0):
            raise ValueError(f"elite_fraction must be in (0, 1], got {self.elite_fraction}")
        if self.elites < 2 or self.elites > self.samples:
            raise ValueError(f"elite_fraction {self.elite_fraction} of {self.samples} samples gives {self.elites} "
                             "elites; need 2..samples")
        if not (0.0 <= float(self.smoothing) < 1.0):
            raise ValueError(f"smoothing (α) must be in [0, 1), got {self.smoothing}")
        if not (math.isfinite(float(self.min_std)) and float(self.min_std) >= 0):
            raise ValueError(f"min_std must be >= 0 and finite, got {self.min_std}")

    @property
    def elites(self) -> int:
        """E: the elites per iteration at the default elite_fraction."""
        return int(math.ceil(float(self.elite_fraction) * self.samples - 1e-9))


class CEMParams(NamedTuple):
    """Traced CEM parameters. noise_std: (du,) σ at the start of a decision (action units); smoothing: () α;
    elite_fraction: () the fraction of the K samples refitted to (at least 2 of them)."""

    noise_std: Array
    smoothing: Array
    elite_fraction: Array


def elite_weights(S: Array, fraction: Array) -> Array:
    """Weights (K,) of the refit: 1/E on the E = clip(⌈fraction·K⌉, 2, K) cheapest of costs S (K,) by rank
    (ties: the lower index first), 0 on the others. fraction: () traced."""
    K = S.shape[-1]
    E = jnp.clip(jnp.ceil(jnp.asarray(fraction, jnp.float32) * K - 1e-4), 2, K)  # 1e-4: float32 products
    rank = jnp.argsort(jnp.argsort(S))
    return jnp.where(rank < E, 1.0 / E, 0.0)


def refit(mean: Array, var: Array, samples: Array, w: Array, alpha: Array, min_std: float) -> tuple[Array, Array]:
    """The smoothed Gaussian refit: mean, var (N, du), samples (K, N, du) and their elite weights w (K,)
    (`elite_weights`) -> (mean, var) (see module)."""
    m_e = jnp.einsum("k,k...->...", w, samples)
    v_e = jnp.einsum("k,k...->...", w, (samples - m_e) ** 2)
    m = alpha * mean + (1.0 - alpha) * m_e
    v = alpha * var + (1.0 - alpha) * v_e
    return m, jnp.maximum(v, min_std ** 2)


def elite_indices(S: Array, count: int) -> Array:
    """Indices of the `count` cheapest of costs S (n,), cheapest first: (count,) int32."""
    return lax.top_k(-S, count)[1]


class CEM(SamplingPlanner):
    """CEM over a model and a task: `CEM(model, task, CEMConfig(...))` (see `mppi.planner.SamplingPlanner`)."""

    Config = CEMConfig
    Params = CEMParams
    LIMITS = {"noise_std": (0.0, math.inf, True, True, "the initial sampling std"),
              "smoothing": (0.0, 1.0, False, True, "the smoothing α"),
              "elite_fraction": (0.0, 1.0, True, False, "the elite fraction")}

    def default_params(self) -> CEMParams:
        c = self.config
        return CEMParams(noise_std=std_params(c, self.task.action_dim), smoothing=jnp.asarray(c.smoothing, jnp.float32),
                         elite_fraction=jnp.asarray(c.elite_fraction, jnp.float32))

    def start(self, state: PlannerState, params: CEMParams):
        var = jnp.broadcast_to(jnp.asarray(params.noise_std, jnp.float32) ** 2, state.mean.shape)
        return state.mean, var

    def iterate(self, x, carry, key, k_roll, cost, params: CEMParams):
        mean, var = carry
        v = self.sample_knots(mean, jnp.sqrt(var), key)
        S = self.costs(x, v, cost, k_roll)
        w = elite_weights(S, params.elite_fraction)
        return refit(mean, var, v, w, params.smoothing, self.config.min_std), jnp.min(S), jnp.mean(S)

    def finish(self, carry, state, params):
        return carry[0], carry[0], ()


