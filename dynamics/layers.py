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

import math

import jax
import jax.numpy as jnp
from jax import Array, lax
from jax.extend import core as jcore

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


def _small_dot(lhs: Array, rhs: Array, dimension_numbers) -> Array:
    """`lax.dot_general` (batch, lhs-free, rhs-free output layout) as a sum of broadcast multiply-adds over the
    contracted entries; for a contraction of at most `SMALL_FANIN` entries."""
    (lc, rc), (lb, rb) = dimension_numbers
    lf = [d for d in range(lhs.ndim) if d not in lc and d not in lb]
    rf = [d for d in range(rhs.ndim) if d not in rc and d not in rb]
    batch = [lhs.shape[d] for d in lb]
    lfs, rfs = [lhs.shape[d] for d in lf], [rhs.shape[d] for d in rf]
    c = math.prod(lhs.shape[d] for d in lc)
    a = lax.transpose(lhs, (*lb, *lf, *lc)).reshape(*batch, math.prod(lfs), c)
    b = lax.transpose(rhs, (*rb, *rc, *rf)).reshape(*batch, c, math.prod(rfs))
    out = a[..., :, 0, None] * b[..., None, 0, :]
    for i in range(1, c):
        out = out + a[..., :, i, None] * b[..., None, i, :]
    return out.reshape(*batch, *lfs, *rfs)


def small_dots(fn):
    """`fn` with every float product of at most `SMALL_FANIN` contracted entries done as multiply-adds.

    The rewrite that a hand-laid first layer does (above), applied to any traceable function, e.g. a user's
    per-sample model after `jax.vmap`: the function is traced to a jaxpr and re-evaluated with such
    `dot_general`s replaced (also inside nested `jit`s; other primitives bound as they are). Same values up to
    float rounding order; differentiable and jittable like `fn`.
    """
    def run(jaxpr, consts, *args):
        env = {}

        def read(v):
            return v.val if isinstance(v, jcore.Literal) else env[v]

        for v, x in zip(jaxpr.constvars, consts):
            env[v] = x
        for v, x in zip(jaxpr.invars, args):
            env[v] = x
        for eqn in jaxpr.eqns:
            ins = [read(v) for v in eqn.invars]
            name = eqn.primitive.name
            if name == "dot_general" and _is_small(eqn):
                outs = [_small_dot(*ins, eqn.params["dimension_numbers"]).astype(eqn.outvars[0].aval.dtype)]
            elif name in ("jit", "pjit") and "jaxpr" in eqn.params:
                inner = eqn.params["jaxpr"]
                outs = run(inner.jaxpr, inner.consts, *ins)
            else:
                with eqn.ctx.manager:
                    outs = eqn.primitive.bind(*ins, **eqn.primitive.get_bind_params(eqn.params))
                outs = outs if eqn.primitive.multiple_results else [outs]
            for v, x in zip(eqn.outvars, outs):
                env[v] = x
        return [read(v) for v in jaxpr.outvars]

    def wrapped(*args):
        closed, shape = jax.make_jaxpr(fn, return_shape=True)(*args)
        flat = jax.tree_util.tree_leaves(args)
        out = run(closed.jaxpr, closed.consts, *flat)
        return jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(shape), out)

    return wrapped


def _is_small(eqn) -> bool:
    (lc, _), _ = eqn.params["dimension_numbers"]
    lhs = eqn.invars[0].aval
    return (jnp.issubdtype(lhs.dtype, jnp.floating) and len(lc) > 0
            and math.prod(lhs.shape[d] for d in lc) <= SMALL_FANIN)
