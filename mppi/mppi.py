"""MPPI with uncertainty penalty and adaptive temperature: the thesis's Algorithm 1 (after Williams et al.).

For K sampled control sequences of T steps from the current state x₀, each is rolled out through the
forward model (`lax.scan` over T of one vmapped model call over the K samples) and costed,
S_k = φ(x_T) + Σ_j r(x_{j+1}, u_j, σ_{j+1}) (eq. 3.6; σ_{j+1} the model's uncertainty at the predicted
state, see `MPPIConfig.sigma_at`); the weights w = softmax(−S/λ) (eq. 3.7, log-sum-exp
stable) average the noise into the update Δu = Σ_k w_k δu_k (eq. 3.8), δu = ε·std with std = 1/√(ρΔt)
(eq. 3.9) or a given one. λ adapts by eq. 3.13: (1 − δ)λ when the iteration's best sampled cost fell
below the previous iteration's, (1 + δ)λ otherwise. Up to P iterations per decision: a `lax.while_loop`
stopping when the best cost has not changed (relative `tol`) for `patience` iterations, or — with
`patience = 0` — a fixed `lax.scan` of P iterations, through which `jax.grad` works. After a decision the
first action is returned, the sequence is shifted and its last element set to `u_init` (warm start).

What pytorch_mppi users expect is here too: control bounds (clipping — the update is a convex
combination of clipped samples — or wrapping round for periodic actions), a terminal cost, a nominal (noise-free) sample, and trajectory sampling
(R rollouts per control sequence of a stochastic model, costed by mean + β·std over the R). The sampled
outcomes use common random numbers: within a decision, the r-th rollout of *every* control sequence, in
*every* iteration, draws the same outcome noise (a sample-average approximation over R scenarios), so
that costs compare control sequences, not luck. With independent draws the best sampled cost jitters by
~5-10 % from one iteration to the next (measured on the push E-MDN with R = 8).

The problem — dimensions, bounds, periodic entries, costs, σ — is the `mppi.Task`'s. The planner's
numeric knobs (λ₀, δ, noise std) are the traced `MPPIParams`, and the cost's (goal, γ, Q, R) the task's
traced cost parameters, kept in `MPPIState.cost`: both can be vmapped in sweeps and differentiated.
Shapes (K, T, P, R) are static in `MPPIConfig`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
from jax import Array, lax
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from dynamics.checks import check_int, check_real
from mppi import core
from mppi.planner import PlannerBase, SearchConfig
from mppi.task import Task

_BIG = core.BIG_COST  # cost given to a rollout whose cost is NaN/inf, so it gets zero weight


@dataclasses.dataclass(frozen=True)
class MPPIConfig(SearchConfig):
    """How MPPI searches: `mppi.planner.SearchConfig` (K, T, R, risk, σ placement, noise std, nominal sample; P is
    the cap per decision), its loop's switches, and the defaults of the traced `MPPIParams`.

    What the problem is (dimensions, bounds, periodic entries, costs, σ reduction) belongs to the `Task`. The
    fields beyond `SearchConfig`'s (and noise_std's None):

    Args:
      temperature: λ₀ > 0 (cost units); adapt: δ ∈ [0, 1] of eq. 3.13.
      noise_std: std of δu, a number or (du,) in action units; None: 1/√(noise_rho·noise_dt) (eq. 3.9).
      patience: > 0 stops a decision after that many iterations in which the best cost changed by at most
        tol·|previous| + atol (`lax.while_loop`); 0 runs all P iterations (`lax.scan`, differentiable).
      carry_temperature: start each decision from the previous decision's final λ (the thesis's loop)
        instead of λ₀ (default: a decision does not depend on how long the episode has run).
      shard_samples: split the K samples over all local devices (speed only; the same actions up to float
        rounding). On a CPU, start Python with `XLA_FLAGS=--xla_force_host_platform_device_count=n` so
        that each core is a device. K must be a multiple of the device count.
    """

    samples: int = 256
    iterations: int = 8
    noise_std: float | tuple[float, ...] | None = 0.2
    temperature: float = 1.0
    adapt: float = 0.1
    noise_rho: float = 1.0
    noise_dt: float = 0.05
    patience: int = 0
    tol: float = 1e-3
    atol: float = 0.0
    carry_temperature: bool = False
    shard_samples: bool = False

    def __post_init__(self):
        super().__post_init__()
        setf = lambda name, v: object.__setattr__(self, name, v)  # noqa: E731
        setf("patience", check_int("patience", self.patience, 0))
        for name in ("temperature", "noise_rho", "noise_dt"):
            setf(name, check_real(name, getattr(self, name), 0.0, low_open=True))
        setf("adapt", check_real("adapt (δ)", self.adapt, 0.0, 1.0))
        for name in ("tol", "atol"):
            setf(name, check_real(name, getattr(self, name), 0.0))

    def _check_noise_std(self) -> None:
        if self.noise_std is not None:  # None: eq. 3.9's 1/√(noise_rho·noise_dt)
            super()._check_noise_std()

    def std(self, action_dim: int) -> tuple[float, ...]:
        """The default noise standard deviation, one per action dimension."""
        if self.noise_std is None:
            return (1.0 / math.sqrt(self.noise_rho * self.noise_dt),) * action_dim
        return super().std(action_dim)

    def params(self, action_dim: int) -> "MPPIParams":
        """The traced parameters with this config's defaults (float32 arrays)."""
        f = lambda v: jnp.asarray(v, jnp.float32)  # noqa: E731
        return MPPIParams(temperature=f(self.temperature), adapt=f(self.adapt), noise_std=f(self.std(action_dim)))


