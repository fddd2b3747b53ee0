"""Closed-loop episode runner: batch equals one by one, holes (the task's hazard) end episodes, γ avoids them,
Algorithm 2 mode."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dynamics.protocol import Prediction
from mppi.mppi import MPPI, MPPIConfig
from mppi.path import PathConfig
from mppi.runner import advance_waypoint, make_episode, make_episode_batch, run_episodes, summarize
from mppi.task import QuadraticTask

CENTER = jnp.array([5.0, 5.0])
STEP = 0.3  # m per push


def world(x, u):
    """An analytic push: 0.3 m in direction 2πu (world frame); heading unchanged."""
    phi = 2 * jnp.pi * u[0]
    return x + jnp.stack([STEP * jnp.cos(phi), STEP * jnp.sin(phi), 0.0 * phi])


def sigma_at(xy):
    d = jnp.linalg.norm(xy - CENTER, axis=-1)
    return 0.02 + jax.nn.sigmoid((1.2 - d) / 0.15)


def model(x, u):
    """The world's mean, with σ high over a disc of radius 1.2 m around (5, 5)."""
    var = jnp.full((3,), sigma_at(x[:2]) ** 2)
    return Prediction(world(x, u), var, var)


def hole(x):
    return jnp.linalg.norm(x[:2] - CENTER) < 0.6


CFG = MPPIConfig(samples=64, horizon=6, iterations=4, temperature=1.0, noise_std=0.2)
# the push-like task: success within 0.25 m of the goal's position, the hole as the hazard, a 10 m table
TASK = QuadraticTask(state_dim=3, action_dim=1, u_init=(0.5,), angle_dims=(2,), q=(1.0, 1.0, 0.0), r=(0.0,),
                     gamma=20.0, position_dims=(0, 1), position_bounds=((0.0, 0.0), (10.0, 10.0)), reach_tol=0.25,
                     hazard=hole)
MAX_PUSHES = 30


@pytest.fixture(scope="module")
def planner():
    return MPPI(model, TASK, CFG)


def _gamma(planner, gamma):
    """The task's cost parameters with γ set (they are a traced argument of the runner)."""
    return planner.default_cost()._replace(gamma=jnp.float32(gamma))


@pytest.fixture(scope="module")
def episodes():
    # start/goal pairs whose straight line crosses the hole
    starts = jnp.array([[3.0, 5.0, 0.0], [3.0, 5.3, 0.0], [5.0, 3.0, 0.0]])
    goals = jnp.array([[7.0, 5.0, 0.0], [7.0, 4.8, 0.0], [5.0, 7.0, 0.0]])
    return starts, goals


@pytest.fixture(scope="module")
def averse(planner, episodes):
    starts, goals = episodes
    return run_episodes(world, planner, starts, goals, jax.random.key(0), MAX_PUSHES)


def test_batched_equals_episode_by_episode(planner, episodes, averse):
    starts, goals = episodes
    keys = jax.random.split(jax.random.key(0), starts.shape[0])
    one = jax.jit(make_episode(world, planner, MAX_PUSHES))
    for e in range(starts.shape[0]):
        single = one(starts[e], goals[e], keys[e], planner.default_params(), planner.default_cost())
        np.testing.assert_allclose(np.asarray(single.states), np.asarray(averse.states[e]), atol=1e-5)
        np.testing.assert_allclose(np.asarray(single.actions), np.asarray(averse.actions[e]), atol=1e-5)
        assert bool(single.success) == bool(averse.success[e]) and int(single.steps) == int(averse.steps[e])


