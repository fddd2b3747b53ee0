"""What every sampling planner shares: rollouts and costs through the task, action bounds, the planner protocol.

A sampling planner (MPPI, KMPPI, CEM, iCEM, predictive sampling, SMPPI) repeats one loop: draw control sequences
(`mppi.sampling` for the noise, `mppi.controls` for knots), roll them out through the forward model and
cost them through the task (`rollout_costs`, the one place where the model meets the sample batch), and
update a distribution over sequences (the planner's own rule, one file each). Between decisions the plan
is shifted by one step (warm start). The pieces here are pure functions of arrays and static settings, so
every planner built on them jits, vmaps and differentiates.

`Planner` is the protocol that the episode runner (`mppi.runner`) and Algorithm 2's waypoint follower
read: `task`, `config.horizon`, `default_params()`, `default_cost()`, `check_params(params)`,
`init(key, params=, cost=)` and `step_pure(state, x, params) -> (u, state, info)`, the state a NamedTuple
with a `cost` field and the info one with `best_cost`, `iterations` and `fallback`.

A decision never returns a non-finite action. Where it cannot plan — traced parameters that `check_params`
would refuse (a jitted or vmapped step cannot raise), a non-finite state, no finite sampled cost, or a plan
that came out non-finite — it acts on the plan its state holds (the previous plan shifted by one step, or
`u_init` at every step before the first decision) and says why in `info.fallback`, one of the `FALLBACK_*`
codes below (`fallback_code`, `keep_plan`: a `jnp.where` on the final plan, no extra rollout).
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple, Protocol, runtime_checkable

import jax
import jax.numpy as jnp
from jax import Array, lax

from dynamics.checks import check_finite, range_text
from dynamics.protocol import Prediction, predict_batch
from mppi.task import Task

BIG_COST = 1e30  # cost given to a rollout whose cost is NaN/inf, so that it gets no weight and is no elite
SIGMA_AT = ("predicted", "input")

# Why a decision acted on its state's plan instead of its own (`info.fallback`, () int32; the first that applies):
FALLBACK_NONE = 0    # the planner's own plan
FALLBACK_PARAMS = 1  # traced parameters outside the planner's `LIMITS` or non-finite (what `check_params` refuses)
FALLBACK_STATE = 2   # the state x is not finite
FALLBACK_COSTS = 3   # no finite sampled cost in the decision's last iteration (every cost NaN/+inf, or a −inf best)
FALLBACK_PLAN = 4    # the plan came out non-finite although the above were fine
FALLBACK_REASONS = ("none", "params", "state", "costs", "plan")  # the names of the codes, by code


class Bounds(NamedTuple):
    """A task's actions as arrays: lo, hi (du,) (±inf where unbounded), init (du,) the neutral action,
    periodic: the actions are points of a circle of period hi − lo (static)."""

    lo: Array
    hi: Array
    init: Array
    periodic: bool


def in_limits(a, lo: float, hi: float, lo_open: bool, hi_open: bool):
    """Elementwise lo < a < hi (≤ at a closed end) for a NumPy or JAX array (or a float): one entry of a planner's
    `LIMITS` table, {params field: (lo, hi, lo_open, hi_open, what)}."""
    return ((a > lo) if lo_open else (a >= lo)) & ((a < hi) if hi_open else (a <= hi))


def limits_valid(params, limits: dict) -> Array:
    """() bool: every field of `params` named in `limits` finite and `in_limits` (as float32) — the traced check of
    a planner's parameters (a decision with invalid ones falls back: `FALLBACK_PARAMS`)."""
    ok = jnp.asarray(True)
    for name, (lo, hi, lo_open, hi_open, _) in limits.items():
        a = jnp.asarray(getattr(params, name), jnp.float32)
        ok &= jnp.all(jnp.isfinite(a) & in_limits(a, lo, hi, lo_open, hi_open))
    return ok


def fallback_code(params_ok: Array, x: Array, best_cost: Array, plan: Any) -> Array:
    """() int32: the `FALLBACK_*` code of one decision, the first of its reasons that applies.

    Args:
      params_ok: () bool, the planner's `params_valid(params)` (`limits_valid`).
      x: (dx,) the state decided from.
      best_cost: () the best sampled cost of the last iteration (`rollout_costs` maps NaN/inf to ±`BIG_COST`).
      plan: a pytree of the arrays the decision keeps (the controls acted on, the next plan).
    """
    finite_plan = jnp.asarray(True)
    for leaf in jax.tree_util.tree_leaves(plan):
        finite_plan &= jnp.all(jnp.isfinite(leaf))
    code = jnp.where(finite_plan, FALLBACK_NONE, FALLBACK_PLAN)
    code = jnp.where(jnp.abs(best_cost) < BIG_COST / 2, code, FALLBACK_COSTS)
    code = jnp.where(jnp.all(jnp.isfinite(x)), code, FALLBACK_STATE)
    return jnp.where(params_ok, code, FALLBACK_PARAMS).astype(jnp.int32)


