"""Uncertainty-averse path in position space: the thesis's Algorithm 2 (a STOMP-like path integral).

Start from the straight line start → goal with N waypoints (the two ends fixed). Each iteration draws K
noisy copies of the interior waypoints, enforces the state bounds (the table, less a margin), costs each
copy by the summed uncertainty of its waypoints J = Σ_i σ(x_i) (eq. 3.14), and moves the waypoints by the
softmax-weighted noise times a gain; the result is clipped to the bounds again. It stops when J has not
changed by more than a relative `tol` for `patience` iterations, or at the iteration cap
(`lax.while_loop`); the lowest-J path seen is returned.

Two choices beyond the thesis's text, both from STOMP (Kalakrishnan et al. 2011), which the thesis cites:
- the noise is smooth — each copy's displacement is drawn from N(0, (AᵀA)⁻¹) with A the second-difference
  matrix over the interior waypoints, scaled so the largest standard deviation is `noise_std` — because
  independent per-waypoint noise lets neighbouring waypoints part (a path that jumps across the
  high-uncertainty region scores as well as one that goes round it);
- the weights are exp(−h·(S − min S)/(max S − min S)) (STOMP's sensitivity h), which needs no temperature
  in the units of σ, whatever model produced it.
After each update the waypoints are re-spaced evenly along the path (`respace`), so that the summed σ of
N waypoints stays a fair sample of the path (a path that bunches its waypoints outside the region while
one long segment crosses it does not look cheap).

The waypoints are then followed by MPPI with γ = 0 (eq. 3.15), see `mppi.runner`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import jax.scipy.ndimage  # noqa: F401  (map_coordinates)
import numpy as np
from jax import Array, lax

from dynamics.checks import check_choice, check_finite, check_int_at_least, check_real_tuple, is_concrete

OBJECTIVES = ("sum", "integral")


@dataclasses.dataclass(frozen=True)
class PathConfig:
    """Settings of the path optimiser.

    waypoints N ≥ 3 (including start and goal); samples K; iterations (cap); noise_std (m, the largest
    std of the smooth noise, at the middle of the path); gain (step on the weighted noise); sensitivity h
    (STOMP weighting); tol (relative change of J counted as "no change") and patience (iterations of no
    change before stopping); bounds lo, hi (2,) in m (the table; None: taken from the task's
    `position_bounds` by the runner, see `with_bounds`) and margin (m) kept from its edges;
    respace (re-space waypoints evenly along the path after each update); noise_decay: the noise std is
    noise_std·decay^p at iteration p (annealing, so that J settles and the stopping rule can fire; 1 keeps
    it constant as in STOMP); objective "sum" (eq. 3.14,
    J = Σ_i σ_i) or "integral" (default: J · L/(N − 1) ≈ ∫σ ds, the uncertainty accumulated along the path).
    With N fixed and the waypoints evenly spaced, eq. 3.14 charges nothing for length: once a path is off the
    uncertain region any detour costs the same, and the optimiser leaves the path wherever its first steps
    threw it (seen with an analytic disc: 11 m for a 6 m crossing). The line integral charges the baseline σ
    per metre, so of two equally safe paths the shorter wins; for a path of fixed length it is eq. 3.14.
    """

    waypoints: int = 24
    samples: int = 64
    iterations: int = 60
    noise_std: float = 0.6
    gain: float = 1.0
    sensitivity: float = 10.0
    tol: float = 1e-3
    patience: int = 5
    lo: tuple[float, float] | None = None
    hi: tuple[float, float] | None = None
    margin: float = 0.3
    respace: bool = True
    objective: str = "integral"
    noise_decay: float = 0.9

    def __post_init__(self):
        check_choice("objective", self.objective, OBJECTIVES)
        for name, minimum in (("waypoints", 3), ("samples", 1), ("iterations", 1), ("patience", 1)):
            check_int_at_least(name, getattr(self, name), minimum, numpy=False)
        if not (0.0 < float(self.noise_decay) <= 1.0):
            raise ValueError(f"noise_decay must be in (0, 1], got {self.noise_decay}")
        for name in ("noise_std", "gain", "sensitivity"):
            v = float(getattr(self, name))
            if not (v > 0 and math.isfinite(v)):
                raise ValueError(f"{name} must be > 0 and finite, got {getattr(self, name)}")
        if not (float(self.tol) >= 0):
            raise ValueError(f"tol must be >= 0, got {self.tol}")
        if not (float(self.margin) >= 0):
            raise ValueError(f"margin must be >= 0, got {self.margin}")
        if (self.lo is None) != (self.hi is None):
            raise ValueError(f"give both lo and hi, or neither (bounds from the task), got lo={self.lo}, hi={self.hi}")
        if self.lo is None:
            return
        lo, hi = check_real_tuple("lo", self.lo, 2, scalar=False), check_real_tuple("hi", self.hi, 2, scalar=False)
        if not all(a + 2 * self.margin < b for a, b in zip(lo, hi)):
            raise ValueError(f"bounds less the margin must be non-empty, got lo={lo}, hi={hi}, margin={self.margin}")
        object.__setattr__(self, "lo", lo)
        object.__setattr__(self, "hi", hi)

    def with_bounds(self, bounds) -> "PathConfig":
        """This config with lo, hi = bounds ((x0, y0), (x1, y1)) where it has none of its own."""
        if self.lo is not None:
            return self
        if bounds is None:
            raise ValueError("the path needs bounds: give PathConfig(lo=, hi=) or a task with position_bounds")
        lo, hi = bounds
        return dataclasses.replace(self, lo=tuple(lo), hi=tuple(hi))

    def _bounds(self) -> tuple[tuple[float, float], tuple[float, float]]:
        if self.lo is None:
            raise ValueError("PathConfig has no bounds (lo, hi): give them, or use with_bounds(task.position_bounds)")
        return self.lo, self.hi

    @property
    def inner_lo(self) -> tuple[float, float]:
        return tuple(v + self.margin for v in self._bounds()[0])

    @property
    def inner_hi(self) -> tuple[float, float]:
        return tuple(v - self.margin for v in self._bounds()[1])


class PathInfo(NamedTuple):
    """cost: () objective of the returned path; initial_cost: () of the straight line; sigma_sum and
    initial_sigma_sum: () Σ_i σ_i (eq. 3.14) of the returned path and of the straight line; iterations: ()
    int; cost_history: (iterations cap,) objective after each iteration (NaN after the stop); length: () m."""

    cost: Array
    initial_cost: Array
    sigma_sum: Array
    initial_sigma_sum: Array
    iterations: Array
    cost_history: Array
    length: Array


def smooth_noise_factor(n_interior: int) -> np.ndarray:
    """Cholesky factor L (n, n) of the STOMP covariance (AᵀA)⁻¹, A the second differences of the interior
    points with both ends fixed, scaled so that the largest variance is 1. Static (numpy)."""
    n = n_interior
    A = np.zeros((n + 2, n))
    for i in range(n + 2):
        for j, c in ((i - 2, 1.0), (i - 1, -2.0), (i, 1.0)):
            if 0 <= j < n:
                A[i, j] = c
    cov = np.linalg.inv(A.T @ A)
    cov = cov / np.max(np.diag(cov))
    return np.linalg.cholesky(cov + 1e-9 * np.eye(n))


def respace(points: Array) -> Array:
    """Re-space (N, 2) points evenly by arc length along their polyline (ends kept). -> (N, 2)."""
    seg = jnp.linalg.norm(jnp.diff(points, axis=0), axis=-1)
    s = jnp.concatenate([jnp.zeros((1,), points.dtype), jnp.cumsum(seg)])
    total = s[-1]
    target = jnp.linspace(0.0, 1.0, points.shape[0], dtype=points.dtype) * total
    # a zero-length path (start == goal) stays as it is
    safe_s = jnp.where(total > 0, s, jnp.linspace(0.0, 1.0, points.shape[0], dtype=points.dtype))
    safe_t = jnp.where(total > 0, target, safe_s)
    out = jnp.stack([jnp.interp(safe_t, safe_s, points[:, d]) for d in range(points.shape[1])], axis=-1)
    return out.at[0].set(points[0]).at[-1].set(points[-1])


def path_length(points: Array) -> Array:
    """Polyline length (m) of (..., N, 2) points -> (...)."""
    return jnp.sum(jnp.linalg.norm(jnp.diff(points, axis=-2), axis=-1), axis=-1)


def optimize_path_pure(uncertainty_fn: Callable, start: Array, goal: Array, config: PathConfig, key: Array):
    """`optimize_path` without validation: pure, jittable, vmappable over start/goal/key."""
    cfg = config
    N, K = cfg.waypoints, cfg.samples
    lo = jnp.asarray(cfg.inner_lo, jnp.float32)
    hi = jnp.asarray(cfg.inner_hi, jnp.float32)
    start = jnp.asarray(start, jnp.float32)
    goal = jnp.asarray(goal, jnp.float32)
    t = jnp.linspace(0.0, 1.0, N, dtype=jnp.float32)[:, None]
    line = jnp.clip((1 - t) * start + t * goal, lo, hi).at[0].set(start).at[-1].set(goal)
    L = jnp.asarray(smooth_noise_factor(N - 2), jnp.float32)

    def sigma_sum(points):  # (..., N, 2) -> (...)
        return jnp.sum(uncertainty_fn(points), axis=-1)

    def cost(points):
        J = sigma_sum(points)
        if cfg.objective == "integral":
            J = J * path_length(points) / (N - 1)
        return J

    J0 = cost(line)

    def cond(c):
        p, stall = c[0], c[4]
        return (p < cfg.iterations) & (stall < cfg.patience)

    def body(c):
        p, X, J, best, stall, bestX, hist = c
        z = jax.random.normal(jax.random.fold_in(key, p), (K, N - 2, 2), jnp.float32)
        std = cfg.noise_std * cfg.noise_decay ** p.astype(jnp.float32)
        dX = std * jnp.einsum("ij,kjd->kid", L, z)  # smooth along the path
        Xk = jnp.clip(X[None, 1:-1] + dX, lo, hi)
        dX = Xk - X[None, 1:-1]  # the noise that the bounds let through
        full = jnp.concatenate([jnp.broadcast_to(X[None, :1], (K, 1, 2)), Xk,
                                jnp.broadcast_to(X[None, -1:], (K, 1, 2))], axis=1)
        S = cost(full)
        S = jnp.nan_to_num(S, nan=jnp.inf)
        smin, smax = jnp.min(S), jnp.max(jnp.where(jnp.isfinite(S), S, -jnp.inf))
        w = jax.nn.softmax(-cfg.sensitivity * (S - smin) / jnp.maximum(smax - smin, 1e-12))
        Xn = X.at[1:-1].add(cfg.gain * jnp.einsum("k,kid->id", w, dX))
        if cfg.respace:
            Xn = respace(Xn)
        Xn = jnp.clip(Xn, lo, hi).at[0].set(X[0]).at[-1].set(X[-1])
        Jn = cost(Xn)
        same = jnp.abs(Jn - J) <= cfg.tol * jnp.abs(J)
        stall = jnp.where(same, stall + 1, 0)
        better = Jn < best
        bestX = jnp.where(better, Xn, bestX)
        best = jnp.where(better, Jn, best)
        return p + 1, Xn, Jn, best, stall, bestX, hist.at[p].set(Jn)

    hist0 = jnp.full((cfg.iterations,), jnp.nan, jnp.float32)
    c0 = (jnp.asarray(0, jnp.int32), line, J0, J0, jnp.asarray(0, jnp.int32), line, hist0)
    iters, _, _, best, _, bestX, hist = lax.while_loop(cond, body, c0)
    info = PathInfo(cost=best, initial_cost=J0, sigma_sum=sigma_sum(bestX), initial_sigma_sum=sigma_sum(line),
                    iterations=iters, cost_history=hist, length=path_length(bestX))
    return bestX, info


def gridded(fn: Callable, lo: tuple[float, float], hi: tuple[float, float], nodes: tuple[int, int] = (101, 101),
            smooth: float = 0.0) -> Callable:
    """Tabulate a position function once and return its bilinear interpolant (clamped at the edges).

    fn: positions (..., 2) -> (...), evaluated here at a grid of nodes (nx, ny) spanning [lo, hi] (m) in
    one call; returns positions (..., 2) -> (...), pure and cheap. For Algorithm 2 with an expensive model:
    the uncertainty of a position does not change while a path is optimised, so one map serves every
    iteration, sample and episode (101 × 101 nodes on a 10 m table: 0.1 m spacing).
    smooth (m): blur the table with a Gaussian of this standard deviation (edges extended) — the expected
    value of fn at a position known only to about `smooth`; for a path that a controller follows with
    that tracking error it keeps the path off the edge of an uncertain region. 0: no blur.
    """
    nx, ny = (int(n) for n in nodes)
    if nx < 2 or ny < 2:
        raise ValueError(f"nodes must be at least (2, 2), got {nodes}")
    if not (smooth >= 0):
        raise ValueError(f"smooth must be >= 0, got {smooth}")
    lo = jnp.asarray(lo, jnp.float32)
    hi = jnp.asarray(hi, jnp.float32)
    xs = jnp.linspace(lo[0], hi[0], nx)
    ys = jnp.linspace(lo[1], hi[1], ny)
    table = jnp.asarray(fn(jnp.stack(jnp.meshgrid(xs, ys), -1)), jnp.float32)  # (ny, nx)
    check_finite("the tabulated function", table)
    if smooth > 0:
        for axis, (a, b, n) in enumerate(((lo[1], hi[1], ny), (lo[0], hi[0], nx))):
            step = (b - a) / (n - 1)
            half = int(np.ceil(3 * smooth / float(step)))
            k = np.exp(-0.5 * (np.arange(-half, half + 1) * float(step) / smooth) ** 2)
            k = jnp.asarray(k / k.sum(), jnp.float32)
            pad = [(0, 0), (0, 0)]
            pad[axis] = (half, half)
            padded = jnp.pad(table, pad, mode="edge")
            table = jnp.apply_along_axis(lambda v: jnp.convolve(v, k, mode="valid"), axis, padded)
    scale = (jnp.asarray([nx, ny], jnp.float32) - 1) / (hi - lo)

    def interp(p):
        t = (jnp.asarray(p, jnp.float32) - lo) * scale
        flat = t.reshape(-1, 2)
        out = jax.scipy.ndimage.map_coordinates(table, [flat[:, 1], flat[:, 0]], order=1, mode="nearest")
        return out.reshape(t.shape[:-1])

    return interp


def check_in_bounds(name: str, xy, config: PathConfig) -> None:
    """Raise `ValueError` if a concrete (2,) position lies outside the config's bounds (lo..hi)."""
    lo, hi = config._bounds()
    if is_concrete(xy):
        a = np.asarray(xy)
        if np.any(a < np.asarray(lo)) or np.any(a > np.asarray(hi)):
            raise ValueError(f"{name} must lie within the bounds [{lo}, {hi}], got {a.tolist()}")


