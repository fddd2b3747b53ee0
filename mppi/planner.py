"""The sampling planners' shared pieces: `PlannerBase` (MPPI and the rest) and `SamplingPlanner` (all but MPPI).

`PlannerBase(model, task, config)` is what every planner of the family has: its static `SearchConfig` (the sample
budget K, T, P, R and how samples are costed), the traced parameters' table (`LIMITS`: `check_params` refuses
concrete values outside it, `params_valid` is its traced twin), the task's cost parameters (`default_cost`),
validation at the public entry points, costs of control sequences (`rollout_costs`, `trajectory_cost`) and the
validated, jitted `step`. A subclass gives its `Config`, `State`, `Params`, `default_params`, `init` and
`step_pure`. MPPI (`mppi.mppi`, Algorithm 1) is one, with its own loop (adaptive λ, early stop).

`SamplingPlanner` is the skeleton that KMPPI, CEM, iCEM, predictive sampling and SMPPI fill: the plan as N knots
(`SamplingConfig`, `mppi.controls`), samples of it (`sample_knots`: mean + std·noise, white or coloured, sample 0
the mean itself), their admissible controls (`to_controls`: interpolated, then wrapped or clipped) and costs, a
fixed number of iterations per decision (`lax.scan`), the returned first action and the warm-start shift of the
knots. A planner subclass gives its traced parameters (a NamedTuple with `LIMITS`) and three pure hooks: `start`
(the iteration carry from the state), `iterate` (one update of the carry from one batch of samples) and `finish`
(the plan to act on and what the next decision keeps).

Periodic actions (the push world's perimeter): the plan lives unwrapped (samples and updates are
ordinary arithmetic), only its controls are wrapped onto [u_min, u_max); after each decision the plan is
moved by whole periods so that its first control lies in [u_min, u_max) (the same controls).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array, lax

from dynamics.checks import (
    INT32_MAX,
    check_choice,
    check_finite,
    check_last_dim,
    check_positive_int,
    check_real,
    is_concrete,
)
from mppi import controls as ctl
from mppi import core, sampling
from mppi.task import Task


@dataclasses.dataclass(frozen=True)
class SearchConfig:
    """What every sampling planner's search has (static shapes and switches; the traced numbers are its params):
    K·R·(T + 1) model calls per iteration with σ "predicted", K·R·T with "input".

    Args:
      samples: K control sequences per iteration; horizon: T steps; iterations: P per decision (MPPI's: the cap).
      rollouts: R rollouts per control sequence (R > 1 or a `sample_fn`: trajectory sampling), costed by
        mean + risk·std over the R (risk = β ≥ 0).
      sigma_at: "predicted" — step j's running cost sees σ *at* the predicted state x_{j+1} (one more model
        call at x_T), so a step into an uncertain region is charged in that step; "input" — σ of the
        prediction that produced x_{j+1}, i.e. at its input x_j (pytorch_mppi's semantics; a region is seen
        one step late). See `mppi.core.rollout_costs`.
      unroll: scan unroll of the horizon loop (speed only).
      noise_std: default std of the sampling noise (action units; a number or (du,)).
      include_nominal: sample 0 is the current plan itself (no noise).
    """

    samples: int = 64
    horizon: int = 10
    iterations: int = 4
    rollouts: int = 1
    risk: float = 0.0
    sigma_at: str = "predicted"
    unroll: int = 1
    noise_std: float | tuple[float, ...] = 0.2
    include_nominal: bool = True

    def __post_init__(self):
        for name in ("samples", "horizon", "iterations", "rollouts", "unroll"):
            check_positive_int(name, getattr(self, name), INT32_MAX, numpy=False)  # JAX's shapes are 32-bit
        if self.include_nominal and self.samples < 2:
            raise ValueError(f"samples must be >= 2 with include_nominal, got {self.samples}")
        object.__setattr__(self, "risk", check_real("risk", self.risk, 0.0))
        check_choice("sigma_at", self.sigma_at, core.SIGMA_AT)
        self._check_noise_std()

    def _check_noise_std(self) -> None:
        """noise_std made a float (a number) or a tuple of floats (a sequence), each > 0 and finite."""
        v = self.noise_std
        if isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool):
            v = check_real("noise_std", v, 0.0, low_open=True)
        else:
            try:
                v = tuple(v)
            except TypeError:
                raise ValueError(f"noise_std must be a number or one per action, got {v!r}") from None
            if not v:
                raise ValueError("noise_std must be a number or one per action, got ()")
            v = tuple(check_real("noise_std", s, 0.0, low_open=True) for s in v)
        object.__setattr__(self, "noise_std", v)

    def std(self, action_dim: int) -> tuple[float, ...]:
        """The default noise std, one per action dimension."""
        if isinstance(self.noise_std, float):
            return (self.noise_std,) * action_dim
        if len(self.noise_std) != action_dim:
            raise ValueError(f"noise_std must have {action_dim} entries (the task's action_dim), got {self.noise_std}")
        return self.noise_std


@dataclasses.dataclass(frozen=True)
class SamplingConfig(SearchConfig):
    """`SearchConfig` and the plan's parameterisation: knots, N knots (None: every step, N = T);
    interpolation: "zero", "linear" or "cubic" (`mppi.controls`)."""

    knots: int | None = None
    interpolation: str = "linear"

    def __post_init__(self):
        super().__post_init__()
        if self.knots is not None:
            check_positive_int("knots", self.knots, numpy=False)
            if not 2 <= self.knots <= self.horizon:
                raise ValueError(f"knots must be in 2..horizon ({self.horizon}) or None (every step), got {self.knots}")
        check_choice("interpolation", self.interpolation, ctl.INTERPOLATIONS)

    @property
    def n_knots(self) -> int:
        """N: the knots of the plan (T when every step is a knot)."""
        return self.horizon if self.knots is None else self.knots


class PlannerState(NamedTuple):
    """A sampling planner's state between decisions. mean: (N, du) the plan's knots (unwrapped for periodic
    actions); key: PRNG key; cost: the task's cost parameters (its `goal` the target); extra: what the
    planner keeps beyond the mean (iCEM's elites (E, N, du), SMPPI's last action (du,); () otherwise)."""

    mean: Array
    key: Array
    cost: Any
    extra: Any = ()

    @property
    def goal(self) -> Array:
        return self.cost.goal


class PlannerInfo(NamedTuple):
    """What one decision did. best_cost/mean_cost: () best and mean sampled cost of the last iteration (NaN on a
    fallback); iterations: () int32 (P); best_history: (P,) best sampled cost per iteration; controls: (T, du)
    the admissible plan acted on (its first row is the returned action); fallback: () int32,
    `mppi.core.FALLBACK_NONE` (0) or why the decision acted on the state's plan (`mppi.core.FALLBACK_*`)."""

    best_cost: Array
    mean_cost: Array
    iterations: Array
    best_history: Array
    controls: Array
    fallback: Array


