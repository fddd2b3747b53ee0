"""The PETS baseline of benchmarks/pets.py: mbrl-lib's loss and log-variance bounds against numpy, a fit that
recovers a known linear change, and the same key giving the same model. Tiny sizes (a few seconds)."""

import importlib.util
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "pets.py"
_spec = importlib.util.spec_from_file_location("fmplan_bench_test_pets", PATH)
pets = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(pets)

TINY = pets.PETSConfig(members=3, hidden=(32, 32), max_epochs=60)
A = np.array([[0.1, -0.2], [0.3, 0.05]], np.float32)  # Δ = A x + B u
B = np.array([[0.5], [-0.4]], np.float32)


def linear_data(n, seed):
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1, 1, (n, 2)).astype(np.float32)
    u = rng.uniform(-1, 1, (n, 1)).astype(np.float32)
    return x, u, (x + x @ A.T + u @ B.T + 0.01 * rng.normal(size=(n, 2))).astype(np.float32)


@pytest.fixture(scope="module")
def fitted():
    return pets.fit_pets(*linear_data(300, 0), jax.random.PRNGKey(0), TINY)


def test_nll_term_is_twice_the_gaussian_nll_less_log_2pi_and_the_loss_sums_members():
    rng = np.random.default_rng(1)
    mean, logvar, y = rng.normal(size=(3, 4, 5, 2))
    var = np.exp(logvar)
    gaussian_nll = 0.5 * np.log(2 * np.pi * var) + 0.5 * (y - mean) ** 2 / var
    terms = np.asarray(pets.nll_terms(jnp.asarray(mean), jnp.asarray(logvar), jnp.asarray(y)))
    np.testing.assert_allclose(terms, 2 * gaussian_nll - math.log(2 * math.pi), rtol=1e-5, atol=1e-5)

    lo, hi = np.array([-9.0, -8.0]), np.array([0.4, 0.7])
    weight = np.array([1.0, 1.0, 1.0, 0.0, 0.0])  # the last two rows are padding
    loss = pets.ensemble_loss(*(jnp.asarray(a) for a in (mean, logvar, y, weight, lo, hi)))
    expected = np.sum(np.mean(terms[:, :3], axis=(1, 2))) + 0.01 * (hi.sum() - lo.sum())
    np.testing.assert_allclose(float(loss), expected, rtol=1e-5)


def test_log_variance_bounds_are_mbrl_libs_softplus_clamp():
    raw = np.linspace(-40.0, 40.0, 81)
    lo, hi = -10.0, 0.5
    softplus = lambda z: np.logaddexp(0.0, z)  # noqa: E731
    expected = lo + softplus(hi - softplus(hi - raw) - lo)
    got = np.asarray(pets.soft_bound_logvar(jnp.asarray(raw), jnp.asarray(lo), jnp.asarray(hi)))
    np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-5)
    assert got[0] == pytest.approx(lo, abs=1e-4) and got[-1] == pytest.approx(hi, abs=1e-4)
    assert got[np.argmin(np.abs(raw + 5.0))] == pytest.approx(-5.0, abs=0.02)  # far from both bounds: raw


def test_fit_recovers_a_linear_change(fitted):
    model, history = fitted
    x, u, x_next = linear_data(200, 1)
    pred = model(x, u)
    assert pred.mean.shape == pred.var.shape == pred.epistemic.shape == (200, 2)
    delta_err = np.asarray(pred.mean) - (x + x @ A.T + u @ B.T)  # against the noise-free change
    assert np.sqrt(np.mean(delta_err**2)) < 0.015, np.sqrt(np.mean(delta_err**2))  # noise 0.01, |Δ| ~ 0.4
    assert np.all(np.asarray(pred.var) >= np.asarray(pred.epistemic))
    assert history["epochs"] == len(history["val_mse"]) >= 1 and history["val_mse"][-1] < history["val_mse"][0]
    assert model(x[0], u[0]).mean.shape == (2,)  # one (x, u) without a batch axis


def test_same_key_gives_the_same_model(fitted):
    model, _ = fitted
    x, u, _ = linear_data(50, 2)
    again, _ = pets.fit_pets(*linear_data(300, 0), jax.random.PRNGKey(0), TINY)
    for a, b in zip(model(x, u), again(x, u)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
