"""Low-pass filtering of force signals: Butterworth design (scipy) and JAX IIR filtering.

The thesis (Sec. 4.3) filters the force-torque readings with a 3rd-order low-pass Butterworth
filter so that sensor noise does not spawn spurious IGMM components. Here:

* ``butter_lowpass(cutoff_hz, fs)`` designs the filter with ``scipy.signal.butter``;
* ``iir_init`` / ``iir_step`` run it causally, one sample per control step, inside ``jit``/``vmap``/
  ``lax.scan`` (any number of channels);
* ``lfilter`` filters a whole signal (``lax.scan``), matching ``scipy.signal.lfilter``;
* ``filtfilt`` filters logged data forward and backward (zero phase), matching
  ``scipy.signal.filtfilt`` with its defaults (odd padding of ``3 * max(len(a), len(b))`` samples,
  steady-state initial conditions).

Coefficients ``b``, ``a`` are 1-D arrays (``a[0]`` need not be 1) and must be concrete: they are
design constants, closed over by the jitted loop, not traced. Internally the transfer function
is run as a cascade of second-order sections (``scipy.signal.tf2sos``), each a direct-form-II-
transposed biquad: the same filter as ``(b, a)``, but float32-accurate. Measured against scipy's
float64 ``lfilter``/``filtfilt`` (error relative to the output's peak), 3rd order: a single direct
form in float32 is off by ~1e-4 at cutoff = 0.02 fs and ~1e-3 at 0.01 fs; the cascade by < 1e-5
for cutoffs >= 0.02 fs (10 Hz at 500 Hz), ~2e-5 at 0.01 fs and ~1e-4 at 0.002 fs.
Computes in float32 (float64 with JAX's x64 mode).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from scipy.signal import butter, sosfilt_zi, tf2sos

from dynamics.checks import check_finite, check_int_at_least, is_concrete


def butter_lowpass(cutoff_hz: float, fs: float, order: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Digital Butterworth low-pass filter: ``(b, a)`` numpy float64 arrays of length order + 1.

    cutoff_hz: -3 dB frequency, Hz, in (0, fs/2); fs: sampling rate, Hz (the control rate);
    order: >= 1 (the thesis uses 3).
    """
    order = check_int_at_least("order", order, 1)
    if not (np.isfinite(fs) and fs > 0):
        raise ValueError(f"fs must be > 0 Hz, got {fs!r}")
    if not (np.isfinite(cutoff_hz) and 0 < cutoff_hz < 0.5 * fs):
        raise ValueError(f"cutoff_hz must be in (0, fs/2) = (0, {0.5 * fs}), got {cutoff_hz!r}")
    b, a = butter(int(order), cutoff_hz, btype="low", fs=fs)
    return np.asarray(b, np.float64), np.asarray(a, np.float64)


@functools.lru_cache(maxsize=64)
def _sos_cached(b: tuple[float, ...], a: tuple[float, ...]) -> np.ndarray:
    n = max(len(b), len(a))
    if n == 1:
        return np.array([[b[0] / a[0], 0.0, 0.0, 1.0, 0.0, 0.0]])
    return tf2sos(np.asarray(b), np.asarray(a))


def _sos(b, a) -> np.ndarray:
    """Validated (b, a) as second-order sections (n_sections, 6), float64, each with a0 = 1."""
    for name, c in (("b", b), ("a", a)):
        if not is_concrete(c):
            raise ValueError(
                f"{name} must be concrete filter coefficients (numpy or an evaluated jax array), not traced: "
                "close over them instead of passing them through jit/vmap"
            )
        arr = np.asarray(c, np.float64)
        if arr.ndim != 1 or arr.shape[0] < 1:
            raise ValueError(f"{name} must be a non-empty 1-D array of filter coefficients, got shape {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} must be finite, got NaN or inf")
    a_arr = np.asarray(a, np.float64)
    if a_arr[0] == 0.0:
        raise ValueError("a[0] must be nonzero")
    return _sos_cached(tuple(np.asarray(b, np.float64).tolist()), tuple(a_arr.tolist()))


class IIRState(NamedTuple):
    """Delay lines of the filter's second-order sections: z (n_sections, 2, *channels)."""

    z: Array


def _step(sos, z: Array, x: Array) -> tuple[Array, Array]:
    """One sample through the cascade; each section is a direct-form-II-transposed biquad.

    sos: (n_sections, 6) numpy constants or a (traced) array; z (n_sections, 2, *shape); x (*shape).
    """
    sos = jnp.asarray(sos, z.dtype)
    y = x
    zs = []
    for s in range(sos.shape[0]):
        b0, b1, b2, _, a1, a2 = (sos[s, i] for i in range(6))
        u = y
        y = b0 * u + z[s, 0]
        zs.append(jnp.stack([b1 * u - a1 * y + z[s, 1], b2 * u - a2 * y], axis=0))
    return y, jnp.stack(zs, axis=0)


def _dtype():
    return jnp.result_type(float)


