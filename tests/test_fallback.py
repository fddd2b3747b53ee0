"""Issue 30, class 1: no NaN action from a jitted planner. Invalid traced parameters, no finite sampled cost or a
non-finite state give the state's plan (the previous plan shifted, u_init before the first decision), flagged in
`info.fallback` (`mppi.core.FALLBACK_*`); the runner counts such steps and a sweep marks a bad row invalid.

Every planner of the family, on one small problem, one compiled `step_pure` per planner."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mppi import MPPIConfig, QuadraticTask, make_episode_batch, run_episodes, summarize
from mppi import core
from mppi.path import PathConfig, optimize_path_pure
from mppi.tune import make_planner, planner_classes

NAMES = tuple(planner_classes())  # mppi, kmppi, cem, icem, ps, smppi
HOLE = 50.0  # the model returns NaN from states with x[0] > HOLE: every sampled cost is NaN there
U_INIT = np.array([0.1, -0.2], np.float32)
GOAL = jnp.asarray([1.0, -0.5])
M = 6  # episode steps

# the example per planner: MPPI's family takes temperature = -1; the others their own knob
BAD = {"mppi": dict(temperature=-1.0), "kmppi": dict(temperature=-1.0), "smppi": dict(temperature=-1.0),
       "cem": dict(elite_fraction=-0.1), "icem": dict(elite_fraction=-0.1), "ps": dict(noise_std=-1.0)}
# a variant of my own per planner: 0, NaN or inf temperature, negative/NaN noise, NaN or out-of-range adapt, ...
VARIANT = {"mppi": dict(adapt=1.5), "kmppi": dict(adapt=float("nan")), "smppi": dict(temperature=float("inf")),
           "cem": dict(smoothing=1.0), "icem": dict(beta=-1.0), "ps": dict(noise_std=float("nan"))}


def model(x, u):
    """x' = x + u, NaN from a state past the hole (a model that breaks down)."""
    return jnp.where(x[0] > HOLE, jnp.nan, x + u)


def task() -> QuadraticTask:
    return QuadraticTask(state_dim=2, action_dim=2, u_min=(-0.5, -0.5), u_max=(0.5, 0.5), u_init=tuple(U_INIT),
                         q=(1.0, 1.0), r=(0.01, 0.01), reach_tol=0.15, position_dims=(0, 1),
                         position_bounds=((-5.0, -5.0), (100.0, 5.0)))


@pytest.fixture(scope="module")
def planners():
    """{name: (planner, jitted step_pure)}: T = 4 (KMPPI's 4 knots are every step)."""
    base = MPPIConfig(samples=16, horizon=4, iterations=2, noise_std=0.3)
    out = {}
    for name in NAMES:
        p = make_planner(name, model, task(), base)
        out[name] = (p, jax.jit(p.step_pure))
    return out


def bad_params(planner, changes):
    p = planner.default_params()
    return p._replace(**{k: jnp.full(jnp.shape(getattr(p, k)), v, jnp.float32) for k, v in changes.items()})


def held_action(planner, state):
    """The first control of the plan the state holds (what a fallback acts on)."""
    return np.asarray(planner.to_controls(planner.held_plan(state))[0]) if hasattr(planner, "held_plan") \
        else np.asarray(state.u[0])


def assert_fell_back(u, info, expected, code):
    u = np.asarray(u)
    assert np.all(np.isfinite(u))
    np.testing.assert_allclose(u, expected, rtol=0, atol=1e-6)
    np.testing.assert_array_equal(np.asarray(info.controls[0]), u)  # the plan acted on starts with the action
    assert int(info.fallback) == code
    assert np.isnan(float(info.best_cost))