class PlannerBase:
    """What every planner of the family has (MPPI and the `SamplingPlanner`s): see the module docstring.

    `planner = Planner(model, task, config)`; `state = planner.init(key, u_nominal=None, goal=None, params=None,
    cost=None)`; `u, state, info = planner.step(state, x, params=None)` (validated, jitted) or `step_pure` (pure:
    jit, vmap, scan it). model(x (dx,), u (du,)) -> `Prediction` or a plain next state (dx,) (then σ = 0); called
    vmapped over samples, so a single-item function is enough. sample_fn(key, x (dx,), u (du,)) -> next-state
    sample (dx,) or a `Prediction` whose mean is the sample: trajectory sampling of a stochastic model (e.g.
    `EMDN.sample` bound to its params); without it, `config.rollouts > 1` samples x' ~ N(mean, var) of the
    model's `Prediction`.
    """

    Config: type = SearchConfig
    State: type = NamedTuple
    Params: type = NamedTuple
    LIMITS: dict = {}  # Params field -> (low, high, low_open, high_open, what): what `check_params` refuses

    def __init__(self, model: Callable, task: Task, config: SearchConfig | None = None,
                 sample_fn: Callable | None = None):
        if not callable(model):
            raise ValueError(f"model must be callable, got {type(model).__name__}")
        if not isinstance(task, Task):
            raise ValueError(f"task must be an mppi.Task, got {type(task).__name__}")
        config = self.Config() if config is None else config
        if not isinstance(config, self.Config):
            raise ValueError(f"config must be {self.Config.__name__}, got {type(config).__name__}")
        if sample_fn is not None and not callable(sample_fn):
            raise ValueError(f"sample_fn must be callable, got {type(sample_fn).__name__}")
        self.model, self.task, self.config, self.sample_fn = model, task, config, sample_fn
        config.std(task.action_dim)  # refuses a noise_std of the wrong size
        self.bounds = core.task_bounds(task)
        self._step_jit = jax.jit(self.step_pure)
        self._cost_jit = jax.jit(self.trajectory_cost_pure)

    # ------------------------------------------------------------------------------- parameters
    def default_params(self):
        """The traced parameters with the config's defaults (float32 arrays)."""
        raise NotImplementedError

    def check_params(self, params) -> None:
        """Refuse concrete parameters that would silently corrupt a plan: not `Params`, outside `LIMITS` or
        non-finite (ValueError naming the field). Traced values pass (they are checked where they are made, e.g.
        by the sweep; a decision with invalid ones falls back, `params_valid`)."""
        name_of = self.Params.__name__
        if not isinstance(params, self.Params):
            raise ValueError(f"params must be {name_of}, got {type(params).__name__}")
        for name, (lo, hi, lo_open, hi_open, what) in self.LIMITS.items():
            v = getattr(params, name)
            if not is_concrete(v):
                continue
            a = np.asarray(v, np.float64)
            if not np.all(np.isfinite(a)):
                raise ValueError(f"{name_of}.{name} ({what}) must be finite, got {a}")
            if not np.all(core.in_limits(a, lo, hi, lo_open, hi_open)):
                raise ValueError(f"{name_of}.{name} ({what}) must be {core.limit_text(lo, hi, lo_open, hi_open)}, got {a}")

    def params_valid(self, params) -> Array:
        """() bool, the traced twin of `check_params`: every `LIMITS` field finite and within its limits. Where it
        is False `step_pure` falls back (`mppi.core.FALLBACK_PARAMS`: the state's plan, NaN costs) — a traced
        λ ≤ 0 or zero noise would otherwise plan greedily or not explore, silently, or return NaN."""
        return core.limits_valid(params, self.LIMITS)

    def resolve_params(self, params):
        """params (default `default_params()`), checked (`check_params`)."""
        params = self.default_params() if params is None else params
        self.check_params(params)
        return params

    def default_cost(self, goal: Array | None = None) -> Any:
        """The task's cost parameters with their defaults (and `goal` (dx,) if given)."""
        cost = self.task.default_params()
        return cost if goal is None else self.task.with_goal(cost, jnp.asarray(goal, jnp.float32))

    # ------------------------------------------------------------------------------- input checks
    def check_state(self, x: Array, name: str = "x") -> Array:
        """x as a (dx,) float32 array, or ValueError naming `name` (a wrong shape, NaN or inf)."""
        check_last_dim(name, jnp.asarray(x), self.task.state_dim)
        x = jnp.asarray(x, jnp.float32)
        if x.shape != (self.task.state_dim,):
            raise ValueError(f"{name} must have shape ({self.task.state_dim},), got {x.shape}")
        check_finite(name, x)
        return x

    def initial_plan(self, u_nominal: Array | None, rows: int, what: str = "steps") -> Array:
        """The plan (rows, du) a state starts from: u_nominal (that shape, finite) or the task's u_init at every
        row (float32; not yet wrapped or clipped). what: the rows' name in the error message."""
        du = self.task.action_dim
        if u_nominal is None:
            return jnp.broadcast_to(self.bounds.init, (rows, du))
        u = jnp.asarray(u_nominal, jnp.float32)
        if u.shape != (rows, du):
            raise ValueError(f"u_nominal must have shape ({rows}, {du}) ({what} × actions), got {u.shape}")
        check_finite("u_nominal", u)
        return u

    # ------------------------------------------------------------------------------- costs
    def rollout_costs(self, x0: Array, v: Array, cost: Any, key: Array, risk: float | Array | None = None) -> Array:
        """Cost S (eq. 3.6) of each admissible control sequence: x0 (dx,), v (n, T, du), cost: the task's cost
        parameters -> (n,). `mppi.core.rollout_costs` with this planner's model, task and config: deterministic
        (mean propagation) unless `config.rollouts > 1` or a `sample_fn` is set; then R sampled rollouts per
        sequence (common random numbers), costed by mean + risk·std over them (risk default `config.risk`)."""
        cfg = self.config
        risk = cfg.risk if risk is None else risk
        return core.rollout_costs(self.model, self.task, x0, v, cost, key, rollouts=cfg.rollouts, risk=risk,
                                  sigma_at=cfg.sigma_at, unroll=cfg.unroll, sample_fn=self.sample_fn)

    def trajectory_cost_pure(self, x0: Array, controls: Array, cost: Any, key: Array) -> Array:
        """Cost (eq. 3.6) of one admissible control sequence (T, du) from x0 (dx,) under the task's cost
        parameters: () — pure, differentiable (in controls and in cost)."""
        return self.rollout_costs(x0, controls[None], cost, key)[0]

    def trajectory_cost(self, x0: Array, controls: Array, cost: Any = None, key: Array | None = None) -> Array:
        """Validated, jitted `trajectory_cost_pure`: x0 (dx,), controls (T, du) (NaN/inf and wrong shapes
        refused); cost default `default_cost()` (`default_cost(goal)` for another goal); key default key(0)."""
        x0 = self.check_state(x0, "x0")
        controls = jnp.asarray(controls, jnp.float32)
        shape = (self.config.horizon, self.task.action_dim)
        if controls.shape != shape:
            raise ValueError(f"controls must have shape {shape}, got {controls.shape}")
        check_finite("controls", controls)
        cost = self.default_cost() if cost is None else cost
        key = jax.random.key(0) if key is None else key
        return self._cost_jit(x0, controls, cost, key)

    def predict_trajectory(self, x0: Array, controls: Array) -> tuple[Array, Array]:
        """Mean-propagated states (T + 1, dx) and σ (T,) of one sequence (T, du) from x0 (dx,)."""
        return core.predict_trajectory(self.model, self.task, x0, controls)

    # ------------------------------------------------------------------------------- decisions
    def init(self, key: Array, u_nominal: Array | None = None, goal: Array | None = None, params=None,
             cost: Any = None):
        """The initial `State`."""
        raise NotImplementedError

    def step_pure(self, state, x: Array, params) -> tuple[Array, Any, Any]:
        """One decision from state x (dx,): (u (du,), new state, info). Pure."""
        raise NotImplementedError

    def step(self, state, x: Array, params=None) -> tuple[Array, Any, Any]:
        """Validated, jitted `step_pure`: x (dx,) (NaN/inf and wrong shapes refused), params default
        `default_params()` (checked)."""
        if not isinstance(state, self.State):
            raise ValueError(f"state must be {self.State.__name__} (from planner.init), got {type(state).__name__}")
        x = self.check_state(x)
        return self._step_jit(state, x, self.resolve_params(params))


