"""The task/planner split (issue 13): costs see traced parameters, a sweep over a task parameter equals
separate runs, the generic runner on a system whose position is not x[:2], the pytorch_mppi shorthand,
and Task / MPPIParams validation."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dynamics.protocol import Prediction
from mppi import MPPI, MPPIConfig, MPPIParams, PathConfig, QuadraticTask, Task, run_episodes, summarize
from mppi.runner import make_episode_batch
from mppi.search import evaluate

# ---------------------------------------------------------------------------------------------------
# A planar point whose state interleaves velocity and position: x = (vx, px, vy, py), u = (ux, uy) ∈ [-1, 1]²;
# one step moves the position by 0.3·u m and sets the velocity entries to u. x[:2] = (vx, px) is no position.
# ---------------------------------------------------------------------------------------------------
POS = (1, 3)
CENTER = jnp.array([5.0, 5.0])
STEP = 0.3
TABLE = ((0.0, 0.0), (10.0, 10.0))
M = 30  # steps per episode


def world4(x, u):
    u = jnp.clip(u, -1.0, 1.0)
    return jnp.stack([u[0], x[1] + STEP * u[0], u[1], x[3] + STEP * u[1]])


def sigma_xy(p):
    """σ over positions (..., 2): high over a disc of radius 1.2 m round (5, 5)."""
    d = jnp.linalg.norm(p - CENTER, axis=-1)
    return 0.02 + jax.nn.sigmoid((1.2 - d) / 0.15)


def position(x):
    return x[..., jnp.asarray(POS)]


def model4(x, u):
    """The world's mean with epistemic variance σ²/4 per entry, so that the task's σ (all dims) is sigma_xy."""
    var = jnp.full((4,), sigma_xy(position(x)) ** 2 / 4)
    return Prediction(world4(x, u), var, var)


def hazard4(x):
    return jnp.linalg.norm(position(x) - CENTER) < 0.6


TASK4 = QuadraticTask(state_dim=4, action_dim=2, u_min=(-1.0, -1.0), u_max=(1.0, 1.0), q=(0.0, 1.0, 0.0, 1.0),
                      r=(0.0, 0.0), gamma=20.0, position_dims=POS, reach_dims=POS, reach_tol=0.25, hazard=hazard4,
                      position_bounds=TABLE)
CFG4 = MPPIConfig(samples=64, horizon=6, iterations=4, temperature=1.0, noise_std=0.3)
# vx, vy < 0 at the starts: read as a position, x[:2] would lie off the table (and be refused)
STARTS = jnp.array([[-0.5, 3.0, -0.5, 5.0], [-0.2, 3.0, 0.3, 5.3], [-0.7, 5.0, -0.4, 3.0]])
GOALS = jnp.array([[0.0, 7.0, 0.0, 5.0], [0.0, 7.0, 0.0, 4.8], [0.0, 5.0, 0.0, 7.0]])  # the lines cross the hazard


@pytest.fixture(scope="module")
def planner4():
    return MPPI(model4, TASK4, CFG4)


def _cost(planner, **fields):
    return planner.default_cost()._replace(**{k: jnp.asarray(v, jnp.float32) for k, v in fields.items()})


@pytest.fixture(scope="module")
def alg1(planner4):
    """Algorithm 1 with γ = 20 and γ = 0 (one compiled batch: the cost parameters are its argument)."""
    run = lambda g: run_episodes(world4, planner4, STARTS, GOALS, jax.random.key(0), M,  # noqa: E731
                                 cost=_cost(planner4, gamma=g), measure_planning=False)
    return {20.0: run(20.0), 0.0: run(0.0), "planner": planner4}


# ----------------------------------------------------------------------------- (c) generic runner, Algorithm 1
def test_generic_runner_alg1_goes_round_the_hazard_on_positions_at_dims_1_3(alg1):
    res = alg1[20.0]
    assert np.all(np.asarray(res.success)) and not np.any(np.asarray(res.failed))
    for e in range(STARTS.shape[0]):
        n = int(res.steps[e])
        traj = np.asarray(res.states[e, : n + 1])[:, POS]
        assert np.min(np.linalg.norm(traj - np.asarray(CENTER), axis=-1)) > 0.6  # never in the hazard
        assert np.linalg.norm(traj[-1] - np.asarray(GOALS[e])[list(POS)]) <= 0.25  # success on dims (1, 3)
        assert n >= 4 / (STEP * np.sqrt(2))  # at least the straight-line distance at the fastest (diagonal) speed
        np.testing.assert_array_equal(np.asarray(res.states[e, n:]), np.broadcast_to(res.states[e, n], (M + 1 - n, 4)))
    s = summarize(res)
    assert s["success_rate"] == 1.0 and s["failure_rate"] == 0.0 and s["timeout_rate"] == 0.0


def test_generic_runner_alg1_without_uncertainty_cost_fails_in_the_hazard(alg1):
    res = alg1[0.0]
    assert np.all(np.asarray(res.failed)) and not np.any(np.asarray(res.success))
    for e in range(STARTS.shape[0]):
        n = int(res.steps[e])
        assert bool(hazard4(res.states[e, n])) and not any(bool(hazard4(s)) for s in res.states[e, :n])
    assert summarize(res)["failure_rate"] == 1.0
    # a plain number in the cost pytree runs too (the same compiled batch, the same episodes)
    plain = run_episodes(world4, alg1["planner"], STARTS, GOALS, jax.random.key(0), M,
                         cost=alg1["planner"].default_cost()._replace(gamma=0.0), measure_planning=False)
    np.testing.assert_array_equal(np.asarray(plain.states), np.asarray(res.states))


# ----------------------------------------------------------------------------- (c) generic runner, Algorithm 2
def test_generic_runner_alg2_paths_over_the_position_dims(planner4):
    path = PathConfig(waypoints=16, samples=32, iterations=30)  # bounds: the task's position_bounds
    res = run_episodes(world4, planner4, STARTS[:2], GOALS[:2], jax.random.key(1), M,
                       cost=_cost(planner4, gamma=1e3),  # the follower must ignore it (γ = 0)
                       uncertainty_fn=sigma_xy, path_config=path, measure_planning=False,
                       waypoint_tol=0.9)  # aim 2 waypoints ahead: the quadratic follower slows near its target
    assert np.all(np.asarray(res.success)) and not np.any(np.asarray(res.failed))
    assert np.all(np.asarray(res.path_sigma_sum) < 0.3 * np.asarray(res.path_initial_sigma_sum))
    wp = np.asarray(res.waypoints)
    np.testing.assert_allclose(wp[:, 0], np.asarray(STARTS[:2])[:, list(POS)], atol=1e-6)
    np.testing.assert_allclose(wp[:, -1], np.asarray(GOALS[:2])[:, list(POS)], atol=1e-6)
    assert np.all((wp >= 0.3 - 1e-6) & (wp <= 10.0 - 0.3 + 1e-6))  # inside the task's table less the margin
    idx = np.asarray(res.waypoint_index)
    assert np.all(np.diff(idx, axis=1) >= 0) and np.all(idx[:, -1] == path.waypoints - 1)
    for e in range(2):
        traj = np.asarray(res.states[e, : int(res.steps[e]) + 1])[:, POS]
        assert np.min(np.linalg.norm(traj - np.asarray(CENTER), axis=-1)) > 0.6


def test_runner_refuses_states_off_the_task_bounds_and_alg2_without_positions(planner4):
    key = jax.random.key(0)
    with pytest.raises(ValueError, match=r"goals\[1\] must lie within the bounds"):  # px = 12 at dim 1
        run_episodes(world4, planner4, STARTS, GOALS.at[1, 1].set(12.0), key, M)
    no_pos = MPPI(model4, dataclasses.replace(TASK4, position_dims=None, position_bounds=None), CFG4)
    with pytest.raises(ValueError, match="Algorithm 2 needs a task with position_dims"):
        run_episodes(world4, no_pos, STARTS, GOALS, key, M, uncertainty_fn=sigma_xy, path_config=PathConfig())


def test_non_finite_world_state_is_a_failure_and_plain_costs_run_in_the_runner():
    """A world that returns NaN past px = 3.5 fails the episode there; the task from plain callables (no
    success test, no hazard, no bounds) otherwise runs to its time-out. max_pushes is max_steps' alias."""

    def nan_world(x, u):
        x_next = world4(x, u)
        return jnp.where(x_next[1] > 3.5, jnp.nan, x_next)

    running = lambda x, u, s: (x[1] - 7.0) ** 2 + (x[3] - 5.0) ** 2  # noqa: E731
    planner = MPPI(world4, running, None, MPPIConfig(samples=16, horizon=3, iterations=3, noise_std=0.5),
                   state_dim=4, action_dim=2, u_min=(-1.0, -1.0), u_max=(1.0, 1.0))
    starts = jnp.array([[0.0, 3.0, 0.0, 5.0], [0.0, 1.0, 0.0, 5.0]])
    goals = jnp.zeros((2, 4))
    res = run_episodes(nan_world, planner, starts, goals, jax.random.key(0), max_pushes=6, measure_planning=False)
    np.testing.assert_array_equal(np.asarray(res.failed), [True, False])  # the second cannot pass 3.5 in 6 steps
    np.testing.assert_array_equal(np.asarray(res.success), [False, False])
    n = int(res.steps[0])
    assert 2 <= n <= 6 and np.all(np.isfinite(np.asarray(res.states[0, :n])))
    assert np.all(np.isnan(np.asarray(res.states[0, n:])))  # frozen at the failed state
    assert int(res.steps[1]) == 6 and np.all(np.isfinite(np.asarray(res.states[1])))
    s = summarize(res)
    assert s["failure_rate"] == 0.5 and s["timeout_rate"] == 0.5


