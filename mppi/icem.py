"""iCEM (Pinneri et al. 2020, as mbrl-lib plans PETS): CEM with coloured noise and elites kept.

Three changes to CEM (`mppi.cem`): samples are coloured noise with exponent β along the time axis
(`mppi.sampling.colored_noise`: smooth plans for β ≈ 2–4); a fraction of each iteration's elites is kept
into the next iteration's population in place of as many fresh samples (the population stays K, so the
model calls stay K·R·(T + 1) an iteration); at the next decision the kept elites are shifted one step and
seed its first iteration. A decision acts on the cheapest plan it costed (mbrl-lib's default), not the
mean.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from mppi.cem import CEMConfig, elite_indices, elite_weights, refit
from mppi.planner import PlannerState, SamplingPlanner, std_params


@dataclasses.dataclass(frozen=True)
class ICEMConfig(CEMConfig):
    """`CEMConfig` and: keep_fraction in [0, 1] of the elites (at the default elite_fraction; static: it
    sizes the population's parts) kept into the next population (at least 1 when > 0); beta: default
    coloured-noise exponent β ≥ 0."""

    keep_fraction: float = 0.3
    beta: float = 2.0

    def __post_init__(self):
        super().__post_init__()
        if not (0.0 <= float(self.keep_fraction) <= 1.0):
            raise ValueError(f"keep_fraction must be in [0, 1], got {self.keep_fraction}")
        if self.samples - self.kept < 2:
            raise ValueError(f"keeping {self.kept} elites leaves {self.samples - self.kept} fresh samples; need >= 2")
        if not (math.isfinite(float(self.beta)) and float(self.beta) >= 0):
            raise ValueError(f"beta must be >= 0 and finite, got {self.beta}")

    @property
    def kept(self) -> int:
        """Elites carried into the next population."""
        return 0 if self.keep_fraction == 0 else max(1, int(round(float(self.keep_fraction) * self.elites)))


class ICEMParams(NamedTuple):
    """Traced iCEM parameters. noise_std: (du,) σ at the start of a decision; smoothing: () α; beta: () β;
    elite_fraction: () the fraction of the K samples refitted to (at least 2)."""

    noise_std: Array
    smoothing: Array
    beta: Array
    elite_fraction: Array


class ICEM(SamplingPlanner):
    """iCEM over a model and a task: `ICEM(model, task, ICEMConfig(...))` (see `mppi.planner.SamplingPlanner`)."""

    Config = ICEMConfig
    Params = ICEMParams
    LIMITS = {"noise_std": (0.0, math.inf, True, True, "the initial sampling std"),
              "smoothing": (0.0, 1.0, False, True, "the smoothing α"),
              "beta": (0.0, math.inf, False, True, "the coloured-noise exponent β"),
              "elite_fraction": (0.0, 1.0, True, False, "the elite fraction")}

    def default_params(self) -> ICEMParams:
        c = self.config
        f = lambda v: jnp.asarray(v, jnp.float32)  # noqa: E731
        return ICEMParams(noise_std=std_params(c, self.task.action_dim), smoothing=f(c.smoothing), beta=f(c.beta),
                          elite_fraction=f(c.elite_fraction))

    def initial_extra(self, mean, params):
        return jnp.broadcast_to(mean, (self.config.kept,) + mean.shape)

    def shift_extra(self, extra, knots):
        return self.recentre(self.shift_knots(extra))

    def held_plan(self, state: PlannerState) -> Array:
        """The first kept elite (the cheapest plan of the last decision, shifted; the plan acted on), or the
        mean when none is kept."""
        return state.extra[0] if self.config.kept else state.mean

    def start(self, state: PlannerState, params: ICEMParams):
        var = jnp.broadcast_to(jnp.asarray(params.noise_std, jnp.float32) ** 2, state.mean.shape)
        best = jnp.asarray(jnp.inf, jnp.float32)
        return state.mean, var, state.extra, state.mean, best

    def iterate(self, x, carry, key, k_roll, cost, params: ICEMParams):
        mean, var, kept, best_knots, best = carry
        c = self.config
        fresh = self.sample_knots(mean, jnp.sqrt(var), key, beta=params.beta, count=c.samples - c.kept)
        v = jnp.concatenate([fresh, kept], axis=0)  # (K, N, du)
        S = self.costs(x, v, cost, k_roll)
        mean, var = refit(mean, var, v, elite_weights(S, params.elite_fraction), params.smoothing, c.min_std)
        idx = elite_indices(S, max(c.kept, 1))  # the cheapest first
        i = idx[0]
        better = S[i] < best
        best_knots = jnp.where(better, v[i], best_knots)
        best = jnp.where(better, S[i], best)
        return (mean, var, v[idx[:c.kept]], best_knots, best), S[i], jnp.mean(S)

    def finish(self, carry, state, params):
        mean, _, kept, best_knots, _ = carry
        return best_knots, mean, kept
