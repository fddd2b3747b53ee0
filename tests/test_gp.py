"""Exact GP: posterior against scikit-learn, marginal likelihood, fitting, and the push forward model."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

from dynamics.gp import GP, Hyper, as_forward_model, log_marginal_likelihood, posterior, predict
from train.fitting.gp import fit, fit_dynamics

LS, SV, NV, JITTER = np.array([0.7, 1.3, 2.0]), 1.7, 0.05, 1e-6


@pytest.fixture(scope="module")
def problem():
    rng = np.random.default_rng(0)
    x = rng.uniform(-2, 2, (40, 3))
    y = np.stack([np.sin(x).sum(1), np.cos(x[:, 0]) * x[:, 1]], 1) + 0.1 * rng.normal(size=(40, 2))
    xq = rng.uniform(-3, 3, (30, 3))
    return x, y, xq


def sklearn_gp(x, y):
    kernel = ConstantKernel(SV, "fixed") * RBF(LS, "fixed") + WhiteKernel(NV, "fixed")
    return GaussianProcessRegressor(kernel, alpha=JITTER * SV, optimizer=None).fit(x, y)


def test_posterior_matches_sklearn_with_the_same_fixed_kernel(problem):
    """float64 (jax.enable_x64): in float32 the mean agrees only to ~1e-4 relative, at the tolerance."""
    x, y, xq = problem
    with jax.enable_x64(True):
        state = posterior(x, y, Hyper(LS, SV, NV), jitter=JITTER)
        mean, var = predict(state, xq)
        assert mean.dtype == jnp.float64
        for k in range(2):
            m, s = sklearn_gp(x, y[:, k]).predict(xq, return_std=True)
            np.testing.assert_allclose(mean[:, k], m, rtol=1e-4, atol=1e-10)
            np.testing.assert_allclose(var[:, k], s**2, rtol=1e-4)  # var includes the noise
        lml = log_marginal_likelihood(state.x_train, state.y_train, state.hyper, JITTER)
        for k in range(2):
            ref = sklearn_gp(x, y[:, k]).log_marginal_likelihood_value_
            assert float(lml[k]) == pytest.approx(ref, rel=1e-6)


def test_float32_posterior_is_close_to_sklearn(problem):
    x, y, xq = problem
    mean, var = predict(posterior(x, y, Hyper(LS, SV, NV), jitter=JITTER), xq)
    m, s = sklearn_gp(x, y[:, 0]).predict(xq, return_std=True)
    np.testing.assert_allclose(mean[:, 0], m, rtol=1e-3, atol=1e-4)
    np.testing.assert_allclose(var[:, 0], s**2, rtol=1e-3)


def test_predict_broadcasts_and_variance_is_latent_plus_noise(problem):
    x, y, xq = problem
    state = posterior(x, y, Hyper(LS, SV, NV))
    mean, var = predict(state, xq.reshape(5, 6, 3))
    assert mean.shape == var.shape == (5, 6, 2)
    fm = as_forward_model(state)  # no coding: inputs concat(x, u), output the next state
    pred = fm(jnp.asarray(xq[:, :2]), jnp.asarray(xq[:, 2:]))
    np.testing.assert_allclose(pred.var - pred.epistemic, NV, rtol=1e-4)
    far = fm(jnp.full((1, 2), 50.0), jnp.zeros((1, 1)))
    np.testing.assert_allclose(far.epistemic, SV, rtol=1e-4)  # prior variance far from the data


def test_fit_raises_the_marginal_likelihood_and_finds_the_noise():
    rng = np.random.default_rng(1)
    x = rng.uniform(-3, 3, (300, 1))
    y = np.sin(2 * x) + 0.2 * rng.normal(size=(300, 1))
    state, hist = fit(x, y, jax.random.PRNGKey(0), steps=150, max_points=120, progress=False)
    assert hist["points"] == 120 and len(hist["nll"]) == 150
    assert hist["nll"][-1] < hist["nll"][0] - 0.3
    noise = float(state.hyper.noise_var[0] * state.out_norm.std[0] ** 2)  # raw units
    assert 0.5 * 0.04 < noise < 2.0 * 0.04
    mean, _ = predict(state, jnp.linspace(-2.5, 2.5, 50)[:, None])
    np.testing.assert_allclose(mean[:, 0], np.sin(2 * np.linspace(-2.5, 2.5, 50)), atol=0.15)


def test_push_gp_uses_the_emdn_encoding():
    rng = np.random.default_rng(2)
    n = 150
    x = np.concatenate([rng.uniform(0, 10, (n, 2)), rng.uniform(-np.pi, np.pi, (n, 1))], 1).astype(np.float32)
    u = rng.uniform(0, 1, (n, 1)).astype(np.float32)
    turn = 0.5 * np.sin(2 * np.pi * u[:, 0])
    xn = x.copy()
    xn[:, 0] += 0.3 * np.cos(x[:, 2])
    xn[:, 2] = np.angle(np.exp(1j * (x[:, 2] + turn)))

    class DS:
        pass

    ds = DS()
    ds.x, ds.u, ds.x_next = x, u, xn
    model = GP(3, 1, angle_dims=(2,))
    state, _ = fit_dynamics(model, ds, jax.random.PRNGKey(0), steps=60, max_points=150, progress=False)
    assert state.x_train.shape == (150, 5)  # (x, y, cos θ, sin θ, u)
    q = jnp.asarray([[5.0, 5.0, 3.1]])
    pred = model.bind(state)(q, jnp.asarray([[0.25]]))  # turn +0.5: wraps past π
    want = math.atan2(math.sin(3.6), math.cos(3.6))
    assert float(pred.mean[0, 2]) == pytest.approx(want, abs=0.1)
    assert float(pred.mean[0, 0]) == pytest.approx(5.0 + 0.3 * math.cos(3.1), abs=0.05)
    assert bool(jnp.all(pred.var >= pred.epistemic))


def test_bad_input_is_refused():
    x = np.zeros((5, 2))
    with pytest.raises(ValueError, match="x_train must be finite"):
        posterior(np.full((5, 2), np.nan), np.zeros((5, 1)), Hyper(1.0, 1.0, 0.1))
    with pytest.raises(ValueError, match="empty"):
        posterior(np.zeros((0, 2)), np.zeros((0, 1)), Hyper(1.0, 1.0, 0.1))
    with pytest.raises(ValueError, match="same n"):
        posterior(x, np.zeros((4, 1)), Hyper(1.0, 1.0, 0.1))
    with pytest.raises(ValueError, match="lengthscale must be > 0"):
        posterior(x, np.zeros((5, 1)), Hyper(-1.0, 1.0, 0.1))
    with pytest.raises(ValueError, match="empty"):
        fit(np.zeros((0, 2)), np.zeros((0, 1)), jax.random.PRNGKey(0), steps=1)
    state = posterior(x, np.zeros((5, 1)), Hyper(1.0, 1.0, 0.1))
    with pytest.raises(ValueError, match=r"x must have shape \(\.\.\., 2\)"):
        predict(state, np.zeros((3, 4)))


def test_gp_on_an_encoding_predicts_in_its_output_frame():
    """GP(encoding=PushEncoding()): regression on the encoding's features and local targets δ = to_local(x, u, Δ),
    and a prediction whose moments are from_local's of the GP's own (the same GP fitted on those arrays by hand)."""
    from sims import PushEncoding
    from train.fitting.gp import fit as gp_fit

    rng = np.random.default_rng(3)
    n = 120
    x = np.concatenate([rng.uniform(0, 10, (n, 2)), rng.uniform(-np.pi, np.pi, (n, 1))], 1).astype(np.float32)
    u = rng.uniform(0, 1, (n, 1)).astype(np.float32)
    xn = (x + rng.normal(0, 0.1, x.shape)).astype(np.float32)

    class DS:
        pass

    ds = DS()
    ds.x, ds.u, ds.x_next = x, u, xn
    enc = PushEncoding()
    model = GP(3, 1, encoding=enc)
    assert model.angle_dims == (2,) and GP(**{**model.config_dict()}) == model
    state, _ = fit_dynamics(model, ds, jax.random.PRNGKey(0), steps=20, max_points=n, progress=False)
    z, local = enc.features(x, u), enc.to_local(x, u, enc.delta(x, xn))
    raw, _ = gp_fit(z, local, jax.random.PRNGKey(0), steps=20, max_points=n, progress=False)
    q, qu = x[:7], u[:7]
    pred = model.predict(state, q, qu)
    m, v = predict(raw, enc.features(q, qu))
    want_mean, want_var = enc.from_local(q, qu, m, v)
    np.testing.assert_allclose(pred.mean, enc.compose(q, want_mean), rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(pred.var, want_var, rtol=1e-4, atol=1e-6)
    with pytest.raises(ValueError, match="encoding is for state_dim"):
        GP(4, 1, encoding=enc)