# ----------------------------------------------------------------------------- (b) a sweep over a task parameter
def test_sweep_over_cost_gamma_equals_separate_runs_row_by_row(planner4, alg1):
    """`mppi.search.evaluate` vmaps one batch over CostParams.gamma (one compiled call); each row is that γ
    run alone by `run_episodes` with the same key (so the same episode keys)."""
    gammas = np.float32([20.0, 5.0, 0.0])
    batch = make_episode_batch(world4, planner4, M)
    keys = jax.random.split(jax.random.key(0), STARTS.shape[0])  # as run_episodes splits its key
    params, base = planner4.default_params(), planner4.default_cost()

    def fn(values, key_unused):
        res = batch(STARTS, GOALS, keys, params, base._replace(gamma=values["gamma"]))
        return {"success": res.success, "failed": res.failed, "steps": res.steps, "states": res.states}

    out, timing = evaluate(fn, {"gamma": gammas}, jax.random.key(0))
    assert timing["configs"] == 3
    for i, g in enumerate(gammas):
        alone = alg1.get(float(g)) or run_episodes(world4, planner4, STARTS, GOALS, jax.random.key(0), M,
                                                     cost=_cost(planner4, gamma=g), measure_planning=False)
        np.testing.assert_array_equal(out["success"][i], np.asarray(alone.success))
        np.testing.assert_array_equal(out["failed"][i], np.asarray(alone.failed))
        np.testing.assert_array_equal(out["steps"][i], np.asarray(alone.steps))
        # the extra vmap level changes XLA's fusion and float rounding (~1e-7), which the sampling-based
        # planner's selective weights amplify over the steps: trajectories agree to a few cm, outcomes exactly
        np.testing.assert_allclose(out["states"][i], np.asarray(alone.states), atol=0.05)
    assert out["success"][0].all() and out["failed"][2].all()  # the rows differ as γ says


