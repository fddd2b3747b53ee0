"""Closed-loop episodes on any task, a whole batch in one compiled call.

Each episode plans with the planner's *model*, applies the first action to the *world* — `world_step(x, u)`,
the "reality" (e.g. `sims.PushWorld.step` or `sims.MJXWorld.step`, pure and vmappable) — and feeds the
resulting state back, for up to `max_steps` steps (`lax.scan`); episodes are `vmap`ped. An episode ends
(and its state freezes) when the planner's task says the goal is reached (`task.reached(x, goal)`:
success) or the state has failed (`task.failed(x)`, e.g. the box in a hole, or a non-finite state from
the world: failure; so is a non-finite action, which no planner of the family returns). A decision that could
not plan — traced parameters that the planner's `check_params` would refuse (e.g. λ ≤ 0 in a sweep), no finite
sampled cost — acts on its previous plan shifted (`info.fallback`, `mppi.core.FALLBACK_*`); the episode goes
on, and `EpisodeBatch.fallback` / `fallback_steps` record such decisions. Any planner of the family (`mppi.core.Planner`: MPPI,
CEM, iCEM, predictive sampling, SMPPI) plans the episodes and follows Algorithm 2's waypoints. In Algorithm-2
mode (an `uncertainty_fn` and
a `PathConfig` given) each episode first optimises a low-uncertainty path over the task's position
(`task.position_dims`, within `task.position_bounds` unless the path config has bounds of its own), then the planner follows its
waypoints with the task's uncertainty cost off (`task.without_uncertainty`): its goal is the current
waypoint, which advances past every waypoint the position has come within `waypoint_tol` of (eq. 3.15);
the last waypoint is the goal.

`make_episode` gives the pure single-episode function and `make_episode_batch` the vmapped batch function
(jit it, or vmap it once more over a params axis for a sweep); `run_episodes` validates, compiles, runs
and times a batch. Compiled functions are kept in the project's one compile cache (`dynamics.compile`),
per planner.
"""

from __future__ import annotations

import time
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array, lax

from dynamics.checks import check_finite, check_positive_int
from dynamics.compile import cached
from mppi.core import Planner, check_planner
from mppi.path import PathConfig, check_in_bounds, optimize_path_pure


class EpisodeBatch(NamedTuple):
    """Per-episode arrays (E episodes, M = max_steps; a single episode has no leading E).

    states: (E, M + 1, dx), frozen after the end; actions: (E, M, du), NaN after the end; success, failed:
    (E,) bool (goal reached / failed); steps: (E,) int32 steps applied; best_cost: (E, M) best sampled cost
    per decision; iterations: (E, M) int32 planner iterations per decision; waypoint_index: (E, M + 1)
    int32 current waypoint (0 in Algorithm-1 mode); waypoints: (E, N, 2) or None; path_sigma_sum,
    path_initial_sigma_sum: (E,) Σσ of the optimised path and of the straight line (eq. 3.14), or None;
    path_iterations: (E,) int32 or None; fallback: (E, M) int32 the `info.fallback` code of each applied
    decision (`mppi.core.FALLBACK_*`; 0 after the end); fallback_steps: (E,) int32 applied decisions that fell
    back (acted on the previous plan, shifted).
    """

    states: Array
    actions: Array
    success: Array
    failed: Array
    steps: Array
    best_cost: Array
    iterations: Array
    waypoint_index: Array
    waypoints: Array | None
    path_sigma_sum: Array | None
    path_initial_sigma_sum: Array | None
    path_iterations: Array | None
    fallback: Array
    fallback_steps: Array


class EpisodeResult(NamedTuple):
    """An `EpisodeBatch` and its timings (s, wall clock, `time.perf_counter` around the compiled call and
    `block_until_ready`). The batch's fields read through: `result.success` is `result.episodes.success`.

    compile_time_s: lowering + XLA compile of the batch (0 when cached); wall_time_s: the compiled batch,
    planning and world together; planning_time_s: a second compiled call that replays the same decisions
    (and, in Algorithm-2 mode, the path optimisation) on the recorded states without the world (NaN when not
    measured); planning_time_per_step_s = planning_time_s / (E · M), the amortised planning time per
    decision (every decision slot is computed in the batch, also after an episode has ended).
    """

    episodes: EpisodeBatch
    compile_time_s: float
    wall_time_s: float
    planning_time_s: float
    planning_time_per_step_s: float

    def __getattr__(self, name):
        if name in EpisodeBatch._fields:
            return getattr(self.episodes, name)
        raise AttributeError(f"EpisodeResult has no attribute {name!r}")


