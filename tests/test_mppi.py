"""MPPI (Algorithm 1) and the quadratic task's costs: against LQR, eq. 3.7/3.13, bounds, shift, sampling, bad input."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg
import scipy.special

from dynamics.protocol import Prediction
from mppi.costs import pose_error, uncertainty, wrap_angle
from mppi.mppi import MPPI, MPPIConfig, MPPIState, adapt_temperature, sample_weights
from mppi.task import CostParams, QuadraticTask, Task

# ----------------------------------------------------------------------------- linear system + LQR oracle
A = np.array([[1.0, 0.1], [0.0, 1.0]])  # double integrator, Δt = 0.1
B = np.array([[0.0], [0.1]])
Q = np.diag([1.0, 0.1])
R = np.array([[0.01]])
T_LQR = 15
LIN = dict(state_dim=2, action_dim=1)  # the shorthand's task fields: unbounded actions, u_init 0


def lin_model(x, u):
    return jnp.asarray(A, jnp.float32) @ x + jnp.asarray(B, jnp.float32) @ u


def lin_running(x, u, sigma):
    return x @ jnp.asarray(Q, jnp.float32) @ x + u @ jnp.asarray(R, jnp.float32) @ u


def lin_terminal(x):
    return x @ jnp.asarray(Q, jnp.float32) @ x


def exact_sequence(x0: np.ndarray, T: int) -> np.ndarray:
    """Minimiser of Σ_{j=1..T} x_jᵀQx_j + u_{j-1}ᵀRu_{j-1} + x_TᵀQx_T by solving the normal equations."""
    F = np.zeros((2 * T, T))
    G = np.zeros((2 * T, 2))
    for j in range(T):
        G[2 * j : 2 * j + 2] = np.linalg.matrix_power(A, j + 1)
        for i in range(j + 1):
            F[2 * j : 2 * j + 2, i] = (np.linalg.matrix_power(A, j - i) @ B)[:, 0]
    W = np.kron(np.eye(T), Q)
    W[-2:, -2:] += Q
    H = F.T @ W @ F + np.kron(np.eye(T), R)
    return -np.linalg.solve(H, F.T @ W @ G @ x0)


@pytest.fixture(scope="module")
def lqr_planner():
    cfg = MPPIConfig(samples=512, horizon=T_LQR, iterations=30, temperature=0.01, adapt=0.0, noise_std=1.0)
    return MPPI(lin_model, lin_running, lin_terminal, cfg, **LIN)


def test_converges_to_lqr_action(lqr_planner):
    x0 = np.array([1.0, 0.0])
    P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    u_lqr = float(-(K @ x0)[0])
    u_exact = exact_sequence(x0, T_LQR)
    assert abs(u_exact[0] - u_lqr) < 0.01 * abs(u_lqr)  # a 15-step horizon is long enough for this system
    u, _, info = lqr_planner.step(lqr_planner.init(jax.random.key(0)), x0)
    assert abs(float(u[0]) - u_lqr) < 0.06 * abs(u_lqr)
    # and its cost is within 1% of the optimum's
    opt_cost = float(lqr_planner.trajectory_cost(x0, u_exact[:, None]))
    got_cost = float(lqr_planner.trajectory_cost(x0, info.controls))
    assert opt_cost <= got_cost < 1.01 * opt_cost


# ----------------------------------------------------------------------------------------- eq. 3.7 weights
def test_weights_finite_for_costs_spread_over_1e6():
    rng = np.random.default_rng(0)
    S = np.sort(rng.uniform(0.0, 1e6, 1024)).astype(np.float32) + 3e5
    for lam in (1e-3, 1.0, 1e3, 1e6):
        w = np.asarray(sample_weights(jnp.asarray(S), lam))
        assert np.all(np.isfinite(w)) and abs(w.sum() - 1.0) < 1e-5
        np.testing.assert_allclose(w, scipy.special.softmax(-S.astype(np.float64) / lam), atol=1e-6)


def test_planner_finite_when_sample_costs_spread_over_1e6():
    cfg = MPPIConfig(samples=64, horizon=4, iterations=3, temperature=1.0, noise_std=50.0)
    planner = MPPI(lin_model, lambda x, u, s: 1e3 * jnp.sum(u * u), None, cfg, **LIN)  # costs ~ 1e3 · 50² · 4 ≈ 1e7
    u, state, info = planner.step(planner.init(jax.random.key(1)), jnp.array([1.0, 0.0]))
    assert float(info.best_history[0]) < 1e5 and float(info.mean_cost) > 1e6
    assert np.all(np.isfinite(np.asarray(u))) and np.all(np.isfinite(np.asarray(state.u)))


# ------------------------------------------------------------------------------------------ eq. 3.13 rule
def test_temperature_rule_on_scripted_costs():
    costs = [10.0, 8.0, 8.0, 9.0, 3.0, 3.5]
    lam, delta = 2.0, 0.25
    got = [lam]
    for prev, best in zip(costs[:-1], costs[1:]):
        lam = float(adapt_temperature(jnp.float32(lam), jnp.float32(best), jnp.float32(prev), delta))
        got.append(lam)
    # fell, same, rose, fell, rose -> ×0.75, ×1.25, ×1.25, ×0.75, ×1.25
    expected = [2.0, 1.5, 1.875, 2.34375, 1.7578125, 2.197265625]
    np.testing.assert_allclose(got, expected, rtol=1e-6)


def test_planner_temperature_follows_its_own_best_costs(lqr_planner):
    cfg = MPPIConfig(**{**lqr_planner.config.__dict__, "iterations": 12, "adapt": 0.3, "temperature": 0.5,
                        "noise_std": 0.5, "samples": 32})
    planner = MPPI(lin_model, lin_running, lin_terminal, cfg, **LIN)
    _, state, info = planner.step(planner.init(jax.random.key(3)), jnp.array([1.0, -0.5]))
    best = np.asarray(info.best_history, np.float64)
    lam = [0.5]
    for p in range(1, len(best)):
        lam.append(lam[-1] * (0.7 if best[p] < best[p - 1] else 1.3))
    np.testing.assert_allclose(np.asarray(info.temperature_history), lam, rtol=1e-5)
    assert np.any(np.diff(best) < 0) and float(state.temperature) == pytest.approx(lam[-1], rel=1e-5)


def test_early_stop_after_patience_on_flat_cost():
    cfg = MPPIConfig(samples=16, horizon=3, iterations=20, patience=3)
    planner = MPPI(lin_model, lambda x, u, s: jnp.float32(7.0), None, cfg, **LIN)  # every sample costs the same
    _, _, info = planner.step(planner.init(jax.random.key(0)), jnp.array([0.0, 0.0]))
    assert int(info.iterations) == 4  # iteration 1, then 3 without change
    hist = np.asarray(info.best_history)
    assert np.allclose(hist[:4], 3 * 7.0) and np.all(np.isnan(hist[4:]))  # T = 3 steps of 7


# ------------------------------------------------------------------------------------- bounds, shift, key
@pytest.fixture(scope="module")
def bounded_planner():
    cfg = MPPIConfig(samples=64, horizon=6, iterations=5, noise_std=0.3, temperature=0.1)
    # the cost wants u = 5, far above the bound
    return MPPI(lin_model, lambda x, u, s: jnp.sum((u - 5.0) ** 2), None, cfg, **LIN, u_min=(0.2,), u_max=(0.6,),
                u_init=(0.4,))


def test_bounds_respected(bounded_planner):
    state = bounded_planner.init(jax.random.key(0))
    x = jnp.array([0.0, 0.0])
    for _ in range(3):
        u, state, info = bounded_planner.step(state, x)
        ctrl = np.asarray(info.controls)
        assert np.all(ctrl >= 0.2 - 1e-6) and np.all(ctrl <= 0.6 + 1e-6)
    assert float(u[0]) > 0.55  # pressed against the upper bound


def test_periodic_actions_wrap_round_instead_of_clipping():
    # the cost wants u = 0.95; from u = 0.05 the short way is down through 0, which clipping cannot take
    cfg = MPPIConfig(samples=64, horizon=3, iterations=8, noise_std=0.1, temperature=0.01)
    bounds = dict(LIN, u_min=(0.0,), u_max=(1.0,), u_init=(0.05,))

    def circular(x, u, s):
        d = jnp.mod(u - 0.95 + 0.5, 1.0) - 0.5  # distance on the circle of circumference 1
        return jnp.sum(d * d)

    planner = MPPI(lin_model, circular, None, cfg, **bounds, periodic_actions=True)
    clipped = MPPI(lin_model, circular, None, cfg, **bounds, periodic_actions=False)
    x = jnp.zeros(2)
    _, _, info = planner.step(planner.init(jax.random.key(0)), x)
    _, _, info_c = clipped.step(clipped.init(jax.random.key(0)), x)
    ctrl = np.asarray(info.controls)
    assert np.all(ctrl >= 0.0) and np.all(ctrl < 1.0)
    assert np.all(np.abs(ctrl - 0.95) < 0.03)
    assert np.all(np.asarray(info_c.controls) < 0.2)  # clipped: stuck near the lower bound
    np.testing.assert_allclose(np.asarray(planner.wrap(jnp.array([[1.0], [-0.25], [2.5]]))), [[0.0], [0.75], [0.5]])


def test_shift_warm_start(bounded_planner):
    state = bounded_planner.init(jax.random.key(0), u_nominal=jnp.linspace(0.2, 0.6, 6)[:, None])
    u, new_state, info = bounded_planner.step(state, jnp.array([0.0, 0.0]))
    np.testing.assert_array_equal(np.asarray(u), np.asarray(info.controls[0]))
    np.testing.assert_array_equal(np.asarray(new_state.u[:-1]), np.asarray(info.controls[1:]))
    np.testing.assert_array_equal(np.asarray(new_state.u[-1]), np.float32([0.4]))


def test_same_key_same_plan_other_key_other_plan(bounded_planner):
    x = jnp.array([0.3, 0.1])
    a = bounded_planner.step(bounded_planner.init(jax.random.key(5)), x)
    b = bounded_planner.step(bounded_planner.init(jax.random.key(5)), x)
    c = bounded_planner.step(bounded_planner.init(jax.random.key(6)), x)
    np.testing.assert_array_equal(np.asarray(a[2].controls), np.asarray(b[2].controls))
    assert not np.array_equal(np.asarray(a[2].controls), np.asarray(c[2].controls))


def test_nominal_sample_bounds_the_best_cost(bounded_planner):
    state = bounded_planner.init(jax.random.key(2), u_nominal=jnp.full((6, 1), 0.6))  # already optimal
    x = jnp.array([0.0, 0.0])
    _, _, info = bounded_planner.step(state, x)
    nominal = float(bounded_planner.trajectory_cost(x, state.u))
    assert float(info.best_history[0]) <= nominal + 1e-4


# ------------------------------------------------------------------------------------- trajectory sampling
def test_trajectory_sampling_costs_match_the_expected_cost():
    # x' = x + u + N(0, s²): E[Σ_j x_j²] = Σ_j (x0 + Σ u)² + j·s², for Gaussian sampling and a sample_fn
    s = 0.5

    def model(x, u):
        return Prediction(x + u, jnp.full_like(x, s * s), jnp.zeros_like(x))

    def sample_fn(key, x, u):
        return x + u + s * jax.random.normal(key, x.shape)

    T = 4
    v = jnp.array([[[0.3], [0.2], [-0.1], [0.4]]])  # (1, T, 1)
    means = 1.0 + np.cumsum(np.asarray(v[0, :, 0]))
    expected = float(np.sum(means**2 + s * s * np.arange(1, T + 1)))
    run = lambda x, u, sig: jnp.sum(x * x)  # noqa: E731
    for fn in (None, sample_fn):
        cfg = MPPIConfig(samples=2, horizon=T, rollouts=20000)
        planner = MPPI(model, run, None, cfg, sample_fn=fn, state_dim=1, action_dim=1)
        ctx = planner.default_cost()
        costs = jax.jit(planner.rollout_costs)
        S = float(costs(jnp.array([1.0]), v, ctx, jax.random.key(0), 0.0)[0])
        assert S == pytest.approx(expected, rel=0.02)
        # risk-averse cost adds β × the std over rollouts (> 0 for a noisy model)
        S_risk = float(costs(jnp.array([1.0]), v, ctx, jax.random.key(0), 1.0)[0])
        assert S_risk > S + 0.5


def test_sampled_rollouts_share_their_draws_across_sequences():
    # common random numbers: equal sequences get equal sampled costs (independent draws would differ)
    def model(x, u):
        return Prediction(x + u, jnp.ones_like(x), jnp.zeros_like(x))

    cfg = MPPIConfig(samples=2, horizon=3, rollouts=4)
    planner = MPPI(model, lambda x, u, s: jnp.sum(x * x), None, cfg, state_dim=1, action_dim=1)
    ctx = planner.default_cost()
    v = jnp.array([[[0.2], [0.2], [0.2]], [[0.2], [0.2], [0.2]], [[-0.3], [-0.3], [-0.3]]])
    costs = jax.jit(planner.rollout_costs)
    S = np.asarray(costs(jnp.array([1.0]), v, ctx, jax.random.key(3), 0.0))
    other = np.asarray(costs(jnp.array([1.0]), v, ctx, jax.random.key(4), 0.0))
    assert S[0] == S[1] and S[0] != S[2]
    assert other[0] != S[0]  # the costs are sampled: another key, other draws


# ------------------------------------------------------------------------------------------ differentiable
def test_gradient_through_fixed_iteration_decision():
    cfg = MPPIConfig(samples=32, horizon=5, iterations=3, temperature=1.0, adapt=0.1, noise_std=0.5)
    planner = MPPI(lin_model, lin_running, lin_terminal, cfg, **LIN)
    state = planner.init(jax.random.key(0))
    x = jnp.array([1.0, 0.0])

    def outcome(lam):
        params = planner.default_params()._replace(temperature=lam)
        _, _, info = planner.step_pure(state, x, params)
        return planner.trajectory_cost_pure(x, info.controls, state.cost, jax.random.key(0))

    value_and_grad = jax.jit(jax.value_and_grad(outcome))
    g = float(value_and_grad(jnp.float32(1.0))[1])
    h = 1e-2
    fd = (float(value_and_grad(jnp.float32(1.0 + h))[0]) - float(value_and_grad(jnp.float32(1.0 - h))[0])) / (2 * h)
    assert math.isfinite(g) and g != 0.0
    assert g == pytest.approx(fd, rel=0.05, abs=1e-3)


# -------------------------------------------------------------------------------------------------- costs
def test_quadratic_task_cost_is_eq_3_11_and_3_12():
    goal = jnp.array([6.5, 0.5, 0.0])
    x = jnp.array([5.0, 2.5, 3.0])
    u = jnp.array([0.4])
    task = QuadraticTask(state_dim=3, action_dim=1, angle_dims=(2,), q=(1.0, 2.0, 0.5), r=(0.17,), gamma=115.0)
    params = task.default_params()._replace(goal=goal)
    assert isinstance(params, CostParams)
    e = np.array([-1.5, 2.0, 3.0])
    quad = 1.0 * e[0] ** 2 + 2.0 * e[1] ** 2 + 0.5 * e[2] ** 2
    assert float(task.running_cost(x, u, jnp.float32(0.2), params)) == pytest.approx(115 * 0.2 + quad + 0.17 * 0.16, rel=1e-5)
    assert float(task.terminal_cost(x, params)) == pytest.approx(quad, rel=1e-5)
    # the costs read goal, γ and the weights from the traced parameters (here Q scaled by 2), not the fields
    p2 = params._replace(q=2.0 * params.q)
    assert float(task.running_cost(x, u, jnp.float32(0.2), p2)) == pytest.approx(115 * 0.2 + 2 * quad + 0.17 * 0.16, rel=1e-5)
    assert float(task.terminal_cost(x, p2)) == pytest.approx(2 * quad, rel=1e-5)


def test_heading_error_wraps():
    e = pose_error(jnp.array([0.0, 0.0, -math.pi + 0.1]), jnp.array([0.0, 0.0, math.pi - 0.1]), angle_dims=(2,))
    assert float(e[2]) == pytest.approx(0.2, abs=1e-5)
    # no angle entries by default (a generic state): the error is the plain difference
    e = pose_error(jnp.array([0.0, 0.0, -math.pi + 0.1]), jnp.array([0.0, 0.0, math.pi - 0.1]))
    assert float(e[2]) == pytest.approx(-2 * math.pi + 0.2, abs=1e-5)
    assert float(wrap_angle(jnp.float32(3 * math.pi / 2))) == pytest.approx(-math.pi / 2, abs=1e-5)


def test_uncertainty_reductions():
    pred = Prediction(jnp.zeros(3), jnp.array([0.04, 0.05, 0.5]), jnp.array([0.01, 0.03, 0.2]))
    assert float(uncertainty(pred)) == pytest.approx(math.sqrt(0.24), rel=1e-6)
    assert float(uncertainty(pred, "total")) == pytest.approx(math.sqrt(0.59), rel=1e-6)
    assert float(uncertainty(pred, "epistemic", dims=(0, 1))) == pytest.approx(math.sqrt(0.04), rel=1e-6)
    with pytest.raises(ValueError, match="kind"):
        uncertainty(pred, "aleatoric")


def _half_line_planner(sigma_at: str, horizon: int) -> MPPI:
    """A point that moves by u; the model is uncertain (σ = 1) at x > 0, certain at x <= 0."""

    def model(x, u):
        sig2 = jnp.where(x > 0.0, 1.0, 0.0)
        return Prediction(x + u, sig2, sig2)

    cfg = MPPIConfig(samples=256, horizon=horizon, iterations=10, noise_std=0.5, temperature=0.1, sigma_at=sigma_at)
    task = QuadraticTask(state_dim=1, action_dim=1, q=(1.0,), r=(0.0,), gamma=0.0, u_min=(-1.0,), u_max=(1.0,),
                         u_init=(0.0,))
    return MPPI(model, task, cfg)


def _with_gamma(state, gamma):
    """The planner state with the task's traced γ set (the cost parameters live in the state)."""
    return state._replace(cost=state.cost._replace(gamma=jnp.float32(gamma)))


