"""Online force model: an incremental Gaussian mixture (IGMM, Engel & Heinen 2010) queried by GMR.

The impedance controller of the thesis (Ch. 4) learns the joint density of points
``X_t = [S_{t-1}, f_t]`` one datum per control step and predicts ``f_{t+1} | S_t`` by Gaussian
mixture regression. Here the mixture has a fixed capacity of ``C`` component slots with an
``active`` mask, so that ``update`` and ``predict`` are pure, jittable, vmappable over trials and
usable inside ``lax.scan``.

Update of one datum ``x`` (D,), exactly as Engel & Heinen (2010):

* novelty: if the squared Mahalanobis distance ``d_j^2 = (x - mu_j)^T C_j^{-1} (x - mu_j)`` exceeds
  the chi-square quantile ``chi2_D.ppf(novelty_p)`` for every active component (or none is active),
  a component is created: ``mu = x``, ``C = diag(sigma_init^2)``, ``sp = 1``, ``v = 1``. It goes into
  the first free slot; when all slots are taken it *replaces the weakest active component* (lowest
  ``sp``). The other components are left unchanged.
* otherwise every active component ``j`` is updated with its posterior ``p(j|x)`` (log space,
  log-sum-exp): ``v_j += 1``, ``sp_j += p(j|x)``, ``w_j = p(j|x)/sp_j``, ``dmu = w_j (x - mu_j)``,
  ``mu_j += dmu``, ``e* = x - mu_j(new)``, ``C_j = (1 - w_j) C_j + w_j e* e*^T - dmu dmu^T``.
* priors are ``p(j) = sp_j / sum sp``; components with ``v_j > v_min`` and ``sp_j < sp_min`` are
  removed (their slot is freed).

Keeping covariances positive definite, without any eigendecomposition. With ``e = x - mu_j(old)``
the update above is ``C' = a C + c e e^T`` with ``a = 1 - w`` and ``c = w((1-w)^2 - w)``. Let ``F =
diag(cov_floor)``. Every stored covariance satisfies ``C >= F`` (Loewner order) and each update keeps it:

1. ``c >= 0`` (always once ``sp >= 1.62``, i.e. after a component's first update or two): the stored
   matrix is ``C' = a C + c e e^T + w F``: the E&H recursion acting on ``C - F`` (the floor is a
   constant ``F`` added to an exact E&H covariance, like scikit-learn's ``reg_covar``).
2. ``c < 0`` (the E&H downdate ``-dmu dmu^T`` outweighs ``w e* e*^T``; happens only while ``w > 0.38``):
   ``a C + c e e^T`` scales the variance along the whitened direction of ``e`` by
   ``m = 1 + (c/a) d^2``, which E&H's formula lets go negative (an indefinite matrix) for
   ``d^2 > a/|c|``. ``c`` is clamped so that ``m >= DOWNDATE_KEEP`` (0.1), and ``a (1 - m) F`` is added
   back, which restores ``C' >= F`` exactly.

The result is symmetrised and factorised (a Cholesky factor is cached in the state, so ``predict``
on the leading input dimensions needs no factorisation at all). Should float32 round-off still
break a factorisation, that component's covariance falls back to its (floored) diagonal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from dynamics.protocol import check_finite, is_concrete

DOWNDATE_KEEP = 0.1
"""Smallest factor by which one update may scale a component's variance along the datum's direction."""

_LOG_2PI = math.log(2.0 * math.pi)

# ----------------------------------------------------------------------------------------------
# Features of the thesis (Sec. 4.2.2, 5.1): X_t = [S_{t-1}, f_t], S = [xdot, f] or [xdot, f, u].
# ----------------------------------------------------------------------------------------------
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

    xdot: (..., 3) end-effector velocity, m/s; f: (..., 3) measured (filtered) force, N;
    u: (..., 3) commanded task-space force, N, or None. Returns (..., 6) or (..., 9) float32.
    Use it as ``x_in`` of ``predict(state, S_t, IN_IDX)`` to get ``f_{t+1}``.
    """
    parts = [_check_3("xdot", xdot), _check_3("f", f)]
    if u is not None:
        parts.append(_check_3("u", u))
    lead = jnp.broadcast_shapes(*(p.shape[:-1] for p in parts))
    return jnp.concatenate([jnp.broadcast_to(p, lead + (3,)) for p in parts], axis=-1)