@pytest.mark.parametrize("name", NAMES)
def test_bad_traced_params_give_u_init_then_the_shifted_previous_plan(planners, name):
    """The issue's example: a jitted step with the planner's bad knob acts on u_init before any decision, and on
    the previous decision's plan shifted by one step after one; eager `step` still refuses the params."""
    planner, step = planners[name]
    x = jnp.zeros(2)
    state = planner.init(jax.random.key(0), goal=GOAL)
    bad = bad_params(planner, BAD[name])
    u, _, info = step(state, x, bad)
    assert_fell_back(u, info, U_INIT, core.FALLBACK_PARAMS)

    u1, state1, info1 = step(state, x, planner.default_params())
    assert int(info1.fallback) == core.FALLBACK_NONE and np.all(np.isfinite(np.asarray(u1)))
    assert not np.allclose(np.asarray(u1), U_INIT)  # a real decision
    x1 = x + u1
    u2, state2, info2 = step(state1, x1, bad)
    # the previous plan shifted (SMPPI: its rates after the applied action, re-clipped, so from the state)
    expected = held_action(planner, state1) if name == "smppi" else np.asarray(info1.controls[1])
    assert_fell_back(u2, info2, expected, core.FALLBACK_PARAMS)
    u3, _, info3 = step(state2, x1 + u2, bad)  # and on: the plan advances a step per fallback
    assert_fell_back(u3, info3, held_action(planner, state2), core.FALLBACK_PARAMS)
    if name != "smppi":
        np.testing.assert_allclose(np.asarray(u3), np.asarray(info1.controls[2]), atol=1e-6)

    u4, _, info4 = step(state1, x1, bad_params(planner, VARIANT[name]))
    assert_fell_back(u4, info4, np.asarray(u2), core.FALLBACK_PARAMS)
    with pytest.raises(ValueError, match=next(iter(BAD[name]))):
        planner.step(state, x, bad)


@pytest.mark.parametrize("name", NAMES)
def test_no_finite_cost_or_a_nan_state_fall_back_with_their_own_codes(planners, name):
    """A model that returns NaN for every sample (a state past its hole) and a NaN state: the held plan, finite."""
    planner, step = planners[name]
    state = planner.init(jax.random.key(1), goal=GOAL)
    u, _, info = step(state, jnp.asarray([HOLE + 10.0, 0.0]), planner.default_params())
    assert_fell_back(u, info, U_INIT, core.FALLBACK_COSTS)
    assert np.all(np.asarray(info.best_history) >= core.BIG_COST / 2)  # every iteration's costs were NaN

    _, state1, info1 = step(state, jnp.zeros(2), planner.default_params())
    u, _, info = step(state1, jnp.asarray([jnp.nan, 0.0]), planner.default_params())
    assert_fell_back(u, info, held_action(planner, state1), core.FALLBACK_STATE)
    # the order of the reasons: bad params first
    _, _, info = step(state1, jnp.asarray([jnp.nan, 0.0]), bad_params(planner, BAD[name]))
    assert int(info.fallback) == core.FALLBACK_PARAMS


def test_the_codes_are_documented_in_one_table():
    codes = [core.FALLBACK_NONE, core.FALLBACK_PARAMS, core.FALLBACK_STATE, core.FALLBACK_COSTS, core.FALLBACK_PLAN]
    assert codes == list(range(5)) and core.FALLBACK_REASONS == ("none", "params", "state", "costs", "plan")
    ok, x, plan = jnp.asarray(True), jnp.zeros(2), jnp.zeros((3, 2))
    assert int(core.fallback_code(ok, x, jnp.float32(1.0), plan)) == core.FALLBACK_NONE
    assert int(core.fallback_code(ok, x, jnp.float32(-core.BIG_COST), plan)) == core.FALLBACK_COSTS  # a −inf won
    assert int(core.fallback_code(ok, x, jnp.float32(1.0), plan.at[2, 1].set(jnp.inf))) == core.FALLBACK_PLAN


