"""KMPPI (pytorch_mppi's "kernel MPPI"; hydrax's spline MPPI): the thesis's MPPI update over N knots of the plan.

The plan is N knots (`mppi.controls`: zero-order, linear or natural-cubic interpolation to the T control
steps), so the noise is drawn on the knots, K·N·du numbers instead of K·T·du, and every sampled control
sequence is as smooth as the interpolation. The update is Algorithm 1's (`mppi.mppi`) on the knots:

.. math:: w = \\mathrm{softmax}(−(S − \\min S)/λ),\\qquad z ← \\sum_k w_k\\, z_k,\\qquad
          λ ← (1 ∓ δ)\\,λ \\text{ (eq. 3.13, from the second iteration)}

with z_k = z + σ·ε_k the sampled knots (sample 0 the plan itself) and S their costs through the task
(`mppi.core.rollout_costs` of the interpolated controls). λ starts every decision at the traced λ₀. With
N = T (``knots=None``) every step is a knot and KMPPI is MPPI: the same key gives the same actions as
`mppi.MPPI` with the same shapes and `patience = 0` (for periodic actions, the same up to whole periods).
Its traced parameters are `mppi.MPPIParams` (λ₀, δ, noise std), so sweeps and the tuner treat both alike.
"""

from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp

from mppi.mppi import MPPI, MPPIParams, adapt_temperature, sample_weights
from mppi.planner import PlannerState, SamplingConfig, SamplingPlanner, std_params


@dataclasses.dataclass(frozen=True)
class KMPPIConfig(SamplingConfig):
    """`SamplingConfig` (knots and interpolation: the plan's parameterisation; None is every step) and the
    defaults of the traced λ₀ > 0 (cost units) and δ ∈ [0, 1] (`mppi.MPPIConfig`'s temperature and adapt)."""

    temperature: float = 1.0
    adapt: float = 0.1

    def __post_init__(self):
        super().__post_init__()
        if not (math.isfinite(float(self.temperature)) and float(self.temperature) > 0):
            raise ValueError(f"temperature must be > 0 and finite, got {self.temperature}")
        if not (0.0 <= float(self.adapt) <= 1.0):
            raise ValueError(f"adapt (δ) must be in [0, 1], got {self.adapt}")


class KMPPI(SamplingPlanner):
    """KMPPI over a model and a task: `KMPPI(model, task, KMPPIConfig(knots=4, interpolation="cubic"))` (see
    `mppi.planner.SamplingPlanner`); `PlannerState.mean` holds the knots (N, du)."""

    Config = KMPPIConfig
    Params = MPPIParams
    LIMITS = MPPI.LIMITS  # MPPI's parameters (λ, δ, the noise std), on the knots

    def default_params(self) -> MPPIParams:
        c = self.config
        return MPPIParams(temperature=jnp.asarray(c.temperature, jnp.float32), adapt=jnp.asarray(c.adapt, jnp.float32),
                          noise_std=std_params(c, self.task.action_dim))

    def start(self, state: PlannerState, params: MPPIParams):
        """(knots, λ, the previous iteration's best cost, iteration index)."""
        lam = jnp.asarray(params.temperature, jnp.float32)
        return state.mean, lam, jnp.asarray(jnp.inf, jnp.float32), jnp.asarray(0, jnp.int32)

    def iterate(self, x, carry, key, k_roll, cost, params: MPPIParams):
        mean, lam, prev, p = carry
        v = self.sample_knots(mean, jnp.asarray(params.noise_std, jnp.float32), key)
        S = self.costs(x, v, cost, k_roll)
        mean = jnp.einsum("k,knd->nd", sample_weights(S, lam), v)  # eq. 3.8 on the knots (a convex combination)
        best = jnp.min(S)
        lam = jnp.where(p > 0, adapt_temperature(lam, best, prev, params.adapt), lam)
        return (mean, lam, best, p + 1), best, jnp.mean(S)

    def finish(self, carry, state, params):
        return carry[0], carry[0], ()