def feature_vector(xdot_prev: Array, f_prev: Array, f_now: Array, u_prev: Array | None = None) -> Array:
    """One IGMM datum ``X_t = [S_{t-1}, f_t]``: ``[xdot_{t-1}, f_{t-1}, (u_{t-1},) f_t]``.

    xdot_prev: (..., 3) m/s; f_prev, f_now: (..., 3) N; u_prev: (..., 3) N or None.
    Returns (..., 9) (FEATURE_DIM) or, with ``u_prev``, (..., 12) (FEATURE_DIM_EFFERENT), float32.
    Its first ``STATE_DIM`` (or ``STATE_DIM_EFFERENT``) entries are ``state_vector(...)`` of t-1.
    """
    s = state_vector(xdot_prev, f_prev, u_prev)
    f_now = _check_3("f_now", f_now)
    lead = jnp.broadcast_shapes(s.shape[:-1], f_now.shape[:-1])
    return jnp.concatenate(
        [jnp.broadcast_to(s, lead + s.shape[-1:]), jnp.broadcast_to(f_now, lead + (3,))], axis=-1
    )


def sigma_init_from_data(x, delta: float = 0.1, minimum: float = 1e-3) -> tuple[float, ...]:
    """Per-dimension ``sigma_init = delta * range`` of sample data (Engel & Heinen's rule).

    x: (n, D) representative data (e.g. from a demonstration at high stiffness); ``minimum``
    bounds each entry from below (a dimension with no spread). Returns a tuple of D floats.
    """
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2 or x.shape[0] < 1:
        raise ValueError(f"x must have shape (n, D) with n >= 1, got {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError("x must be finite, got NaN or inf")
    if not delta > 0 or not minimum > 0:
        raise ValueError(f"delta and minimum must be > 0, got {delta}, {minimum}")
    return tuple(float(max(delta * r, minimum)) for r in np.ptp(x, axis=0))


# ----------------------------------------------------------------------------------------------
# Configuration, parameters, state
# ----------------------------------------------------------------------------------------------
def _per_dim(name: str, value, dim: int) -> tuple[float, ...]:
    if isinstance(value, (int, float, np.floating, np.integer)):
        vals = (float(value),) * dim
    else:
        vals = tuple(float(v) for v in value)
        if len(vals) != dim:
            raise ValueError(f"{name} must be a float or a sequence of dim={dim} floats, got {len(vals)} values")
    if not all(math.isfinite(v) and v > 0 for v in vals):
        raise ValueError(f"{name} must be finite and > 0, got {vals}")
    return vals


@dataclass(frozen=True)
class IGMMConfig:
    """Static settings of an incremental GMM over D-dimensional data.

    dim:        D, data dimension (FEATURE_DIM = 9 for the thesis's features, 12 with efferent copy).
    capacity:   C, number of component slots (fixed shapes; creation replaces the weakest when full).
    novelty_p:  a datum is novel when it lies outside the ``novelty_p`` chi-square(D) ellipsoid of
                every component. Default 0.99: at 0.95, 1 datum in 20 drawn from a component already
                learned would spawn a new one (25 spurious components/s at the thesis's 500 Hz).
    sigma_init: std of a new component per dimension (float or D floats, data units); E&H use a
                fraction of each dimension's range (``sigma_init_from_data``). Stored as a tuple.
    v_min, sp_min: a component older than ``v_min`` data that has gathered less than ``sp_min``
                posterior mass is removed. Defaults 20 and 2: after 20 data it must have explained
                at least one more datum than the one that created it.
    cov_floor:  floor F on every covariance, ``C >= diag(cov_floor)`` (float or D floats, squared data
                units); None: ``(0.01 * sigma_init)**2`` per dimension. Must be < sigma_init**2.
    """

    dim: int
    capacity: int = 32
    novelty_p: float = 0.99
    sigma_init: float | tuple[float, ...] = 1.0
    v_min: float = 20.0
    sp_min: float = 2.0
    cov_floor: float | tuple[float, ...] | None = None

    def __post_init__(self):
        if not isinstance(self.dim, (int, np.integer)) or isinstance(self.dim, bool) or self.dim < 1:
            raise ValueError(f"dim must be an integer >= 1, got {self.dim!r}")
        if not isinstance(self.capacity, (int, np.integer)) or isinstance(self.capacity, bool) or self.capacity < 1:
            raise ValueError(f"capacity must be an integer >= 1, got {self.capacity!r}")
        object.__setattr__(self, "dim", int(self.dim))
        object.__setattr__(self, "capacity", int(self.capacity))
        if not (isinstance(self.novelty_p, (int, float)) and 0.0 < self.novelty_p < 1.0):
            raise ValueError(f"novelty_p must be in (0, 1), got {self.novelty_p!r}")
        object.__setattr__(self, "sigma_init", _per_dim("sigma_init", self.sigma_init, self.dim))
        if not (math.isfinite(self.v_min) and self.v_min >= 1.0):
            raise ValueError(f"v_min must be >= 1 (a new component has v = 1), got {self.v_min!r}")
        if not (math.isfinite(self.sp_min) and self.sp_min > 0.0):
            raise ValueError(f"sp_min must be > 0, got {self.sp_min!r}")
        if self.cov_floor is None:
            floor = tuple((0.01 * s) ** 2 for s in self.sigma_init)
        else:
            floor = _per_dim("cov_floor", self.cov_floor, self.dim)
        if any(f >= s * s for f, s in zip(floor, self.sigma_init)):
            raise ValueError(f"cov_floor must be < sigma_init**2 per dimension, got {floor} vs sigma_init {self.sigma_init}")
        object.__setattr__(self, "cov_floor", floor)

    @property
    def novelty_threshold(self) -> float:
        """``chi2.ppf(novelty_p, dim)``: the squared Mahalanobis distance above which a datum is novel."""
        from scipy.stats import chi2

        return float(chi2.ppf(self.novelty_p, self.dim))


class IGMMParams(NamedTuple):
    """Numeric IGMM settings that may be traced (vmapped sweeps, one compile), from ``default_params``.

    novelty_p: () in (0, 1); sigma_init: (D,) std of new components; v_min: (); sp_min: ().
    """

    novelty_p: Array
    sigma_init: Array
    v_min: Array
    sp_min: Array


def default_params(config: IGMMConfig) -> IGMMParams:
    """The config's numeric settings as float32 arrays (the pytree to vmap over in a sweep)."""
    return IGMMParams(
        novelty_p=jnp.float32(config.novelty_p),
        sigma_init=jnp.asarray(config.sigma_init, jnp.float32),
        v_min=jnp.float32(config.v_min),
        sp_min=jnp.float32(config.sp_min),
    )


class IGMMState(NamedTuple):
    """A mixture with C fixed slots over D dims; inactive slots hold mu = 0, C = diag(sigma_init^2).

    means: (C, D); covs: (C, D, D) positive definite, >= diag(cov_floor); chol: (C, D, D) lower
    Cholesky factor of covs (cached); sp: (C,) accumulated posterior mass (0 when inactive);
    v: (C,) age in data (0 when inactive); active: (C,) bool; count: () int32 data seen.
    """

    means: Array
    covs: Array
    chol: Array
    sp: Array
    v: Array
    active: Array
    count: Array


def _check_params(params: IGMMParams, config: IGMMConfig) -> None:
    if not isinstance(params, IGMMParams):
        raise ValueError(f"params must be an IGMMParams (see default_params), got {type(params).__name__}")
    if jnp.shape(params.sigma_init) != (config.dim,):
        raise ValueError(f"params.sigma_init must have shape ({config.dim},), got {jnp.shape(params.sigma_init)}")
    for name in params._fields:
        check_finite(f"params.{name}", getattr(params, name))
    p = params.novelty_p
    if is_concrete(p) and not bool(np.all((np.asarray(p) > 0) & (np.asarray(p) < 1))):
        raise ValueError(f"params.novelty_p must be in (0, 1), got {np.asarray(p)}")
    s = params.sigma_init
    if is_concrete(s) and not bool(np.all(np.asarray(s) ** 2 > np.asarray(config.cov_floor))):
        raise ValueError(f"params.sigma_init**2 must exceed cov_floor {config.cov_floor}, got {np.asarray(s)}")


def init(config: IGMMConfig, params: IGMMParams | None = None) -> IGMMState:
    """An empty mixture: no active component. ``params`` (default from config) gives sigma_init."""
    if not isinstance(config, IGMMConfig):
        raise ValueError(f"config must be an IGMMConfig, got {type(config).__name__}")
    params = default_params(config) if params is None else params
    _check_params(params, config)
    c, d = config.capacity, config.dim
    sig = jnp.asarray(params.sigma_init, jnp.float32)
    return IGMMState(
        means=jnp.zeros((c, d), jnp.float32),
        covs=jnp.broadcast_to(jnp.diag(sig**2), (c, d, d)),
        chol=jnp.broadcast_to(jnp.diag(sig), (c, d, d)),
        sp=jnp.zeros((c,), jnp.float32),
        v=jnp.zeros((c,), jnp.float32),
        active=jnp.zeros((c,), bool),
        count=jnp.zeros((), jnp.int32),
    )


# ----------------------------------------------------------------------------------------------
# Small dense linear algebra, unrolled over D (vectorised over components and trials)
# ----------------------------------------------------------------------------------------------
def _cholesky(a: Array) -> Array:
    """Lower Cholesky factor of (..., n, n) SPD matrices; NaN where not positive definite."""
    n = a.shape[-1]
    rows = jnp.arange(n)
    cols = []
    for j in range(n):
        s = a[..., :, j]
        if j > 0:
            prev = jnp.stack(cols, axis=-1)  # (..., n, j)
            s = s - jnp.einsum("...ik,...k->...i", prev, prev[..., j, :])
        d = jnp.sqrt(s[..., j])
        cols.append(jnp.where(rows >= j, s / d[..., None], 0.0))
    return jnp.stack(cols, axis=-1)


def _solve_lower(l: Array, b: Array) -> Array:
    """z with ``l z = b`` for lower-triangular l (..., n, n) and b (..., n)."""
    n = l.shape[-1]
    z = []
    for i in range(n):
        r = b[..., i]
        if i > 0:
            r = r - jnp.sum(l[..., i, :i] * jnp.stack(z, axis=-1), axis=-1)
        z.append(r / l[..., i, i])
    return jnp.stack(z, axis=-1)


def _masked_softmax(logits: Array, mask: Array) -> Array:
    """softmax over the last axis restricted to ``mask`` (log-sum-exp); all zeros where none is masked in."""
    neg = jnp.where(mask, logits, -jnp.inf)
    top = jnp.max(jnp.where(mask, logits, jnp.finfo(logits.dtype).min), axis=-1, keepdims=True)
    e = jnp.where(mask, jnp.exp(neg - top), 0.0)
    tot = jnp.sum(e, axis=-1, keepdims=True)
    return e / jnp.where(tot > 0, tot, 1.0)


def chi2_quantile(p: Array, dof: int, iters: int = 6) -> Array:
    """``scipy.stats.chi2.ppf(p, dof)`` for a traceable p in (0, 1) (Wilson-Hilferty, then Newton).

    p: (...) float; dof: static int >= 1. Fixed iterations, so it jits, vmaps and differentiates.
    """
    p = jnp.asarray(p, jnp.float32)
    k = float(dof)
    z = jax.scipy.special.ndtri(p)
    x = k * jnp.maximum(1.0 - 2.0 / (9.0 * k) + z * jnp.sqrt(2.0 / (9.0 * k)), 0.05) ** 3
    half = 0.5 * k
    log_norm = half * math.log(2.0) + jax.scipy.special.gammaln(half)
    for _ in range(iters):
        cdf = jax.scipy.special.gammainc(half, 0.5 * x)
        log_pdf = (half - 1.0) * jnp.log(x) - 0.5 * x - log_norm
        x = jnp.maximum(x - (cdf - p) / jnp.exp(log_pdf), 0.1 * x)
    return x


# ----------------------------------------------------------------------------------------------
# Update
# ----------------------------------------------------------------------------------------------
def _log_gauss(chol: Array, means: Array, x: Array) -> tuple[Array, Array]:
    """(log N(x | mu_j, C_j), d_j^2) for every slot; chol (C, D, D), means (C, D), x (D,)."""
    z = _solve_lower(chol, x - means)
    d2 = jnp.sum(z * z, axis=-1)
    half_logdet = jnp.sum(jnp.log(jnp.diagonal(chol, axis1=-2, axis2=-1)), axis=-1)
    return -0.5 * d2 - half_logdet - 0.5 * means.shape[-1] * _LOG_2PI, d2


def _update(state: IGMMState, x: Array, params: IGMMParams | None, config: IGMMConfig) -> IGMMState:
    dtype = jnp.float32
    x = jnp.asarray(x, dtype)
    d = config.dim
    floor = jnp.asarray(config.cov_floor, dtype)
    floor_m = jnp.diag(floor)
    if params is None:
        thr = jnp.asarray(config.novelty_threshold, dtype)
        sig = jnp.asarray(config.sigma_init, dtype)
        v_min, sp_min = jnp.asarray(config.v_min, dtype), jnp.asarray(config.sp_min, dtype)
    else:
        thr = chi2_quantile(params.novelty_p, d)
        sig = jnp.asarray(params.sigma_init, dtype)
        v_min, sp_min = jnp.asarray(params.v_min, dtype), jnp.asarray(params.sp_min, dtype)
    init_cov, init_chol = jnp.diag(sig**2), jnp.diag(sig)

    active = state.active
    log_n, d2 = _log_gauss(state.chol, state.means, x)
    novel = jnp.all(jnp.logical_or(~active, d2 > thr))

    # --- update branch (E&H) ---------------------------------------------------------------
    tot_sp = jnp.sum(jnp.where(active, state.sp, 0.0))
    log_prior = jnp.log(jnp.where(active, state.sp, 1.0)) - jnp.log(jnp.where(tot_sp > 0, tot_sp, 1.0))
    post = _masked_softmax(log_prior + log_n, active)  # p(j|x), zeros on inactive slots
    v_u = state.v + active.astype(dtype)
    sp_u = state.sp + post
    w = jnp.where(active, post / jnp.where(active, sp_u, 1.0), 0.0)  # (C,)
    e = x - state.means  # (C, D)
    dmu = w[:, None] * e
    means_u = state.means + dmu
    e_star = x - means_u
    a = 1.0 - w
    # E&H literally: (1-w) C + w e* e*^T - dmu dmu^T  ==  a C + c e e^T
    c = w * ((1.0 - w) ** 2 - w)
    c_min = -a * (1.0 - DOWNDATE_KEEP) / jnp.maximum(d2, 1e-30)
    c_cl = jnp.maximum(c, c_min)
    m = jnp.minimum(1.0, 1.0 + c_cl / a * d2)
    outer = e[:, :, None] * e[:, None, :]
    covs_u = (
        a[:, None, None] * state.covs
        + w[:, None, None] * e_star[:, :, None] * e_star[:, None, :]
        - dmu[:, :, None] * dmu[:, None, :]
        + (c_cl - c)[:, None, None] * outer
        + (w + a * (1.0 - m))[:, None, None] * floor_m
    )
    covs_u = 0.5 * (covs_u + jnp.swapaxes(covs_u, -1, -2))

    # --- creation branch ---------------------------------------------------------------------
    slot = jnp.argmin(jnp.where(active, state.sp, -jnp.inf))  # first free slot, else the weakest
    is_new = jnp.arange(config.capacity) == slot

    def pick(new_val, upd_val, old_val):
        created = jnp.where(is_new.reshape((-1,) + (1,) * (old_val.ndim - 1)), new_val, old_val)
        return jnp.where(novel, created, upd_val)

    means = pick(x, means_u, state.means)
    covs = pick(init_cov, covs_u, state.covs)
    sp = pick(1.0, sp_u, state.sp)
    v = pick(1.0, v_u, state.v)
    act = jnp.where(novel, active | is_new, active)

    # --- pruning -----------------------------------------------------------------------------
    keep = act & ~((v > v_min) & (sp < sp_min))
    kb = keep[:, None, None]
    means = jnp.where(keep[:, None], means, 0.0)
    covs = jnp.where(kb, covs, init_cov)
    sp = jnp.where(keep, sp, 0.0)
    v = jnp.where(keep, v, 0.0)

    # --- factorise (fallback to the floored diagonal should round-off break one) ---------------
    chol = _cholesky(covs)
    ok = jnp.all(jnp.isfinite(chol), axis=(-1, -2), keepdims=True)
    diag = jnp.maximum(jnp.diagonal(covs, axis1=-2, axis2=-1), floor)
    covs = jnp.where(ok, covs, jax.vmap(jnp.diag)(diag))
    chol = jnp.where(ok, chol, jax.vmap(jnp.diag)(jnp.sqrt(diag)))
    chol = jnp.where(kb, chol, init_chol)
    return IGMMState(means, covs, chol, sp, v, keep, state.count + 1)


_update_jit = jax.jit(_update, static_argnames=("config",))


def _check_state(state: IGMMState, config: IGMMConfig) -> None:
    if not isinstance(state, IGMMState):
        raise ValueError(f"state must be an IGMMState (from init), got {type(state).__name__}")
    c, d = config.capacity, config.dim
    if jnp.shape(state.means) != (c, d) or jnp.shape(state.covs) != (c, d, d):
        raise ValueError(
            f"state does not match config (capacity={c}, dim={d}): means {jnp.shape(state.means)}, covs {jnp.shape(state.covs)}"
        )


def update(state: IGMMState, x: Array, config: IGMMConfig, params: IGMMParams | None = None) -> IGMMState:
    """Learn one datum ``x`` (D,) (Engel & Heinen 2010; see the module docstring). Pure.

    state: from ``init``/``update``; config: static (hashable); params: optional traced numeric
    settings (``default_params(config)``), e.g. vmapped novelty_p in a sweep; None uses the config's
    values as compile-time constants (the chi-square quantile then costs nothing per step).
    One datum per call: ``vmap`` over trials, ``lax.scan`` over time. Raises ValueError for a
    concrete ``x`` of the wrong shape or with NaN/inf (tracers are not inspected).
    """
    if not isinstance(config, IGMMConfig):
        raise ValueError(f"config must be an IGMMConfig, got {type(config).__name__}")
    _check_state(state, config)
    if jnp.shape(x) != (config.dim,):
        raise ValueError(f"x must have shape ({config.dim},) (one datum; vmap for more), got {jnp.shape(x)}")
    check_finite("x", x)
    if params is not None:
        _check_params(params, config)
    return _update_jit(state, x, params, config)


def fit(state: IGMMState, xs: Array, config: IGMMConfig, params: IGMMParams | None = None) -> IGMMState:
    """Learn the data ``xs`` (T, D) in order, one ``update`` per row, in a ``lax.scan``."""
    if not isinstance(config, IGMMConfig):
        raise ValueError(f"config must be an IGMMConfig, got {type(config).__name__}")
    _check_state(state, config)
    if jnp.ndim(xs) != 2 or jnp.shape(xs)[1] != config.dim:
        raise ValueError(f"xs must have shape (T, {config.dim}), got {jnp.shape(xs)}")
    check_finite("xs", xs)
    if params is not None:
        _check_params(params, config)
    return _fit_jit(state, jnp.asarray(xs, jnp.float32), params, config)


def _fit(state, xs, params, config):
    return jax.lax.scan(lambda s, x: (_update(s, x, params, config), None), state, xs)[0]


_fit_jit = jax.jit(_fit, static_argnames=("config",))


def priors(state: IGMMState) -> Array:
    """Mixture weights ``sp_j / sum sp`` (C,); zero on inactive slots, all zero when none is active."""
    sp = jnp.where(state.active, state.sp, 0.0)
    tot = jnp.sum(sp)
    return sp / jnp.where(tot > 0, tot, 1.0)


def num_components(state: IGMMState) -> Array:
    """Number of active components, () int32."""
    return jnp.sum(state.active.astype(jnp.int32))


def log_density(state: IGMMState, x: Array) -> Array:
    """log p(x) of the mixture at x (D,) (log-sum-exp); -inf when no component is active."""
    log_n, _ = _log_gauss(state.chol, state.means, jnp.asarray(x, jnp.float32))
    w = priors(state)
    return jax.nn.logsumexp(jnp.where(state.active, log_n, -jnp.inf), b=jnp.where(state.active, w, 0.0))


# ----------------------------------------------------------------------------------------------
# Gaussian mixture regression
# ----------------------------------------------------------------------------------------------
def _split(in_idx: Sequence[int], dim: int) -> tuple[tuple[int, ...], tuple[int, ...]]:
    in_idx = tuple(int(i) for i in in_idx)
    if len(in_idx) == 0 or len(set(in_idx)) != len(in_idx) or any(i < 0 or i >= dim for i in in_idx):
        raise ValueError(f"in_idx must be distinct dimensions in [0, {dim}), at least one, got {in_idx}")
    out_idx = tuple(i for i in range(dim) if i not in in_idx)
    if not out_idx:
        raise ValueError(f"in_idx must leave at least one output dimension of {dim}, got {in_idx}")
    return in_idx, out_idx


def _combine(h: Array, cm: Array, ccov: Array, empty_cov: Array) -> tuple[Array, Array]:
    """Moment-match the conditional mixture: h (C,), cm (C, Do), ccov (C, Do, Do)."""
    mean = jnp.sum(h[:, None] * cm, axis=0)
    dev = cm - mean
    cov = jnp.sum(h[:, None, None] * (ccov + dev[:, :, None] * dev[:, None, :]), axis=0)
    cov = 0.5 * (cov + cov.T)
    any_ = jnp.sum(h) > 0
    return jnp.where(any_, mean, 0.0), jnp.where(any_, cov, empty_cov)


def _gmr_from_chol(log_w, mask, mu_i, mu_o, l_ii, sig_oi, sig_oo, x_in, empty_cov):
    z = _solve_lower(l_ii, x_in - mu_i)  # (C, Di)
    d_in = mu_i.shape[-1]
    log_marg = (
        -0.5 * jnp.sum(z * z, axis=-1)
        - jnp.sum(jnp.log(jnp.diagonal(l_ii, axis1=-2, axis2=-1)), axis=-1)
        - 0.5 * d_in * _LOG_2PI
    )
    h = _masked_softmax(log_w + log_marg, mask)
    # W = L_ii^{-1} Sigma_io  (C, Di, Do), one forward substitution per output column
    wmat = jax.vmap(_solve_lower, in_axes=(None, -1), out_axes=-1)(l_ii, jnp.swapaxes(sig_oi, -1, -2))
    cm = mu_o + jnp.einsum("cio,ci->co", wmat, z)
    ccov = sig_oo - jnp.einsum("cio,cip->cop", wmat, wmat)
    return _combine(h, cm, ccov, empty_cov)


def _gmr(weights, means, covs, x_in, in_idx, out_idx, empty_cov):
    ii, oo = jnp.asarray(in_idx), jnp.asarray(out_idx)
    mask = weights > 0
    log_w = jnp.log(jnp.where(mask, weights, 1.0))
    sig_ii = covs[:, ii][:, :, ii]
    sig_oi = covs[:, oo][:, :, ii]
    sig_oo = covs[:, oo][:, :, oo]
    # inactive (weight 0) slots may hold anything: give them an identity block so nothing NaNs
    eye = jnp.eye(len(in_idx), dtype=covs.dtype)
    sig_ii = jnp.where(mask[:, None, None], sig_ii, eye)
    l_ii = _cholesky(sig_ii)
    return _gmr_from_chol(log_w, mask, means[:, ii], means[:, oo], l_ii, sig_oi, sig_oo, x_in, empty_cov)


_gmr_jit = jax.jit(_gmr, static_argnames=("in_idx", "out_idx"))


def gmr(
    weights: Array, means: Array, covs: Array, x_in: Array, in_idx: Sequence[int], empty_cov: Array | None = None
) -> tuple[Array, Array]:
    """Gaussian mixture regression: the moment-matched p(x_out | x_in) of a mixture over D dims.

    weights: (C,) mixture weights >= 0 (need not sum to 1; weight 0 = component ignored, so pass
    weights already masked); means: (C, D); covs: (C, D, D) SPD where weight > 0; x_in: (Din,)
    values of the dimensions ``in_idx`` (static tuple of Din distinct ints). The outputs are the
    remaining dims in increasing order. Gating is by each component's *marginal* density of the
    input dims (log space). Returns (mean (Dout,), cov (Dout, Dout)): the mixture's conditional
    mean and total covariance (within-component conditional covariances + spread of the means).
    When every weight is 0: mean zeros and ``empty_cov`` (default identity). One query per call;
    vmap for more. Concrete inputs are validated (shapes, NaN, negative weights).
    """
    means = jnp.asarray(means, jnp.float32)
    if means.ndim != 2:
        raise ValueError(f"means must have shape (C, D), got {means.shape}")
    c, d = means.shape
    in_idx, out_idx = _split(in_idx, d)
    weights = jnp.asarray(weights, jnp.float32)
    covs = jnp.asarray(covs, jnp.float32)
    x_in = jnp.asarray(x_in, jnp.float32)
    if weights.shape != (c,):
        raise ValueError(f"weights must have shape ({c},), got {weights.shape}")
    if covs.shape != (c, d, d):
        raise ValueError(f"covs must have shape ({c}, {d}, {d}), got {covs.shape}")
    if x_in.shape != (len(in_idx),):
        raise ValueError(f"x_in must have shape ({len(in_idx)},) to match in_idx, got {x_in.shape}")
    for name, arr in (("weights", weights), ("means", means), ("covs", covs), ("x_in", x_in)):
        check_finite(name, arr)
    if is_concrete(weights) and bool(np.any(np.asarray(weights) < 0)):
        raise ValueError("weights must be >= 0")
    if empty_cov is None:
        empty_cov = jnp.eye(len(out_idx), dtype=jnp.float32)
    empty_cov = jnp.asarray(empty_cov, jnp.float32)
    if empty_cov.shape != (len(out_idx),) * 2:
        raise ValueError(f"empty_cov must have shape ({len(out_idx)}, {len(out_idx)}), got {empty_cov.shape}")
    return _gmr_jit(weights, means, covs, x_in, in_idx, out_idx, empty_cov)


def _predict(state: IGMMState, x_in: Array, in_idx, out_idx):
    w = priors(state)
    empty = _initial_out_cov(state, out_idx)
    if in_idx == tuple(range(len(in_idx))):
        # leading inputs: the cached Cholesky factor of C_j already holds everything
        di = len(in_idx)
        l = state.chol
        l_ii, l_oi, l_oo = l[:, :di, :di], l[:, di:, :di], l[:, di:, di:]
        z = _solve_lower(l_ii, x_in - state.means[:, :di])
        log_marg = (
            -0.5 * jnp.sum(z * z, axis=-1)
            - jnp.sum(jnp.log(jnp.diagonal(l_ii, axis1=-2, axis2=-1)), axis=-1)
            - 0.5 * di * _LOG_2PI
        )
        mask = state.active
        h = _masked_softmax(jnp.log(jnp.where(mask, w, 1.0)) + log_marg, mask)
        cm = state.means[:, di:] + jnp.einsum("coi,ci->co", l_oi, z)
        ccov = jnp.einsum("cop,cqp->coq", l_oo, l_oo)
        return _combine(h, cm, ccov, empty)
    return _gmr(w, state.means, state.covs, x_in, in_idx, out_idx, empty)


def _initial_out_cov(state: IGMMState, out_idx) -> Array:
    # slots that are inactive hold diag(sigma_init^2); when none is active, slot 0 is one of them
    oo = jnp.asarray(out_idx)
    return state.covs[0][oo][:, oo]


_predict_jit = jax.jit(_predict, static_argnames=("in_idx", "out_idx"))


def predict(state: IGMMState, x_in: Array, in_idx: Sequence[int] = IN_IDX) -> tuple[Array, Array]:
    """GMR prediction of the remaining dims given ``x_in`` (Din,) at dims ``in_idx`` (static).

    For the thesis's model: ``predict(state, state_vector(xdot_t, f_t), IN_IDX)`` gives the mean
    (3,) N and covariance (3, 3) N^2 of ``f_{t+1}``. Weights are the priors ``sp_j / sum sp`` of
    active components. With no active component: mean zeros and the initial covariance
    ``diag(sigma_init[out]^2)``. With ``in_idx`` the leading dims (0..Din-1) no factorisation is
    needed (cached Cholesky). One query per call; vmap over trials.
    """
    if not isinstance(state, IGMMState):
        raise ValueError(f"state must be an IGMMState (from init), got {type(state).__name__}")
    in_idx, out_idx = _split(in_idx, state.means.shape[-1])
    if jnp.shape(x_in) != (len(in_idx),):
        raise ValueError(f"x_in must have shape ({len(in_idx)},) to match in_idx, got {jnp.shape(x_in)}")
    check_finite("x_in", x_in)
    return _predict_jit(state, jnp.asarray(x_in, jnp.float32), in_idx, out_idx)
