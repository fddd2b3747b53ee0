"""The sampling-planner family (CEM, iCEM, predictive sampling, SMPPI) and its shared core: each update rule
against a case with a known answer, noise spectra, knot interpolation, determinism, sweeps, bad input."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.interpolate

from mppi import (CEM, ICEM, KMPPI, MPPI, SMPPI, CEMConfig, ICEMConfig, KMPPIConfig, MPPIConfig, PredictiveSampling,
                  QuadraticTask, SamplingConfig, SMPPIConfig, make_episode_batch, run_episodes)
from mppi import controls as ctl
from mppi import core
from mppi.cem import CEMParams
from mppi.path import PathConfig
from mppi.predictive_sampling import keep_best
from mppi.sampling import colored_noise

# ------------------------------------------------------------------- a linear system with a known optimum
T = 4
Q, R = 1.0, 0.1


def integrator(x, u):
    """x' = x + u (a plain next state: σ = 0)."""
    return x + u


def reach_task(bounded: bool = False) -> QuadraticTask:
    lim = dict(u_min=(-1.0, -1.0), u_max=(1.0, 1.0)) if bounded else {}
    return QuadraticTask(state_dim=2, action_dim=2, q=(Q, Q), r=(R, R), reach_tol=0.1,
                         position_dims=(0, 1), position_bounds=((-5.0, -5.0), (5.0, 5.0)), **lim)


