"""Gradients through fmplan (issue 7): E-MDN rollout costs, closed-loop MPPI, MJX impedance trials vs central FD.

All checks run in float32 (fmplan's default dtype, which the library casts to throughout); the step sizes
h are chosen per quantity so that central differences are accurate to well below the 1e-2 tolerance
(rounding error ~ eps·|f|/h against truncation error ~ h²·|f'''|). Also the helpers of `train.experiments.gradtools`
against analytic oracles.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dynamics.emdn import EMDN
from mppi.mppi import MPPI, MPPIConfig
from mppi.task import QuadraticTask
from mppi.refine import projected_descent, refine_plan
from sims import impedance as imp
from sims.impedance import StiffnessParams
from sims.tasks.springs import SpringConfig, SpringTask
from train.experiments import gradtools as gt

RTOL = 1e-2
# the push-shaped task of these checks: pose (x, y, θ), u ∈ [0, 1] clipped, success tested nowhere
PUSH_LIKE = dict(state_dim=3, action_dim=1, u_init=(0.5,), angle_dims=(2,), q=(1.0, 1.0, 0.0), r=(0.0,))


def toy_pushes(n: int, seed: int = 0):
    """Position-independent pushes: 0.3 m in direction θ + 2πu, heading turned by 0.2 sin(4πu)."""
    rng = np.random.default_rng(seed)
    x = np.concatenate([rng.uniform(0, 10, (n, 2)), rng.uniform(-np.pi, np.pi, (n, 1))], 1).astype(np.float32)
    u = rng.uniform(0, 1, (n, 1)).astype(np.float32)
    a = x[:, 2] + 2 * np.pi * u[:, 0]
    xn = x.copy()
    xn[:, 0] += 0.3 * np.cos(a)
    xn[:, 1] += 0.3 * np.sin(a)
    xn[:, 2] = np.angle(np.exp(1j * (x[:, 2] + 0.2 * np.sin(4 * np.pi * u[:, 0]))))
    return x, u, xn


@pytest.fixture(scope="module")
def emdn():
    """A 3-member E-MDN with the data's normalisation and a conditioned spline prior (networks at init:
    a smooth, position-dependent model is all a gradient check needs)."""
    model = EMDN(3, 1, members=3, hidden=(16,), angle_dims=(2,), prior_nodes=8)
    x, u, xn = toy_pushes(300)

    @jax.jit
    def prepare(x, u, xn):
        p = model.init(jax.random.PRNGKey(0))
        p = model.with_normalisation(p, x, u, xn)
        return model.condition_prior(p, x, jax.random.PRNGKey(1))

    return model.bind(prepare(x, u, xn))


@pytest.fixture(scope="module")
def planner(emdn):
    cfg = MPPIConfig(samples=16, horizon=4, iterations=3, noise_std=0.25)
    task = QuadraticTask(**PUSH_LIKE, u_min=(0.0,), u_max=(1.0,), gamma=1.0, uncertainty_dims=(0, 1))
    return MPPI(emdn, task, cfg)


X0 = jnp.array([3.0, 3.0, 0.3])
GOAL = jnp.array([4.0, 3.5, 0.0])
U0 = jnp.array([[0.4], [0.5], [0.6], [0.7]])


# ------------------------------------------------------------------------------------ E-MDN rollout cost
@pytest.fixture(scope="module")
def rollout_cost(planner):
    cost = planner.default_cost(GOAL)
    return jax.jit(jax.value_and_grad(lambda u: planner.trajectory_cost_pure(X0, u, cost, jax.random.key(0))))


def test_rollout_cost_gradient_wrt_controls_matches_central_differences(rollout_cost):
    """∂S/∂u_t of eq. 3.6 (Q and γσ terms through 4 E-MDN predictions) vs central differences, h = 0.01."""
    cost, grad = rollout_cost(U0)
    grad = np.asarray(grad)
    assert np.all(np.isfinite(grad)) and np.isfinite(float(cost))
    assert np.max(np.abs(grad)) > 1e-3  # the controls matter
    for t in range(U0.shape[0]):
        e = jnp.zeros_like(U0).at[t, 0].set(1.0)
        fd = gt.directional_difference(rollout_cost, U0, e, 1e-2)
        assert gt.relative_error(grad[t, 0], fd) <= RTOL, (t, grad[t, 0], fd)
    # and along a random direction of all controls together
    v = jax.random.normal(jax.random.key(3), U0.shape)
    fd = gt.directional_difference(rollout_cost, U0, v, 1e-2)
    assert gt.relative_error(float(jnp.sum(grad * v)), fd) <= RTOL


def test_refine_plan_lowers_the_rollout_cost_and_keeps_the_bounds(planner):
    refine = jax.jit(lambda u: refine_plan(planner, X0, u, GOAL, jax.random.key(0), steps=30,
                                              learning_rate=0.05))
    out = refine(U0)
    cost = planner.default_cost(GOAL)
    start_cost = float(planner.trajectory_cost(X0, U0, cost, key=jax.random.key(0)))
    assert float(out.history[0]) == pytest.approx(start_cost, rel=1e-5)
    assert float(out.cost) < 0.95 * start_cost  # the untrained model moves the box little: ~9 % at the bound u = 1
    assert float(out.cost) == pytest.approx(float(np.min(np.asarray(out.history))), rel=1e-6)
    assert float(planner.trajectory_cost(X0, out.controls, cost, key=jax.random.key(0))) == pytest.approx(
        float(out.cost), rel=1e-5)
    assert np.all(np.asarray(out.controls) >= 0.0) and np.all(np.asarray(out.controls) <= 1.0)


# ------------------------------------------------------------------------------------ closed loop
def test_closed_loop_outcome_gradient_wrt_gamma_and_lambda_matches_central_differences(emdn):
    """Mean final distance after 3 pushes (MPPI with patience 0, the E-MDN's mean as reality) vs γ and λ:
    grad vs FD with h = 1 % of the value.

    δ = 0: eq. 3.13's switch of λ is a jump in the outcome wherever two best costs cross, so with δ > 0 a
    finite difference is only valid if no switch falls within ±h. Actions clipped (not periodic): kinks,
    no jumps. The costs of this untrained model are ~10, so λ = 1 leaves the softmax smooth (at λ far below
    the costs' spread the weights are nearly an argmax and the outcome is rough: see notebook 2).
    At γ = 10 the uncertainty term moves the outcome by ~1 mm per unit γ; at γ = 1 only by ~0.2 mm, which
    float32 central differences of a ~1.5 m outcome cannot resolve to 1 % (rounding ~ 1e-7 · 1.5 m / h).
    """
    cfg = MPPIConfig(samples=16, horizon=4, iterations=3, noise_std=0.25, adapt=0.0)
    task = QuadraticTask(**PUSH_LIKE, u_min=(0.0,), u_max=(1.0,), gamma=1.0, uncertainty_dims=(0, 1))
    planner = MPPI(emdn, task, cfg)
    starts = jnp.array([[3.0, 3.0, 0.3], [6.0, 6.0, 1.0]])
    goals = jnp.array([[4.5, 3.5, 0.0], [5.0, 7.2, 0.0]])
    keys = jax.random.split(jax.random.key(5), 2)
    base, cost = planner.default_params(), planner.default_cost()
    step = gt.mean_step(emdn)

    def outcome(gamma, lam):  # γ is the task's traced cost parameter, λ the planner's
        return gt.mean_final_distance(planner, step, starts, goals, keys, base._replace(temperature=lam), 3,
                                      cost=cost._replace(gamma=gamma))

    value_and_grad = jax.jit(jax.value_and_grad(outcome, argnums=(0, 1)))
    g0, l0 = jnp.float32(10.0), jnp.float32(1.0)
    value, (d_gamma, d_lam) = value_and_grad(g0, l0)
    assert np.isfinite(float(value)) and np.isfinite(float(d_gamma)) and np.isfinite(float(d_lam))
    hg, hl = 0.01 * float(g0), 0.01 * float(l0)
    fd_gamma = (float(value_and_grad(g0 + hg, l0)[0]) - float(value_and_grad(g0 - hg, l0)[0])) / (2 * hg)
    fd_lam = (float(value_and_grad(g0, l0 + hl)[0]) - float(value_and_grad(g0, l0 - hl)[0])) / (2 * hl)
    assert abs(fd_lam) > 1e-4 and abs(fd_gamma) > 1e-4
    assert gt.relative_error(d_gamma, fd_gamma) <= RTOL, (float(d_gamma), fd_gamma)
    assert gt.relative_error(d_lam, fd_lam) <= RTOL, (float(d_lam), fd_lam)


def _analytic_push(x, u):
    """0.3 m along the world direction 2πu, heading unchanged."""
    phi = 2 * jnp.pi * u[0]
    return x + jnp.stack([0.3 * jnp.cos(phi), 0.3 * jnp.sin(phi), 0.0 * phi])


def test_closed_loop_applies_the_planner_actions_to_the_step_function():
    """The loop is the planner's decisions fed through step_fn: replaying its actions reproduces the states,
    and the planner (whose model is this world) brings the box towards the goal."""
    cfg = MPPIConfig(samples=32, horizon=3, iterations=3, noise_std=0.25)
    planner = MPPI(_analytic_push, QuadraticTask(**PUSH_LIKE), cfg)  # unbounded actions
    loop = jax.jit(lambda k: gt.closed_loop(planner, _analytic_push, X0, GOAL, k, planner.default_params(), 4))(
        jax.random.key(1))
    x = X0
    for t in range(4):
        x = _analytic_push(x, loop.actions[t])
        np.testing.assert_allclose(np.asarray(loop.states[t + 1]), np.asarray(x), atol=1e-5)
    d_all = np.asarray(gt.distances_to_goal(loop.states, GOAL))
    np.testing.assert_allclose(d_all, np.linalg.norm(np.asarray(loop.states[:, :2] - GOAL[:2]), axis=-1), rtol=1e-5)
    d = float(gt.final_distance(loop.states, GOAL))
    assert d == pytest.approx(d_all[-1], rel=1e-6)
    assert d < 0.5 * float(jnp.linalg.norm(X0[:2] - GOAL[:2]))  # 1.1 m to go, 4 pushes of 0.3 m
    with pytest.raises(ValueError, match="pushes must be an int >= 1"):
        gt.closed_loop(planner, _analytic_push, X0, GOAL, jax.random.key(1), planner.default_params(), 0)


# ------------------------------------------------------------------------------------ MJX impedance trial
FD_STEPS = {"k_free": 2.0, "k_max": 40.0, "slope": 0.05, "centre": 0.05}


@pytest.fixture(scope="module")
def impedance_check():
    """The loss of notebook 03 at its CI size (RMS tracking error summed over axes, mean over 2 trials of 200
    steps = 0.4 s of a 0.3 s spring pull, + 1e-5 × mean stiffness) as a function of the stiffness law's
    parameters, at the thesis's law; one compiled value-and-gradient serves gradient and FDs. It is the
    notebook's program, built the same way, so the suite compiles it once (the run's XLA cache, conftest.py)."""
    task = SpringTask(SpringConfig(kind="linear", pull_time=0.3))
    cfg = imp.ImpedanceConfig(k_bounds=(50.0, 2000.0), sensor_noise=0.5, igmm=imp.default_igmm_config(capacity=4))
    params = cfg.params()._replace(novelty_p=None)
    k_noise, k_off = jax.random.split(jax.random.PRNGKey(0))
    keys = jax.random.split(k_noise, 2)
    offsets = 0.005 * jax.random.normal(k_off, (2, 3))
    objective = imp.stiffness_objective(task, cfg, 200, keys, offsets, stiffness_weight=1e-5, record_every=2)
    value_and_grad = jax.jit(jax.value_and_grad(objective, has_aux=True))
    (value, aux), grads = value_and_grad(params)
    return value, aux.metrics, grads, gt.fd_check(value_and_grad, grads, params, FD_STEPS)


def test_impedance_trial_gradient_is_finite_and_nonzero(impedance_check):
    value, metrics, grads, _ = impedance_check
    rms = float(jnp.mean(jnp.sum(metrics.rms_error, -1)))
    assert float(value) == pytest.approx(rms + 1e-5 * float(jnp.mean(jnp.sum(metrics.mean_stiffness, -1))), rel=1e-5)
    assert 0 < rms < 0.05  # m: the spring is tracked to within centimetres
    for name in FD_STEPS:
        g = float(getattr(grads, name))
        assert math.isfinite(g) and g != 0.0, name


@pytest.mark.parametrize("name", list(FD_STEPS))
def test_impedance_trial_gradient_matches_central_differences(impedance_check, name):
    check = impedance_check[3][name]
    assert check["rel_error"] <= RTOL, check


# ------------------------------------------------------------------------------------ helpers vs oracles
class Pair(NamedTuple):
    a: jax.Array
    b: jax.Array


def test_central_difference_of_a_smooth_function_has_second_order_error():
    f = lambda p: jnp.sin(p.a) * jnp.exp(p.b)  # ∂f/∂a = cos(a) e^b
    p = Pair(jnp.float32(0.7), jnp.float32(0.2))
    exact = math.cos(0.7) * math.exp(0.2)
    e1 = abs(gt.central_difference(f, p, "a", 0.1) - exact)
    e2 = abs(gt.central_difference(f, p, "a", 0.05) - exact)
    assert e1 == pytest.approx(exact * 0.1**2 / 6, rel=0.05)  # truncation error f'''h²/6 = cos(a)e^b h²/6
    assert e2 < e1 / 3.5
    vec = lambda q: jnp.stack([jnp.sin(q.a), q.a * q.b])  # an array-valued fn gives the FD of each entry
    np.testing.assert_allclose(gt.central_difference(vec, p, "a", 1e-2), [math.cos(0.7), 0.2], rtol=1e-3)
    with pytest.raises(ValueError, match="h must be > 0"):
        gt.central_difference(f, p, "a", 0.0)
    with pytest.raises(ValueError, match="field 'c'"):
        gt.central_difference(f, p, "c", 0.1)


def test_projected_descent_reaches_the_clipped_minimiser_of_a_quadratic():
    c = jnp.array([0.3, 1.4, -0.2])
    out = jax.jit(lambda x: projected_descent(lambda y: jnp.sum((y - c) ** 2), x, 300, 0.05,
                                                          lambda y: jnp.clip(y, 0.0, 1.0)))(jnp.zeros(3) + 0.5)
    np.testing.assert_allclose(np.asarray(out.controls), [0.3, 1.0, 0.0], atol=1e-3)
    assert float(out.cost) == pytest.approx(0.4**2 + 0.2**2, abs=1e-3)
    assert out.history.shape == (301,)


def test_descend_follows_the_gradient_to_the_projected_minimum():
    """Adam with per-parameter steps on (a − 3)² + (b − 50)²/100 with b ≤ 40: ends at (3, 40)."""
    loss = lambda p: (p.a - 3.0) ** 2 + (p.b - 50.0) ** 2 / 100.0
    vg = jax.jit(jax.value_and_grad(loss))
    project = lambda p: p._replace(b=jnp.minimum(p.b, 40.0))
    out = gt.descend(vg, Pair(jnp.float32(0.0), jnp.float32(0.0)), 400, Pair(0.05, 1.0), project)
    assert float(out.params.a) == pytest.approx(3.0, abs=0.05)
    assert float(out.params.b) == pytest.approx(40.0, abs=1e-4)
    assert out.losses.shape == (401,) and out.losses[0] == pytest.approx(9.0 + 25.0)
    assert out.loss == pytest.approx(float(loss(out.params)), rel=1e-5)
    assert len(out.trajectory) == 401


def test_project_stiffness_restores_the_law_constraints():
    p = StiffnessParams(jnp.float32(1200.0), jnp.float32(300.0), jnp.float32(-1.0), jnp.float32(-0.5))
    q = imp.project_stiffness(p, (100.0, 1000.0))
    assert float(q.k_free) == 1000.0 and float(q.k_max) == 1000.0
    assert float(q.slope) > 0 and float(q.centre) == 0.0
    q = imp.project_stiffness(p._replace(k_free=jnp.float32(50.0)), (100.0, 1000.0))
    assert float(q.k_free) == 100.0 and float(q.k_max) == 300.0
