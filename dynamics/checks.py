"""The one home of the type and range checks that every config and public entry point shares.

Arrays: `check_finite` (no NaN or inf in a concrete array; tracers pass), `nonfinite_leaf` (the first pytree leaf
that is not finite), `check_last_dim` (a shape (..., size)), `is_concrete` (values inspectable now). Scalar
settings, each returning the value normalised (a Python int, float or bool) or raising `ValueError` that names
the setting and what it may be: `check_int` (an integer in [low, high], at most `INT32_MAX` by default),
`check_positive_int` (an int > 0), `check_int_at_least` (an int >= low), `check_seed` (in [0, `SEED_MAX`]),
`check_real` (a finite number in a range; `range_text` says a range as the messages do), `check_real_tuple` (a
number or a sequence as `size` finite floats), `check_bool` (True or False) and `check_choice` (one of a few
values). A bool is never taken for an integer or a number (as a sequence's entry `check_real_tuple` reads it as 0/1).

No JAX at import: `import dynamics` (and so `fmplan --version`) stays fast; the array checks import it on use.
"""

from __future__ import annotations

import math
from typing import Iterable

import jax
import numpy as np

INT32_MAX = 2**31 - 1
"""The largest size or count a setting may have: JAX's integers are 32-bit (x64 off), and so are its indices."""

SEED_MAX = 2**32 - 1
"""The largest seed: `jax.random.key(seed)` keeps a seed's low 32 bits (x64 off), so a larger seed (or a negative
one) would silently give the key of another."""


# ------------------------------------------------------------------------------------------------------ arrays
def is_concrete(x) -> bool:
    """True for an array whose values can be inspected now (not a tracer inside jit/vmap/grad)."""
    return not isinstance(x, jax.core.Tracer)


def check_finite(name: str, x) -> None:
    """Raise `ValueError` naming `name` if a concrete array holds NaN or inf (tracers pass through)."""
    if is_concrete(x):
        arr = np.asarray(x)
        if arr.dtype.kind in "fc" and not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} must be finite, got NaN or inf")


def nonfinite_leaf(tree) -> tuple[str, int, int] | None:
    """The first floating leaf of a pytree that holds NaN or inf, as (its path "a/b", how many entries, of how
    many), or None where every leaf is finite (concrete arrays only)."""
    for keys, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]:
        a = np.asarray(leaf)
        if a.dtype.kind in "fc" and not np.all(np.isfinite(a)):
            path = "/".join(str(getattr(k, "key", getattr(k, "name", getattr(k, "idx", k)))) for k in keys)
            return path, int(np.sum(~np.isfinite(a))), int(a.size)
    return None


def check_last_dim(name: str, x, size: int) -> None:
    """Raise `ValueError` unless `x` has at least one axis and its last axis has `size` entries."""
    shape = getattr(x, "shape", None)
    if shape is None or len(shape) == 0 or shape[-1] != size:
        raise ValueError(f"{name} must have shape (..., {size}), got {tuple(shape) if shape is not None else type(x).__name__}")


# ---------------------------------------------------------------------------------------------------- integers
def _is_int(v, numpy: bool = True) -> bool:
    """An integer, not a bool: a Python int, or also a NumPy integer where `numpy` (numpy=False: a config that
    keeps the value as given, not the int returned, takes Python ints only)."""
    return not isinstance(v, bool) and isinstance(v, (int, np.integer) if numpy else int)


def check_int(name: str, v, low: int = 0, high: int = INT32_MAX) -> int:
    """`v` as a Python int, or `ValueError` naming `name` and the range [low, high]: a bool, a float (even 3.0),
    a string, or an integer outside the range is refused (a NumPy integer is accepted). The default high is
    `INT32_MAX`."""
    text = f"{name} must be >= {low} and at most {high} (an integer)"
    if not _is_int(v):
        raise ValueError(f"{text}, got {v!r}")
    if not low <= int(v) <= high:
        raise ValueError(f"{text}, got {int(v)}")
    return int(v)


