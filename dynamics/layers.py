"""Dense-layer products for networks with few inputs.

A forward model's first layer maps a handful of features (the push E-MDN: 6) to a wide hidden layer.
XLA:CPU lowers such a product to a generic dot; written as a sum of broadcast multiply-adds, the same
arithmetic fuses with the bias and the activation into one loop. Measured on this project's 2-core
AMD EPYC (jax 0.10.2), a 21-step rollout of a 5-member (5 → 64 → 64 → 3) tanh ensemble over 1024
samples: 20.4 → 14.3 ms with the members' axis first, 19.4 → 18.8 ms vmapped per sample (the MPPI
planner's form); see benchmarks/RESULTS.md.

`dot_general` is a drop-in for flax's `nn.Dense(..., dot_general=...)` (same parameters, same
checkpoints); `matmul` is the same for plain arrays. Both fall back to `lax.dot_general` for larger
contractions, and both are exact up to float rounding order.
"""

from __future__ import annotations

from jax import Array, lax

SMALL_FANIN = 16  # largest contraction size computed as multiply-adds


def _small(lhs: Array, rhs: Array) -> Array:
    out = lhs[..., 0, None] * rhs[0]
    for i in range(1, rhs.shape[0]):
        out = out + lhs[..., i, None] * rhs[i]
    return out


def dot_general(lhs: Array, rhs: Array, dimension_numbers, precision=None, preferred_element_type=None, **kwargs) -> Array:
    """`lax.dot_general`, with a (…, n) × (n, m) product of n ≤ `SMALL_FANIN` done as multiply-adds."""
    (lc, rc), (lb, rb) = dimension_numbers
    if (not lb and not rb and rhs.ndim == 2 and tuple(lc) == (lhs.ndim - 1,) and tuple(rc) == (0,)
            and rhs.shape[0] <= SMALL_FANIN and preferred_element_type is None):
        return _small(lhs, rhs)
    return lax.dot_general(lhs, rhs, dimension_numbers, precision=precision,
                           preferred_element_type=preferred_element_type, **kwargs)


def matmul(x: Array, w: Array) -> Array:
    """x (…, n) @ w (n, m) -> (…, m), as multiply-adds when n ≤ `SMALL_FANIN`."""
    if w.ndim != 2 or x.shape[-1] != w.shape[0]:
        raise ValueError(f"matmul needs x (..., n) and w (n, m), got {x.shape} and {w.shape}")
    if w.shape[0] <= SMALL_FANIN:
        return _small(x, w)
    return x @ w
