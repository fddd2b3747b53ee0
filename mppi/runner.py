"""Closed-loop push episodes, a whole batch in one compiled call.

Each episode plans with the planner's *model*, applies the first action to the *world* — `world_step(x, u)`,
the "reality" (e.g. `sims.push.PushWorld.step`, pure and vmappable) — and feeds the resulting pose back,
for up to `max_pushes` pushes (`lax.scan`); episodes are `vmap`ped. An episode ends (and its pose freezes)
when the box is within the pose tolerance of the goal (success) or, with a `hole_fn`, when it lies in a
hole (failure). In Algorithm-2 mode (an `uncertainty_fn` and a `PathConfig` given) each episode first
optimises a low-uncertainty path (`mppi.path`), then MPPI with γ = 0 follows its waypoints: the planner's
goal is the current waypoint, which advances past every waypoint the box has come within `waypoint_tol`
of (eq. 3.15); the last waypoint is the goal.

`make_episode` gives the pure single-episode function and `make_episode_batch` the vmapped batch function
(jit it, or vmap it once more over a params axis for a sweep); `run_episodes` validates, compiles, runs
and times a batch.
"""

from __future__ import annotations

import functools
import time
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array, lax

from dynamics.protocol import check_finite
from mppi.costs import wrap_angle
from mppi.mppi import MPPI, MPPIParams
from mppi.path import PathConfig, check_in_bounds, optimize_path_pure


class EpisodeBatch(NamedTuple):
    """Per-episode arrays (E episodes, M = max_pushes; a single episode has no leading E).

    states: (E, M + 1, dx) poses, frozen after the end; actions: (E, M, du), NaN after the end;
    success, failed: (E,) bool (goal reached / entered a hole); pushes: (E,) int32 pushes applied;
    best_cost: (E, M) best sampled cost per decision; iterations: (E, M) int32 MPPI iterations per decision;
    waypoint_index: (E, M + 1) int32 current waypoint (0 in Algorithm-1 mode);
    waypoints: (E, N, 2) or None; path_sigma_sum, path_initial_sigma_sum: (E,) Σσ of the optimised path
    and of the straight line (eq. 3.14), or None; path_iterations: (E,) int32 or None.
    """

    states: Array
    actions: Array
    success: Array
    failed: Array
    pushes: Array
    best_cost: Array
    iterations: Array
    waypoint_index: Array
    waypoints: Array | None
    path_sigma_sum: Array | None
    path_initial_sigma_sum: Array | None
    path_iterations: Array | None


class EpisodeResult(NamedTuple):
    """`EpisodeBatch` fields plus timings (s, wall clock, measured with `time.perf_counter` around the
    compiled call and `block_until_ready`): compile_time_s (lowering + XLA compile of the batch),
    wall_time_s (the compiled batch: planning and world together), planning_time_s (a second compiled
    call that replays the same decisions — and, in Algorithm-2 mode, the path optimisation — on the
    recorded poses without the world; NaN when not measured), planning_time_per_push_s =
    planning_time_s / (E · M): the amortised planning time per decision (every decision slot is computed
    in the batch, also after an episode has ended)."""

    states: Array
    actions: Array
    success: Array
    failed: Array
    pushes: Array
    best_cost: Array
    iterations: Array
    waypoint_index: Array
    waypoints: Array | None
    path_sigma_sum: Array | None
    path_initial_sigma_sum: Array | None
    path_iterations: Array | None
    compile_time_s: float
    wall_time_s: float
    planning_time_s: float
    planning_time_per_push_s: float

    def batch(self) -> EpisodeBatch:
        return EpisodeBatch(*self[: len(EpisodeBatch._fields)])


def reached(x: Array, goal: Array, pos_tol: float, angle_tol: float | None) -> Array:
    """Pose within tolerance: |xy − goal_xy| ≤ pos_tol (m) and, unless angle_tol is None, |wrap(θ − θ_g)| ≤
    angle_tol (rad). x, goal: (..., 3) -> (...) bool."""
    ok = jnp.linalg.norm(x[..., :2] - goal[..., :2], axis=-1) <= pos_tol
    if angle_tol is not None:
        ok = ok & (jnp.abs(wrap_angle(x[..., 2] - goal[..., 2])) <= angle_tol)
    return ok


