"""The cross-entropy method (CEM) on a task: sample plans, keep the elites, refit a Gaussian to them.

Each iteration draws K plans from N(μ, diag σ²) over the knots (`mppi.planner`), costs them and refits the
mean and variance to the E = ⌈elite_fraction·K⌉ cheapest, smoothed with the previous ones (mbrl-lib's α):

.. math:: μ ← α μ + (1 − α)\\,\\mathrm{mean}(\\text{elites}),\\qquad
          σ² ← α σ² + (1 − α)\\,\\mathrm{var}(\\text{elites}),\\qquad σ ≥ σ_{min}

A decision starts from σ = noise_std and the shifted mean of the last one, and acts on the final mean
(hydrax's CEM). iCEM (`mppi.icem`) adds coloured noise and elites kept across iterations.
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
    """`SamplingConfig` and: elite_fraction in (0, 1] (E = ceil(fraction·K) elites, at least 2); smoothing:
    default α in [0, 1); min_std: floor of σ (action units, ≥ 0)."""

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
        """E: the elites per iteration."""
        return int(math.ceil(float(self.elite_fraction) * self.samples - 1e-9))


class CEMParams(NamedTuple):
    """Traced CEM parameters. noise_std: (du,) σ at the start of a decision (action units); smoothing: () α."""

    noise_std: Array
    smoothing: Array


def refit(mean: Array, var: Array, elites: Array, alpha: Array, min_std: float) -> tuple[Array, Array]:
    """The smoothed Gaussian refit: mean, var (N, du) and elites (E, N, du) -> (mean, var) (see module)."""
    m = alpha * mean + (1.0 - alpha) * jnp.mean(elites, axis=0)
    v = alpha * var + (1.0 - alpha) * jnp.var(elites, axis=0)
    return m, jnp.maximum(v, min_std ** 2)


def elite_indices(S: Array, count: int) -> Array:
    """Indices of the `count` cheapest of costs S (n,), cheapest first: (count,) int32."""
    return lax.top_k(-S, count)[1]


class CEM(SamplingPlanner):
    """CEM over a model and a task: `CEM(model, task, CEMConfig(...))` (see `mppi.planner.SamplingPlanner`)."""

    Config = CEMConfig
    Params = CEMParams
    LIMITS = {"noise_std": (0.0, math.inf, True, True, "the initial sampling std"),
              "smoothing": (0.0, 1.0, False, True, "the smoothing α")}

    def default_params(self) -> CEMParams:
        return CEMParams(noise_std=std_params(self.config, self.task.action_dim),
                         smoothing=jnp.asarray(self.config.smoothing, jnp.float32))

    def start(self, state: PlannerState, params: CEMParams):
        var = jnp.broadcast_to(jnp.asarray(params.noise_std, jnp.float32) ** 2, state.mean.shape)
        return state.mean, var

    def iterate(self, x, carry, key, k_roll, cost, params: CEMParams):
        mean, var = carry
        v = self.sample_knots(mean, jnp.sqrt(var), key)
        S = self.costs(x, v, cost, k_roll)
        elites = v[elite_indices(S, self.config.elites)]
        return refit(mean, var, elites, params.smoothing, self.config.min_std), jnp.min(S), jnp.mean(S)

    def finish(self, carry, state, params):
        return carry[0], carry[0], ()


