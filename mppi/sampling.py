"""Sampling noise for the planners: white Gaussian, and coloured (power-law) Gaussian along the time axis.

Coloured noise is iCEM's (Pinneri et al. 2020, after the `colorednoise` package): a Gaussian sequence
whose power spectral density falls as 1/f^β along the time axis — β = 0 is white noise, β = 2 is
Brownian-like; larger β gives smoother control sequences, which the planner needs fewer samples to
explore. It is made in the frequency domain: complex Gaussian coefficients scaled by f^(−β/2) (f at least
1/n), transformed back by an inverse real FFT and normalised to unit variance (in expectation). β is traced (sweepable).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import Array


def white_noise(key: Array, shape: tuple[int, ...]) -> Array:
    """Standard-normal draws of `shape` (float32)."""
    return jax.random.normal(key, shape, jnp.float32)


def colored_noise(key: Array, shape: tuple[int, ...], beta: Array | float, axis: int = -2) -> Array:
    """Unit-variance Gaussian noise of `shape` whose spectrum along `axis` (time, n steps) falls as 1/f^β.

    key: PRNG key; shape: e.g. (K, T, du) with T on `axis`; beta: () exponent β ≥ 0 (traced).

    .. math:: \\hat y(f) = (a + i b)\\, \\max(f, 1/n)^{-β/2},\\quad a, b \\sim N(0, 1),
              \\quad y = \\mathrm{irfft}(\\hat y) / σ_β

    with σ_β the standard deviation that the scaling gives (so Var y = 1 in expectation). Returns (shape) float32.
    """
    axis = axis % len(shape)
    n = shape[axis]
    moved = tuple(s for i, s in enumerate(shape) if i != axis) + (n,)
    if n == 1:
        return white_noise(key, shape)
    beta = jnp.asarray(beta, jnp.float32)
    f = jnp.maximum(jnp.fft.rfftfreq(n).astype(jnp.float32), 1.0 / n)
    scale = f ** (-beta / 2.0)  # (n//2 + 1,)
    # Var y_t = (2 s_0² + 4 Σ_mid s_k² + 2 s_Nyq²) / n² for the coefficients below (exact, in expectation;
    # colorednoise leaves the DC term out, which leaves its β = 2 noise with a std of ~1.15)
    w2 = 4.0 * scale ** 2
    w2 = w2.at[0].multiply(0.5)
    if n % 2 == 0:  # the Nyquist coefficient is real
        w2 = w2.at[-1].multiply(0.5)
    sigma = jnp.sqrt(jnp.sum(w2)) / n
    kr, ki = jax.random.split(key)
    m = scale.shape[0]
    sr = jax.random.normal(kr, moved[:-1] + (m,), jnp.float32) * scale
    si = jax.random.normal(ki, moved[:-1] + (m,), jnp.float32) * scale
    if n % 2 == 0:  # real Nyquist coefficient
        si = si.at[..., -1].set(0.0)
        sr = sr.at[..., -1].multiply(jnp.sqrt(2.0))
    si = si.at[..., 0].set(0.0)  # real DC coefficient
    sr = sr.at[..., 0].multiply(jnp.sqrt(2.0))
    y = jnp.fft.irfft(sr + 1j * si, n=n, axis=-1) / sigma
    return jnp.moveaxis(y.astype(jnp.float32), -1, axis)