def keep_plan(code: Array, planned: Any, held: Any) -> Any:
    """`planned` where `code` is `FALLBACK_NONE`, else `held` (the plan the state holds): pytrees of the same
    structure, selected leaf by leaf with one `jnp.where` on the scalar code each."""
    keep = code == FALLBACK_NONE
    return jax.tree_util.tree_map(lambda a, b: jnp.where(keep, a, b), planned, held)


def limit_text(lo: float, hi: float, lo_open: bool, hi_open: bool) -> str:
    """A `LIMITS` entry's range as an error message says it: "> 0", ">= 0" or "in [0, 1]"
    (`dynamics.checks.range_text`)."""
    return range_text(lo, hi, lo_open, hi_open)


def task_bounds(task: Task) -> Bounds:
    """The `Bounds` of a task (float32)."""
    du = task.action_dim
    lo = jnp.asarray(task.u_min if task.u_min is not None else (-jnp.inf,) * du, jnp.float32)
    hi = jnp.asarray(task.u_max if task.u_max is not None else (jnp.inf,) * du, jnp.float32)
    return Bounds(lo, hi, jnp.asarray(task.u_init, jnp.float32), bool(task.periodic_actions))


def wrap(u: Array, b: Bounds) -> Array:
    """Map actions onto [lo, hi) periodically. (..., du) -> (..., du)."""
    period = b.hi - b.lo
    w = b.lo + jnp.mod(u - b.lo, period)
    return jnp.where(w >= b.hi, b.lo, w)  # float rounding of a tiny negative offset


def project(u: Array, b: Bounds) -> Array:
    """Actions made admissible: wrapped round for periodic actions, else clipped to [lo, hi]. (..., du)."""
    return wrap(u, b) if b.periodic else jnp.clip(u, b.lo, b.hi)


def shift(u: Array, fill: Array) -> Array:
    """The warm start: u (T, du) advanced by one step, its last row `fill` (du,). -> (T, du)."""
    return jnp.concatenate([u[1:], fill[None]], axis=0)


def resolve_cost(task: Task, cost: Any = None, goal: Array | None = None) -> Any:
    """A planner's starting cost pytree: `cost` (default: the task's `default_params()`) with `goal`
    ((state_dim,), finite) set through `task.with_goal`, if given."""
    cost = task.default_params() if cost is None else cost
    if goal is None:
        return cost
    goal = jnp.asarray(goal, jnp.float32)
    if goal.shape != (task.state_dim,):
        raise ValueError(f"goal must have shape ({task.state_dim},), got {goal.shape}")
    check_finite("goal", goal)
    return task.with_goal(cost, goal)