def advance_waypoint(xy: Array, waypoints: Array, index: Array, tol: float) -> Array:
    """Index of the waypoint to aim at: one past the furthest waypoint within tol (m) of xy, never going
    back and never past the last. xy: (2,); waypoints: (N, 2); index: () int -> () int32."""
    n = waypoints.shape[0]
    near = jnp.linalg.norm(waypoints - xy, axis=-1) <= tol
    furthest = jnp.max(jnp.where(near, jnp.arange(n), -1))
    return jnp.clip(jnp.maximum(index, furthest + 1), 0, n - 1).astype(jnp.int32)


def make_episode(
    world_step: Callable,
    planner: MPPI,
    max_pushes: int,
    *,
    hole_fn: Callable | None = None,
    pos_tol: float = 0.25,
    angle_tol: float | None = None,
    uncertainty_fn: Callable | None = None,
    path_config: PathConfig | None = None,
    waypoint_tol: float = 0.3,
) -> Callable:
    """The pure single-episode function `episode(start (dx,), goal (dx,), key, params, replay=None) -> EpisodeBatch`.

    world_step(x (dx,), u (du,)) -> x' (dx,); hole_fn(x (dx,)) -> () bool or None. Algorithm-2 mode when
    both uncertainty_fn (positions (..., 2) -> σ (...)) and path_config are given; its follower runs
    with params.gamma set to 0. `replay` (M + 1, dx): take the next poses from there instead of the world
    (used to time planning alone). Randomness: key → (planner key, path key) by `jax.random.split`.
    """
    if (uncertainty_fn is None) != (path_config is None):
        raise ValueError("Algorithm-2 mode needs both uncertainty_fn and path_config (or neither)")
    if isinstance(max_pushes, bool) or not isinstance(max_pushes, int) or max_pushes <= 0:
        raise ValueError(f"max_pushes must be an int > 0, got {max_pushes!r}")
    if not (pos_tol > 0):
        raise ValueError(f"pos_tol must be > 0, got {pos_tol}")
    if angle_tol is not None and not (angle_tol > 0):
        raise ValueError(f"angle_tol must be > 0 or None, got {angle_tol}")
    if not (waypoint_tol > 0):
        raise ValueError(f"waypoint_tol must be > 0, got {waypoint_tol}")
    alg2 = path_config is not None
    M = max_pushes

    def in_hole(x):
        return jnp.asarray(False) if hole_fn is None else jnp.asarray(hole_fn(x), bool)

    def episode(start, goal, key, params: MPPIParams, replay=None):
        start = jnp.asarray(start, jnp.float32)
        goal = jnp.asarray(goal, jnp.float32)
        k_plan, k_path = jax.random.split(key)
        if alg2:
            wp, pinfo = optimize_path_pure(uncertainty_fn, start[:2], goal[:2], path_config, k_path)
            follow = params._replace(gamma=jnp.zeros_like(params.gamma))
            poses = jnp.concatenate([wp, jnp.broadcast_to(goal[2:], (wp.shape[0],) + goal[2:].shape)], axis=-1)
            poses = poses.at[-1].set(goal)
            idx0 = advance_waypoint(start[:2], wp, jnp.asarray(0, jnp.int32), waypoint_tol)
        else:
            wp, pinfo, follow, poses = None, None, params, goal[None]
            idx0 = jnp.asarray(0, jnp.int32)
        state0 = planner.init(k_plan, goal=poses[idx0], params=follow)
        failed0 = in_hole(start)
        success0 = reached(start, goal, pos_tol, angle_tol) & ~failed0

        def body(carry, m):
            x, state, idx, success, failed, pushes = carry
            done = success | failed
            state = state._replace(goal=poses[idx])
            u, new_state, info = planner.step_pure(state, x, follow)
            x_next = world_step(x, u) if replay is None else replay[m + 1]
            x_next = jnp.where(done, x, jnp.asarray(x_next, jnp.float32))
            new_state = jax.tree_util.tree_map(lambda a, b: jnp.where(done, a, b), state, new_state)
            hole = in_hole(x_next) & ~done
            hit = reached(x_next, goal, pos_tol, angle_tol) & ~done & ~hole
            if alg2:
                idx = jnp.where(done, idx, advance_waypoint(x_next[:2], wp, idx, waypoint_tol))
            out = (x_next, jnp.where(done, jnp.nan, u), info.best_cost, info.iterations, idx)
            carry = (x_next, new_state, idx, success | hit, failed | hole, pushes + (~done).astype(jnp.int32))
            return carry, out

        c0 = (start, state0, idx0, success0, failed0, jnp.asarray(0, jnp.int32))
        (_, _, _, success, failed, pushes), (xs, us, best, iters, idxs) = lax.scan(body, c0, jnp.arange(M))
        return EpisodeBatch(
            states=jnp.concatenate([start[None], xs], axis=0),
            actions=us,
            success=success,
            failed=failed,
            pushes=pushes,
            best_cost=best,
            iterations=iters,
            waypoint_index=jnp.concatenate([idx0[None], idxs], axis=0),
            waypoints=wp,
            path_sigma_sum=None if pinfo is None else pinfo.sigma_sum,
            path_initial_sigma_sum=None if pinfo is None else pinfo.initial_sigma_sum,
            path_iterations=None if pinfo is None else pinfo.iterations,
        )

    return episode


