"""The one contract between layers: a forward model maps (x, u) to a `Prediction`.

A physics world, a Gaussian process, an E-MDN ensemble and a trained IGMM are all just
`ForwardModel`s to a planner (see ../shared/DESIGN.md). The checks that every layer's public entry points
share live here too: finite arrays (`check_finite`), shapes (`check_last_dim`), and the ranges of scalar
settings (`check_int`, `check_seed`, `check_real`; `range_text` says a range as their messages do).
"""

from __future__ import annotations

import math
from typing import Callable, NamedTuple

import jax.numpy as jnp
from jax import Array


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


def is_concrete(x) -> bool:
    """True for an array whose values can be inspected now (not a tracer inside jit/vmap/grad)."""
    import jax

    return not isinstance(x, jax.core.Tracer)


def check_finite(name: str, x) -> None:
    """Raise `ValueError` naming `name` if a concrete array holds NaN or inf (tracers pass through)."""
    import numpy as np

    if is_concrete(x):
        arr = np.asarray(x)
        if arr.dtype.kind in "fc" and not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} must be finite, got NaN or inf")


def nonfinite_leaf(tree) -> tuple[str, int, int] | None:
    """The first floating leaf of a pytree that holds NaN or inf, as (its path "a/b", how many entries, of how
    many), or None where every leaf is finite (concrete arrays only)."""
    import jax
    import numpy as np

    for keys, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]:
        a = np.asarray(leaf)
        if a.dtype.kind in "fc" and not np.all(np.isfinite(a)):
            path = "/".join(str(getattr(k, "key", getattr(k, "name", getattr(k, "idx", k)))) for k in keys)
            return path, int(np.sum(~np.isfinite(a))), int(a.size)
    return None


INT32_MAX = 2**31 - 1
"""The largest size or count a setting may have: JAX's integers are 32-bit (x64 off), and so are its indices."""

SEED_MAX = 2**32 - 1
"""The largest seed: `jax.random.key(seed)` keeps a seed's low 32 bits (x64 off), so a larger seed (or a negative
one) would silently give the key of another."""


def range_text(low: float | None = None, high: float | None = None, low_open: bool = False,
               high_open: bool = False) -> str:
    """A range as an error message says it: "> 0", ">= 1", "<= 5", "in [0, 1)" (None or ±inf: no bound)."""
    lo = None if low is None or low == -math.inf else low
    hi = None if high is None or high == math.inf else high
    if lo is not None and hi is not None:
        return f"in {'(' if low_open else '['}{lo:g}, {hi:g}{')' if high_open else ']'}"
    if lo is not None:
        return f"{'>' if low_open else '>='} {lo:g}"
    if hi is not None:
        return f"{'<' if high_open else '<='} {hi:g}"
    return ""


def check_int(name: str, v, low: int = 0, high: int = INT32_MAX) -> int:
    """`v` as a Python int, or `ValueError` naming `name` and the range [low, high]: a bool, a float (even 3.0),
    a string, or an integer outside the range is refused. The default high is `INT32_MAX`."""
    import numpy as np

    text = f"{name} must be >= {low} and at most {high} (an integer)"
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
        raise ValueError(f"{text}, got {v!r}")
    if not low <= int(v) <= high:
        raise ValueError(f"{text}, got {int(v)}")
    return int(v)


def check_seed(name: str, v) -> int:
    """A seed as an int in [0, `SEED_MAX`] (what `jax.random.key` tells apart), or `ValueError` saying so."""
    try:
        return check_int(name, v, 0, SEED_MAX)
    except ValueError as err:
        raise ValueError(f"{err} (jax.random keeps a seed's low 32 bits: a seed outside this range would be "
                         "another seed's key)") from None


def check_real(name: str, v, low: float | None = None, high: float | None = None, low_open: bool = False,
               high_open: bool = False) -> float:
    """`v` as a finite float in the range (`range_text`), or `ValueError` naming `name`: a bool, a string, NaN,
    ±inf or a value outside the range is refused."""
    import numpy as np

    text = " ".join(t for t in ("a finite number", range_text(low, high, low_open, high_open)) if t)
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not math.isfinite(v):
        raise ValueError(f"{name} must be {text}, got {v!r}")
    x = float(v)
    below = low is not None and (x <= low if low_open else x < low)
    above = high is not None and (x >= high if high_open else x > high)
    if below or above:
        raise ValueError(f"{name} must be {text}, got {v!r}")
    return x


def check_last_dim(name: str, x, size: int) -> None:
    """Raise `ValueError` unless `x` has at least one axis and its last axis has `size` entries."""
    shape = getattr(x, "shape", None)
    if shape is None or len(shape) == 0 or shape[-1] != size:
        raise ValueError(f"{name} must have shape (..., {size}), got {tuple(shape) if shape is not None else type(x).__name__}")


def broadcast_single(fn: Callable, x: Array, u: Array, x_dim: int, u_dim: int):
    """Apply `fn(x: (x_dim,), u: (u_dim,))` over broadcast leading axes of `x` and `u` with one vmap."""
    import jax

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
    import jax

    from dynamics.layers import small_dots

    if isinstance(model, Batched):
        fn = lambda x, u: as_prediction(model.fn(x, u))  # noqa: E731
    else:
        fn = jax.vmap(lambda xi, ui: as_prediction(model(xi, ui)))
    out = small_dots(fn)(x, u)
    if out.mean.shape != x.shape:
        raise ValueError(f"the model must return next states of shape {x.shape} for a batch x of that shape, "
                         f"got {out.mean.shape}")
    return out