def test_uncertainty_averse_episodes_go_round_the_hole(averse, episodes):
    _, goals = episodes
    assert np.all(np.asarray(averse.success)) and not np.any(np.asarray(averse.failed))
    for e in range(goals.shape[0]):
        n = int(averse.steps[e])
        traj = np.asarray(averse.states[e, : n + 1, :2])
        assert np.min(np.linalg.norm(traj - np.asarray(CENTER), axis=-1)) > 0.6
        assert np.linalg.norm(traj[-1] - np.asarray(goals[e, :2])) <= 0.25
        assert n >= 4 / STEP  # at least the straight-line distance
        # frozen after success, no actions recorded
        np.testing.assert_array_equal(np.asarray(averse.states[e, n:]), np.broadcast_to(averse.states[e, n], (MAX_PUSHES + 1 - n, 3)))
        assert np.all(np.isnan(np.asarray(averse.actions[e, n:]))) and not np.any(np.isnan(np.asarray(averse.actions[e, :n])))
    assert averse.compile_time_s > 0 and averse.wall_time_s > 0 and averse.planning_time_per_step_s > 0


def test_without_uncertainty_cost_episodes_fall_in_the_hole(planner, episodes):
    starts, goals = episodes
    res = run_episodes(world, planner, starts, goals, jax.random.key(0), MAX_PUSHES, cost=_gamma(planner, 0.0),
                       measure_planning=False)
    assert np.all(np.asarray(res.failed)) and not np.any(np.asarray(res.success))
    for e in range(starts.shape[0]):
        n = int(res.steps[e])
        assert bool(hole(res.states[e, n])) and not any(bool(hole(s)) for s in res.states[e, :n])
    s = summarize(res)
    assert s["failure_rate"] == 1.0 and s["success_rate"] == 0.0 and s["timeout_rate"] == 0.0


def test_params_axis_vmaps_into_one_call_equal_to_separate_runs(planner, episodes, averse):
    # the sweep contract (issue 6): one compiled call over a γ axis gives each γ's own episodes
    starts, goals = episodes
    batch = make_episode_batch(world, planner, MAX_PUSHES)
    c = planner.default_cost()
    stacked = jax.tree_util.tree_map(lambda a: jnp.stack([a, a]), c)._replace(gamma=jnp.array([20.0, 0.0]))
    keys = jax.random.split(jax.random.key(0), starts.shape[0])
    out = jax.jit(jax.vmap(batch, in_axes=(None, None, None, None, 0)))(starts, goals, keys, planner.default_params(),
                                                                        stacked)
    # the extra vmap level changes XLA's fusion and float rounding (~1e-7), which the sampling-based
    # planner's selective weights amplify over the pushes: trajectories agree to a few cm, outcomes exactly
    np.testing.assert_allclose(np.asarray(out.states[0]), np.asarray(averse.states), atol=0.05)
    np.testing.assert_array_equal(np.asarray(out.success[0]), np.asarray(averse.success))
    np.testing.assert_array_equal(np.asarray(out.steps[0]), np.asarray(averse.steps))
    assert np.all(np.asarray(out.failed[1]))  # γ = 0: into the hole


def test_algorithm_2_follows_a_low_uncertainty_path(planner, episodes):
    starts, goals = episodes
    path = PathConfig(waypoints=16, samples=32, iterations=30)
    cost = _gamma(planner, 1e3)  # the follower must ignore it (γ = 0); the path's bounds are the task's table
    res = run_episodes(world, planner, starts[:2], goals[:2], jax.random.key(1), MAX_PUSHES, cost=cost,
                       uncertainty_fn=sigma_at, path_config=path, measure_planning=False)
    assert np.all(np.asarray(res.success))
    assert np.all(np.asarray(res.path_sigma_sum) < 0.3 * np.asarray(res.path_initial_sigma_sum))
    idx = np.asarray(res.waypoint_index)
    assert np.all(np.diff(idx, axis=1) >= 0) and np.all(idx[:, -1] == path.waypoints - 1)
    wp = np.asarray(res.waypoints)
    np.testing.assert_allclose(wp[:, 0], np.asarray(starts[:2, :2]), atol=1e-6)
    np.testing.assert_allclose(wp[:, -1], np.asarray(goals[:2, :2]), atol=1e-6)


