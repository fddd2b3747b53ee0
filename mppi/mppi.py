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
import numpy as np
from jax import Array, lax

from dynamics.protocol import INT32_MAX, check_finite, check_last_dim, is_concrete
from mppi import core
from mppi.task import Task

_BIG = core.BIG_COST  # cost given to a rollout whose cost is NaN/inf, so it gets zero weight


@dataclasses.dataclass(frozen=True)
class MPPIConfig:
    """How MPPI searches: sample and iteration shapes, switches, and the defaults of the traced `MPPIParams`.

    What the problem is (dimensions, bounds, periodic entries, costs, σ reduction) belongs to the `Task`.

    Args:
      samples: K control sequences per iteration; horizon: T steps; iterations: P, the cap per decision.
      rollouts: R rollouts per control sequence (R > 1 or a `sample_fn`: trajectory sampling), costed by
        mean + risk·std over the R (risk = β ≥ 0).
      temperature: λ₀ > 0 (cost units); adapt: δ ∈ [0, 1] of eq. 3.13.
      noise_std: std of δu, a number or (du,) in action units; None: 1/√(noise_rho·noise_dt) (eq. 3.9).
      patience: > 0 stops a decision after that many iterations in which the best cost changed by at most
        tol·|previous| + atol (`lax.while_loop`); 0 runs all P iterations (`lax.scan`, differentiable).
      include_nominal: sample 0 is the current sequence itself.
      carry_temperature: start each decision from the previous decision's final λ (the thesis's loop)
        instead of λ₀ (default: a decision does not depend on how long the episode has run).
      sigma_at: "predicted" — step j's running cost sees σ *at* the predicted state x_{j+1} (one more model
        call at x_T), so a step into an uncertain region is charged in that step; "input" — σ of the
        prediction that produced x_{j+1}, i.e. at its input x_j (pytorch_mppi's semantics; a region is seen
        one step late).
      unroll: scan unroll of the horizon loop (speed only).
      shard_samples: split the K samples over all local devices (speed only; the same actions up to float
        rounding). On a CPU, start Python with `XLA_FLAGS=--xla_force_host_platform_device_count=n` so
        that each core is a device. K must be a multiple of the device count.
    """

    samples: int = 256
    horizon: int = 10
    iterations: int = 8
    temperature: float = 1.0
    adapt: float = 0.1
    noise_std: float | tuple[float, ...] | None = 0.2
    noise_rho: float = 1.0
    noise_dt: float = 0.05
    patience: int = 0
    tol: float = 1e-3
    atol: float = 0.0
    include_nominal: bool = True
    rollouts: int = 1
    risk: float = 0.0
    carry_temperature: bool = False
    unroll: int = 1
    sigma_at: str = "predicted"
    shard_samples: bool = False

    def __post_init__(self):
        def setf(name, value):
            object.__setattr__(self, name, value)

        for name in ("samples", "horizon", "iterations", "rollouts", "unroll"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
                raise ValueError(f"{name} must be an int > 0, got {v!r}")
        if isinstance(self.patience, bool) or not isinstance(self.patience, int) or self.patience < 0:
            raise ValueError(f"patience must be an int >= 0, got {self.patience!r}")
        for name in ("samples", "horizon", "iterations", "rollouts", "unroll", "patience"):
            if getattr(self, name) > INT32_MAX:  # JAX's integers and shapes are 32-bit
                raise ValueError(f"{name} must be at most {INT32_MAX} (JAX's 32-bit integers), got {getattr(self, name)}")
        if self.include_nominal and self.samples < 2:
            raise ValueError(f"samples must be >= 2 with include_nominal, got {self.samples}")
        for name in ("temperature", "noise_rho", "noise_dt"):
            v = float(getattr(self, name))
            if not (0.0 < v < math.inf):
                raise ValueError(f"{name} must be > 0 and finite, got {getattr(self, name)}")
            setf(name, v)
        if not (0.0 <= float(self.adapt) <= 1.0):
            raise ValueError(f"adapt (δ) must be in [0, 1], got {self.adapt}")
        for name in ("tol", "atol", "risk"):
            v = float(getattr(self, name))
            if not (v >= 0.0 and math.isfinite(v)):
                raise ValueError(f"{name} must be >= 0 and finite, got {getattr(self, name)}")
        if self.noise_std is not None:
            std = (float(self.noise_std),) if isinstance(self.noise_std, (int, float)) else tuple(map(float, self.noise_std))
            if not std or not all(s > 0 and math.isfinite(s) for s in std):
                raise ValueError(f"noise_std must be > 0 and finite, got {self.noise_std}")
            setf("noise_std", std[0] if isinstance(self.noise_std, (int, float)) else std)
        if self.sigma_at not in ("predicted", "input"):
            raise ValueError(f"sigma_at must be 'predicted' or 'input', got {self.sigma_at!r}")

    def std(self, action_dim: int) -> tuple[float, ...]:
        """The default noise standard deviation, one per action dimension."""
        if self.noise_std is None:
            return (1.0 / math.sqrt(self.noise_rho * self.noise_dt),) * action_dim
        if isinstance(self.noise_std, float):
            return (self.noise_std,) * action_dim
        if len(self.noise_std) != action_dim:
            raise ValueError(f"noise_std must have {action_dim} entries (the task's action_dim), got {self.noise_std}")
        return self.noise_std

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


LIMITS = {  # MPPIParams field -> (low, high, low_open, high_open, what), the table every planner has (`Planner.LIMITS`)
    "temperature": (0.0, math.inf, True, True, "the temperature λ"),
    "adapt": (0.0, 1.0, False, False, "the temperature adaptation δ"),
    "noise_std": (0.0, math.inf, True, True, "the std of the control noise"),
}


def check_params(params: MPPIParams) -> None:
    """Refuse concrete parameters that would silently corrupt a plan: outside `LIMITS` (λ ≤ 0, δ outside [0, 1],
    noise ≤ 0) or non-finite. Traced values pass (they are checked where they are made, e.g. by the sweep)."""
    for name, (lo, hi, lo_open, hi_open, what) in LIMITS.items():
        v = getattr(params, name)
        if not is_concrete(v):
            continue
        a = np.asarray(v, np.float64)
        if not np.all(np.isfinite(a)):
            raise ValueError(f"MPPIParams.{name} ({what}) must be finite, got {a}")
        if not np.all(core.in_limits(a, lo, hi, lo_open, hi_open)):
            raise ValueError(f"MPPIParams.{name} ({what}) must be {core.limit_text(lo, hi, lo_open, hi_open)}, got {a}")


def params_valid(params: MPPIParams) -> Array:
    """() bool: the traced twin of `check_params` — every field finite and within `LIMITS`. Where it is False
    `step_pure` falls back (`mppi.core.FALLBACK_PARAMS`: the warm-start sequence's first action, NaN costs) —
    a traced λ ≤ 0 or zero noise would otherwise plan greedily or not explore, silently, or return NaN."""
    return core.limits_valid(params, LIMITS)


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


class MPPI:
    """Algorithm 1 over any forward model, on a `Task`.

    `MPPI(model, task, config)`, or pytorch_mppi's shorthand `MPPI(model, running_cost, terminal_cost,
    config, state_dim=..., action_dim=..., u_min=..., ...)` with plain callables `running_cost(x, u, sigma)
    -> ()` and `terminal_cost(x) -> ()` (or None) and the other `Task` fields as keywords.

    model(x (dx,), u (du,)) -> `Prediction` or a plain next state (dx,) (then σ = 0); called vmapped over
    samples, so a single-item function is enough (a broadcasting `ForwardModel` works as well).
    sample_fn(key, x (dx,), u (du,)) -> next-state sample (dx,) or a `Prediction` whose mean is the sample:
    trajectory sampling of a stochastic model (e.g. `EMDN.sample` bound to its params). Without it,
    `config.rollouts > 1` samples x' ~ N(mean, var) from the model's `Prediction`.

    `state = planner.init(key, goal=None, cost=None, params=None, u_nominal=None)`;
    `u, state, info = planner.step(state, x, params=None)`. `step` takes one state; vmap it (or use
    `mppi.runner`) for batches. It is jitted and pure: the same state and x give the same action.
    """

    Params = MPPIParams
    LIMITS = LIMITS  # what `check_params` refuses, as every planner's (train.sweep reads it)

    def __init__(self, model: Callable, task: Task | Callable, *args, config: MPPIConfig | None = None,
                 sample_fn: Callable | None = None, **task_fields):
        if not callable(model):
            raise ValueError(f"model must be callable, got {type(model).__name__}")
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
        config = MPPIConfig() if config is None else config
        if not isinstance(config, MPPIConfig):
            raise ValueError(f"config must be an MPPIConfig, got {type(config).__name__}")
        if sample_fn is not None and not callable(sample_fn):
            raise ValueError(f"sample_fn must be callable, got {type(sample_fn).__name__}")
        self.model = model
        self.task = task
        self.config = config
        self.sample_fn = sample_fn
        du = task.action_dim
        config.std(du)  # refuses a noise_std of the wrong size
        self._bounds = core.task_bounds(task)
        self._u_min, self._u_max, self._u_init = self._bounds.lo, self._bounds.hi, self._bounds.init
        self._sample_sharding = None
        if config.shard_samples and len(jax.local_devices()) > 1:
            from jax.sharding import Mesh, NamedSharding, PartitionSpec

            devices = jax.local_devices()
            if config.samples % len(devices):
                raise ValueError(f"shard_samples needs samples to be a multiple of the {len(devices)} devices, "
                                 f"got {config.samples}")
            self._sample_sharding = NamedSharding(Mesh(devices, ("samples",)), PartitionSpec("samples"))
        self._step_jit = jax.jit(self.step_pure)
        self._cost_jit = jax.jit(self.trajectory_cost_pure)

    # ----------------------------------------------------------------------------------------- state
    def default_params(self) -> MPPIParams:
        """`MPPIParams` with the config's defaults."""
        return self.config.params(self.task.action_dim)

    def check_params(self, params: MPPIParams) -> None:
        """`check_params` (the `mppi.core.Planner` protocol)."""
        if not isinstance(params, MPPIParams):
            raise ValueError(f"params must be MPPIParams, got {type(params).__name__}")
        check_params(params)

    def default_cost(self, goal: Array | None = None) -> Any:
        """The task's cost parameters with their defaults (and `goal` (dx,) if given)."""
        cost = self.task.default_params()
        return cost if goal is None else self.task.with_goal(cost, jnp.asarray(goal, jnp.float32))

    def init(self, key: Array, u_nominal: Array | None = None, goal: Array | None = None,
             params: MPPIParams | None = None, cost: Any = None) -> MPPIState:
        """Initial state. key: PRNG key; u_nominal: (T, du) initial sequence (default: the task's u_init
        repeated); goal: (dx,) target (replaces cost's goal); params: for λ₀; cost: the task's cost
        parameters (default `task.default_params()`)."""
        cfg, task = self.config, self.task
        if u_nominal is None:
            u = jnp.broadcast_to(self._u_init, (cfg.horizon, task.action_dim))
        else:
            u = jnp.asarray(u_nominal, jnp.float32)
            if u.shape != (cfg.horizon, task.action_dim):
                raise ValueError(f"u_nominal must have shape ({cfg.horizon}, {task.action_dim}), got {u.shape}")
            check_finite("u_nominal", u)
        u = self.wrap(u) if task.periodic_actions else jnp.clip(u, self._u_min, self._u_max)
        cost = core.resolve_cost(task, cost, goal)
        params = self.default_params() if params is None else params
        check_params(params)
        return MPPIState(u=u, key=key, temperature=jnp.asarray(params.temperature, jnp.float32), cost=cost)

    def _check_x(self, x):
        x = jnp.asarray(x, jnp.float32)
        if x.shape != (self.task.state_dim,):
            raise ValueError(f"x must have shape ({self.task.state_dim},), got {x.shape}")
        check_finite("x", x)
        return x

    # --------------------------------------------------------------------------------------- rollouts
    def rollout_costs(self, x0: Array, v: Array, cost: Any, key: Array, risk: float | Array = 0.0) -> Array:
        """Cost S (eq. 3.6) of each control sequence. x0: (dx,); v: (N, T, du); cost: the task's cost
        parameters -> (N,). `mppi.core.rollout_costs` with this planner's model, task and config:
        deterministic (mean propagation) unless `config.rollouts > 1` or a `sample_fn` is set; then R
        sampled rollouts per sequence (common random numbers), costed by mean + risk·std over them."""
        cfg = self.config
        return core.rollout_costs(self.model, self.task, x0, v, cost, key, rollouts=cfg.rollouts, risk=risk,
                                  sigma_at=cfg.sigma_at, unroll=cfg.unroll, sample_fn=self.sample_fn)

    def trajectory_cost_pure(self, x0: Array, controls: Array, cost: Any, key: Array) -> Array:
        """Cost (eq. 3.6) of one control sequence (T, du) from x0 (dx,) under the task's cost parameters:
        () — pure, differentiable (in controls and in cost)."""
        return self.rollout_costs(x0, controls[None], cost, key, self.config.risk)[0]

    def trajectory_cost(self, x0, controls, goal=None, cost=None, key=None) -> Array:
        """Validated, jitted `trajectory_cost_pure` (cost default the task's, with `goal` if given; key
        default key(0))."""
        x0 = self._check_x(x0)
        controls = jnp.asarray(controls, jnp.float32)
        shape = (self.config.horizon, self.task.action_dim)
        if controls.shape != shape:
            raise ValueError(f"controls must have shape {shape}, got {controls.shape}")
        check_finite("controls", controls)
        cost = self.task.default_params() if cost is None else cost
        if goal is not None:
            cost = self.task.with_goal(cost, jnp.asarray(goal, jnp.float32))
        key = jax.random.key(0) if key is None else key
        return self._cost_jit(x0, controls, cost, key)

    def predict_trajectory(self, x0: Array, controls: Array) -> tuple[Array, Array]:
        """Mean-propagated states (T + 1, dx) and σ (T,) of one sequence (T', du) from x0 (dx,)."""
        return core.predict_trajectory(self.model, self.task, x0, controls)

    # --------------------------------------------------------------------------------------- decision
    def _iteration(self, x0, u, lam, k_noise, k_roll, cost, params):
        """One MPPI update of u (T, du) at temperature lam: returns (u_new, best, mean). k_noise draws the
        control noise; k_roll the sampled outcomes (the same for every iteration of a decision)."""
        cfg = self.config
        eps = jax.random.normal(k_noise, (cfg.samples, cfg.horizon, self.task.action_dim), jnp.float32)
        eps = eps * params.noise_std
        if cfg.include_nominal:
            eps = eps.at[0].set(0.0)
        if self.task.periodic_actions:
            v = self.wrap(u[None] + eps)  # (K, T, du) on the circle [u_min, u_max)
        else:
            v = jnp.clip(u[None] + eps, self._u_min, self._u_max)  # (K, T, du), within bounds
        if self._sample_sharding is not None:  # each device rolls out its share of the samples
            v = lax.with_sharding_constraint(v, self._sample_sharding)
        S = self.rollout_costs(x0, v, cost, k_roll, cfg.risk)
        w = sample_weights(S, lam)
        if self.task.periodic_actions:
            u_new = self.wrap(u + jnp.einsum("k,ktd->td", w, eps))  # eq. 3.8 on the unwrapped noise
        else:
            u_new = jnp.einsum("k,ktd->td", w, v)  # u + Σ w (v − u), eq. 3.8 with the clipped perturbation
            u_new = jnp.clip(u_new, self._u_min, self._u_max)
        return u_new, jnp.min(S), jnp.mean(S)

    def wrap(self, u: Array) -> Array:
        """Map actions onto [u_min, u_max) periodically (for the task's `periodic_actions`). (..., du) -> (..., du)."""
        return core.wrap(u, self._bounds)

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
        code = core.fallback_code(params_valid(params), x, best, u)
        u, lam = core.keep_plan(code, (u, lam), (state.u, state.temperature))
        nan = jnp.asarray(jnp.nan, jnp.float32)
        best, mean = core.keep_plan(code, (best, mean), (nan, nan))
        new_state = MPPIState(u=core.shift(u, self._u_init), key=next_key, temperature=lam, cost=state.cost)
        info = MPPIInfo(best_cost=best, mean_cost=mean, iterations=iters, temperature=lam,
                        best_history=bh, temperature_history=lh, controls=u, fallback=code)
        return u[0], new_state, info

    def step(self, state: MPPIState, x: Array, params: MPPIParams | None = None) -> tuple[Array, MPPIState, MPPIInfo]:
        """Validated, jitted `step_pure`: x (dx,) pose (NaN/inf and wrong shapes rejected when concrete)."""
        if not isinstance(state, MPPIState):
            raise ValueError(f"state must be an MPPIState (from planner.init), got {type(state).__name__}")
        check_last_dim("x", jnp.asarray(x), self.task.state_dim)
        x = self._check_x(x)
        params = self.default_params() if params is None else params
        check_params(params)
        return self._step_jit(state, x, params)