# ----------------------------------------------------------------------------- (a) costs see traced parameters
@pytest.mark.parametrize("sigma_at", ["predicted", "input"])
def test_cost_gradients_wrt_cost_params_are_the_rollout_sums(sigma_at):
    """S = Σ_j γσ_j + eⱼᵀQeⱼ + uⱼᵀRuⱼ + e_TᵀQe_T is linear in γ, Q, R: ∂S/∂γ = Σ_j σ_j (σ at the predicted
    states x_1..x_T, or at the inputs x_0..x_{T-1}), ∂S/∂q_i = Σ_{j=1..T} e_{j,i}² + e_{T,i}², ∂S/∂r_i =
    Σ_j u_{j,i}², ∂S/∂goal = −2 q ⊙ (Σ_{j=1..T} e_j + e_T)."""
    planner = MPPI(model4, TASK4, dataclasses.replace(CFG4, sigma_at=sigma_at))
    x0 = jnp.array([0.0, 3.4, 0.0, 4.6])
    u = jnp.array([[1.0, 0.5], [0.8, 1.0], [0.2, 0.9], [-0.3, 0.7], [0.5, 0.5], [1.0, -0.2]])
    cost = _cost(planner, goal=[0.0, 7.0, 0.0, 5.0], gamma=3.0, q=[0.5, 1.0, 0.2, 2.0], r=[0.1, 0.3])
    grad = jax.jit(jax.grad(lambda c: planner.trajectory_cost_pure(x0, u, c, jax.random.key(0))))(cost)

    xs = [np.asarray(x0, np.float64)]
    for t in range(u.shape[0]):
        xs.append(np.asarray(world4(jnp.asarray(xs[-1], jnp.float32), u[t]), np.float64))
    xs = np.stack(xs)  # (T + 1, 4)
    sig = np.asarray(sigma_xy(jnp.asarray(xs[:, list(POS)], jnp.float32)), np.float64)
    sig_sum = sig[1:].sum() if sigma_at == "predicted" else sig[:-1].sum()
    e = xs[1:] - np.asarray(cost.goal, np.float64)
    q = np.asarray(cost.q, np.float64)
    np.testing.assert_allclose(float(grad.gamma), sig_sum, rtol=1e-5)
    np.testing.assert_allclose(np.asarray(grad.q), (e**2).sum(0) + e[-1] ** 2, rtol=1e-5)
    np.testing.assert_allclose(np.asarray(grad.r), (np.asarray(u, np.float64) ** 2).sum(0), rtol=1e-5)
    np.testing.assert_allclose(np.asarray(grad.goal), -2 * q * (e.sum(0) + e[-1]), rtol=1e-5, atol=1e-5)


