"""The sampling-planner skeleton that KMPPI, CEM, iCEM, predictive sampling and SMPPI fill with their update rules.

`SamplingPlanner(model, task, config)` owns what they share: the static `SamplingConfig` (shapes,
knots and interpolation, rollouts and risk, σ placement), validation at the public entry points, the
plan as N knots (`mppi.controls`), samples of it (`sample_knots`: mean + std·noise, white or coloured,
sample 0 the mean itself), their admissible controls (`to_controls`: interpolated, then wrapped or
clipped) and costs (`mppi.core.rollout_costs`), a fixed number of iterations per decision (`lax.scan`),
the returned first action and the warm-start shift of the knots. A planner subclass gives its traced
parameters (a NamedTuple with `LIMITS`) and three pure hooks: `start` (the iteration carry from the
state), `iterate` (one update of the carry from one batch of samples) and `finish` (the plan to act on and
what the next decision keeps). MPPI (`mppi.mppi`) predates this skeleton and keeps its own loop (its
adaptive λ and early stop), on the same core.

Periodic actions (the push world's perimeter): the plan lives unwrapped (samples and updates are
ordinary arithmetic), only its controls are wrapped onto [u_min, u_max); after each decision the plan is
moved by whole periods so that its first control lies in [u_min, u_max) (the same controls).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array, lax

from dynamics.protocol import check_finite, check_last_dim, is_concrete
from mppi import controls as ctl
from mppi import core, sampling
from mppi.task import Task


@dataclasses.dataclass(frozen=True)
class SamplingConfig:
    """How a sampling planner searches (static: shapes and switches; the traced numbers are its params).

    Args:
      samples: K control sequences per iteration (model calls per iteration: K·R·(T + 1) with σ
        "predicted"); horizon: T steps; iterations: P per decision (a fixed `lax.scan`).
      knots: N knots of the plan (None: every step, N = T); interpolation: "zero", "linear" or "cubic"
        (`mppi.controls`).
      rollouts: R rollouts per sequence, costed by mean + risk·std (risk ≥ 0); sigma_at, unroll: as in
        `mppi.MPPIConfig` (`mppi.core.rollout_costs`).
      noise_std: default std of the sampling noise (action units; a number or (du,)).
      include_nominal: sample 0 is the current plan itself (no noise).
    """

    samples: int = 64
    horizon: int = 10
    iterations: int = 4
    knots: int | None = None
    interpolation: str = "linear"
    rollouts: int = 1
    risk: float = 0.0
    sigma_at: str = "predicted"
    unroll: int = 1
    noise_std: float | tuple[float, ...] = 0.2
    include_nominal: bool = True

    def __post_init__(self):
        for name in ("samples", "horizon", "iterations", "rollouts", "unroll"):
            _positive_int(name, getattr(self, name))
        if self.include_nominal and self.samples < 2:
            raise ValueError(f"samples must be >= 2 with include_nominal, got {self.samples}")
        if self.knots is not None:
            _positive_int("knots", self.knots)
            if not 2 <= self.knots <= self.horizon:
                raise ValueError(f"knots must be in 2..horizon ({self.horizon}) or None (every step), got {self.knots}")
        if self.interpolation not in ctl.INTERPOLATIONS:
            raise ValueError(f"interpolation must be one of {ctl.INTERPOLATIONS}, got {self.interpolation!r}")
        if self.sigma_at not in core.SIGMA_AT:
            raise ValueError(f"sigma_at must be one of {core.SIGMA_AT}, got {self.sigma_at!r}")
        if not (math.isfinite(float(self.risk)) and float(self.risk) >= 0):
            raise ValueError(f"risk must be >= 0 and finite, got {self.risk}")
        std = (self.noise_std,) if isinstance(self.noise_std, (int, float)) else tuple(self.noise_std)
        if isinstance(self.noise_std, bool) or not std or not all(
                isinstance(s, (int, float)) and math.isfinite(s) and s > 0 for s in std):
            raise ValueError(f"noise_std must be > 0 and finite (a number or one per action), got {self.noise_std}")

    @property
    def n_knots(self) -> int:
        """N: the knots of the plan (T when every step is a knot)."""
        return self.horizon if self.knots is None else self.knots

    def std(self, action_dim: int) -> tuple[float, ...]:
        """The default noise std, one per action dimension."""
        if isinstance(self.noise_std, (int, float)):
            return (float(self.noise_std),) * action_dim
        if len(self.noise_std) != action_dim:
            raise ValueError(f"noise_std must have {action_dim} entries (the task's action_dim), got {self.noise_std}")
        return tuple(float(s) for s in self.noise_std)


def _positive_int(name: str, v) -> None:
    if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
        raise ValueError(f"{name} must be an int > 0, got {v!r}")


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


class SamplingPlanner:
    """Base of KMPPI, CEM, iCEM, predictive sampling and SMPPI: see the module docstring.

    `planner = Planner(model, task, config)`; `state = planner.init(key, goal=None, params=None, cost=None,
    u_nominal=None)`; `u, state, info = planner.step(state, x, params=None)` (validated, jitted) or
    `step_pure` (pure: jit, vmap, scan it). model(x (dx,), u (du,)) -> `Prediction` or next state (dx,);
    sample_fn: optional trajectory sampler as `mppi.MPPI`'s.
    """

    Config = SamplingConfig
    Params: type = NamedTuple
    LIMITS: dict = {}  # params field -> (low, high, low_open, high_open, what)

    def __init__(self, model: Callable, task: Task, config: SamplingConfig | None = None,
                 sample_fn: Callable | None = None):
        if not callable(model):
            raise ValueError(f"model must be callable, got {type(model).__name__}")
        if not isinstance(task, Task):
            raise ValueError(f"task must be an mppi.Task, got {type(task).__name__}")
        config = self.Config() if config is None else config
        if not isinstance(config, self.Config):
            raise ValueError(f"config must be a {self.Config.__name__}, got {type(config).__name__}")
        if sample_fn is not None and not callable(sample_fn):
            raise ValueError(f"sample_fn must be callable, got {type(sample_fn).__name__}")
        self.model, self.task, self.config, self.sample_fn = model, task, config, sample_fn
        config.std(task.action_dim)  # refuses a noise_std of the wrong size
        self.bounds = core.task_bounds(task)
        T, N = config.horizon, config.n_knots
        self._W = jnp.asarray(ctl.interpolation_matrix(T, N, config.interpolation), jnp.float32)
        S, fill = ctl.shift_matrix(T, N, config.interpolation)
        self._S, self._fill = jnp.asarray(S, jnp.float32), jnp.asarray(fill, jnp.float32)
        self._step_jit = jax.jit(self.step_pure)

    # ------------------------------------------------------------------------------- parameters
    def default_params(self):
        """The traced parameters with the config's defaults (float32 arrays)."""
        raise NotImplementedError

    def check_params(self, params) -> None:
        """Refuse concrete parameters outside `LIMITS` or non-finite (ValueError naming the field)."""
        if not isinstance(params, self.Params):
            raise ValueError(f"params must be {self.Params.__name__}, got {type(params).__name__}")
        for name, (lo, hi, lo_open, hi_open, what) in self.LIMITS.items():
            v = getattr(params, name)
            if not is_concrete(v):
                continue
            a = np.asarray(v, np.float64)
            ok = np.all(np.isfinite(a)) and np.all(core.in_limits(a, lo, hi, lo_open, hi_open))
            if not ok:
                span = f"{'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
                raise ValueError(f"{self.Params.__name__}.{name} ({what}) must be finite and in {span}, got {a}")

    def params_valid(self, params) -> Array:
        """() bool, the traced twin of `check_params`: a decision with invalid traced params falls back
        (`mppi.core.FALLBACK_PARAMS`)."""
        return core.limits_valid(params, self.LIMITS)

    def default_cost(self, goal: Array | None = None) -> Any:
        """The task's cost parameters with their defaults (and `goal` (dx,) if given)."""
        cost = self.task.default_params()
        return cost if goal is None else self.task.with_goal(cost, jnp.asarray(goal, jnp.float32))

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
        """Cost of each plan: knots (n, N, du) from x0 (dx,) -> (n,) (`mppi.core.rollout_costs` of their controls)."""
        cfg = self.config
        return core.rollout_costs(self.model, self.task, x0, self.to_controls(knots), cost, key, rollouts=cfg.rollouts,
                                  risk=cfg.risk, sigma_at=cfg.sigma_at, unroll=cfg.unroll, sample_fn=self.sample_fn)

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
        task, N = self.task, self.config.n_knots
        if u_nominal is None:
            mean = jnp.broadcast_to(self.bounds.init, (N, task.action_dim))
        else:
            mean = jnp.asarray(u_nominal, jnp.float32)
            if mean.shape != (N, task.action_dim):
                raise ValueError(f"u_nominal must have shape ({N}, {task.action_dim}) (knots × actions), got {mean.shape}")
            check_finite("u_nominal", mean)
        mean = self.recentre(mean) if self.bounds.periodic else jnp.clip(mean, self.bounds.lo, self.bounds.hi)
        cost = core.resolve_cost(task, cost, goal)
        params = self.default_params() if params is None else params
        self.check_params(params)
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

    def step(self, state: PlannerState, x: Array, params=None) -> tuple[Array, PlannerState, PlannerInfo]:
        """Validated, jitted `step_pure`: x (dx,) (NaN/inf and wrong shapes refused)."""
        if not isinstance(state, PlannerState):
            raise ValueError(f"state must be a PlannerState (from planner.init), got {type(state).__name__}")
        check_last_dim("x", jnp.asarray(x), self.task.state_dim)
        x = jnp.asarray(x, jnp.float32)
        if x.shape != (self.task.state_dim,):
            raise ValueError(f"x must have shape ({self.task.state_dim},), got {x.shape}")
        check_finite("x", x)
        params = self.default_params() if params is None else params
        self.check_params(params)
        return self._step_jit(state, x, params)

    def trajectory_cost(self, x0: Array, controls: Array, cost: Any = None, key: Array | None = None) -> Array:
        """Cost of one admissible control sequence (T, du) from x0 (dx,): () (cost default the task's)."""
        cfg = self.config
        cost = self.task.default_params() if cost is None else cost
        key = jax.random.key(0) if key is None else key
        v = jnp.asarray(controls, jnp.float32)[None]
        return core.rollout_costs(self.model, self.task, jnp.asarray(x0, jnp.float32), v, cost, key,
                                  rollouts=cfg.rollouts, risk=cfg.risk, sigma_at=cfg.sigma_at, unroll=cfg.unroll,
                                  sample_fn=self.sample_fn)[0]


def std_params(config: SamplingConfig, action_dim: int) -> Array:
    """The config's noise std as a (du,) float32 array."""
    return jnp.asarray(config.std(action_dim), jnp.float32)