def optimize_path(uncertainty_fn: Callable, start: Array, goal: Array, config: PathConfig = PathConfig(),
                  key: Array | None = None, bounds=None) -> tuple[Array, PathInfo]:
    """Algorithm 2: a low-uncertainty path of `config.waypoints` positions from start to goal.

    uncertainty_fn: positions (..., 2) in m -> σ (...) (broadcasting; e.g. the model's σ averaged over a
    fixed set of actions and headings, `dynamics.uncertainty.position_uncertainty`). start, goal: (2,) m,
    within the bounds. key: PRNG key (same key → same path). bounds: ((x0, y0), (x1, y1)) m where the
    config has none (e.g. `task.position_bounds`). Returns waypoints (N, 2) — waypoints[0] = start,
    waypoints[-1] = goal, the rest inside the bounds less the margin — and a `PathInfo`.
    """
    if not callable(uncertainty_fn):
        raise ValueError(f"uncertainty_fn must be callable, got {type(uncertainty_fn).__name__}")
    if not isinstance(config, PathConfig):
        raise ValueError(f"config must be a PathConfig, got {type(config).__name__}")
    if key is None:
        raise ValueError("key must be a PRNG key, got None")
    config = config.with_bounds(bounds)
    start = jnp.asarray(start, jnp.float32)
    goal = jnp.asarray(goal, jnp.float32)
    for name, v in (("start", start), ("goal", goal)):
        if v.shape != (2,):
            raise ValueError(f"{name} must have shape (2,), got {v.shape}")
        check_finite(name, v)
        check_in_bounds(name, v, config)
    return _optimize_jit(uncertainty_fn, start, goal, config, key)


_optimize_jit = jax.jit(optimize_path_pure, static_argnums=(0, 3))