def test_gamma_steers_plans_away_from_uncertainty():
    # with γ = 0 the plan goes straight to the goal at +1; with γ > 0 it stays on the known side
    planner = _half_line_planner("predicted", 3)
    state = planner.init(jax.random.key(0), goal=jnp.array([1.0]))
    u0, _, _ = planner.step(state, jnp.array([-0.5]))
    u1, _, _ = planner.step(_with_gamma(state, 10.0), jnp.array([-0.5]))
    assert float(-0.5 + u0[0]) > 0.3  # crosses into x > 0
    assert float(-0.5 + u1[0]) <= 0.0  # stays on the known side


def test_sigma_at_predicted_state_sees_the_region_one_step_earlier():
    # one-step horizon from x = -0.5: "predicted" charges σ at x_1 and stops short of x > 0; "input"
    # charges σ at x_0 (the same for every sample) and walks in
    for sigma_at, crosses in (("predicted", False), ("input", True)):
        planner = _half_line_planner(sigma_at, 1)
        state = _with_gamma(planner.init(jax.random.key(0), goal=jnp.array([1.0])), 10.0)
        u, _, _ = planner.step(state, jnp.array([-0.5]))
        assert (float(-0.5 + u[0]) > 0.3) == crosses, sigma_at


# ---------------------------------------------------------------------------------------------- bad input
def test_bad_config_values_fail_clearly():
    with pytest.raises(ValueError, match=r"samples must be an int > 0 \(at most 2147483647\), got 0"):
        MPPIConfig(samples=0)
    with pytest.raises(ValueError, match="horizon"):
        MPPIConfig(horizon=-1)
    with pytest.raises(ValueError, match="adapt"):
        MPPIConfig(adapt=1.5)
    with pytest.raises(ValueError, match="temperature"):
        MPPIConfig(temperature=0.0)
    with pytest.raises(ValueError, match="u_min must be < u_max"):  # bounds are the task's now
        Task(state_dim=3, action_dim=1, u_min=(1.0,), u_max=(0.0,))
    with pytest.raises(ValueError, match="q must have 3 entries"):  # and so are the cost weights
        QuadraticTask(state_dim=3, action_dim=1, q=(1.0, 1.0))
    with pytest.raises(ValueError, match="noise_std"):
        MPPIConfig(noise_std=-0.1)