def test_changing_q_and_goal_in_the_cost_pytree_acts_like_a_rebuilt_task(planner4):
    x = jnp.array([0.3, 3.0, -0.2, 4.0])
    goal = jnp.array([0.0, 6.0, 0.0, 8.0])
    q2 = (0.0, 1.0, 0.0, 4.0)
    key = jax.random.key(7)
    traced = planner4.init(key, cost=_cost(planner4, q=q2, gamma=0.0, goal=goal))
    rebuilt = MPPI(model4, dataclasses.replace(TASK4, q=q2, gamma=0.0), CFG4)
    u_traced, _, info_t = planner4.step(traced, x)
    u_rebuilt, _, info_r = rebuilt.step(rebuilt.init(key, goal=goal), x)
    np.testing.assert_allclose(np.asarray(u_traced), np.asarray(u_rebuilt), rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(float(info_t.best_cost), float(info_r.best_cost), rtol=1e-6)
    u_orig, _, _ = planner4.step(planner4.init(key, goal=jnp.array([0.0, 8.0, 0.0, 4.0])), x)  # other goal, q, γ
    assert np.max(np.abs(np.asarray(u_orig) - np.asarray(u_traced))) > 0.1  # the cost pytree matters


# ----------------------------------------------------------------------------- (d) the pytorch_mppi shorthand
def lin_model(x, u):
    nxt = x + 0.1 * jnp.concatenate([u, jnp.sin(u)])
    var = jnp.full((2,), 0.01 * (1.0 + x[0] ** 2))
    return Prediction(nxt, var, var)


def lin_running(x, u, sigma):
    return 0.5 * sigma + jnp.sum((x - 1.0) ** 2) + 0.01 * jnp.sum(u**2)


def lin_terminal(x):
    return jnp.sum((x - 1.0) ** 2)


@dataclasses.dataclass(frozen=True, eq=False)
class LinTask(Task):
    """The same problem as a Task subclass."""

    def running_cost(self, x, u, sigma, params):
        return lin_running(x, u, sigma)

    def terminal_cost(self, x, params):
        return lin_terminal(x)


def test_shorthand_gives_the_same_action_as_the_equivalent_task():
    cfg = MPPIConfig(samples=32, horizon=5, iterations=3, noise_std=0.4)
    fields = dict(state_dim=2, action_dim=1, u_min=(-1.0,), u_max=(1.0,))
    short = MPPI(lin_model, lin_running, lin_terminal, cfg, **fields)
    keyword = MPPI(lin_model, lin_running, config=cfg, terminal_cost=lin_terminal, **fields)
    sub = MPPI(lin_model, LinTask(**fields), cfg)
    quad = MPPI(lin_model, QuadraticTask(**fields, q=(1.0, 1.0), r=(0.01,), gamma=0.5), cfg)
    assert isinstance(short.task, Task) and short.task.u_max == (1.0,)
    x, key = jnp.array([0.2, -0.4]), jax.random.key(3)
    u_sub, _, info_sub = sub.step(sub.init(key), x)
    for p in (short, keyword):
        u, _, info = p.step(p.init(key), x)
        np.testing.assert_array_equal(np.asarray(u), np.asarray(u_sub))
        np.testing.assert_array_equal(np.asarray(info.controls), np.asarray(info_sub.controls))
    u_q, _, _ = quad.step(quad.init(key, goal=jnp.ones(2)), x)  # the same cost written as eq. 3.11 with goal 1
    np.testing.assert_allclose(np.asarray(u_q), np.asarray(u_sub), atol=1e-4)
    controls = info_sub.controls
    c_sub = float(sub.trajectory_cost(x, controls))
    assert float(short.trajectory_cost(x, controls)) == c_sub
    assert float(quad.trajectory_cost(x, controls, quad.default_cost(jnp.ones(2)))) == pytest.approx(c_sub, rel=1e-5)


# ----------------------------------------------------------------------------- (e) validation
@pytest.mark.parametrize(
    "fields, message",
    [
        (dict(state_dim=0, action_dim=1), "state_dim must be an int > 0, got 0"),
        (dict(state_dim=2, action_dim=1.0), "action_dim must be an int > 0"),
        (dict(state_dim=2, action_dim=1, u_min=(1.0,), u_max=(1.0,)), "u_min must be < u_max"),
        (dict(state_dim=2, action_dim=1, u_min=(2.0,), u_max=(1.0,)), "u_min must be < u_max"),
        (dict(state_dim=2, action_dim=2, u_min=(0.0,), u_max=(1.0, 1.0)), "u_min must have 2 entries"),
        (dict(state_dim=2, action_dim=1, u_max=(float("nan"),)), "u_max must be finite"),
        (dict(state_dim=2, action_dim=1, u_min=(0.0,), u_max=(1.0,), u_init=(2.0,)), "u_init must lie within"),
        (dict(state_dim=2, action_dim=1, periodic_actions=True), "periodic_actions needs finite u_min and u_max"),
        (dict(state_dim=2, action_dim=1, u_min=(0.0,), periodic_actions=True), "periodic_actions needs finite"),
        (dict(state_dim=3, action_dim=1, angle_dims=(3,)), r"angle_dims must be distinct indices in 0..2"),
        (dict(state_dim=3, action_dim=1, angle_dims=(1, 1)), "angle_dims must be distinct"),
        (dict(state_dim=3, action_dim=1, uncertainty_dims=()), "uncertainty_dims must not be empty"),
        (dict(state_dim=3, action_dim=1, uncertainty_dims=(-1,)), "uncertainty_dims must be distinct indices"),
        (dict(state_dim=3, action_dim=1, uncertainty="aleatoric"), "uncertainty must be one of"),
        (dict(state_dim=3, action_dim=1, position_dims=(0,)), "position_dims must name 2 state entries"),
        (dict(state_dim=3, action_dim=1, position_dims=(0, 3)), "position_dims must be distinct indices"),
        (dict(state_dim=3, action_dim=1, position_bounds=TABLE), "position_bounds needs position_dims"),
        (dict(state_dim=3, action_dim=1, position_dims=(0, 1), position_bounds=((0, 0), (0, 10))), "lo < hi"),
        (dict(state_dim=3, action_dim=1, position_dims=(0, 1), position_bounds=(0, 10)), "position_bounds must be"),
    ],
)
def test_task_refuses_bad_fields(fields, message):
    with pytest.raises(ValueError, match=message):
        Task(**fields)


@pytest.mark.parametrize(
    "fields, message",
    [
        (dict(gamma=-1.0), "gamma must be >= 0"),
        (dict(gamma=float("inf")), "gamma must be >= 0 and finite"),
        (dict(q=(1.0, -1.0, 0.0)), "q and r must be >= 0"),
        (dict(r=(-0.1,)), "q and r must be >= 0"),
        (dict(q=(1.0, 1.0)), "q must have 3 entries"),
        (dict(reach_dims=(3,)), "reach_dims must be distinct indices"),
        (dict(reach_tol=0.0), "reach_tol must be > 0"),
        (dict(hazard=1.0), "hazard must be callable"),
    ],
)
def test_quadratic_task_refuses_bad_fields(fields, message):
    with pytest.raises(ValueError, match=message):
        QuadraticTask(state_dim=3, action_dim=1, **fields)


def test_quadratic_task_defaults():
    t = QuadraticTask(state_dim=4, action_dim=2, position_dims=(3, 1))
    assert t.q == (1.0,) * 4 and t.r == (0.0, 0.0) and t.gamma == 0.0 and t.u_init == (0.0, 0.0)
    assert t.reach_dims == (3, 1)  # from position_dims
    assert QuadraticTask(state_dim=4, action_dim=1).reach_dims == (0, 1, 2, 3)  # no position: all entries
    assert Task(state_dim=1, action_dim=1, u_min=(0.0,), u_max=(1.0,)).u_init == (0.5,)  # the middle of the bounds
    assert Task(state_dim=1, action_dim=1, u_min=(0.2,)).u_init == (0.2,)  # the finite bound
    np.testing.assert_array_equal(np.asarray(t.position(jnp.arange(8.0).reshape(2, 4))), [[3.0, 1.0], [7.0, 5.0]])
    with pytest.raises(ValueError, match="has no position_dims"):
        Task(state_dim=2, action_dim=1).position(jnp.zeros(2))
    with pytest.raises(NotImplementedError, match="without_uncertainty"):
        Task(state_dim=2, action_dim=1).without_uncertainty(None)


def test_step_refuses_concrete_bad_planner_params(planner4):
    state = planner4.init(jax.random.key(0))
    x = STARTS[0]
    good = planner4.default_params()
    assert isinstance(good, MPPIParams) and good._fields == ("temperature", "adapt", "noise_std")
    for bad, message in (
        (good._replace(temperature=jnp.float32(-1.0)), r"MPPIParams.temperature \(the temperature λ\) must be > 0"),
        (good._replace(temperature=jnp.float32(0.0)), r"MPPIParams.temperature \(the temperature λ\) must be > 0"),
        (good._replace(noise_std=jnp.zeros(2)), r"MPPIParams.noise_std \(the std of the control noise\) must be > 0"),
        (good._replace(adapt=jnp.float32(1.5)), r"MPPIParams.adapt \(the temperature adaptation δ\) must be in \[0, 1\]"),
        (good._replace(temperature=jnp.float32(jnp.nan)), r"MPPIParams.temperature \(the temperature λ\) must be finite"),
    ):
        with pytest.raises(ValueError, match=message):
            planner4.step(state, x, bad)
        with pytest.raises(ValueError, match=message):
            planner4.init(jax.random.key(0), params=bad)
    with pytest.raises(ValueError, match=r"MPPIParams.temperature \(the temperature λ\) must be > 0"):
        run_episodes(world4, planner4, STARTS, GOALS, jax.random.key(0), M,
                     params=good._replace(temperature=jnp.float32(-1.0)))