def test_start_in_hole_fails_at_once_and_start_at_goal_succeeds(planner):
    # three episodes and MAX_PUSHES, so that the compiled batch of the γ = 0 test is reused
    starts = jnp.array([[5.0, 5.0, 0.0], [2.0, 2.0, 0.0], [2.0, 8.0, 0.0]])
    goals = jnp.array([[8.0, 8.0, 0.0], [2.1, 2.0, 0.0], [2.0, 7.0, 0.0]])
    res = run_episodes(world, planner, starts, goals, jax.random.key(0), MAX_PUSHES, measure_planning=False)
    np.testing.assert_array_equal(np.asarray(res.failed), [True, False, False])
    np.testing.assert_array_equal(np.asarray(res.success), [False, True, True])
    assert int(res.steps[0]) == 0 and int(res.steps[1]) == 0 and 3 <= int(res.steps[2]) <= 6


def test_reached_and_waypoint_advance():
    g = jnp.array([1.0, 1.0, 0.0])
    pose = dict(state_dim=3, action_dim=1, angle_dims=(2,), reach_tol=0.2)
    position_only = QuadraticTask(**pose, position_dims=(0, 1))  # reach_dims default: the position
    with_heading = QuadraticTask(**pose, reach_dims=(0, 1, 2))
    assert position_only.reach_dims == (0, 1)
    assert bool(position_only.reached(jnp.array([1.1, 1.1, 3.0]), g))
    assert not bool(with_heading.reached(jnp.array([1.1, 1.1, 3.0]), g))
    assert bool(with_heading.reached(jnp.array([1.0, 1.0, -3.1]), jnp.array([1.0, 1.0, 3.1])))  # wrapped
    wp = jnp.stack([jnp.linspace(0, 3, 7), jnp.zeros(7)], -1)  # every 0.5 m
    assert int(advance_waypoint(jnp.array([1.05, 0.0]), wp, jnp.int32(0), 0.3)) == 3  # past 0.5 and 1.0
    assert int(advance_waypoint(jnp.array([0.0, 0.0]), wp, jnp.int32(4), 0.3)) == 4  # never back
    assert int(advance_waypoint(jnp.array([3.0, 0.0]), wp, jnp.int32(5), 0.3)) == 6  # never past the last


def test_bad_input_fails_clearly(planner, episodes):
    starts, goals = episodes
    key = jax.random.key(0)
    with pytest.raises(ValueError, match="starts and goals must have the same shape"):
        run_episodes(world, planner, starts, goals[:2], key, 5)
    with pytest.raises(ValueError, match=r"goals\[0\] must lie within the bounds"):  # the task's table
        run_episodes(world, planner, starts, goals.at[0, 0].set(12.0), key, 5)
    with pytest.raises(ValueError, match="starts must be finite"):
        run_episodes(world, planner, starts.at[1, 1].set(jnp.nan), goals, key, 5)
    with pytest.raises(ValueError, match=r"starts must have shape \(E, 3\)"):
        run_episodes(world, planner, starts[:, :2], goals[:, :2], key, 5)
    with pytest.raises(ValueError, match="max_steps must be an int > 0"):
        run_episodes(world, planner, starts, goals, key, 0)
    with pytest.raises(ValueError, match="max_steps must be an int > 0"):
        run_episodes(world, planner, starts, goals, key, max_pushes=0)  # the alias
    with pytest.raises(ValueError, match="not both"):
        run_episodes(world, planner, starts, goals, key, 5, max_pushes=6)
    with pytest.raises(ValueError, match="needs both"):
        run_episodes(world, planner, starts, goals, key, 5, uncertainty_fn=sigma_at)


def test_run_episodes_tells_its_log_where_it_is_and_the_log_changes_nothing(planner, episodes, averse):
    """Issue 31: a long batch of episodes says when it compiles, runs and replays (a line before and after each)."""
    starts, goals = episodes
    lines = []
    res = run_episodes(world, planner, starts, goals, jax.random.key(0), MAX_PUSHES, log=lines.append)
    assert [line.split(":")[0] for line in lines] == ["3 episodes"] * 3 + ["their decisions replayed (the planning time)"] * 3
    assert lines[0].endswith("compiling ...") and "compiled in" in lines[1] and "ran in" in lines[2]
    np.testing.assert_array_equal(np.asarray(res.states), np.asarray(averse.states))
