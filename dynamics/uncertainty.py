"""How uncertain a forward model is at a table position: its predictive σ averaged over pushes.

The push world's state is the pose (x, y, θ). `position_uncertainty` scores a position by the model's
σ averaged over a fixed set of headings θ and actions u, in one broadcast call of the model. The
uncertainty map of `train.viz.report` (the demo's, `fmplan heatmap`'s) and the planners' uncertainty costs all use
it, with one definition: the σ of a position is √(σ_x² + σ_y²) of the predicted end position, in m
(`POSITION_DIMS`, `SIGMA_LABEL`); θ (rad) is not mixed in unless `dims` asks for it.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

from dynamics.checks import check_last_dim
from dynamics.protocol import ForwardModel

POSITION_DIMS = (0, 1)
"""The state entries of "the σ of a position": the pose's x and y (m)."""

SIGMA_LABEL = "of the position (x, y), m"
"""How plots and printed lines name that σ: "epistemic σ " + SIGMA_LABEL."""


def default_actions(n: int = 8, action_dim: int = 1) -> Array:
    """n actions spread evenly over [0, 1) per entry: (n, action_dim) (push world: u ∈ [0, 1])."""
    a = (jnp.arange(n, dtype=jnp.float32) + 0.5) / n
    return jnp.broadcast_to(a[:, None], (n, action_dim))


def default_headings(n: int = 4) -> Array:
    """n headings spread evenly over (−π, π]: (n,) rad."""
    return -jnp.pi + (jnp.arange(n, dtype=jnp.float32) + 1.0) * (2.0 * jnp.pi / n)


def position_sigmas(
    model_fn: ForwardModel,
    xy: Array,
    actions: Array | None = None,
    headings: Array | None = None,
    dims: tuple[int, ...] | None = POSITION_DIMS,
) -> tuple[Array, Array]:
    """Both scores of `position_uncertainty` from one model call: (total (...), epistemic (...))."""
    check_last_dim("xy", xy, 2)
    actions = default_actions() if actions is None else jnp.asarray(actions, jnp.float32)
    headings = default_headings() if headings is None else jnp.asarray(headings, jnp.float32)
    if actions.ndim != 2:
        raise ValueError(f"actions must have shape (A, du), got {actions.shape}")
    if headings.ndim != 1:
        raise ValueError(f"headings must have shape (H,), got {headings.shape}")
    xy = jnp.asarray(xy, jnp.float32)
    lead = xy.shape[:-1]
    H, A = headings.shape[0], actions.shape[0]
    pose = jnp.concatenate(
        [
            jnp.broadcast_to(xy[..., None, None, :], lead + (H, A, 2)),
            jnp.broadcast_to(headings[:, None, None], lead + (H, A, 1)),
        ],
        axis=-1,
    )
    u = jnp.broadcast_to(actions, lead + (H, A, actions.shape[-1]))
    pred = model_fn(pose, u)

    def score(var):
        if dims is not None:
            var = var[..., list(dims)]
        return jnp.mean(jnp.sqrt(jnp.sum(var, axis=-1)), axis=(-2, -1))

    return score(pred.var), score(pred.epistemic)


def position_uncertainty(
    model_fn: ForwardModel,
    xy: Array,
    actions: Array | None = None,
    headings: Array | None = None,
    kind: str = "total",
    dims: tuple[int, ...] | None = POSITION_DIMS,
) -> Array:
    """Mean predictive standard deviation of `model_fn` at positions xy over headings × actions.

    model_fn: ForwardModel over poses (x, y, θ) and actions (du,), broadcasting over leading axes.
    xy: (..., 2) positions (m).  actions: (A, du) (default `default_actions()`: 8 pushes spread over
    [0, 1)).  headings: (H,) rad (default `default_headings()`: 4 headings).
    kind: "total" (σ from Prediction.var, i.e. σ*) or "epistemic" (σ from Prediction.epistemic).
    dims: state entries whose variances are summed before the square root (default `POSITION_DIMS`, x and y;
    None: all three), so the score is sqrt(Σ_d var_d) averaged over the H·A pushes (m for the default).
    Returns (...) the score; pure and jittable, one call of model_fn on a (..., H, A) batch.
    """
    if kind not in ("total", "epistemic"):
        raise ValueError(f"kind must be 'total' or 'epistemic', got {kind!r}")
    total, epistemic = position_sigmas(model_fn, xy, actions, headings, dims)
    return total if kind == "total" else epistemic