class MPPIParams(NamedTuple):
    """Traced planner parameters (vmap over them for sweeps; differentiate them).

    temperature: () initial λ of a decision (cost units); adapt: () δ of eq. 3.13; noise_std: (du,) std of
    δu (action units). The cost's parameters (goal, γ, Q, R) are the task's, in `MPPIState.cost`.
    """

    temperature: Array
    adapt: Array
    noise_std: Array


class MPPIState(NamedTuple):
    """Planner state between decisions. u: (T, du) warm-start sequence; key: PRNG key; temperature: () λ at
    the end of the last decision; cost: the task's cost-parameter pytree (its `goal` is the target)."""

    u: Array
    key: Array
    temperature: Array
    cost: Any

    @property
    def goal(self) -> Array:
        return self.cost.goal


class MPPIInfo(NamedTuple):
    """What one decision did. best_cost/mean_cost: () of the last iteration's samples (NaN on a fallback);
    iterations: () int; temperature: () final λ (the state's on a fallback); best_history/temperature_history:
    (P,) per iteration (NaN after an early stop); controls: (T, du) the sequence acted on, before the shift (its
    first row is the returned action); fallback: () int32, `mppi.core.FALLBACK_NONE` (0) or why the decision
    acted on the state's sequence instead (`mppi.core.FALLBACK_*`)."""

    best_cost: Array
    mean_cost: Array
    iterations: Array
    temperature: Array
    best_history: Array
    temperature_history: Array
    controls: Array
    fallback: Array


def adapt_temperature(lam: Array, best: Array, prev_best: Array, delta: Array) -> Array:
    """Eq. 3.13: (1 − δ)λ if best < prev_best (the cost fell), else (1 + δ)λ. Scalars (or broadcasting)."""
    return jnp.where(best < prev_best, (1.0 - delta) * lam, (1.0 + delta) * lam)


def sample_weights(costs: Array, temperature: Array) -> Array:
    """Eq. 3.7: w = softmax(−S/λ) over the last axis, computed stably (log-sum-exp: the best sample gets
    exp(0)), so costs spread over 1e6 give finite weights summing to 1. The best cost is subtracted before
    dividing by λ, so that in float32 the weights of the near-best samples keep their precision when the
    costs themselves are large. costs: (..., K); temperature: ()."""
    shifted = costs - lax.stop_gradient(jnp.min(costs, axis=-1, keepdims=True))
    return jax.nn.softmax(-shifted / jnp.maximum(temperature, 1e-12), axis=-1)