def test_run_episodes_counts_fallback_steps_and_summarize_reports_them(planners):
    """Episode 0 starts past the model's hole (every decision falls back: it holds u_init), episode 1 plans
    normally to its goal; the world is the true integrator."""
    planner, _ = planners["mppi"]
    world = lambda x, u: x + u  # noqa: E731
    starts = jnp.asarray([[HOLE + 10.0, 0.0], [0.0, 0.0]])
    goals = jnp.asarray([[HOLE + 11.0, 0.0], [1.0, -0.5]])
    res = run_episodes(world, planner, starts, goals, jax.random.key(2), M, measure_planning=False)
    steps = np.asarray(res.steps)
    assert steps[0] == M and bool(res.success[1]) and not np.any(np.asarray(res.failed))
    np.testing.assert_array_equal(np.asarray(res.fallback_steps), [M, 0])
    np.testing.assert_array_equal(np.asarray(res.fallback[0]), [core.FALLBACK_COSTS] * M)
    np.testing.assert_array_equal(np.asarray(res.fallback[1]), 0)  # 0 after the end too
    np.testing.assert_allclose(np.asarray(res.actions[0]), np.tile(U_INIT, (M, 1)))
    assert np.all(np.isfinite(np.asarray(res.actions[1, :steps[1]])))
    s = summarize(res)
    assert s["fallback_steps"] == M and s["fallback_rate"] == pytest.approx(M / (M + steps[1]))


def test_a_sweep_row_with_a_bad_parameter_acts_finitely_and_is_marked_invalid(planners):
    """Through `mppi.search.episodes_fn` (the push sweep's function) and `evaluate`: λ = −1 in row 1 gives
    finite actions and invalid = 1 (its every decision fell back), row 0 plans as alone."""
    from mppi.search import episodes_fn, evaluate
    from train.experiments.sweeps import push_params

    planner, _ = planners["mppi"]
    world = lambda x, u: x + u  # noqa: E731
    batch = make_episode_batch(world, planner, M)
    starts, goals = jnp.zeros((2, 2)), jnp.asarray([[1.0, -0.5], [-1.0, 0.5]])
    keys = jax.random.split(jax.random.key(3), 2)
    params, cost = planner.default_params(), planner.default_cost()
    fn = episodes_fn(batch, params, cost, starts, goals, keys, push_params("mppi"), M)
    table = {"temperature": np.asarray([1.0, -1.0], np.float32)}
    m, _ = evaluate(fn, table, None)
    np.testing.assert_array_equal(m["invalid"], [0.0, 1.0])
    np.testing.assert_array_equal(m["fallback_rate"], [0.0, 1.0])
    assert m["success_rate"][0] == 1.0 and np.all(m["failure_rate"] == 0.0)

    p = jax.tree.map(lambda a: jnp.stack([a, a]), params)._replace(temperature=jnp.asarray(table["temperature"]))
    res = jax.jit(jax.vmap(batch, in_axes=(None, None, None, 0, None)))(starts, goals, keys, p, cost)
    applied = np.arange(M)[None, None, :] < np.asarray(res.steps)[..., None]
    assert np.all(np.isfinite(np.asarray(res.actions)[applied]))
    np.testing.assert_allclose(np.asarray(res.actions[1]), np.broadcast_to(U_INIT, (2, M, 2)))  # u_init held


def test_algorithm_2_keeps_finite_waypoints_when_sigma_is_nan():
    """Algorithm 2 makes waypoints, not actions: with σ NaN everywhere it returns the straight line (finite), so
    the planner that follows it gets finite goals."""
    cfg = PathConfig(waypoints=5, samples=8, iterations=3, lo=(-1.0, -1.0), hi=(1.0, 1.0), margin=0.0)
    wp, info = jax.jit(lambda k: optimize_path_pure(lambda p: jnp.full(p.shape[:-1], jnp.nan), jnp.asarray([-0.5, 0.0]),
                                                   jnp.asarray([0.5, 0.0]), cfg, k))(jax.random.key(0))
    np.testing.assert_allclose(np.asarray(wp), np.stack([np.linspace(-0.5, 0.5, 5), np.zeros(5)], axis=1), atol=1e-6)
