"""Input/output encoding shared by the learned forward models (E-MDN and GP).

Learned models see a state-action pair `(x, u)` as a feature vector in which every angle is replaced by
its (cos, sin), and they predict the *change* of the state `Δ = x_next − x`, with angle changes wrapped
to (−π, π]. `StateCoding` holds which state dimensions are angles; `Normaliser` holds the per-feature
mean and standard deviation taken from the training data, stored with a model's parameters.

`Encoding` is the protocol an E-MDN accepts in place of `StateCoding` (`EMDN(..., encoding=...)`): its own
features of (x, u), and a *local frame* of the output, δ = to_local(x, u, Δ), in which the outcome is
simpler to learn (the push world's `sims.push.PushEncoding`: the change along and across the push). The
model predicts δ and maps its moments back with `from_local`. `StateCoding` is the identity frame.
An encoding serialises as {"name", "config"} (`encoding_to_dict`); `register_encoding` makes a name
loadable (`encoding_from_dict`), which a module defining an encoding does when it is imported.
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar, NamedTuple, Protocol, runtime_checkable

import jax.numpy as jnp
from jax import Array

from dynamics.checks import check_int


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

    name: ClassVar[str] = "state"

    state_dim: int
    action_dim: int
    angle_dims: tuple[int, ...] = ()

    def __post_init__(self):
        object.__setattr__(self, "state_dim", check_int("state_dim", self.state_dim, 1))
        object.__setattr__(self, "action_dim", check_int("action_dim", self.action_dim, 0))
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

    def feature_index(self, dims: tuple[int, ...]) -> tuple[int, ...]:
        """Feature entries that hold the (raw) state entries `dims`: the plain dims come first, in order."""
        plain = self.plain_dims
        for d in dims:
            if d not in plain:
                raise ValueError(f"state entry {d} is not a plain feature of this coding (plain: {plain})")
        return tuple(plain.index(d) for d in dims)

    def angle_feature_index(self, dim: int) -> tuple[int, int]:
        """Feature entries (cos, sin) of the angle state entry `dim`."""
        if dim not in self.angle_dims:
            raise ValueError(f"state entry {dim} is not an angle of this coding (angles: {self.angle_dims})")
        k, base = self.angle_dims.index(dim), len(self.plain_dims)
        return base + k, base + len(self.angle_dims) + k

    def to_local(self, x: Array, u: Array, delta: Array) -> Array:
        """The change in the model's output frame: here the world frame itself, δ = Δ (..., dx)."""
        return jnp.asarray(delta)

    def from_local(self, x: Array, u: Array, local: Array, var: Array) -> tuple[Array, Array]:
        """Mean and diagonal variance of Δ from those of δ (..., dx): here unchanged."""
        return jnp.asarray(local), jnp.asarray(var)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self) | {"angle_dims": list(self.angle_dims)}


@runtime_checkable
class Encoding(Protocol):
    """How a learned model encodes (x, u) and in which frame it predicts the state change.

    Attributes: `name` (class-level, the registry key), `state_dim` dx, `action_dim` du, `angle_dims`,
    `plain_dims` (the non-angle state entries), `feature_dim` F. Methods, all broadcasting over leading axes:

      features(x (..., dx), u (..., du)) -> (..., F)
      feature_index(dims) -> the feature entries holding the raw state entries `dims` (the E-MDN's prior
          reads the position from them)
      delta(x, x_next) -> Δ (..., dx), angle changes wrapped;  compose(x, Δ) -> x + Δ, angles wrapped
      to_local(x, u, Δ) -> δ = Rᵀ Δ (..., dx), the change in the output frame of (x, u)
      from_local(x, u, δ, v) -> (R δ, diag(R diag(v) Rᵀ)): mean and diagonal variance in the world frame;
          δ and v may carry extra leading axes (members) that broadcast against x and u
      to_dict() -> JSON-able constructor arguments (`type(enc)(**to_dict())` rebuilds it)

    R must be orthogonal for each (x, u), so densities in the two frames are equal (unit Jacobian): the
    E-MDN's `log_prob` is evaluated in the local frame. `StateCoding` is the identity frame (R = I).
    """

    name: ClassVar[str]
    state_dim: int
    action_dim: int
    angle_dims: tuple[int, ...]

    @property
    def plain_dims(self) -> tuple[int, ...]: ...

    @property
    def feature_dim(self) -> int: ...

    def features(self, x: Array, u: Array) -> Array: ...

    def feature_index(self, dims: tuple[int, ...]) -> tuple[int, ...]: ...

    def delta(self, x: Array, x_next: Array) -> Array: ...

    def compose(self, x: Array, delta: Array) -> Array: ...

    def to_local(self, x: Array, u: Array, delta: Array) -> Array: ...

    def from_local(self, x: Array, u: Array, local: Array, var: Array) -> tuple[Array, Array]: ...

    def to_dict(self) -> dict: ...