def test_bad_inputs_fail_clearly(bounded_planner):
    state = bounded_planner.init(jax.random.key(0))
    with pytest.raises(ValueError, match="x must be finite"):
        bounded_planner.step(state, jnp.array([jnp.nan, 0.0]))
    with pytest.raises(ValueError, match=r"x must have shape \(\.\.\., 2\)"):
        bounded_planner.step(state, jnp.zeros(3))
    with pytest.raises(ValueError, match="u_nominal must have shape"):
        bounded_planner.init(jax.random.key(0), u_nominal=jnp.zeros((5, 1)))
    with pytest.raises(ValueError, match="goal must have shape"):
        bounded_planner.init(jax.random.key(0), goal=jnp.zeros(3))
    with pytest.raises(ValueError, match="state must be MPPIState"):
        bounded_planner.step(tuple(state), jnp.zeros(2))
    # the pytorch_mppi shorthand builds a task: it needs its dims, callables, and a Task takes no extra fields
    with pytest.raises(ValueError, match="needs state_dim and action_dim"):
        MPPI(lin_model, lin_running, None, bounded_planner.config)
    with pytest.raises(ValueError, match="running_cost must be callable"):
        MPPI(lin_model, 3.0, None, bounded_planner.config, **LIN)
    with pytest.raises(ValueError, match="terminal_cost must be callable or None"):
        MPPI(lin_model, lin_running, 3.0, bounded_planner.config, **LIN)
    with pytest.raises(ValueError, match="task fields belong to the Task"):
        MPPI(lin_model, bounded_planner.task, bounded_planner.config, u_min=(0.0,))
    with pytest.raises(ValueError, match="config must be MPPIConfig"):
        MPPI(lin_model, bounded_planner.task, {"samples": 4})
    assert isinstance(state, MPPIState)


