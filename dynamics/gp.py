"""Exact Gaussian-process regression as a forward model (the thesis's GP alternative to the E-MDN).

One independent GP per output dimension, each with an ARD RBF kernel
k(z, z') = s² exp(−½ Σ_i (z_i − z'_i)² / ℓ_i²) and Gaussian noise of variance σ_n² (Rasmussen &
Williams 2006, Alg. 2.1). `posterior` factorises K + (σ_n² + jitter) I by Cholesky; `predict`
returns the mean and the variance *of a new observation* (latent variance + σ_n²).

Cost: the posterior is O(N³) time and O(N²) memory per output (N training points), a prediction
O(N) per query for the mean and O(N²) for the variance — why the thesis found GPs do not scale to its
data, and why `train.fitting.gp.fit` subsamples to `max_points`.

As a forward model (`GP`), the GP uses the same encoding as the E-MDN (`dynamics.encoding`): by default
inputs are (x, u) with angles as (cos, sin), normalised by the training data; outputs are the state
change Δ (angle changes wrapped), normalised; the prediction is x + Δ. An `Encoding` passed as `encoding`
(the push world's `sims.PushEncoding`, the arm's `ArmEncoding`) replaces both, as for the E-MDN: its
features, and the output frame δ = to_local(x, u, Δ), whose moments `from_local` maps back. So a user's
encoding helps every model. `Prediction.epistemic` is the latent (noise-free) variance, `Prediction.var`
adds the noise variance.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
from flax import struct
from jax import Array

from dynamics.checks import check_finite, check_last_dim, is_concrete
from dynamics.encoding import Encoding, Normaliser, StateCoding, encoding_to_dict, resolve_encoding
from dynamics.protocol import ForwardModel, Prediction

DEFAULT_JITTER = 1e-6
"""Added to the diagonal before the Cholesky factorisation, relative to the signal variance."""


class Hyper(NamedTuple):
    """Kernel hyperparameters, per output dimension (in the GP's normalised units).

    lengthscale: (dy, d) ARD lengthscales ℓ.  signal_var: (dy,) s².  noise_var: (dy,) σ_n².
    (Lower-rank arrays broadcast: a (d,) lengthscale and scalar variances serve every output.)
    """

    lengthscale: Array
    signal_var: Array
    noise_var: Array


@struct.dataclass
class GPState:
    """A GP posterior. Inputs/targets are stored normalised; `in_norm`/`out_norm` map raw <-> normalised.

    x_train: (n, d) normalised inputs.  y_train: (n, dy) normalised targets.
    chol: (dy, n, n) lower Cholesky factors of K + (σ_n² + jitter) I.  alpha: (dy, n) = K⁻¹ y.
    hyper: `Hyper` with full shapes (dy, d), (dy,), (dy,).  jitter: () the diagonal jitter used.
    coding: the encoding (`StateCoding` or an `Encoding`) when this GP is a forward model (static), else None.
    """

    x_train: Array
    y_train: Array
    chol: Array
    alpha: Array
    hyper: Hyper
    in_norm: Normaliser
    out_norm: Normaliser
    jitter: Array
    coding: Encoding | None = struct.field(pytree_node=False, default=None)


def rbf(z1: Array, z2: Array, lengthscale: Array, signal_var: Array) -> Array:
    """ARD RBF kernel matrix of one output: z1 (n, d), z2 (m, d), lengthscale (d,), signal_var () -> (n, m)."""
    a, b = z1 / lengthscale, z2 / lengthscale
    sq = jnp.sum(a**2, -1)[:, None] + jnp.sum(b**2, -1)[None, :] - 2.0 * a @ b.T
    return signal_var * jnp.exp(-0.5 * jnp.maximum(sq, 0.0))


def full_hyper(hyper: Hyper, dy: int, d: int) -> Hyper:
    """Broadcast `hyper` to shapes (dy, d), (dy,), (dy,) and check it is positive and finite."""
    ls = jnp.broadcast_to(jnp.asarray(hyper.lengthscale), (dy, d))
    sv = jnp.broadcast_to(jnp.asarray(hyper.signal_var), (dy,))
    nv = jnp.broadcast_to(jnp.asarray(hyper.noise_var), (dy,))
    for name, v in (("lengthscale", ls), ("signal_var", sv), ("noise_var", nv)):
        check_finite(f"hyper.{name}", v)
        if name != "noise_var" and is_concrete(v) and not bool(jnp.all(v > 0)):
            raise ValueError(f"hyper.{name} must be > 0")
    if is_concrete(nv) and not bool(jnp.all(nv >= 0)):
        raise ValueError("hyper.noise_var must be >= 0")
    return Hyper(ls, sv, nv)


def _factor(z: Array, y: Array, hyper: Hyper, jitter: float):
    """Cholesky factors and α for every output; z (n, d) and y (n, dy) normalised."""

    def one(ls, sv, nv, yk):
        K = rbf(z, z, ls, sv) + (nv + jitter * sv) * jnp.eye(z.shape[0], dtype=z.dtype)
        L = jnp.linalg.cholesky(K)
        return L, jax.scipy.linalg.cho_solve((L, True), yk)

    return jax.vmap(one)(hyper.lengthscale, hyper.signal_var, hyper.noise_var, y.T)


def log_marginal_likelihood(z: Array, y: Array, hyper: Hyper, jitter: float = DEFAULT_JITTER) -> Array:
    """Log marginal likelihood per output, log p(y_k | z, θ_k): z (n, d), y (n, dy) -> (dy,). O(n³)."""
    hyper = full_hyper(hyper, y.shape[-1], z.shape[-1])
    L, alpha = _factor(z, y, hyper, jitter)
    n = z.shape[0]
    return (
        -0.5 * jnp.sum(y.T * alpha, -1)
        - jnp.sum(jnp.log(jnp.diagonal(L, axis1=-2, axis2=-1)), -1)
        - 0.5 * n * math.log(2.0 * math.pi)
    )


def posterior(
    x_train: Array,
    y_train: Array,
    hyper: Hyper,
    *,
    in_norm: Normaliser | None = None,
    out_norm: Normaliser | None = None,
    jitter: float = DEFAULT_JITTER,
    coding: Encoding | None = None,
) -> GPState:
    """Condition the GP on data. x_train: (n, d), y_train: (n, dy) raw; hyper in normalised units.

    in_norm/out_norm: the normalisation applied before the GP (default: identity, so hyper is in raw
    units). jitter: diagonal floor jitter·s² added to K + σ_n² I. O(n³) time, O(dy·n²) memory.
    """
    x_train, y_train = jnp.asarray(x_train), jnp.asarray(y_train)
    if x_train.ndim != 2 or y_train.ndim != 2 or x_train.shape[0] != y_train.shape[0]:
        raise ValueError(f"x_train must be (n, d) and y_train (n, dy) with the same n, got {x_train.shape}, {y_train.shape}")
    if x_train.shape[0] == 0:
        raise ValueError("x_train is empty (n = 0)")
    check_finite("x_train", x_train)
    check_finite("y_train", y_train)
    n, d = x_train.shape
    dy = y_train.shape[1]
    in_norm = Normaliser.identity(d) if in_norm is None else in_norm
    out_norm = Normaliser.identity(dy) if out_norm is None else out_norm
    dtype = jnp.result_type(x_train, y_train, jnp.float32)
    in_norm = Normaliser(*(jnp.asarray(a, dtype) for a in in_norm))
    out_norm = Normaliser(*(jnp.asarray(a, dtype) for a in out_norm))
    hyper = full_hyper(hyper, dy, d)
    hyper = Hyper(*(jnp.asarray(a, dtype) for a in hyper))
    z, y = in_norm.apply(x_train.astype(dtype)), out_norm.apply(y_train.astype(dtype))
    return from_normalised(z, y, hyper, in_norm, out_norm, jitter, coding)


def from_normalised(
    z: Array,
    y: Array,
    hyper: Hyper,
    in_norm: Normaliser,
    out_norm: Normaliser,
    jitter: float = DEFAULT_JITTER,
    coding: Encoding | None = None,
) -> GPState:
    """The posterior on already-normalised data z (n, d), y (n, dy) (used by `posterior` and to
    rebuild a saved state exactly)."""
    hyper = full_hyper(hyper, y.shape[-1], z.shape[-1])
    L, alpha = _factor(z, y, hyper, jitter)
    return GPState(z, y, L, alpha, hyper, in_norm, out_norm, jnp.asarray(jitter, z.dtype), coding)


def _predict_latent(state: GPState, x: Array, chunk: int = 4096) -> tuple[Array, Array]:
    """Latent mean and variance (raw units), x: (..., d) -> (..., dy) each; rows in chunks of `chunk`."""
    lead, d = x.shape[:-1], x.shape[-1]
    z = state.in_norm.apply(x.reshape(-1, d).astype(state.x_train.dtype))
    h = state.hyper
    if z.shape[0] == 0:  # no queries: empty results (lax.map cannot take a batch of none)
        empty = jnp.zeros(lead + (state.y_train.shape[-1],), state.y_train.dtype)
        return empty, empty

    def rows(zq):  # zq: (d,) one query
        def one(ls, sv, L, a):
            k = rbf(zq[None], state.x_train, ls, sv)[0]  # (n,)
            v = jax.scipy.linalg.solve_triangular(L, k, lower=True)
            return k @ a, jnp.maximum(sv - v @ v, 0.0)

        return jax.vmap(one)(h.lengthscale, h.signal_var, state.chol, state.alpha)

    mean, var = jax.lax.map(rows, z, batch_size=min(chunk, max(z.shape[0], 1)))
    mean = state.out_norm.invert(mean)
    var = var * state.out_norm.std**2
    return mean.reshape(lead + (-1,)), var.reshape(lead + (-1,))


def predict(state: GPState, x: Array) -> tuple[Array, Array]:
    """Predictive mean and variance of a new observation at x: (..., d) -> ((..., dy), (..., dy)), raw units.

    var = latent variance + noise variance. O(n²) per query.
    """
    x = jnp.asarray(x)
    check_last_dim("x", x, state.x_train.shape[-1])
    check_finite("x", x)
    mean, latent = _predict_latent(state, x)
    return mean, latent + state.hyper.noise_var * state.out_norm.std**2


def as_forward_model(state: GPState) -> ForwardModel:
    """The GP as a ForwardModel (x (..., dx), u (..., du)) -> Prediction, leading axes broadcast.

    With `state.coding` set (a `GP` dynamics posterior) it predicts x + Δ from the encoded features, Δ's
    moments mapped from the coding's output frame by `from_local`; without, its inputs are concat(x, u) and
    its output is the next state itself.
    epistemic = latent variance; var = latent + noise variance.
    """
    coding = state.coding

    def forward(x: Array, u: Array) -> Prediction:
        x, u = jnp.asarray(x, jnp.float32), jnp.asarray(u, jnp.float32)
        check_finite("x", x)
        check_finite("u", u)
        if coding is not None:
            check_last_dim("x", x, coding.state_dim)
            check_last_dim("u", u, coding.action_dim)
            z = coding.features(x, u)
        else:
            lead = jnp.broadcast_shapes(x.shape[:-1], u.shape[:-1])
            z = jnp.concatenate([jnp.broadcast_to(x, lead + x.shape[-1:]), jnp.broadcast_to(u, lead + u.shape[-1:])], -1)
        check_last_dim("features of (x, u)", z, state.x_train.shape[-1])
        mean, latent = _predict_latent(state, z)
        noise = state.hyper.noise_var * state.out_norm.std**2
        if coding is not None:
            local = mean
            mean, latent = coding.from_local(x, u, local, latent)
            noise = coding.from_local(x, u, local, jnp.broadcast_to(noise, local.shape))[1]
            mean = coding.compose(jnp.broadcast_to(x, mean.shape), mean)
        return Prediction(mean.astype(jnp.float32), (latent + noise).astype(jnp.float32), latent.astype(jnp.float32))

    return forward


@dataclasses.dataclass(frozen=True)
class GP:
    """A GP forward model of (x, u) -> x_next with the E-MDN's encoding (see module docstring).

    state_dim, action_dim: dx, du.  angle_dims: state entries that are angles (push world: (2,)).
    encoding: None (`StateCoding(state_dim, action_dim, angle_dims)`), an `Encoding` of the same dims, or its
      `encoding_to_dict` form, as `dynamics.emdn.EMDN` takes it; with angle_dims left at (), the encoding's.
    """

    state_dim: int
    action_dim: int
    angle_dims: tuple[int, ...] = ()
    encoding: Encoding | None = None

    def __post_init__(self):
        enc, angles = resolve_encoding(self.encoding, self.state_dim, self.action_dim, self.angle_dims, cast_int=True)
        object.__setattr__(self, "encoding", enc)
        object.__setattr__(self, "angle_dims", angles)
        StateCoding(self.state_dim, self.action_dim, self.angle_dims)  # validates

    @property
    def coding(self) -> Encoding:
        """`encoding`, or the default `StateCoding(state_dim, action_dim, angle_dims)`."""
        if self.encoding is not None:
            return self.encoding
        return StateCoding(self.state_dim, self.action_dim, self.angle_dims)

    def config_dict(self) -> dict:
        return {"state_dim": self.state_dim, "action_dim": self.action_dim, "angle_dims": list(self.angle_dims),
                "encoding": None if self.encoding is None else encoding_to_dict(self.encoding)}

    def data(self, x: Array, u: Array, x_next: Array) -> tuple[Array, Array]:
        """Regression data of transitions: features (n, F) and the state changes in the coding's output frame,
        δ = to_local(x, u, Δ) (n, dx) (Δ with angle changes wrapped; δ = Δ for the default coding)."""
        c = self.coding
        return c.features(x, u), c.to_local(x, u, c.delta(x, x_next))

    def attach(self, state: GPState) -> GPState:
        """`state` (a posterior on `data(...)`) marked as this model's forward model."""
        if state.x_train.shape[-1] != self.coding.feature_dim or state.y_train.shape[-1] != self.state_dim:
            raise ValueError(
                f"GP state has inputs {state.x_train.shape[-1]} / outputs {state.y_train.shape[-1]}, "
                f"model needs {self.coding.feature_dim} / {self.state_dim}"
            )
        return state.replace(coding=self.coding)

    def bind(self, state: GPState) -> ForwardModel:
        """The ForwardModel of this posterior (see `as_forward_model`)."""
        return as_forward_model(self.attach(state))

    def predict(self, state: GPState, x: Array, u: Array) -> Prediction:
        return self.bind(state)(x, u)