def advance_waypoint(xy: Array, waypoints: Array, index: Array, tol: float) -> Array:
    """Index of the waypoint to aim at: one past the furthest waypoint within tol of xy, never going
    back and never past the last. xy: (2,); waypoints: (N, 2); index: () int -> () int32."""
    n = waypoints.shape[0]
    near = jnp.linalg.norm(waypoints - xy, axis=-1) <= tol
    furthest = jnp.max(jnp.where(near, jnp.arange(n), -1))
    return jnp.clip(jnp.maximum(index, furthest + 1), 0, n - 1).astype(jnp.int32)


def _steps(max_steps, max_pushes) -> int:
    if max_pushes is not None:
        if max_steps is not None and max_steps != max_pushes:
            raise ValueError(f"give max_steps or its alias max_pushes, not both ({max_steps} and {max_pushes})")
        max_steps = max_pushes
    return check_positive_int("max_steps", max_steps, numpy=False)


def make_episode(
    world_step: Callable,
    planner: Planner,
    max_steps: int | None = None,
    *,
    uncertainty_fn: Callable | None = None,
    path_config: PathConfig | None = None,
    waypoint_tol: float = 0.3,
    max_pushes: int | None = None,
) -> Callable:
    """The pure single-episode function `episode(start (dx,), goal (dx,), key, params, cost, replay=None)`.

    world_step(x (dx,), u (du,)) -> x' (dx,). params: the planner's traced parameters (e.g. `MPPIParams`);
    cost: the task's cost parameters (their goal is set from `goal`). Algorithm-2 mode when both uncertainty_fn (positions (..., 2) -> σ
    (...)) and path_config are given. `replay` (M + 1, dx): take the next states from there instead of the
    world (used to time planning alone). Randomness: key → (planner key, path key) by `jax.random.split`.
    `max_pushes` is an alias of `max_steps`.
    """
    check_planner(planner)
    if not callable(world_step):
        raise ValueError(f"world_step must be callable, got {type(world_step).__name__}")
    if (uncertainty_fn is None) != (path_config is None):
        raise ValueError("Algorithm-2 mode needs both uncertainty_fn and path_config (or neither)")
    M = _steps(max_steps, max_pushes)
    if not (waypoint_tol > 0):
        raise ValueError(f"waypoint_tol must be > 0, got {waypoint_tol}")
    task = planner.task
    alg2 = path_config is not None
    if alg2:
        if task.position_dims is None:
            raise ValueError("Algorithm 2 needs a task with position_dims (the plane its path lies in)")
        path_config = path_config.with_bounds(task.position_bounds)
        pos = jnp.asarray(task.position_dims)

    def ended(x):
        return jnp.asarray(task.failed(x), bool) | ~jnp.all(jnp.isfinite(x))

    def episode(start, goal, key, params: Any, cost: Any, replay=None):
        start = jnp.asarray(start, jnp.float32)
        goal = jnp.asarray(goal, jnp.float32)
        k_plan, k_path = jax.random.split(key)
        if alg2:
            wp, pinfo = optimize_path_pure(uncertainty_fn, start[pos], goal[pos], path_config, k_path)
            follow = task.without_uncertainty(cost)
            targets = jnp.broadcast_to(goal, (wp.shape[0],) + goal.shape).at[:, pos].set(wp).at[-1].set(goal)
            idx0 = advance_waypoint(start[pos], wp, jnp.asarray(0, jnp.int32), waypoint_tol)
        else:
            wp, pinfo, follow, targets = None, None, cost, goal[None]
            idx0 = jnp.asarray(0, jnp.int32)
        state0 = planner.init(k_plan, params=params, cost=task.with_goal(follow, targets[idx0]))
        failed0 = ended(start)
        success0 = jnp.asarray(task.reached(start, goal), bool) & ~failed0

        def body(carry, m):
            x, state, idx, success, failed, steps = carry
            done = success | failed
            state = state._replace(cost=task.with_goal(state.cost, targets[idx]))
            u, new_state, info = planner.step_pure(state, x, params)
            x_next = world_step(x, u) if replay is None else replay[m + 1]
            x_next = jnp.where(done, x, jnp.asarray(x_next, jnp.float32))
            new_state = jax.tree_util.tree_map(lambda a, b: jnp.where(done, a, b), state, new_state)
            bad = (ended(x_next) | ~jnp.all(jnp.isfinite(u))) & ~done  # a NaN action (outside the family): failed
            hit = jnp.asarray(task.reached(x_next, goal), bool) & ~done & ~bad
            if alg2:
                idx = jnp.where(done, idx, advance_waypoint(x_next[pos], wp, idx, waypoint_tol))
            code = jnp.where(done, 0, jnp.asarray(info.fallback, jnp.int32))
            out = (x_next, jnp.where(done, jnp.nan, u), info.best_cost, info.iterations, idx, code)
            carry = (x_next, new_state, idx, success | hit, failed | bad, steps + (~done).astype(jnp.int32))
            return carry, out

        c0 = (start, state0, idx0, success0, failed0, jnp.asarray(0, jnp.int32))
        (_, _, _, success, failed, steps), (xs, us, best, iters, idxs, codes) = lax.scan(body, c0, jnp.arange(M))
        return EpisodeBatch(
            states=jnp.concatenate([start[None], xs], axis=0),
            actions=us,
            success=success,
            failed=failed,
            steps=steps,
            best_cost=best,
            iterations=iters,
            waypoint_index=jnp.concatenate([idx0[None], idxs], axis=0),
            waypoints=wp,
            path_sigma_sum=None if pinfo is None else pinfo.sigma_sum,
            path_initial_sigma_sum=None if pinfo is None else pinfo.initial_sigma_sum,
            path_iterations=None if pinfo is None else pinfo.iterations,
            fallback=codes,
            fallback_steps=jnp.sum(codes != 0).astype(jnp.int32),
        )

    return episode