def optimal_sequence(x0: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """Minimiser (T, 2) of Σ_{j=1..T} Q|x_j − g|² + R|u_{j−1}|² + Q|x_T − g|² for x' = x + u (normal equations,
    per coordinate: x_j = x0 + Σ_{i<j} u_i)."""
    L = np.tril(np.ones((T, T)))  # x_{j+1} - x0 = L u
    W = Q * np.eye(T)
    W[-1, -1] += Q  # the terminal cost
    H = L.T @ W @ L + R * np.eye(T)
    return np.stack([np.linalg.solve(H, L.T @ W @ (np.full(T, g) - x)) for x, g in zip(x0, goal)], axis=1)


X0 = np.array([0.3, -0.4], np.float32)
GOAL = np.array([1.5, 0.9], np.float32)


@pytest.fixture(scope="module")
def cem():
    # α = 0.5: without smoothing the 8-D elite variance collapses before the mean arrives (errors up to 0.03)
    cfg = CEMConfig(samples=256, horizon=T, iterations=40, elite_fraction=0.1, smoothing=0.5, noise_std=1.0, min_std=1e-4)
    return CEM(integrator, reach_task(), cfg)


def test_cem_mean_converges_to_the_quadratic_minimiser(cem):
    state = cem.init(jax.random.key(0), goal=GOAL)
    _, _, info = cem.step(state, X0)
    np.testing.assert_allclose(np.asarray(info.controls), optimal_sequence(X0, GOAL), atol=0.015)


def test_cem_smoothing_slows_the_mean(cem):
    """α = 0.99 keeps 99 % of the old mean per iteration: after 40 iterations from u = 0 it is still short of u*."""
    state = cem.init(jax.random.key(0), goal=GOAL)
    slow = CEMParams(noise_std=jnp.ones(2), smoothing=jnp.float32(0.99), elite_fraction=jnp.float32(0.1))
    _, _, info = cem.step(state, X0, slow)
    err = np.abs(np.asarray(info.controls) - optimal_sequence(X0, GOAL)).max()
    assert err > 0.2


def test_elite_weights_are_one_over_e_on_the_e_cheapest():
    from mppi.cem import elite_weights

    S = jnp.asarray([5.0, 1.0, 4.0, 2.0, 9.0, 3.0, 8.0, 7.0, 6.0, 0.5])
    w = np.asarray(elite_weights(S, 0.3))  # E = 3: costs 0.5, 1, 2
    np.testing.assert_allclose(w, np.where(np.isin(np.arange(10), [9, 1, 3]), 1 / 3, 0.0), rtol=1e-6)
    assert np.count_nonzero(np.asarray(elite_weights(S, 0.01))) == 2  # at least 2 elites
    assert np.count_nonzero(np.asarray(jax.jit(elite_weights)(S, jnp.float32(1.0)))) == 10  # traced, all


# ------------------------------------------------------------------- predictive sampling keeps the best
def test_keep_best_returns_the_cheapest_sample_exactly():
    v = jax.random.normal(jax.random.key(1), (16, 3, 2))
    S = jax.random.uniform(jax.random.key(2), (16,))
    best, s = keep_best(v, S)
    i = int(np.argmin(np.asarray(S)))
    assert np.array_equal(np.asarray(best), np.asarray(v[i])) and float(s) == float(S[i])


def test_predictive_sampling_acts_on_the_best_of_its_samples():
    ps = PredictiveSampling(integrator, reach_task(bounded=True), SamplingConfig(samples=32, horizon=T, iterations=1,
                                                                                  noise_std=0.5))
    state = ps.init(jax.random.key(3), goal=GOAL)
    _, new_state, info = ps.step(state, X0)
    _, key, k_roll = jax.random.split(state.key, 3)  # the documented key use of SamplingPlanner.step_pure
    samples = ps.sample_knots(state.mean, ps.default_params().noise_std, jax.random.fold_in(key, 0))
    S = np.asarray(ps.costs(jnp.asarray(X0), samples, state.cost, k_roll))
    i = int(np.argmin(S))
    np.testing.assert_array_equal(np.asarray(info.controls), np.asarray(ps.to_controls(samples[i])))
    assert float(info.best_cost) == pytest.approx(S[i], rel=1e-6)  # jitted vs eager rounding
    assert float(info.best_cost) <= S[0]  # sample 0, the plan itself, never beats the best
    np.testing.assert_array_equal(np.asarray(new_state.mean), np.asarray(core.shift(samples[i], ps.bounds.init)))


@pytest.mark.parametrize("cls, cfg", [
    (PredictiveSampling, SamplingConfig(samples=16, horizon=T, iterations=6)),
    (ICEM, ICEMConfig(samples=16, horizon=T, iterations=6, elite_fraction=0.25, keep_fraction=0.5)),
])
def test_best_cost_never_rises_when_the_best_is_kept(cls, cfg):
    """PS keeps its plan among the samples and iCEM its elites: the best of an iteration is at most the last's."""
    planner = cls(integrator, reach_task(bounded=True), cfg)
    _, _, info = planner.step(planner.init(jax.random.key(4), goal=GOAL), X0)
    bh = np.asarray(info.best_history)
    assert np.all(np.diff(bh) <= 1e-6 * np.abs(bh[:-1])), bh


# ------------------------------------------------------------------- noise and knots
@pytest.mark.parametrize("beta", [0.0, 1.0, 2.0])
def test_colored_noise_has_the_requested_spectrum_slope_and_unit_variance(beta):
    n = 256
    y = np.asarray(colored_noise(jax.random.key(5), (400, n, 1), beta, axis=-2))[..., 0]
    psd = np.mean(np.abs(np.fft.rfft(y, axis=-1)) ** 2, axis=0)
    f = np.fft.rfftfreq(n)
    band = (f >= 4.0 / n) & (f <= 0.4)
    slope = np.polyfit(np.log(f[band]), np.log(psd[band]), 1)[0]
    assert slope == pytest.approx(-beta, abs=0.1)
    assert np.std(y) == pytest.approx(1.0, rel=0.1)


@pytest.mark.parametrize("kind", ["linear", "cubic"])
def test_knot_interpolation_reproduces_linear_controls_exactly(kind):
    Tn, N = 12, 4
    W = ctl.interpolation_matrix(Tn, N, kind)
    tk = ctl.knot_times(Tn, N)
    t = np.arange(Tn)
    np.testing.assert_allclose(W @ (0.7 - 0.2 * tk), 0.7 - 0.2 * t, atol=1e-12)


def test_cubic_knots_are_the_natural_spline_and_zero_order_holds():
    Tn, N = 15, 5
    y = np.random.default_rng(0).normal(size=N)
    tk = ctl.knot_times(Tn, N)
    spline = scipy.interpolate.CubicSpline(tk, y, bc_type="natural")
    np.testing.assert_allclose(ctl.interpolation_matrix(Tn, N, "cubic") @ y, spline(np.arange(Tn)), atol=1e-12)
    held = ctl.interpolation_matrix(Tn, N, "zero") @ y
    expect = y[np.searchsorted(tk, np.arange(Tn), side="right") - 1]
    np.testing.assert_array_equal(held, expect)


def test_knot_shift_is_the_one_step_shift_for_every_step_controls():
    u = jax.random.normal(jax.random.key(6), (T, 2))
    S, fill = ctl.shift_matrix(T, T, "cubic")
    fill_u = jnp.asarray([0.5, -0.5])
    np.testing.assert_allclose(S @ np.asarray(u) + fill[:, None] * np.asarray(fill_u),
                               np.asarray(core.shift(u, fill_u)), atol=1e-7)


# ------------------------------------------------------------------- determinism, periodic actions, sweeps
def ring_task():
    """A periodic one-dimensional action (the push world's kind): u ∈ [0, 1) is a heading."""
    return QuadraticTask(state_dim=2, action_dim=1, u_min=(0.0,), u_max=(1.0,), u_init=(0.5,), periodic_actions=True,
                         q=(1.0, 1.0), r=(0.0,), reach_tol=0.3, position_dims=(0, 1),
                         position_bounds=((-5.0, -5.0), (5.0, 5.0)))


def ring_model(x, u):
    """Every step moves 0.5 towards the heading 2πu: it cannot stop, so the goal disc (radius 0.3) must be hit."""
    a = 2 * jnp.pi * u[0]
    return x + 0.5 * jnp.stack([jnp.cos(a), jnp.sin(a)])


FAMILY = [
    (CEM, CEMConfig(samples=16, horizon=6, iterations=3, knots=3)),
    (ICEM, ICEMConfig(samples=16, horizon=6, iterations=3, elite_fraction=0.25, interpolation="cubic", knots=4)),
    (PredictiveSampling, SamplingConfig(samples=16, horizon=6, iterations=3, knots=3, interpolation="zero")),
    (SMPPI, SMPPIConfig(samples=16, horizon=6, iterations=3, smoothness=0.1)),
    (KMPPI, KMPPIConfig(samples=16, horizon=6, iterations=3, knots=3, interpolation="cubic")),
]


@pytest.mark.parametrize("cls, cfg", FAMILY, ids=lambda v: getattr(v, "__name__", ""))
def test_same_key_same_plan_and_periodic_plans_stay_on_the_circle(cls, cfg):
    planner = cls(ring_model, ring_task(), cfg)
    state = planner.init(jax.random.key(7), goal=jnp.asarray([2.0, -1.0]))
    x = jnp.asarray([0.0, 0.0])
    u1, s1, i1 = planner.step(state, x)
    u2, s2, i2 = planner.step(state, x)
    assert np.array_equal(np.asarray(u1), np.asarray(u2))
    assert np.array_equal(np.asarray(i1.controls), np.asarray(i2.controls))
    u3, _, _ = planner.step(state._replace(key=jax.random.key(8)), x)
    assert not np.array_equal(np.asarray(u1), np.asarray(u3))
    assert 0.0 <= float(u1[0]) < 1.0 and np.all((np.asarray(i1.controls) >= 0) & (np.asarray(i1.controls) < 1))
    if cls is not SMPPI:  # SMPPI's mean holds rates
        assert 0.0 <= float(s1.mean[0, 0]) < 1.0


@pytest.mark.parametrize("cls, cfg", FAMILY, ids=lambda v: getattr(v, "__name__", ""))
def test_runner_reaches_the_goal_with_every_planner(cls, cfg):
    planner = cls(ring_model, ring_task(), cfg)
    starts = jnp.asarray([[0.0, 0.0], [1.0, -1.0]])
    goals = jnp.asarray([[2.0, 1.5], [-1.5, 0.5]])
    res = run_episodes(ring_model, planner, starts, goals, jax.random.key(9), 20, measure_planning=False)
    assert np.all(np.asarray(res.success)), np.asarray(res.states)[:, -1]
    # 0.5 per step: no episode can take fewer steps than distance / 0.5 less the tolerance
    lower = np.ceil((np.linalg.norm(np.asarray(goals - starts), axis=1) - 0.3) / 0.5)
    assert np.all(np.asarray(res.steps) >= lower)


def test_algorithm_2_follows_waypoints_with_a_cem_planner():
    planner = CEM(integrator, reach_task(bounded=True), CEMConfig(samples=32, horizon=T, iterations=3))
    flat = lambda p: jnp.zeros(p.shape[:-1])  # noqa: E731 - no uncertainty anywhere: the path is the line
    res = run_episodes(integrator, planner, jnp.asarray([[-3.0, 0.0]]), jnp.asarray([[3.0, 0.0]]), jax.random.key(10),
                       20, uncertainty_fn=flat, path_config=PathConfig(waypoints=5, iterations=2, margin=0.5),
                       measure_planning=False)
    idx = np.asarray(res.waypoint_index[0])
    assert bool(res.success[0]) and idx[-1] == 4 and np.all(np.diff(idx) >= 0)
    # the follower aimed at the intermediate waypoints (1.5 m apart, 1 m a step at most): it passed through them
    assert len(set(idx[: int(res.steps[0])].tolist())) >= 3


def test_a_sweep_over_a_planner_knob_equals_separate_runs():
    planner = CEM(integrator, reach_task(bounded=True), CEMConfig(samples=16, horizon=T, iterations=2))
    batch = make_episode_batch(integrator, planner, 5)
    starts = jnp.asarray([[0.0, 0.0], [0.5, -1.0]])
    goals = jnp.asarray([[2.0, 1.0], [-1.0, 1.0]])
    keys = jax.random.split(jax.random.key(11), 2)
    cost = planner.default_cost()
    alphas = jnp.asarray([0.0, 0.5, 0.8])
    params = CEMParams(noise_std=jnp.broadcast_to(planner.default_params().noise_std, (3, 2)), smoothing=alphas,
                       elite_fraction=jnp.full(3, 0.125))
    swept = jax.jit(jax.vmap(lambda p: batch(starts, goals, keys, p, cost)))(params)
    one = jax.jit(lambda p: batch(starts, goals, keys, p, cost))
    for i in range(3):
        alone = one(CEMParams(noise_std=params.noise_std[i], smoothing=alphas[i], elite_fraction=jnp.float32(0.125)))
        np.testing.assert_allclose(np.asarray(swept.states[i]), np.asarray(alone.states), atol=1e-5)
    assert not np.allclose(np.asarray(swept.states[0]), np.asarray(swept.states[2]))  # the knob does something


def test_smoothness_cost_makes_smppi_actions_change_less():
    planner = SMPPI(integrator, reach_task(bounded=True), SMPPIConfig(samples=64, horizon=T, iterations=3, noise_std=0.5))
    starts = jnp.zeros((4, 2))
    goals = jnp.asarray([[2.0, 1.0], [-2.0, 1.0], [1.0, -2.0], [-1.0, -1.5]])
    p = planner.default_params()
    changes = []
    for w in (0.0, 5.0):
        res = run_episodes(integrator, planner, starts, goals, jax.random.key(12), 8,
                           params=p._replace(smoothness=jnp.float32(w)), measure_planning=False)
        u = np.asarray(res.actions)
        changes.append(np.nanmean(np.abs(np.diff(u, axis=1))))
    assert changes[1] < 0.7 * changes[0], changes


# ------------------------------------------------------------------- KMPPI
def test_kmppi_with_every_step_a_knot_is_mppi_for_the_same_key():
    """N = T zero-order knots are the controls themselves: KMPPI's samples, weights, λ adaptation and warm
    start are then Algorithm 1's, so three closed-loop decisions give MPPI's actions and plans."""
    shapes = dict(samples=32, horizon=T, iterations=3, noise_std=0.5, temperature=0.5, adapt=0.2)
    mppi = MPPI(integrator, reach_task(bounded=True), MPPIConfig(**shapes))  # bounds ±1: samples get clipped
    kmppi = KMPPI(integrator, reach_task(bounded=True), KMPPIConfig(**shapes, knots=T, interpolation="zero"))
    sm, sk = mppi.init(jax.random.key(14), goal=GOAL), kmppi.init(jax.random.key(14), goal=GOAL)
    xm = xk = jnp.asarray(X0)
    for _ in range(3):
        um, sm, im = mppi.step(sm, xm)
        uk, sk, ik = kmppi.step(sk, xk)
        np.testing.assert_allclose(np.asarray(uk), np.asarray(um), atol=1e-6)
        np.testing.assert_allclose(np.asarray(ik.controls), np.asarray(im.controls), atol=1e-6)
        np.testing.assert_allclose(np.asarray(ik.best_history), np.asarray(im.best_history), rtol=1e-5)
        np.testing.assert_allclose(np.asarray(sk.mean), np.asarray(sm.u), atol=1e-6)
        xm, xk = integrator(xm, um), integrator(xk, uk)
    assert float(jnp.abs(im.controls).max()) > 0.1  # a non-trivial plan (0.24 at the third decision), not zeros


def test_kmppi_controls_are_the_interpolated_knots():
    """With N < T zero-order knots every control sequence KMPPI acts on is held constant between knots."""
    kmppi = KMPPI(integrator, reach_task(bounded=True), KMPPIConfig(samples=32, horizon=6, iterations=2, knots=3,
                                                                    interpolation="zero"))
    _, _, info = kmppi.step(kmppi.init(jax.random.key(15), goal=GOAL), X0)
    u = np.asarray(info.controls)  # knots at t = 0, 2.5, 5: steps 0-2, 3-4, 5
    np.testing.assert_array_equal(u[0], u[1]), np.testing.assert_array_equal(u[1], u[2])
    np.testing.assert_array_equal(u[3], u[4])
    assert not np.array_equal(u[2], u[3])


# ------------------------------------------------------------------- bad input
@pytest.mark.parametrize("make, match", [
    (lambda: CEMConfig(elite_fraction=0.0), "elite_fraction"),
    (lambda: CEMConfig(samples=8, elite_fraction=0.1), "elites"),
    (lambda: CEMConfig(smoothing=1.0), "smoothing"),
    (lambda: SamplingConfig(horizon=5, knots=6), "knots"),
    (lambda: SamplingConfig(knots=1), "knots"),
    (lambda: SamplingConfig(interpolation="quintic"), "interpolation"),
    (lambda: SamplingConfig(noise_std=-0.1), "noise_std"),
    (lambda: SamplingConfig(samples=1), "samples"),
    (lambda: ICEMConfig(beta=-1.0), "beta"),
    (lambda: ICEMConfig(samples=8, elite_fraction=1.0, keep_fraction=1.0), "fresh samples"),
    (lambda: SMPPIConfig(knots=3), "knots must be None"),
    (lambda: SMPPIConfig(temperature=0.0), "temperature"),
    (lambda: KMPPIConfig(adapt=1.5), "adapt"),
    (lambda: CEM(integrator, reach_task(), MPPIConfig()), "CEMConfig"),
    (lambda: CEM(integrator, reach_task(), CEMConfig(noise_std=(0.1, 0.2, 0.3))), "noise_std"),
    (lambda: CEM("model", reach_task()), "model must be callable"),
])
def test_bad_configs_are_refused_with_a_message(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_bad_params_are_refused_and_traced_ones_fall_back_visibly(cem):
    state = cem.init(jax.random.key(0), goal=GOAL)
    with pytest.raises(ValueError, match="smoothing"):
        cem.step(state, X0, CEMParams(noise_std=jnp.ones(2), smoothing=jnp.float32(1.0),
                                      elite_fraction=jnp.float32(0.1)))
    with pytest.raises(ValueError, match="params must be CEMParams"):
        cem.step(state, X0, MPPI(integrator, reach_task(), MPPIConfig(samples=4, horizon=T)).default_params())
    u, _, info = jax.jit(cem.step_pure)(state, jnp.asarray(X0), CEMParams(noise_std=-jnp.ones(2), smoothing=jnp.float32(0),
                                                                         elite_fraction=jnp.float32(0.1)))
    np.testing.assert_array_equal(np.asarray(u), np.asarray(state.mean[0]))  # the held plan (u_init), flagged
    assert int(info.fallback) == core.FALLBACK_PARAMS and np.isnan(float(info.best_cost))
    with pytest.raises(ValueError, match="planner must be"):
        run_episodes(integrator, object(), jnp.zeros((1, 2)), jnp.ones((1, 2)), jax.random.key(0), 3)


def test_predict_trajectory_calls_a_batched_model_on_a_batch():
    """A `batched` model takes (B, dx), (B, du): predict_trajectory calls it on a batch of one (it indexed a
    single state's columns before), and its states are the integrator's running sums."""
    from dynamics.protocol import batched

    def columns(x, u):  # x (B, 2): x[:, 0] fails on one state (2,)
        assert x.ndim == 2, x.shape
        return jnp.stack([x[:, 0] + u[:, 0], x[:, 1] + u[:, 1]], axis=1)

    planner = MPPI(batched(columns), reach_task(), MPPIConfig(samples=4, horizon=T))
    u = np.asarray(jax.random.normal(jax.random.key(13), (T, 2)))
    xs, sig = planner.predict_trajectory(X0, u)
    np.testing.assert_allclose(np.asarray(xs), np.concatenate([X0[None], X0 + np.cumsum(u, axis=0)]), atol=1e-6)
    assert sig.shape == (T,) and np.all(np.asarray(sig) <= 1e-6)  # a plain next state: σ is the 1e-12 variance floor
