"""Control parameterisation: a plan of N knots interpolated to T control steps (zero-order, linear, cubic).

hydrax's spline planners and pytorch_mppi's KMPPI search over a few knots instead of every step: fewer
numbers to sample, smoother controls. Each interpolation here is linear in the knots, so it is a static
(T, N) matrix W built once in numpy, and the controls are u = W·knots, one einsum inside the compiled
planner. Knot n sits at time t_n = n·(T − 1)/(N − 1) (steps); N = T with any kind is every step (W = I).

- "zero": u_t = knot at the last t_n ≤ t (zero-order hold);
- "linear": piecewise-linear between knots;
- "cubic": the natural cubic spline through the knots (second derivative 0 at both ends).
Linear and cubic reproduce a linear control sequence exactly.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jax import Array

from dynamics.checks import check_choice

INTERPOLATIONS = ("zero", "linear", "cubic")


def knot_times(horizon: int, knots: int) -> np.ndarray:
    """Times t_n (steps) of the knots: (N,) float64 from 0 to T − 1."""
    if knots == 1:
        return np.zeros(1)
    return np.linspace(0.0, horizon - 1.0, knots)


def interpolation_matrix(horizon: int, knots: int, kind: str = "linear", times=None) -> np.ndarray:
    """W (len(times), N) with u(times) = W @ knots; times default 0..T − 1 (steps), clipped to [0, T − 1].

    horizon T ≥ 1; knots N in 1..T; kind in `INTERPOLATIONS`. Static numpy (float64)."""
    check_choice("interpolation", kind, INTERPOLATIONS)
    if not 1 <= knots <= horizon:
        raise ValueError(f"knots must be in 1..horizon ({horizon}), got {knots}")
    tk = knot_times(horizon, knots)
    t = np.arange(horizon, dtype=float) if times is None else np.clip(np.asarray(times, float), 0.0, horizon - 1.0)
    if knots == 1:
        return np.ones((t.size, 1))
    if knots == horizon:
        kind = "linear"  # every step: all kinds are the identity at the knot times
    eye = np.eye(knots)
    if kind == "zero":
        idx = np.searchsorted(tk, t + 1e-9, side="right") - 1
        return eye[np.clip(idx, 0, knots - 1)]
    if kind == "linear":
        return np.stack([np.interp(t, tk, eye[:, n]) for n in range(knots)], axis=1)
    return _natural_cubic(tk, t)


def _natural_cubic(tk: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The natural cubic spline through knots at tk evaluated at t, as a (len(t), N) matrix."""
    N = tk.size
    h = np.diff(tk)
    # second derivatives M = A⁻¹ D y with M_0 = M_{N-1} = 0 (natural ends)
    M = np.zeros((N, N))
    if N > 2:
        A = np.zeros((N - 2, N - 2))
        D = np.zeros((N - 2, N))
        for i in range(1, N - 1):
            r = i - 1
            A[r, r] = 2.0 * (h[i - 1] + h[i])
            if r > 0:
                A[r, r - 1] = h[i - 1]
            if r < N - 3:
                A[r, r + 1] = h[i]
            D[r, i - 1] += 6.0 / h[i - 1]
            D[r, i] += -6.0 / h[i - 1] - 6.0 / h[i]
            D[r, i + 1] += 6.0 / h[i]
        M[1:-1] = np.linalg.solve(A, D)
    seg = np.clip(np.searchsorted(tk, t, side="right") - 1, 0, N - 2)
    W = np.zeros((t.size, N))
    for j, (tj, i) in enumerate(zip(t, seg)):
        a = (tk[i + 1] - tj) / h[i]
        b = (tj - tk[i]) / h[i]
        W[j, i] += a
        W[j, i + 1] += b
        W[j] += ((a ** 3 - a) * M[i] + (b ** 3 - b) * M[i + 1]) * h[i] ** 2 / 6.0
    return W


def shift_matrix(horizon: int, knots: int, kind: str = "linear") -> tuple[np.ndarray, np.ndarray]:
    """The warm start on knots: new knots = S @ knots + fill_weight · fill, the plan advanced by one step.

    Knot n takes the plan's value at t_n + 1; where that lies past the horizon (the last knot) it takes the
    fill action instead. Returns S (N, N) and fill_weight (N,) (1 where filled). For N = T: the shift of
    every-step controls by one row, the last row filled (`mppi.core.shift`)."""
    tk = knot_times(horizon, knots)
    later = tk + 1.0
    filled = later > horizon - 1.0 + 1e-9
    S = interpolation_matrix(horizon, knots, kind, later)
    S[filled] = 0.0
    return S, filled.astype(float)


def interpolate(knots: Array, W: Array) -> Array:
    """Controls from knots: (..., N, du) with W (T, N) -> (..., T, du)."""
    return jnp.einsum("tn,...nd->...td", jnp.asarray(W, knots.dtype), knots)