def make_episode_batch(world_step: Callable, planner: Planner, max_steps: int | None = None, **kwargs) -> Callable:
    """`batch(starts (E, dx), goals (E, dx), keys (E,), params, cost, replay=None (E, M + 1, dx)) -> EpisodeBatch`:
    `make_episode` vmapped over episodes (params and cost shared). Pure: jit it, or vmap it over a
    parameter axis (a sweep)."""
    episode = make_episode(world_step, planner, max_steps, **kwargs)

    def batch(starts, goals, keys, params, cost, replay=None):
        if replay is None:
            return jax.vmap(lambda s, g, k: episode(s, g, k, params, cost))(starts, goals, keys)
        return jax.vmap(lambda s, g, k, r: episode(s, g, k, params, cost, r))(starts, goals, keys, replay)

    return batch


def _run_timed(planner: Planner, key: tuple, build: Callable, args: tuple, log: Callable | None = None,
               what: str = "the episodes") -> tuple[object, float, float]:
    """Compile `build()` for these argument shapes (once; kept in the compile cache under the planner) and
    run it; returns (out, compile_s, run_s). log(text): called before the compile, before the run and after it."""
    log = log or (lambda text: None)
    sig = key + tuple((a.shape, str(a.dtype)) for a in jax.tree_util.tree_leaves(args))
    t0 = time.perf_counter()
    log(f"{what}: compiling ...")
    exe = cached(planner, sig, lambda: build().lower(*args).compile())
    compile_s = time.perf_counter() - t0
    log(f"{what}: compiled in {compile_s:.1f} s; running ...")
    t0 = time.perf_counter()
    out = jax.block_until_ready(exe(*args))
    run_s = time.perf_counter() - t0
    log(f"{what}: ran in {run_s:.1f} s")
    return out, compile_s, run_s


def check_states(name: str, v: Array, planner: Planner) -> None:
    """Refuse (E, dx) start or goal states that are empty, non-finite or outside the task's position bounds."""
    task = planner.task
    dx = task.state_dim
    if v.ndim != 2 or v.shape[1] != dx:
        raise ValueError(f"{name} must have shape (E, {dx}), got {v.shape}")
    if v.shape[0] == 0:
        raise ValueError(f"{name} must hold at least one episode, got shape {v.shape}")
    check_finite(name, v)
    if task.position_bounds is not None:
        bounds = PathConfig(lo=task.position_bounds[0], hi=task.position_bounds[1], margin=0.0)
        for e in range(v.shape[0]):
            check_in_bounds(f"{name}[{e}]", task.position(v[e]), bounds)


