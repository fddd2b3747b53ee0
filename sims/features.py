"""The impedance tasks' IGMM feature layout (thesis Sec. 4.2.2, 5.1): X_t = [S_{t-1}, f_t].

The force model of `sims.impedance` is a `dynamics.igmm` mixture over data X_t = [S_{t-1}, f_t], with
the model's input S = [xdot, f] (6) or, with the efferent copy of the command, S = [xdot, f, u] (9).
GMR conditions on S (the dims `IN_IDX`) to predict the next force f (the dims `OUT_IDX`):
``igmm.predict(state, state_vector(xdot_t, f_t), IN_IDX).mean`` is f_{t+1}.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

from dynamics.checks import check_finite

VEL_DIM = 3
FORCE_DIM = 3
CMD_DIM = 3
STATE_DIM = VEL_DIM + FORCE_DIM  # S = [xdot, f]: 6
STATE_DIM_EFFERENT = STATE_DIM + CMD_DIM  # S = [xdot, f, u]: 9
FEATURE_DIM = STATE_DIM + FORCE_DIM  # X = [S_{t-1}, f_t]: 9
FEATURE_DIM_EFFERENT = STATE_DIM_EFFERENT + FORCE_DIM  # 12
IN_IDX = tuple(range(STATE_DIM))  # (0..5): condition on S
OUT_IDX = tuple(range(STATE_DIM, FEATURE_DIM))  # (6, 7, 8): predict f
IN_IDX_EFFERENT = tuple(range(STATE_DIM_EFFERENT))  # (0..8)
OUT_IDX_EFFERENT = tuple(range(STATE_DIM_EFFERENT, FEATURE_DIM_EFFERENT))  # (9, 10, 11)


def _check_3(name: str, a) -> Array:
    a = jnp.asarray(a, dtype=jnp.float32)
    if a.ndim == 0 or a.shape[-1] != 3:
        raise ValueError(f"{name} must have shape (..., 3), got {tuple(a.shape)}")
    check_finite(name, a)
    return a


def state_vector(xdot: Array, f: Array, u: Array | None = None) -> Array:
    """The model's input ``S_t = [xdot_t, f_t]`` (6) or, efferent copy, ``[xdot_t, f_t, u_t]`` (9).

    Args:
      xdot: (..., 3) end-effector velocity, m/s.
      f: (..., 3) measured (filtered) force, N.
      u: (..., 3) commanded task-space force, N, or None.

    Returns:
      (..., 6) or (..., 9) float32, leading axes broadcast; the ``x_in`` of
      ``igmm.predict(state, S_t, IN_IDX)`` (or ``IN_IDX_EFFERENT``), which predicts ``f_{t+1}``.
    """
    parts = [_check_3("xdot", xdot), _check_3("f", f)]
    if u is not None:
        parts.append(_check_3("u", u))
    lead = jnp.broadcast_shapes(*(p.shape[:-1] for p in parts))
    return jnp.concatenate([jnp.broadcast_to(p, lead + (3,)) for p in parts], axis=-1)


def feature_vector(xdot_prev: Array, f_prev: Array, f_now: Array, u_prev: Array | None = None) -> Array:
    """One IGMM datum ``X_t = [S_{t-1}, f_t] = [xdot_{t-1}, f_{t-1}, (u_{t-1},) f_t]``.

    Args:
      xdot_prev: (..., 3) m/s.
      f_prev, f_now: (..., 3) N.
      u_prev: (..., 3) N, or None.

    Returns:
      (..., 9) (FEATURE_DIM) or, with ``u_prev``, (..., 12) (FEATURE_DIM_EFFERENT), float32; its first
      ``STATE_DIM`` (or ``STATE_DIM_EFFERENT``) entries are ``state_vector(...)`` of t-1.
    """
    s = state_vector(xdot_prev, f_prev, u_prev)
    f_now = _check_3("f_now", f_now)
    lead = jnp.broadcast_shapes(s.shape[:-1], f_now.shape[:-1])
    return jnp.concatenate(
        [jnp.broadcast_to(s, lead + s.shape[-1:]), jnp.broadcast_to(f_now, lead + (3,))], axis=-1
    )
