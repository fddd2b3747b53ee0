"""Predictive sampling (hydrax; Howell et al. 2022): sample plans round the current one, keep the best.

Each iteration draws K plans mean + noise_std·ε (sample 0 the current plan itself, so the kept plan never
gets worse under the same outcome draws) and the plan becomes the cheapest of them:

.. math:: μ ← v_{k^*},\\qquad k^* = \\arg\\min_k S(v_k)
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from mppi.planner import SamplingConfig, SamplingPlanner, std_params


class PSParams(NamedTuple):
    """Traced predictive-sampling parameters. noise_std: (du,) std of the sampling noise (action units)."""

    noise_std: Array


def keep_best(samples: Array, S: Array) -> tuple[Array, Array]:
    """The update rule: samples (K, N, du), costs S (K,) -> (the cheapest sample (N, du), its cost ())."""
    i = jnp.argmin(S)
    return samples[i], S[i]


class PredictiveSampling(SamplingPlanner):
    """Predictive sampling over a model and a task: `PredictiveSampling(model, task, SamplingConfig(...))`."""

    Config = SamplingConfig
    Params = PSParams
    LIMITS = {"noise_std": (0.0, math.inf, True, True, "the sampling std")}

    def default_params(self) -> PSParams:
        return PSParams(noise_std=std_params(self.config, self.task.action_dim))

    def start(self, state, params):
        return state.mean

    def iterate(self, x, mean, key, k_roll, cost, params: PSParams):
        v = self.sample_knots(mean, jnp.asarray(params.noise_std, jnp.float32), key)
        S = self.costs(x, v, cost, k_roll)
        best, s = keep_best(v, S)
        return best, s, jnp.mean(S)

    def finish(self, mean, state, params):
        return mean, mean, ()