def run_episodes(
    world_step: Callable,
    planner: Planner,
    starts: Array,
    goals: Array,
    key: Array,
    max_steps: int | None = None,
    *,
    params: Any = None,
    cost: Any = None,
    uncertainty_fn: Callable | None = None,
    path_config: PathConfig | None = None,
    waypoint_tol: float = 0.3,
    measure_planning: bool = True,
    max_pushes: int | None = None,
    log: Callable[[str], None] | None = None,
) -> EpisodeResult:
    """Run E closed-loop episodes in one compiled call and time them.

    world_step(x (dx,), u (du,)) -> x' (dx,) pure and vmappable (the reality); planner: any `mppi.core.Planner`
    on its task and model; starts, goals: (E, dx) states; key: PRNG key, split into one key per episode
    (`jax.random.split(key, E)`, so episode e equals `make_episode(...)(starts[e], goals[e], keys[e],
    params, cost)` run alone); max_steps M (alias max_pushes). params: the planner's traced parameters
    (default the planner's); cost: the task's cost parameters (default the task's; the goal is each episode's).
    uncertainty_fn + path_config: Algorithm-2 mode (see module doc). Starts and goals must lie within the
    task's position bounds. measure_planning: also time the decisions alone (see `EpisodeResult`). log(text):
    told where the call is (compiling, running, replaying: a line before and after each), e.g. a logger's info.
    """
    check_planner(planner)
    M = _steps(max_steps, max_pushes)
    starts = jnp.asarray(starts, jnp.float32)
    goals = jnp.asarray(goals, jnp.float32)
    for name, v in (("starts", starts), ("goals", goals)):
        check_states(name, v, planner)
    if starts.shape != goals.shape:
        raise ValueError(f"starts and goals must have the same shape, got {starts.shape} and {goals.shape}")
    params = planner.default_params() if params is None else params
    planner.check_params(params)
    cost = planner.default_cost() if cost is None else cost
    # plain numbers in the pytrees (cost._replace(gamma=0.0)) as arrays of their dtype (not weak), so that they
    # have shapes for the compile cache's signature and reuse the executable compiled for arrays
    params, cost = (jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.asarray(a).dtype), t) for t in (params, cost))
    E = starts.shape[0]
    keys = jax.random.split(key, E)
    kwargs = dict(uncertainty_fn=uncertainty_fn, path_config=path_config, waypoint_tol=float(waypoint_tol))
    fn = make_episode_batch(world_step, planner, M, **kwargs)  # validates the settings with clear errors
    tag = ("episodes", world_step, M, tuple(sorted(kwargs.items(), key=lambda kv: kv[0])))
    out, compile_s, wall_s = _run_timed(planner, tag, lambda: jax.jit(lambda s, g, k, p, c: fn(s, g, k, p, c)),
                                        (starts, goals, keys, params, cost), log, f"{E} episodes")
    plan_s = float("nan")
    if measure_planning:
        _, _, plan_s = _run_timed(planner, tag + ("replay",), lambda: jax.jit(fn),
                                  (starts, goals, keys, params, cost, out.states), log,
                                  "their decisions replayed (the planning time)")
    return EpisodeResult(out, compile_time_s=compile_s, wall_time_s=wall_s, planning_time_s=plan_s,
                         planning_time_per_step_s=plan_s / (E * M))


def summarize(result: EpisodeBatch | EpisodeResult) -> dict:
    """Rates and means over the episodes of a batch, as plain floats; one meaning per name.

    episodes; success_rate, failure_rate, timeout_rate (fractions of all episodes; they sum to 1);
    steps_mean (steps applied, over all episodes); steps_success_mean (over the successful ones; NaN if
    none); iterations_per_step (planner iterations per applied step); fallback_steps (applied decisions that
    fell back, `EpisodeBatch.fallback_steps` summed over the episodes: int); fallback_rate (their fraction of
    the applied steps; NaN if none). For an `EpisodeResult` also its timings (s): compile_time_s, wall_time_s,
    planning_time_s, planning_time_per_step_s.
    """
    success = np.asarray(result.success)
    failed = np.asarray(result.failed)
    steps = np.asarray(result.steps)
    iters = np.asarray(result.iterations, float)
    M = iters.shape[-1]
    applied = np.arange(M)[None, :] < steps[:, None]
    out = {
        "episodes": int(success.size),
        "success_rate": float(success.mean()),
        "failure_rate": float(failed.mean()),
        "timeout_rate": float(1.0 - success.mean() - failed.mean()),
        "steps_mean": float(steps.mean()),
        "steps_success_mean": float(steps[success].mean()) if success.any() else float("nan"),
        "iterations_per_step": float(iters[applied].mean()) if applied.any() else float("nan"),
        "fallback_steps": int(np.sum(result.fallback_steps)),
        "fallback_rate": float(np.sum(result.fallback_steps) / steps.sum()) if steps.sum() else float("nan"),
    }
    if isinstance(result, EpisodeResult):
        out.update(compile_time_s=float(result.compile_time_s), wall_time_s=float(result.wall_time_s),
                   planning_time_s=float(result.planning_time_s),
                   planning_time_per_step_s=float(result.planning_time_per_step_s))
    if result.path_sigma_sum is not None:
        out.update(path_sigma_sum_mean=float(np.mean(result.path_sigma_sum)),
                   straight_line_sigma_sum_mean=float(np.mean(result.path_initial_sigma_sum)),
                   path_iterations_mean=float(np.mean(result.path_iterations)))
    return out
