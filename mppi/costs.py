"""Costs for the push planner: the thesis's eq. 3.11/3.12 (and 3.15 with γ = 0) and the σ reduction.

A cost function is either *plain* — `running(x, u, sigma) -> ()` and `terminal(x) -> ()`, as in the issue
and as in pytorch_mppi — or *context-aware* — `running(x, u, sigma, ctx)` and `terminal(x, ctx)`, where
`ctx` is a `CostContext` that the planner fills each call from its traced state and parameters (the current
goal, γ, the Q/R weights and their scales). Context-aware costs are what make the goal a traced value (for
waypoint following, eq. 3.15) and γ, Q, R sweepable and differentiable without recompiling. The planner
tells the two kinds apart by their number of positional parameters (`cost_arity`).

σ (`uncertainty`) reduces a `Prediction` to one scalar per state: sqrt of the summed variance over the
chosen dimensions — of the epistemic part by default (see `uncertainty`).
"""

from __future__ import annotations

import inspect
import math
from typing import Callable, NamedTuple

import jax.numpy as jnp
from jax import Array

from dynamics.protocol import Prediction

UNCERTAINTY_KINDS = ("epistemic", "total")


class CostContext(NamedTuple):
    """What a context-aware cost may read, filled by the planner per call (all may be traced).

    goal:    (dx,) target state (the current waypoint in Algorithm-2 mode)
    gamma:   ()    uncertainty weight γ of eq. 3.11
    q:       (dx,) diagonal state weights (the config's `q`)
    r:       (du,) diagonal control weights (the config's `r`)
    q_scale: ()    multiplier on the state weights (swept in issue 6)
    r_scale: ()    multiplier on the control weights
    """

    goal: Array
    gamma: Array
    q: Array
    r: Array
    q_scale: Array
    r_scale: Array


def wrap_angle(a: Array) -> Array:
    """Wrap angles (rad, any shape) to (-π, π]."""
    return jnp.arctan2(jnp.sin(a), jnp.cos(a))


def pose_error(x: Array, goal: Array, angle_dims: tuple[int, ...] = (2,)) -> Array:
    """x − goal with the angle dimensions wrapped to (-π, π]. x, goal: (..., dx) -> (..., dx)."""
    e = x - goal
    if angle_dims:
        idx = jnp.asarray(angle_dims)
        e = e.at[..., idx].set(wrap_angle(e[..., idx]))
    return e


def quadratic(e: Array, W: Array) -> Array:
    """eᵀWe for a diagonal W given as (d,) or a full W given as (d, d). e: (..., d) -> (...)."""
    W = jnp.asarray(W, e.dtype)
    if W.ndim == 1:
        return jnp.sum(W * e * e, axis=-1)
    return jnp.einsum("...i,ij,...j->...", e, W, e)


def uncertainty(pred: Prediction, kind: str = "epistemic", dims: tuple[int, ...] | None = None) -> Array:
    """σ of a prediction: sqrt of the variance summed over `dims` (all when None). (..., dx) -> (...).

    kind="epistemic" (default) uses `pred.epistemic`, the disagreement of the ensemble members' means — the
    part of the uncertainty that comes from missing data and that shrinks where data exists. kind="total"
    uses `pred.var` (eq. 3.5: aleatoric + epistemic). Epistemic is the default because the push outcome has
    aleatoric spread everywhere on the table, also where the model is well trained, so a γ-penalty on the
    total variance also penalises ordinary, well-known pushes (and penalises regions where the *outcome*
    is noisy rather than where the *model* is ignorant); the lesions that H1 is about are visible in the
    epistemic part alone. For the thesis's single-Gaussian E-MDN with little aleatoric noise the two agree.
    A floor of 1e-12 on the variance keeps the gradient finite where σ = 0 (physics models).
    """
    if kind not in UNCERTAINTY_KINDS:
        raise ValueError(f"uncertainty kind must be one of {UNCERTAINTY_KINDS}, got {kind!r}")
    var = pred.epistemic if kind == "epistemic" else pred.var
    if dims is not None:
        var = var[..., jnp.asarray(dims)]
    return jnp.sqrt(jnp.maximum(jnp.sum(var, axis=-1), 1e-12))


def push_cost(
    goal: Array | None = None,
    Q: Array | None = None,
    R: Array | None = None,
    gamma: float | Array | None = None,
    angle_dims: tuple[int, ...] = (2,),
) -> tuple[Callable, Callable]:
    """The thesis's push cost as context-aware `(running_cost, terminal_cost)`.

    running(x (dx,), u (du,), sigma (), ctx) = γ·σ + q_s·eᵀQe + r_s·uᵀRu        (eq. 3.11; 3.15 when γ = 0)
    terminal(x (dx,), ctx)                   = q_s·eᵀQe                          (eq. 3.12)
    with e = x − goal, angles wrapped (pose (x m, y m, θ rad): `angle_dims=(2,)`), q_s/r_s the scales
    from the planner's parameters.

    Every argument left None is read from the planner's `CostContext` at call time: goal from the planner
    state (so the runner can move it, e.g. along waypoints), γ from the traced `MPPIParams.gamma`, Q and R
    from the config's diagonal `q`, `r`. That is the form to use for sweeps and gradients. An argument given
    here is fixed (it may still be a traced array closed over): a given γ means `MPPIParams.gamma` is
    ignored. Q, R: (d,) diagonal or (d, d) matrices; the scales always apply.
    """
    if gamma is not None and not isinstance(gamma, jnp.ndarray) and not (float(gamma) >= 0.0):
        raise ValueError(f"gamma must be >= 0, got {gamma}")

    def running_cost(x, u, sigma, ctx: CostContext):
        g = ctx.goal if goal is None else goal
        e = pose_error(x, jnp.asarray(g, x.dtype), angle_dims)
        qm = ctx.q if Q is None else Q
        rm = ctx.r if R is None else R
        gm = ctx.gamma if gamma is None else gamma
        return gm * sigma + ctx.q_scale * quadratic(e, qm) + ctx.r_scale * quadratic(u, rm)

    def terminal_cost(x, ctx: CostContext):
        g = ctx.goal if goal is None else goal
        e = pose_error(x, jnp.asarray(g, x.dtype), angle_dims)
        qm = ctx.q if Q is None else Q
        return ctx.q_scale * quadratic(e, qm)

    return running_cost, terminal_cost


def cost_arity(fn: Callable, plain: int, name: str) -> bool:
    """True if `fn` takes the context (plain + 1 positional parameters), False if it takes `plain`.

    Raises `ValueError` naming `name` for any other signature. Functions whose signature cannot be read
    (some builtins) count as plain.
    """
    if not callable(fn):
        raise ValueError(f"{name} must be callable, got {type(fn).__name__}")
    try:
        sig = inspect.signature(fn)
    except (TypeError, ValueError):
        return False
    params = list(sig.parameters.values())
    if any(p.kind == p.VAR_POSITIONAL for p in params):
        return False
    positional = [p for p in params if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
    n_req = sum(p.default is p.empty for p in positional)
    if n_req <= plain <= len(positional) and n_req != plain + 1:
        return False
    if n_req <= plain + 1 <= len(positional):
        return True
    raise ValueError(
        f"{name} must take {plain} positional arguments (plain) or {plain + 1} (with a CostContext), "
        f"got signature {sig}"
    )


def thesis_noise_std(rho: float, dt: float) -> float:
    """Standard deviation of δu = ε/√(ρΔt), ε ~ N(0, 1) (eq. 3.9)."""
    return 1.0 / math.sqrt(rho * dt)
