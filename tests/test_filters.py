"""Butterworth design and JAX IIR filtering against scipy.signal."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.signal as ss
from hypothesis import given, settings
from hypothesis import strategies as st

from sims import filters

FS = 500.0


def noisy_force(n=600, channels=3, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) / FS
    clean = np.stack([10 * np.sin(2 * np.pi * 1.5 * t + k) for k in range(channels)], -1)
    return clean + rng.normal(0, 1.0, clean.shape), clean


def close(y, ref, rel=1e-5):
    np.testing.assert_allclose(np.asarray(y), ref, atol=rel * np.abs(ref).max())


def test_butter_lowpass_is_scipy_design_with_minus_3db_at_cutoff():
    b, a = filters.butter_lowpass(20.0, FS)
    b_ref, a_ref = ss.butter(3, 20.0, fs=FS)
    np.testing.assert_allclose(b, b_ref) and np.testing.assert_allclose(a, a_ref)
    assert b.shape == a.shape == (4,)
    _, h = ss.freqz(b, a, worN=[0.0, 20.0, 200.0], fs=FS)
    assert abs(h[0]) == pytest.approx(1.0, rel=1e-9)
    assert abs(h[1]) == pytest.approx(1 / np.sqrt(2), rel=1e-6)
    assert abs(h[2]) < 1e-2


@pytest.mark.parametrize("cutoff", [10.0, 25.0, 50.0])
def test_lfilter_matches_scipy(cutoff):
    b, a = filters.butter_lowpass(cutoff, FS)
    x, _ = noisy_force()
    close(filters.lfilter(b, a, x), ss.lfilter(b, a, x, axis=0))
    close(filters.lfilter(b, a, x.T, axis=1), ss.lfilter(b, a, x.T, axis=1))


@pytest.mark.parametrize("cutoff", [10.0, 25.0, 50.0])
def test_filtfilt_matches_scipy_with_default_padding(cutoff):
    b, a = filters.butter_lowpass(cutoff, FS)
    x, _ = noisy_force()
    close(filters.filtfilt(b, a, x), ss.filtfilt(b, a, x, axis=0))
    close(filters.filtfilt(b, a, x.T, axis=-1), ss.filtfilt(b, a, x.T, axis=-1))


def test_general_coefficients_match_scipy_unnormalised_and_unequal_lengths():
    b, a = np.array([0.5, 0.2]), np.array([2.0, -0.6, 0.1])  # a[0] != 1, len(b) != len(a)
    x, _ = noisy_force(200, 2)
    close(filters.lfilter(b, a, x), ss.lfilter(b, a, x, axis=0))
    close(filters.filtfilt(b, a, x), ss.filtfilt(b, a, x, axis=0))


@settings(max_examples=8, deadline=None)
@given(ratio=st.floats(0.02, 0.4), order=st.integers(1, 5), seed=st.integers(0, 1000))
def test_butterworth_filters_match_scipy_over_designs(ratio, order, seed):
    b, a = filters.butter_lowpass(ratio * FS, FS, order=order)
    x = np.random.default_rng(seed).normal(size=(200, 2))
    close(filters.lfilter(b, a, x), ss.lfilter(b, a, x, axis=0), rel=2e-5)
    close(filters.filtfilt(b, a, x), ss.filtfilt(b, a, x, axis=0), rel=2e-5)


def test_causal_step_in_a_scan_is_lfilter_and_vmaps_over_trials():
    b, a = filters.butter_lowpass(20.0, FS)
    x, _ = noisy_force(300)
    xb = np.stack([x, 2 * x + 1])  # two trials

    def run(xs):
        def body(s, xt):
            y, s = filters.iir_step(b, a, s, xt)
            return s, y

        return jax.lax.scan(body, filters.iir_init(b, a, (3,)), xs)[1]

    y = jax.jit(jax.vmap(run))(jnp.asarray(xb))
    for i in range(2):
        close(y[i], ss.lfilter(b, a, xb[i], axis=0))


def test_filter_started_settled_has_no_transient_and_removes_noise():
    b, a = filters.butter_lowpass(10.0, FS)
    s = filters.iir_init(b, a, (3,), x0=jnp.array([1.0, -2.0, 5.0]))
    for _ in range(5):
        y, s = filters.iir_step(b, a, s, jnp.array([1.0, -2.0, 5.0]))
        np.testing.assert_allclose(np.asarray(y), [1.0, -2.0, 5.0], rtol=1e-5)
    x, clean = noisy_force(1000)
    # noise of unit std is cut by more than 3x
    assert np.std(np.asarray(filters.filtfilt(b, a, x)) - clean) < 0.3
    # on a clean 1.5 Hz sine the zero-phase output is the input scaled by |H|^2 (no delay), while
    # the causal output lags by the filter's group delay at 1.5 Hz (in samples)
    gain2 = abs(ss.freqz(b, a, worN=[1.5], fs=FS)[1][0]) ** 2
    np.testing.assert_allclose(np.asarray(filters.filtfilt(b, a, clean))[100:-100], gain2 * clean[100:-100], atol=0.02)
    _, clean = noisy_force(1200)
    causal = np.asarray(filters.lfilter(b, a, clean))[200:, 0]
    phasor = np.exp(-2j * np.pi * 1.5 * np.arange(200, 1200) / FS)  # exactly 3 periods
    lag = np.angle(np.sum(clean[200:, 0] * phasor) / np.sum(causal * phasor)) / (2 * np.pi * 1.5) * FS
    delay = ss.group_delay((b, a), w=[1.5], fs=FS)[1][0]
    assert delay > 10 and lag == pytest.approx(delay, abs=0.5)


def test_bad_input_is_rejected():
    b, a = filters.butter_lowpass(20.0, FS)
    with pytest.raises(ValueError, match="cutoff_hz"):
        filters.butter_lowpass(250.0, FS)
    with pytest.raises(ValueError, match="order"):
        filters.butter_lowpass(20.0, FS, order=0)
    with pytest.raises(ValueError, match="fs"):
        filters.butter_lowpass(20.0, -1.0)
    with pytest.raises(ValueError, match="x must be finite"):
        filters.lfilter(b, a, np.array([0.0, np.nan, 1.0]))
    with pytest.raises(ValueError, match="padlen"):
        filters.filtfilt(b, a, np.zeros(12))
    with pytest.raises(ValueError, match="a\\[0\\]"):
        filters.lfilter(b, np.array([0.0, 1.0]), np.zeros(5))
    with pytest.raises(ValueError, match="state.z must have shape"):
        filters.iir_step(b, a, filters.iir_init(b, a, (2,)), jnp.zeros(3))
    with pytest.raises(ValueError, match="x must be finite"):
        filters.iir_step(b, a, filters.iir_init(b, a, (3,)), jnp.array([0.0, np.inf, 0.0]))
    with pytest.raises(ValueError, match="concrete"):
        jax.jit(lambda bb: filters.lfilter(bb, a, jnp.zeros(20)))(jnp.asarray(b))