def make_episode_batch(world_step: Callable, planner: MPPI, max_pushes: int, **kwargs) -> Callable:
    """`batch(starts (E, dx), goals (E, dx), keys (E,), params, replay=None (E, M + 1, dx)) -> EpisodeBatch`:
    `make_episode` vmapped over episodes (params shared). Pure: jit it, or vmap it over a params axis."""
    episode = make_episode(world_step, planner, max_pushes, **kwargs)

    def batch(starts, goals, keys, params, replay=None):
        if replay is None:
            return jax.vmap(lambda s, g, k: episode(s, g, k, params))(starts, goals, keys)
        return jax.vmap(lambda s, g, k, r: episode(s, g, k, params, r))(starts, goals, keys, replay)

    return batch


@functools.lru_cache(maxsize=64)
def _compiled_batch(world_step, planner, max_pushes, kwargs_items, replay: bool):
    fn = make_episode_batch(world_step, planner, max_pushes, **dict(kwargs_items))
    if replay:
        return jax.jit(lambda s, g, k, p, r: fn(s, g, k, p, r))
    return jax.jit(lambda s, g, k, p: fn(s, g, k, p))


_EXECUTABLES: dict = {}


def _run_timed(jitted, args) -> tuple[object, float, float]:
    """Compile (once per function and argument shapes; cached) and run; returns (out, compile_s, run_s)."""
    sig = (id(jitted),) + tuple((a.shape, str(a.dtype)) for a in jax.tree_util.tree_leaves(args))
    compile_s = 0.0
    if sig not in _EXECUTABLES:
        t0 = time.perf_counter()
        _EXECUTABLES[sig] = (jitted, jitted.lower(*args).compile())
        compile_s = time.perf_counter() - t0
    exe = _EXECUTABLES[sig][1]
    t0 = time.perf_counter()
    out = jax.block_until_ready(exe(*args))
    return out, compile_s, time.perf_counter() - t0