_ENCODINGS: dict[str, type] = {"state": StateCoding}


def register_encoding(cls: type) -> type:
    """Make encodings of class `cls` loadable under `cls.name` (`encoding_from_dict`); usable as a decorator."""
    name = getattr(cls, "name", None)
    if not isinstance(name, str) or not name:
        raise ValueError(f"an encoding class needs a non-empty class attribute `name`, got {name!r}")
    known = _ENCODINGS.get(name)
    if known is not None and known is not cls and known.__qualname__ != cls.__qualname__:
        raise ValueError(f"encoding name {name!r} is already taken by {known.__module__}.{known.__qualname__}")
    _ENCODINGS[name] = cls
    return cls


def encoding_to_dict(encoding: Encoding) -> dict[str, Any]:
    """{"name": the registry key, "config": its constructor arguments}, JSON-able."""
    return {"name": type(encoding).name, "config": encoding.to_dict()}


def encoding_from_dict(d: dict[str, Any]) -> Encoding:
    """The encoding that `encoding_to_dict` wrote (its module must have been imported to register it)."""
    if not isinstance(d, dict) or not isinstance(d.get("name"), str) or not isinstance(d.get("config", {}), dict):
        raise ValueError(f"an encoding is given as {{'name': str, 'config': dict}}, got {d!r}")
    cls = _ENCODINGS.get(d["name"])
    if cls is None:
        raise ValueError(f"unknown encoding {d['name']!r} (registered: {sorted(_ENCODINGS)}); import the module "
                         "that defines it")
    config = {k: (tuple(v) if isinstance(v, list) else v) for k, v in d.get("config", {}).items()}
    return cls(**config)


def resolve_encoding(encoding, state_dim: int, action_dim: int, angle_dims, *,
                     cast_int: bool) -> tuple[Encoding | None, tuple]:
    """A model's `encoding` and `angle_dims` arguments resolved and checked against each other.

    Args:
      encoding: None, an `Encoding`, or its `encoding_to_dict` form (rebuilt by `encoding_from_dict`).
      state_dim, action_dim: the model's dx, du; an encoding must have the same.
      angle_dims: the model's angle entries; left at (), the encoding's are taken.
      cast_int: return angle_dims with each entry cast by `int` (the GP), or as given (the E-MDN, which
        checks them with `check_int` later).

    Returns:
      (the `Encoding` or None, angle_dims as a tuple). `ValueError` if `encoding` is not an `Encoding`, has
      other dims, or has angle dims other than angle_dims (compared as ints).
    """
    if isinstance(encoding, dict):
        encoding = encoding_from_dict(encoding)
    if encoding is not None:
        if not isinstance(encoding, Encoding):
            raise ValueError(f"encoding must be a dynamics.encoding.Encoding or None, got {type(encoding).__name__}")
        if (encoding.state_dim, encoding.action_dim) != (state_dim, action_dim):
            raise ValueError(f"encoding is for state_dim {encoding.state_dim}, action_dim {encoding.action_dim}; "
                             f"the model has {state_dim}, {action_dim}")
        if tuple(angle_dims) == ():
            angle_dims = tuple(encoding.angle_dims)
    angle_dims = tuple(int(a) for a in angle_dims) if cast_int else tuple(angle_dims)
    if encoding is not None and tuple(int(a) for a in angle_dims) != tuple(encoding.angle_dims):
        raise ValueError(f"angle_dims {angle_dims} differ from the encoding's {tuple(encoding.angle_dims)}")
    return encoding, angle_dims


class Normaliser(NamedTuple):
    """Per-feature affine normalisation z = (v − mean) / std; mean, std: (d,)."""

    mean: Array
    std: Array

    @staticmethod
    def fit(v: Array, min_std: float = 1e-6) -> "Normaliser":
        """Mean and standard deviation of data v: (n, d) over its first axis; jit-able.

        A column that does not vary (std <= min_std · max(1, |mean|): one point, identical points, a constant
        feature) keeps its own units (std 1) rather than being divided by a floor: a model's variances are
        scaled back by std², so a floor of 1e-6 would make it claim σ ≈ 1e-6 of that output everywhere, and
        a feature constant in the data would count a change of 1e-6 as far from every datum.
        """
        v = jnp.asarray(v, jnp.float32)
        mean, std = jnp.mean(v, axis=0), jnp.std(v, axis=0)
        flat = std <= min_std * jnp.maximum(1.0, jnp.abs(mean))
        return Normaliser(mean, jnp.where(flat, 1.0, std))

    @staticmethod
    def identity(d: int) -> "Normaliser":
        return Normaliser(jnp.zeros((d,), jnp.float32), jnp.ones((d,), jnp.float32))

    def apply(self, v: Array) -> Array:
        return (v - self.mean) / self.std

    def invert(self, z: Array) -> Array:
        return z * self.std + self.mean
