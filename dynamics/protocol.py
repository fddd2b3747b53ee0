"""The one contract between layers: a forward model maps (x, u) to a `Prediction`.

A physics world, a Gaussian process, an E-MDN ensemble and a trained IGMM are all just
`ForwardModel`s to a planner (README.md, "Packages": the layers and what crosses between them). Planners call
a model through `predict_batch` (per item, vmapped, or once on a `batched` model's whole batch). The checks
that every layer's entry points share (finite arrays, shapes, the ranges of settings) live in `dynamics.checks`.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from dynamics.layers import small_dots


class Prediction(NamedTuple):
    """A predictive distribution over the next state, diagonal per dimension.

    mean:      (..., dx) next-state mean
    var:       (..., dx) total predictive variance (aleatoric + epistemic)
    epistemic: (..., dx) variance of the members' means; zeros where a model has none
    """

    mean: Array
    var: Array
    epistemic: Array


ForwardModel = Callable[[Array, Array], Prediction]
"""(x: (..., dx), u: (..., du)) -> Prediction; pure and jittable."""


def as_prediction(out: Prediction | Array) -> Prediction:
    """Wrap a plain next state (a deterministic model) as a zero-variance `Prediction`."""
    if isinstance(out, Prediction):
        return out
    out = jnp.asarray(out)
    zeros = jnp.zeros_like(out)
    return Prediction(out, zeros, zeros)


def broadcast_single(fn: Callable, x: Array, u: Array, x_dim: int, u_dim: int):
    """Apply `fn(x: (x_dim,), u: (u_dim,))` over broadcast leading axes of `x` and `u` with one vmap."""
    lead = jnp.broadcast_shapes(x.shape[:-1], u.shape[:-1])
    xf = jnp.broadcast_to(x, lead + (x_dim,)).reshape(-1, x_dim)
    uf = jnp.broadcast_to(u, lead + (u_dim,)).reshape(-1, u_dim)
    out = jax.vmap(fn)(xf, uf)
    return jax.tree_util.tree_map(lambda a: a.reshape(lead + a.shape[1:]), out)


class Batched(NamedTuple):
    """A forward model that takes a whole batch: fn(x (B, dx), u (B, du)) -> `Prediction` of (B, dx) arrays
    or next states (B, dx) (pytorch_mppi's form). Make one with `batched(fn)`; call it like `fn`."""

    fn: Callable

    def __call__(self, x: Array, u: Array):
        return self.fn(x, u)


def batched(fn: Callable) -> Batched:
    """Mark `fn` as batched: planners call it once on all their samples instead of vmapping it per sample."""
    if not callable(fn):
        raise ValueError(f"batched needs a callable model, got {type(fn).__name__}")
    return fn if isinstance(fn, Batched) else Batched(fn)


def predict_batch(model: Callable, x: Array, u: Array) -> Prediction:
    """A model over a batch, as planners call it: x (B, dx), u (B, du) -> `Prediction` (B, dx).

    A `batched` model is called once on the batch; any other is a per-item model `model(x (dx,), u (du,))`,
    vmapped over the B items. Either way its products over a handful of inputs (a first layer's fan-in, at
    most `dynamics.layers.SMALL_FANIN`) are done as multiply-adds (`dynamics.layers.small_dots`), which
    XLA:CPU runs faster than its generic dot; the values are the same up to float rounding order.
    """
    if isinstance(model, Batched):
        fn = lambda x, u: as_prediction(model.fn(x, u))  # noqa: E731
    else:
        fn = jax.vmap(lambda xi, ui: as_prediction(model(xi, ui)))
    out = small_dots(fn)(x, u)
    if out.mean.shape != x.shape:
        raise ValueError(f"the model must return next states of shape {x.shape} for a batch x of that shape, "
                         f"got {out.mean.shape}")
    return out