def run_episodes(
    world_step: Callable,
    planner: MPPI,
    starts: Array,
    goals: Array,
    key: Array,
    max_pushes: int,
    *,
    params: MPPIParams | None = None,
    hole_fn: Callable | None = None,
    pos_tol: float = 0.25,
    angle_tol: float | None = None,
    uncertainty_fn: Callable | None = None,
    path_config: PathConfig | None = None,
    waypoint_tol: float = 0.3,
    table: PathConfig | tuple | None = None,
    measure_planning: bool = True,
) -> EpisodeResult:
    """Run E closed-loop episodes in one compiled call and time them.

    world_step(x (dx,), u (du,)) -> x' (dx,) pure and vmappable (the reality); planner: an `MPPI` over the
    model; starts, goals: (E, dx) poses (x m, y m, θ rad for the push task); key: PRNG key, split into one
    key per episode (`jax.random.split(key, E)`, so episode e equals `make_episode(...)(starts[e],
    goals[e], keys[e], params)` run alone); max_pushes M. params: `MPPIParams` (default the planner's).
    pos_tol (m) / angle_tol (rad or None = any heading): success tolerance. hole_fn(x) -> bool: failure.
    uncertainty_fn + path_config: Algorithm-2 mode (see module doc). table: ((x0, y0), (x1, y1)) bounds or a
    `PathConfig` whose lo/hi are used: starts and goals must lie on it (the path config's bounds are
    checked in any case). measure_planning: also time the decisions alone (see `EpisodeResult`).
    """
    if not isinstance(planner, MPPI):
        raise ValueError(f"planner must be an MPPI, got {type(planner).__name__}")
    dx = planner.config.state_dim
    starts = jnp.asarray(starts, jnp.float32)
    goals = jnp.asarray(goals, jnp.float32)
    for name, v in (("starts", starts), ("goals", goals)):
        if v.ndim != 2 or v.shape[1] != dx:
            raise ValueError(f"{name} must have shape (E, {dx}), got {v.shape}")
        if v.shape[0] == 0:
            raise ValueError(f"{name} must hold at least one episode, got shape {v.shape}")
        check_finite(name, v)
    if starts.shape != goals.shape:
        raise ValueError(f"starts and goals must have the same shape, got {starts.shape} and {goals.shape}")
    bounds = table if table is not None else path_config
    if bounds is not None:
        if not isinstance(bounds, PathConfig):
            (x0, y0), (x1, y1) = bounds
            bounds = PathConfig(lo=(x0, y0), hi=(x1, y1), margin=0.0)
        for name, v in (("starts", starts), ("goals", goals)):
            for e in range(v.shape[0]):
                check_in_bounds(f"{name}[{e}]", v[e, :2], bounds)
    params = planner.default_params() if params is None else params
    E = starts.shape[0]
    keys = jax.random.split(key, E)
    kwargs = dict(hole_fn=hole_fn, pos_tol=float(pos_tol), angle_tol=None if angle_tol is None else float(angle_tol),
                  uncertainty_fn=uncertainty_fn, path_config=path_config, waypoint_tol=float(waypoint_tol))
    items = tuple(sorted(kwargs.items()))
    make_episode(world_step, planner, max_pushes, **kwargs)  # validates the settings with clear errors
    fn = _compiled_batch(world_step, planner, max_pushes, items, False)
    out, compile_s, wall_s = _run_timed(fn, (starts, goals, keys, params))
    plan_s = float("nan")
    if measure_planning:
        rfn = _compiled_batch(world_step, planner, max_pushes, items, True)
        _, _, plan_s = _run_timed(rfn, (starts, goals, keys, params, out.states))
    return EpisodeResult(*out, compile_time_s=compile_s, wall_time_s=wall_s, planning_time_s=plan_s,
                         planning_time_per_push_s=plan_s / (E * max_pushes))


def summarize(result: EpisodeBatch | EpisodeResult) -> dict:
    """Rates and means over episodes as plain floats: success_rate, hole_rate, mean pushes over all
    episodes and over the successful ones (NaN if none), mean MPPI iterations per applied push."""
    success = np.asarray(result.success)
    failed = np.asarray(result.failed)
    pushes = np.asarray(result.pushes)
    iters = np.asarray(result.iterations, float)
    M = iters.shape[-1]
    applied = np.arange(M)[None, :] < pushes[:, None]
    return {
        "episodes": int(success.size),
        "success_rate": float(success.mean()),
        "hole_rate": float(failed.mean()),
        "mean_pushes": float(pushes.mean()),
        "mean_pushes_success": float(pushes[success].mean()) if success.any() else float("nan"),
        "mean_iterations_per_push": float(iters[applied].mean()) if applied.any() else float("nan"),
    }