def iir_init(b, a, shape: tuple[int, ...] = (), x0: Array | None = None) -> IIRState:
    """Initial delay lines for filtering signals of per-sample shape ``shape`` (e.g. (3,) for a force).

    x0: None for a filter at rest (zeros), or a (*shape) value the filter starts settled at (its
    output is then x0 for a constant input x0: no start-up transient). b, a: concrete coefficients.
    """
    sos = _sos(b, a)
    shape = tuple(int(s) for s in shape)
    if x0 is None:
        return IIRState(jnp.zeros((sos.shape[0], 2) + shape, _dtype()))
    x0 = jnp.asarray(x0, _dtype())
    if x0.shape != shape:
        raise ValueError(f"x0 must have shape {shape}, got {x0.shape}")
    check_finite("x0", x0)
    zi = jnp.asarray(sosfilt_zi(sos), _dtype())
    return IIRState(zi.reshape(zi.shape + (1,) * len(shape)) * x0)


def iir_step(b, a, state: IIRState, x: Array) -> tuple[Array, IIRState]:
    """One causal filter step: x (*shape) -> (y (*shape), new state). Pure; use inside ``lax.scan``.

    b, a: concrete coefficients (e.g. from ``butter_lowpass``, closed over by the jitted loop).
    """
    sos = _sos(b, a)
    x = jnp.asarray(x, _dtype())
    want = (sos.shape[0], 2) + x.shape
    if state.z.shape != want:
        raise ValueError(f"state.z must have shape {want} for x of shape {x.shape}, got {state.z.shape}")
    check_finite("x", x)
    y, z = _step(sos, state.z, x)
    return y, IIRState(z)


def _scan_filter(sos: np.ndarray, x: Array, z0: Array) -> tuple[Array, Array]:
    """Filter x (T, ...) along axis 0 from delay lines z0: (y (T, ...), final delay lines)."""

    def body(z, xt):
        y, z = _step(sos, z, xt)
        return z, y

    z_t, y = jax.lax.scan(body, z0, x)
    return y, z_t


def _prep_signal(x, axis: int) -> tuple[Array, int]:
    x = jnp.asarray(x, jnp.result_type(float))
    if x.ndim == 0:
        raise ValueError("x must have at least one axis (time)")
    if not -x.ndim <= axis < x.ndim:
        raise ValueError(f"axis {axis} out of range for x of shape {x.shape}")
    check_finite("x", x)
    return x, axis % x.ndim


@jax.jit
def _lfilter_jit(sos: Array, xt: Array) -> Array:
    return _scan_filter(sos, xt, jnp.zeros((sos.shape[0], 2) + xt.shape[1:], xt.dtype))[0]


@functools.partial(jax.jit, static_argnames=("padlen",))
def _filtfilt_jit(sos: Array, zi: Array, xt: Array, padlen: int) -> Array:
    first, last = xt[:1], xt[-1:]
    ext = jnp.concatenate([2 * first - xt[padlen:0:-1], xt, 2 * last - xt[-2 : -padlen - 2 : -1]], axis=0)
    zi = zi.reshape(zi.shape + (1,) * (xt.ndim - 1))
    y, _ = _scan_filter(sos, ext, zi * ext[0])
    y = y[::-1]
    y, _ = _scan_filter(sos, y, zi * y[0])
    return y[::-1][padlen:-padlen]


def lfilter(b, a, x: Array, axis: int = 0) -> Array:
    """Causal IIR filtering of x along ``axis`` from rest, as ``scipy.signal.lfilter(b, a, x, axis=axis)``.

    x: any shape with time along ``axis``; returns y of the same shape. One jitted ``lax.scan``
    (the coefficients are an argument: one compile per number of sections and signal shape).
    """
    sos = _sos(b, a)
    x, axis = _prep_signal(x, axis)
    y = _lfilter_jit(jnp.asarray(sos, x.dtype), jnp.moveaxis(x, axis, 0))
    return jnp.moveaxis(y, 0, axis)


def filtfilt(b, a, x: Array, axis: int = 0) -> Array:
    """Zero-phase filtering of logged data, as ``scipy.signal.filtfilt(b, a, x, axis=axis)`` (defaults).

    Odd extension of ``padlen = 3 * max(len(a), len(b))`` samples at both ends; forward and backward
    passes start settled at the first sample of what they filter (scipy's ``lfilter_zi`` rule).
    x: time along ``axis``, more than ``padlen`` samples; returns the same shape. The magnitude
    response is |H|^2 (a 3rd-order Butterworth is then 6 dB down at the cutoff), with no phase lag.
    """
    sos = _sos(b, a)
    padlen = 3 * max(np.shape(b)[0], np.shape(a)[0])
    x, axis = _prep_signal(x, axis)
    xt = jnp.moveaxis(x, axis, 0)
    if xt.shape[0] <= padlen:
        raise ValueError(f"x must have more than padlen={padlen} samples along axis {axis}, got {xt.shape[0]}")
    zi = jnp.asarray(sosfilt_zi(sos), x.dtype)
    y = _filtfilt_jit(jnp.asarray(sos, x.dtype), zi, xt, padlen)
    return jnp.moveaxis(y, 0, axis)