def test_samples_sharded_over_devices_give_the_same_plan():
    """shard_samples on 2 forced host devices: the same action as one device; K must divide evenly."""
    import os
    import subprocess
    import sys
    import textwrap

    code = textwrap.dedent(
        """
        import json, jax, jax.numpy as jnp
        from mppi.mppi import MPPI, MPPIConfig
        model = lambda x, u: x + 0.1 * jnp.concatenate([u, jnp.sin(u)])
        run = lambda x, u, s: jnp.sum((x - 1.0) ** 2) + 0.01 * jnp.sum(u ** 2)
        out = {"devices": len(jax.local_devices())}
        task = dict(state_dim=2, action_dim=1, u_min=(-1.0,), u_max=(1.0,), u_init=(0.0,))
        for shard in (False, True):
            cfg = MPPIConfig(samples=64, horizon=5, iterations=3, shard_samples=shard)
            p = MPPI(model, run, None, cfg, **task)
            u, _, info = p.step(p.init(jax.random.PRNGKey(3)), jnp.zeros(2))
            # vmapped over episodes, as mppi.runner does
            states = jax.vmap(p.init)(jax.random.split(jax.random.PRNGKey(4), 2))
            uv, _, _ = jax.jit(jax.vmap(p.step_pure, (0, 0, None)))(states, jnp.ones((2, 2)), p.default_params())
            out[str(shard)] = [float(u[0]), float(info.best_cost)] + [float(a) for a in uv[:, 0]]
        try:
            MPPI(model, run, None, MPPIConfig(samples=63, horizon=5, shard_samples=True), **task)
        except ValueError as e:
            out["error"] = str(e)
        print(json.dumps(out))
        """
    )
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu")
    res = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    out = __import__("json").loads(res.stdout.strip().splitlines()[-1])
    assert out["devices"] == 2
    np.testing.assert_allclose(out["True"], out["False"], rtol=1e-5, atol=1e-6)
    assert "multiple of the 2 devices" in out["error"]