class MPPI(PlannerBase):
    """Algorithm 1 over any forward model, on a `Task` (a `mppi.planner.PlannerBase`: model, sample_fn, `step`,
    `check_params`, `trajectory_cost` as the family's).

    `MPPI(model, task, config)`, or pytorch_mppi's shorthand `MPPI(model, running_cost, terminal_cost,
    config, state_dim=..., action_dim=..., u_min=..., ...)` with plain callables `running_cost(x, u, sigma)
    -> ()` and `terminal_cost(x) -> ()` (or None) and the other `Task` fields as keywords.

    `state = planner.init(key, goal=None, cost=None, params=None, u_nominal=None)`;
    `u, state, info = planner.step(state, x, params=None)`. `step` takes one state; vmap it (or use
    `mppi.runner`) for batches. It is jitted and pure: the same state and x give the same action.
    """

    Config = MPPIConfig
    State = MPPIState
    Params = MPPIParams
    LIMITS = {  # what `check_params` refuses, as every planner's (train.sweep reads it)
        "temperature": (0.0, math.inf, True, True, "the temperature λ"),
        "adapt": (0.0, 1.0, False, False, "the temperature adaptation δ"),
        "noise_std": (0.0, math.inf, True, True, "the std of the control noise"),
    }

    def __init__(self, model: Callable, task: Task | Callable, *args, config: MPPIConfig | None = None,
                 sample_fn: Callable | None = None, **task_fields):
        if isinstance(task, Task):
            if len(args) > 1 or task_fields:
                raise ValueError("with a Task, call MPPI(model, task, config); task fields belong to the Task, "
                                 f"got extra {args[1:] or sorted(task_fields)}")
            config = args[0] if args else config
        else:
            if len(args) > 2:
                raise ValueError("call MPPI(model, running_cost, terminal_cost, config, **task_fields)")
            terminal = args[0] if args else task_fields.pop("terminal_cost", None)
            config = args[1] if len(args) > 1 else config
            task = Task.from_costs(task, terminal, **task_fields)
        super().__init__(model, task, config, sample_fn)
        self._sample_sharding = None
        if self.config.shard_samples and len(jax.local_devices()) > 1:
            devices = jax.local_devices()
            if self.config.samples % len(devices):
                raise ValueError(f"shard_samples needs samples to be a multiple of the {len(devices)} devices, "
                                 f"got {self.config.samples}")
            self._sample_sharding = NamedSharding(Mesh(devices, ("samples",)), PartitionSpec("samples"))

    # ----------------------------------------------------------------------------------------- state
    def default_params(self) -> MPPIParams:
        """`MPPIParams` with the config's defaults."""
        return self.config.params(self.task.action_dim)

    def init(self, key: Array, u_nominal: Array | None = None, goal: Array | None = None,
             params: MPPIParams | None = None, cost: Any = None) -> MPPIState:
        """Initial state. key: PRNG key; u_nominal: (T, du) initial sequence (default: the task's u_init
        repeated); goal: (dx,) target (replaces cost's goal); params: for λ₀; cost: the task's cost
        parameters (default `task.default_params()`)."""
        u = self.initial_plan(u_nominal, self.config.horizon)
        u = self.wrap(u) if self.bounds.periodic else jnp.clip(u, self.bounds.lo, self.bounds.hi)
        cost = core.resolve_cost(self.task, cost, goal)
        params = self.resolve_params(params)
        return MPPIState(u=u, key=key, temperature=jnp.asarray(params.temperature, jnp.float32), cost=cost)

    # --------------------------------------------------------------------------------------- decision
    def _iteration(self, x0, u, lam, k_noise, k_roll, cost, params):
        """One MPPI update of u (T, du) at temperature lam: returns (u_new, best, mean). k_noise draws the
        control noise; k_roll the sampled outcomes (the same for every iteration of a decision)."""
        cfg, b = self.config, self.bounds
        eps = jax.random.normal(k_noise, (cfg.samples, cfg.horizon, self.task.action_dim), jnp.float32)
        eps = eps * params.noise_std
        if cfg.include_nominal:
            eps = eps.at[0].set(0.0)
        if b.periodic:
            v = self.wrap(u[None] + eps)  # (K, T, du) on the circle [u_min, u_max)
        else:
            v = jnp.clip(u[None] + eps, b.lo, b.hi)  # (K, T, du), within bounds
        if self._sample_sharding is not None:  # each device rolls out its share of the samples
            v = lax.with_sharding_constraint(v, self._sample_sharding)
        S = self.rollout_costs(x0, v, cost, k_roll, cfg.risk)
        w = sample_weights(S, lam)
        if b.periodic:
            u_new = self.wrap(u + jnp.einsum("k,ktd->td", w, eps))  # eq. 3.8 on the unwrapped noise
        else:
            u_new = jnp.einsum("k,ktd->td", w, v)  # u + Σ w (v − u), eq. 3.8 with the clipped perturbation
            u_new = jnp.clip(u_new, b.lo, b.hi)
        return u_new, jnp.min(S), jnp.mean(S)

    def wrap(self, u: Array) -> Array:
        """Map actions onto [u_min, u_max) periodically (for the task's `periodic_actions`). (..., du) -> (..., du)."""
        return core.wrap(u, self.bounds)

    def step_pure(self, state: MPPIState, x: Array, params: MPPIParams) -> tuple[Array, MPPIState, MPPIInfo]:
        """One decision from pose x (dx,): (u (du,), new state, info). Pure; jit/vmap/grad-able (grad only
        with patience = 0). The action is always finite: traced params that `check_params` would refuse (λ ≤ 0,
        noise ≤ 0, δ ∉ [0, 1], non-finite; see `params_valid`), a non-finite x, no finite sampled cost or a
        non-finite result make the decision act on `state.u` (the previous sequence shifted, or u_init's) with
        NaN best/mean cost and `info.fallback` the reason (`mppi.core.FALLBACK_*`)."""
        cfg = self.config
        P = cfg.iterations
        x = jnp.asarray(x, jnp.float32)
        next_key, key, k_roll = jax.random.split(state.key, 3)
        lam0 = state.temperature if cfg.carry_temperature else jnp.asarray(params.temperature, jnp.float32)
        lam0 = jnp.asarray(lam0, jnp.float32)
        inf = jnp.asarray(jnp.inf, jnp.float32)

        def body(p, u, lam, prev_best):
            u_new, best, mean = self._iteration(x, u, lam, jax.random.fold_in(key, p), k_roll, state.cost, params)
            lam_new = jnp.where(p > 0, adapt_temperature(lam, best, prev_best, params.adapt), lam)
            return u_new, lam_new, best, mean

        if cfg.patience == 0:
            def scan_body(carry, p):
                u, lam, prev = carry
                u, lam, best, mean = body(p, u, lam, prev)
                return (u, lam, best), (best, mean, lam)

            (u, lam, best), (bh, mh, lh) = lax.scan(scan_body, (state.u, lam0, inf), jnp.arange(P))
            mean, iters = mh[-1], jnp.asarray(P, jnp.int32)
        else:
            tol = jnp.asarray(cfg.tol, jnp.float32)

            def cond(c):
                p, stall = c[0], c[5]
                return (p < P) & (stall < cfg.patience)

            def wl_body(c):
                p, u, lam, prev, mean, stall, bh, lh = c
                u, lam, best, mean = body(p, u, lam, prev)
                same = (p > 0) & (jnp.abs(best - prev) <= tol * jnp.abs(prev) + cfg.atol)
                stall = jnp.where(same, stall + 1, 0)
                return p + 1, u, lam, best, mean, stall, bh.at[p].set(best), lh.at[p].set(lam)

            nan = jnp.full((P,), jnp.nan, jnp.float32)
            c0 = (jnp.asarray(0, jnp.int32), state.u, lam0, inf, inf, jnp.asarray(0, jnp.int32), nan, nan)
            iters, u, lam, best, mean, _, bh, lh = lax.while_loop(cond, wl_body, c0)

        # bad traced params, state or costs (not refused under jit): act on the warm start, flagged
        code = core.fallback_code(self.params_valid(params), x, best, u)
        u, lam = core.keep_plan(code, (u, lam), (state.u, state.temperature))
        nan = jnp.asarray(jnp.nan, jnp.float32)
        best, mean = core.keep_plan(code, (best, mean), (nan, nan))
        new_state = MPPIState(u=core.shift(u, self.bounds.init), key=next_key, temperature=lam, cost=state.cost)
        info = MPPIInfo(best_cost=best, mean_cost=mean, iterations=iters, temperature=lam,
                        best_history=bh, temperature_history=lh, controls=u, fallback=code)
        return u[0], new_state, info
