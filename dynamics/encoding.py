"""Input/output encoding shared by the learned forward models (E-MDN and GP).

Learned models see a state-action pair `(x, u)` as a feature vector in which every angle is replaced by
its (cos, sin), and they predict the *change* of the state `Δ = x_next − x`, with angle changes wrapped
to (−π, π]. `StateCoding` holds which state dimensions are angles; `Normaliser` holds the per-feature
mean and standard deviation taken from the training data, stored with a model's parameters.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax.numpy as jnp
from jax import Array


def wrap_angle(a: Array) -> Array:
    """Wrap angles (rad, any shape) to (−π, π]."""
    w = jnp.mod(a + jnp.pi, 2.0 * jnp.pi) - jnp.pi
    return jnp.where(w <= -jnp.pi, w + 2.0 * jnp.pi, w)


@dataclasses.dataclass(frozen=True)
class StateCoding:
    """How a learned model encodes `(x, u)` and decodes its output into a next state.

    state_dim:  dx, length of a state; action_dim: du, length of an action.
    angle_dims: indices of the state entries that are angles (rad); each is fed as (cos, sin) and its
                change is wrapped. The push world's pose (x, y, θ) uses `angle_dims=(2,)`.
    Feature layout: the non-angle state entries (in order), then (cos, sin) of each angle, then u.
    """

    state_dim: int
    action_dim: int
    angle_dims: tuple[int, ...] = ()

    def __post_init__(self):
        if self.state_dim < 1:
            raise ValueError(f"state_dim must be >= 1, got {self.state_dim}")
        if self.action_dim < 0:
            raise ValueError(f"action_dim must be >= 0, got {self.action_dim}")
        object.__setattr__(self, "angle_dims", tuple(int(a) for a in self.angle_dims))
        for a in self.angle_dims:
            if not 0 <= a < self.state_dim:
                raise ValueError(f"angle_dims entries must lie in [0, {self.state_dim}), got {a}")
        if len(set(self.angle_dims)) != len(self.angle_dims):
            raise ValueError(f"angle_dims must not repeat, got {self.angle_dims}")

    @property
    def plain_dims(self) -> tuple[int, ...]:
        """State indices that are not angles (e.g. the position (0, 1) of the push pose)."""
        return tuple(i for i in range(self.state_dim) if i not in self.angle_dims)

    @property
    def feature_dim(self) -> int:
        """Length of `features(x, u)`: plain dims + 2 per angle + du."""
        return len(self.plain_dims) + 2 * len(self.angle_dims) + self.action_dim

    def features(self, x: Array, u: Array) -> Array:
        """x: (..., dx), u: (..., du) -> (..., feature_dim), leading axes broadcast."""
        lead = jnp.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        x = jnp.broadcast_to(x, lead + x.shape[-1:])
        u = jnp.broadcast_to(u, lead + u.shape[-1:])
        parts = [x[..., list(self.plain_dims)]]
        if self.angle_dims:
            ang = x[..., list(self.angle_dims)]
            parts += [jnp.cos(ang), jnp.sin(ang)]
        parts.append(u)
        return jnp.concatenate(parts, axis=-1)

    def delta(self, x: Array, x_next: Array) -> Array:
        """The change x_next − x (..., dx), with the angle entries wrapped to (−π, π]."""
        d = jnp.asarray(x_next) - jnp.asarray(x)
        if self.angle_dims:
            idx = jnp.asarray(self.angle_dims)
            d = d.at[..., idx].set(wrap_angle(d[..., idx]))
        return d

    def compose(self, x: Array, delta: Array) -> Array:
        """x + delta (..., dx), angle entries wrapped to (−π, π]."""
        out = jnp.asarray(x) + jnp.asarray(delta)
        if self.angle_dims:
            idx = jnp.asarray(self.angle_dims)
            out = out.at[..., idx].set(wrap_angle(out[..., idx]))
        return out

    def to_dict(self) -> dict:
        return dataclasses.asdict(self) | {"angle_dims": list(self.angle_dims)}


class Normaliser(NamedTuple):
    """Per-feature affine normalisation z = (v − mean) / std; mean, std: (d,)."""

    mean: Array
    std: Array

    @staticmethod
    def fit(v: Array, min_std: float = 1e-6) -> "Normaliser":
        """Mean and standard deviation of data v: (n, d) over its first axis (std floored at min_std)."""
        v = jnp.asarray(v, jnp.float32)
        return Normaliser(jnp.mean(v, axis=0), jnp.maximum(jnp.std(v, axis=0), min_std))

    @staticmethod
    def identity(d: int) -> "Normaliser":
        return Normaliser(jnp.zeros((d,), jnp.float32), jnp.ones((d,), jnp.float32))

    def apply(self, v: Array) -> Array:
        return (v - self.mean) / self.std

    def invert(self, z: Array) -> Array:
        return z * self.std + self.mean