def _check_int_from(name: str, v, low: int, high: int | None, text: str, numpy: bool) -> int:
    if not (_is_int(v, numpy) and low <= v and (high is None or v <= high)):
        at_most = "" if high is None else f" (at most {high})"
        raise ValueError(f"{name} must be an int {text}{at_most}, got {v!r}")
    return int(v)


def check_positive_int(name: str, v, high: int | None = None, *, numpy: bool = True) -> int:
    """`v` as a Python int > 0 (and <= `high` where given), or `ValueError` "`name` must be an int > 0, got v".
    A bool, a float or a string is refused; a NumPy integer is accepted where `numpy`."""
    return _check_int_from(name, v, 1, high, "> 0", numpy)


def check_int_at_least(name: str, v, low: int, *, numpy: bool = True) -> int:
    """`v` as a Python int >= `low`, or `ValueError` "`name` must be an int >= low, got v". A bool, a float or a
    string is refused; a NumPy integer is accepted where `numpy`."""
    return _check_int_from(name, v, low, None, f">= {low}", numpy)


def check_seed(name: str, v) -> int:
    """A seed as an int in [0, `SEED_MAX`] (what `jax.random.key` tells apart), or `ValueError` saying so."""
    try:
        return check_int(name, v, 0, SEED_MAX)
    except ValueError as err:
        raise ValueError(f"{err} (jax.random keeps a seed's low 32 bits: a seed outside this range would be "
                         "another seed's key)") from None


# ------------------------------------------------------------------------------------------ reals, bools, choices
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


def check_real(name: str, v, low: float | None = None, high: float | None = None, low_open: bool = False,
               high_open: bool = False) -> float:
    """`v` as a finite float in the range (`range_text`), or `ValueError` "`name` must be a finite number > 0,
    got v": a bool, a string, NaN, ±inf or a value outside the range is refused (NumPy scalars are accepted)."""
    text = " ".join(t for t in ("a finite number", range_text(low, high, low_open, high_open)) if t)
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not math.isfinite(v):
        raise ValueError(f"{name} must be {text}, got {v!r}")
    x = float(v)
    below = low is not None and (x <= low if low_open else x < low)
    above = high is not None and (x >= high if high_open else x > high)
    if below or above:
        raise ValueError(f"{name} must be {text}, got {v!r}")
    return x


def check_real_tuple(name: str, value, size: int, *, scalar: bool = True) -> tuple[float, ...]:
    """`value` as `size` finite floats, or `ValueError` naming `name`: a sequence of `size` numbers, or (where
    `scalar`) one number, repeated. A bool alone is refused; NaN and ±inf are refused."""
    if scalar and not isinstance(value, bool) and isinstance(value, (int, float, np.integer, np.floating)):
        value = (value,) * size
    try:
        out = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        what = f"a number or a sequence of {size} numbers" if scalar else f"a sequence of {size} numbers"
        raise ValueError(f"{name} must be {what}, got {value!r}") from None
    if len(out) != size:
        raise ValueError(f"{name} must have {size} entries, got {len(out)}")
    if not all(math.isfinite(v) for v in out):
        raise ValueError(f"{name} must be finite, got {out}")
    return out


def check_bool(name: str, v) -> bool:
    """`v` as a Python bool (a NumPy bool is accepted), or `ValueError` "`name` must be True or False, got v"
    (1, "yes" and None are refused)."""
    if not isinstance(v, (bool, np.bool_)):
        raise ValueError(f"{name} must be True or False, got {v!r}")
    return bool(v)


def check_choice(name: str, v, choices: Iterable):
    """`v` where it is one of `choices` (compared with ==), or `ValueError` "`name` must be one of (...), got v"."""
    choices = tuple(choices)
    try:
        known = v in choices
    except (TypeError, ValueError):  # an array, whose == is elementwise
        known = False
    if not known:
        raise ValueError(f"{name} must be one of {choices}, got {v!r}")
    return v
