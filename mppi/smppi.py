"""Smooth MPPI (SMPPI, Kim et al. 2022, as pytorch_mppi has it): MPPI that samples the action *rate*.

The plan is a sequence of action changes a (T, du) after the last applied action u₋₁ (the anchor, kept in
`PlannerState.extra`): u_t = u₋₁ + Σ_{s ≤ t} a_s. Noise is added to the rates, so sampled action
sequences are random walks round the plan (smooth), and each sample pays a smoothness cost on its rates:

.. math:: S'_k = S(u_k) + w \\sum_t \\lVert a_{k,t} \\rVert^2,\\qquad
          a ← \\sum_k \\mathrm{softmax}(−(S' − \\min S')/λ)_k\\, a_k

(`mppi.mppi.sample_weights`, log-sum-exp stable) with a fixed temperature λ per decision. After a decision
the anchor becomes the action applied and the rates shift one step (a zero rate fills the tail), so the
rest of the plan's actions are unchanged. Every step is a knot (`knots` must be None).
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from mppi import core
from mppi.mppi import sample_weights
from mppi.planner import PlannerState, SamplingConfig, SamplingPlanner, std_params
from mppi.sampling import white_noise


@dataclasses.dataclass(frozen=True)
class SMPPIConfig(SamplingConfig):
    """`SamplingConfig` (noise_std: the std of the rate noise, action units per step; knots must be None)
    and the defaults of the traced temperature λ > 0 and smoothness weight w ≥ 0 (cost per (action unit)²)."""

    temperature: float = 1.0
    smoothness: float = 0.0

    def __post_init__(self):
        super().__post_init__()
        if self.knots is not None:
            raise ValueError(f"SMPPI plans every step (its rates are the knots): knots must be None, got {self.knots}")
        if not (math.isfinite(float(self.temperature)) and float(self.temperature) > 0):
            raise ValueError(f"temperature must be > 0 and finite, got {self.temperature}")
        if not (math.isfinite(float(self.smoothness)) and float(self.smoothness) >= 0):
            raise ValueError(f"smoothness must be >= 0 and finite, got {self.smoothness}")


class SMPPIParams(NamedTuple):
    """Traced SMPPI parameters. temperature: () λ; noise_std: (du,) std of the rate noise; smoothness: () w."""

    temperature: Array
    noise_std: Array
    smoothness: Array


class SMPPI(SamplingPlanner):
    """SMPPI over a model and a task: `SMPPI(model, task, SMPPIConfig(...))`; `PlannerState.mean` holds the
    rates (T, du) and `extra` the anchor (du,)."""

    Config = SMPPIConfig
    Params = SMPPIParams
    LIMITS = {"temperature": (0.0, math.inf, True, True, "the temperature λ"),
              "noise_std": (0.0, math.inf, True, True, "the std of the rate noise"),
              "smoothness": (0.0, math.inf, False, True, "the smoothness weight")}

    def default_params(self) -> SMPPIParams:
        c = self.config
        return SMPPIParams(temperature=jnp.asarray(c.temperature, jnp.float32),
                           noise_std=std_params(c, self.task.action_dim),
                           smoothness=jnp.asarray(c.smoothness, jnp.float32))

    def init(self, key, u_nominal=None, goal=None, params=None, cost=None) -> PlannerState:
        """As `SamplingPlanner.init`; u_nominal (T, du) are actions: the anchor is u_init, the rates their steps."""
        state = super().init(key, u_nominal, goal, params, cost)
        anchor = self.bounds.init
        rates = jnp.diff(jnp.concatenate([anchor[None], state.mean], axis=0), axis=0)
        return state._replace(mean=rates, extra=anchor)

    def actions(self, rates: Array, anchor: Array) -> Array:
        """Unwrapped actions of rates (..., T, du) after the anchor (du,): anchor + cumulative sum."""
        return anchor + jnp.cumsum(rates, axis=-2)

    def held_plan(self, state: PlannerState) -> Array:
        """The actions (T, du) of the state's rates after its anchor (what a fallback decision acts on)."""
        return self.actions(state.mean, state.extra)

    def shift_knots(self, rates: Array) -> Array:
        return jnp.concatenate([rates[..., 1:, :], jnp.zeros_like(rates[..., :1, :])], axis=-2)

    def recentre(self, knots: Array) -> Array:
        return knots  # rates are not positions on the circle; the anchor is recentred in shift_extra

    def shift_extra(self, anchor, actions):
        return core.project(actions[0], self.bounds)  # the action applied (wrapped or clipped)

    def start(self, state: PlannerState, params: SMPPIParams):
        return state.mean, state.extra

    def iterate(self, x, carry, key, k_roll, cost, params: SMPPIParams):
        rates, anchor = carry
        eps = white_noise(key, (self.config.samples,) + rates.shape)
        if self.config.include_nominal:
            eps = eps.at[0].set(0.0)
        a = rates[None] + jnp.asarray(params.noise_std, jnp.float32) * eps  # (K, T, du) rates, unbounded
        S = self.costs(x, self.actions(a, anchor), cost, k_roll)  # the actions are wrapped or clipped there
        S = S + params.smoothness * jnp.sum(a * a, axis=(-2, -1))
        w = sample_weights(S, params.temperature)
        return (jnp.einsum("k,ktd->td", w, a), anchor), jnp.min(S), jnp.mean(S)

    def finish(self, carry, state, params):
        rates, anchor = carry
        return self.actions(rates, anchor), rates, anchor