def rollout_costs(model: Callable, task: Task, x0: Array, v: Array, cost: Any, key: Array, *, rollouts: int = 1,
                  risk: float | Array = 0.0, sigma_at: str = "predicted", unroll: int = 1,
                  sample_fn: Callable | None = None) -> Array:
    """Cost S (eq. 3.6) of each control sequence: THE one place where the model is called over the sample batch.

    Every planner's samples reach the model here, a `lax.scan` over the T steps of one model call over all
    N·R rollouts (`dynamics.protocol.predict_batch`: vmapped per item, or once on the batch for a
    `dynamics.protocol.batched` model).

    Args:
      model: x (dx,), u (du,) -> `Prediction` or a plain next state (dx,) (σ = 0 then); or `batched(fn)` with
        fn(x (B, dx), u (B, du)) -> the same of (B, dx).
      task: the costs (`running_cost`, `terminal_cost`) and σ (`task.sigma`).
      x0: (dx,) start; v: (N, T, du) admissible control sequences; cost: the task's cost parameters.
      key: drives trajectory sampling; the r-th rollout of every sequence uses the same draws (common
        random numbers).
      rollouts: R; with R > 1 or a `sample_fn`, R sampled rollouts per sequence (x' ~ N(mean, var) of the
        model's `Prediction`, or sample_fn(key, x, u)), costed by mean + risk·std over the R.
      sigma_at: "predicted" (σ at x_{j+1}, one more model call at x_T) or "input" (σ at x_j).
      unroll: scan unroll (speed only).

    A model with a method `rollout_horizon(x (B, dx), v (S, B, du)) -> Prediction (S, B, dx)` (its own
    horizon loop, e.g. `dynamics.fused.TanhEnsemble`: all steps in one kernel) is rolled out by it instead
    of the scan, unless trajectories are sampled.

    .. math:: S = φ(x_T) + Σ_{j<T} r(x_{j+1}, u_j, σ_{j+1}),  S_risk = mean_R(S) + risk·std_R(S)

    Returns (N,) float32; NaN/inf costs become ±1e30 (no weight, never an elite).
    """
    n, T, du = v.shape
    R = rollouts
    sampling = sample_fn is not None or R > 1
    if not sampling:
        R = 1
    dx = task.state_dim
    x = jnp.broadcast_to(x0, (n * R, dx))
    vt = jnp.repeat(v, R, axis=0) if R > 1 else v  # (n*R, T, du)
    vt = jnp.swapaxes(vt, 0, 1)  # (T, n*R, du)
    lookahead = sigma_at == "predicted"
    if lookahead:  # one more model call, at x_T, for the uncertainty there (its action: the last one)
        vt = jnp.concatenate([vt, vt[-1:]], axis=0)
    steps = vt.shape[0]
    keys = jax.random.split(key, steps)

    def body(x, inp):
        u_t, k_t = inp
        if sample_fn is not None:
            ks = jax.random.split(k_t, R)[jnp.arange(n * R) % R]  # rollout r: the same key for every sequence
            out = jax.vmap(sample_fn)(ks, x, u_t)
            if isinstance(out, Prediction):
                x_next, sigma = out.mean, task.sigma(out)
            else:
                x_next, sigma = jnp.asarray(out), task.sigma(predict_batch(model, x, u_t))
        else:
            pred = predict_batch(model, x, u_t)
            sigma = task.sigma(pred)
            x_next = pred.mean
            if sampling:  # rollout r: the same standard-normal draw for every sequence
                eps = jnp.tile(jax.random.normal(k_t, (R, dx), x_next.dtype), (n, 1))
                x_next = x_next + jnp.sqrt(jnp.maximum(pred.var, 0.0)) * eps
        return x_next, (x_next, sigma)

    fused = None if sampling else getattr(model, "rollout_horizon", None)
    if fused is not None:  # the model's own loop over the steps
        pred = fused(x, vt)
        xs, sig = pred.mean, task.sigma(pred)
    else:
        _, (xs, sig) = lax.scan(body, x, (vt, keys), unroll=min(unroll, steps))
    # xs[j] = x_{j+1}; sig[j] = σ of the model at x_j
    sig = sig[1:] if lookahead else sig  # σ at x_{j+1} (the predicted state) or at x_j (the input)
    xs, vt = xs[:T], vt[:T]
    run = jax.vmap(jax.vmap(task.running_cost, in_axes=(0, 0, 0, None)), in_axes=(0, 0, 0, None))
    S = jnp.sum(run(xs, vt, sig, cost), axis=0)
    S = S + jax.vmap(task.terminal_cost, in_axes=(0, None))(xs[-1], cost)
    S = jnp.nan_to_num(S.astype(jnp.float32), nan=BIG_COST, posinf=BIG_COST, neginf=-BIG_COST)
    if R > 1:
        S = S.reshape(n, R)
        S = jnp.mean(S, axis=1) + risk * jnp.std(S, axis=1)
    return S


def predict_trajectory(model: Callable, task: Task, x0: Array, controls: Array) -> tuple[Array, Array]:
    """Mean-propagated states (T + 1, dx) and σ (T,) of one sequence (T, du) from x0 (dx,).

    The model is called as the planners call it (`dynamics.protocol.predict_batch`), on a batch of one, so a
    `dynamics.protocol.batched` model works here too."""
    def body(x, u):
        pred = jax.tree.map(lambda a: a[0], predict_batch(model, x[None], u[None]))
        return pred.mean, (pred.mean, task.sigma(pred))

    x0 = jnp.asarray(x0, jnp.float32)
    _, (xs, sig) = lax.scan(body, x0, jnp.asarray(controls, jnp.float32))
    return jnp.concatenate([x0[None], xs], 0), sig


@runtime_checkable
class Planner(Protocol):
    """What `mppi.runner` and Algorithm 2's follower need of a planner (MPPI, KMPPI, CEM, iCEM, PS, SMPPI)."""

    task: Task
    config: Any

    def default_params(self) -> Any: ...

    def default_cost(self, goal: Array | None = None) -> Any: ...

    def check_params(self, params: Any) -> None: ...

    def init(self, key: Array, u_nominal: Array | None = None, goal: Array | None = None,
             params: Any = None, cost: Any = None) -> Any: ...

    def step_pure(self, state: Any, x: Array, params: Any) -> tuple[Array, Any, Any]: ...


def check_planner(planner: Any) -> None:
    """Refuse what is not a `Planner` (ValueError naming what is missing)."""
    missing = [n for n in ("task", "config", "default_params", "default_cost", "check_params", "init", "step_pure")
               if not hasattr(planner, n)]
    if missing or not isinstance(planner.task, Task):
        raise ValueError(f"planner must be an mppi planner (MPPI, KMPPI, CEM, ICEM, PredictiveSampling, SMPPI), got "
                         f"{type(planner).__name__}" + (f" (no {', '.join(missing)})" if missing else ""))
