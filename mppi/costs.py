"""Cost pieces shared by tasks: pose errors with wrapped angles, quadratic forms, and σ of a `Prediction`.

The thesis's cost (eq. 3.11, 3.12) is assembled from them by `mppi.task.QuadraticTask`. σ (`uncertainty`)
reduces a `Prediction` to one scalar per state: sqrt of the summed variance over the chosen dimensions —
of the epistemic part by default.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
from jax import Array

from dynamics.checks import check_choice
from dynamics.encoding import wrap_angle
from dynamics.protocol import Prediction

UNCERTAINTY_KINDS = ("epistemic", "total")


def pose_error(x: Array, goal: Array, angle_dims: tuple[int, ...] = ()) -> Array:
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
    check_choice("uncertainty kind", kind, UNCERTAINTY_KINDS)
    var = pred.epistemic if kind == "epistemic" else pred.var
    if dims is not None:
        var = var[..., jnp.asarray(dims)]
    return jnp.sqrt(jnp.maximum(jnp.sum(var, axis=-1), 1e-12))


def thesis_noise_std(rho: float, dt: float) -> float:
    """Standard deviation of δu = ε/√(ρΔt), ε ~ N(0, 1) (eq. 3.9)."""
    return 1.0 / math.sqrt(rho * dt)