class SamplingPlanner(PlannerBase):
    """Base of KMPPI, CEM, iCEM, predictive sampling and SMPPI: see the module docstring (and `PlannerBase`)."""

    Config = SamplingConfig
    State = PlannerState

    def __init__(self, model: Callable, task: Task, config: SamplingConfig | None = None,
                 sample_fn: Callable | None = None):
        super().__init__(model, task, config, sample_fn)
        T, N = self.config.horizon, self.config.n_knots
        self._W = jnp.asarray(ctl.interpolation_matrix(T, N, self.config.interpolation), jnp.float32)
        S, fill = ctl.shift_matrix(T, N, self.config.interpolation)
        self._S, self._fill = jnp.asarray(S, jnp.float32), jnp.asarray(fill, jnp.float32)

    # ------------------------------------------------------------------------------- the plan
    def to_controls(self, knots: Array) -> Array:
        """Admissible controls of knots: (..., N, du) -> (..., T, du), interpolated then wrapped or clipped."""
        return core.project(ctl.interpolate(knots, self._W), self.bounds)

    def sample_knots(self, mean: Array, std: Array, key: Array, beta: Array | None = None, count: int | None = None) -> Array:
        """count (default K) samples of the plan: mean (N, du) + std (du,) or (N, du) · noise, white (beta
        None) or coloured with exponent beta along the knots (`mppi.sampling`); sample 0 is the mean with
        `include_nominal`. Bounded actions: clipped to the bounds. -> (count, N, du)."""
        count = self.config.samples if count is None else count
        shape = (count,) + mean.shape
        eps = sampling.white_noise(key, shape) if beta is None else sampling.colored_noise(key, shape, beta, axis=-2)
        if self.config.include_nominal:
            eps = eps.at[0].set(0.0)
        v = mean[None] + std * eps
        return v if self.bounds.periodic else jnp.clip(v, self.bounds.lo, self.bounds.hi)

    def costs(self, x0: Array, knots: Array, cost: Any, key: Array) -> Array:
        """Cost of each plan: knots (n, N, du) from x0 (dx,) -> (n,) (`rollout_costs` of their controls)."""
        return self.rollout_costs(x0, self.to_controls(knots), cost, key)

    def shift_knots(self, knots: Array) -> Array:
        """The warm start: the plan (..., N, du) advanced one step (`mppi.controls.shift_matrix`), the tail
        filled with the task's u_init (for periodic actions its copy nearest the last knot)."""
        fill = jnp.broadcast_to(self.bounds.init, knots[..., -1, :].shape)
        if self.bounds.periodic:
            period = self.bounds.hi - self.bounds.lo
            fill = fill + period * jnp.round((knots[..., -1, :] - fill) / period)
        return jnp.einsum("mn,...nd->...md", self._S, knots) + self._fill[:, None] * fill[..., None, :]

    def recentre(self, knots: Array) -> Array:
        """Periodic actions: the plan (..., N, du) moved by whole periods so its first knot is in [lo, hi)."""
        if not self.bounds.periodic:
            return knots
        period = self.bounds.hi - self.bounds.lo
        turns = jnp.floor((knots[..., :1, :] - self.bounds.lo) / period)
        return knots - turns * period

    # ------------------------------------------------------------------------------- hooks
    def start(self, state: PlannerState, params) -> Any:
        """The iteration carry at the start of a decision."""
        raise NotImplementedError

    def iterate(self, x: Array, carry: Any, key: Array, k_roll: Array, cost: Any, params) -> tuple[Any, Array, Array]:
        """One update: (carry, best sampled cost (), mean sampled cost ())."""
        raise NotImplementedError

    def finish(self, carry: Any, state: PlannerState, params) -> tuple[Array, Array, Any]:
        """(knots acted on (N, du), the next decision's mean (N, du) before the shift, the next extra)."""
        raise NotImplementedError

    def initial_extra(self, mean: Array, params) -> Any:
        """`PlannerState.extra` of a fresh plan."""
        return ()

    def shift_extra(self, extra: Any, knots: Array) -> Any:
        """The extra advanced to the next decision (knots: the knots acted on)."""
        return extra

    def held_plan(self, state: PlannerState) -> Array:
        """The knots (N, du) that the state's plan acts on — the previous plan shifted, or u_init's before the
        first decision: what a decision that falls back (`mppi.core.FALLBACK_*`) acts on, as `finish`'s first."""
        return state.mean

    # ------------------------------------------------------------------------------- decisions
    def init(self, key: Array, u_nominal: Array | None = None, goal: Array | None = None, params=None,
             cost: Any = None) -> PlannerState:
        """Initial state. u_nominal: (N, du) initial knots (default the task's u_init at every knot); goal:
        (dx,) target (replaces cost's goal); params: the traced parameters (checked); cost: the task's cost
        parameters (default `task.default_params()`)."""
        mean = self.initial_plan(u_nominal, self.config.n_knots, "knots")
        mean = self.recentre(mean) if self.bounds.periodic else jnp.clip(mean, self.bounds.lo, self.bounds.hi)
        cost = core.resolve_cost(self.task, cost, goal)
        params = self.resolve_params(params)
        return PlannerState(mean=mean, key=key, cost=cost, extra=self.initial_extra(mean, params))

    def step_pure(self, state: PlannerState, x: Array, params) -> tuple[Array, PlannerState, PlannerInfo]:
        """One decision from state x (dx,): (u (du,), new state, info). Pure. Keys: (next, iterations,
        outcomes) = split(state.key, 3); iteration p samples with fold_in(iterations key, p); the outcome
        key is the same for every iteration (common random numbers). The action is always finite: invalid
        traced params, a non-finite x, no finite sampled cost or a non-finite plan make the decision act on
        `held_plan(state)` (the state's mean and extra are kept, then shifted), with NaN best/mean cost and
        `info.fallback` the reason (`mppi.core.FALLBACK_*`)."""
        x = jnp.asarray(x, jnp.float32)
        next_key, key, k_roll = jax.random.split(state.key, 3)

        def body(carry, p):
            carry, best, mean = self.iterate(x, carry, jax.random.fold_in(key, p), k_roll, state.cost, params)
            return carry, (best, mean)

        carry, (bh, mh) = lax.scan(body, self.start(state, params), jnp.arange(self.config.iterations))
        act, mean, extra = self.finish(carry, state, params)
        u = self.to_controls(act)
        # bad traced params, state or costs (not refused under jit): act on the state's plan, flagged
        code = core.fallback_code(self.params_valid(params), x, bh[-1], (u, mean, extra))
        held = self.held_plan(state)
        act, u, mean, extra = core.keep_plan(code, (act, u, mean, extra),
                                             (held, self.to_controls(held), state.mean, state.extra))
        nan = jnp.asarray(jnp.nan, jnp.float32)
        best, mean_cost = core.keep_plan(code, (bh[-1], mh[-1]), (nan, nan))
        new_state = PlannerState(mean=self.recentre(self.shift_knots(mean)), key=next_key, cost=state.cost,
                                 extra=self.shift_extra(extra, act))
        info = PlannerInfo(best_cost=best, mean_cost=mean_cost, iterations=jnp.asarray(self.config.iterations, jnp.int32),
                           best_history=bh, controls=u, fallback=code)
        return u[0], new_state, info


def std_params(config: SamplingConfig, action_dim: int) -> Array:
    """The config's noise std as a (du,) float32 array."""
    return jnp.asarray(config.std(action_dim), jnp.float32)
