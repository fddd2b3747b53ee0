"""Online force model: an incremental Gaussian mixture (IGMM, Engel & Heinen 2010) queried by GMR.

The impedance controller of the thesis (Ch. 4) learns the joint density of points
``X_t = [S_{t-1}, f_t]`` one datum per control step and predicts ``f_{t+1} | S_t`` by Gaussian
mixture regression (the feature layout lives with the task, in ``sims.features``); ``predict`` returns
a `Prediction` and ``as_forward_model`` binds a fitted mixture as a `ForwardModel`. Here the mixture has a fixed capacity of ``C`` component slots with an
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

Representation and positive definiteness, with no factorisation or eigendecomposition per step:
each component stores the *inverse Cholesky factor* ``U_j`` (lower triangular, positive diagonal,
``C_j^{-1} = U_j^T U_j``), so ``C_j`` is symmetric positive definite by construction. With
``e = x - mu_j(old)`` and ``p = U_j e`` (``d_j^2 = |p|^2``) the update above is exactly
``C' = a C + c e e^T`` with ``a = 1 - w``, ``c = w((1-w)^2 - w)``, i.e.
``C' = a L (I + (c/a) p p^T) L^T``; the Cholesky factor of ``I + alpha p p^T`` and its inverse have a
closed form (Gill, Golub, Murray & Saunders 1974), so ``U' = M^{-1} U / sqrt(a)`` with
``M = chol(I + alpha p p^T)``, ``alpha = c/a``, costs O(D^2) per component (``w <= 1/2`` always, since
``sp >= 1``). Two safeguards:

1. ``c < 0`` happens while ``w > 0.38`` (a component's first update or two): E&H's ``-dmu dmu^T``
   then outweighs ``w e* e*^T`` and scales the variance along ``e`` by ``m = 1 + (c/a) d^2``, which
   E&H's formula lets go negative (an indefinite "covariance") for ``d^2 > a/|c|``. ``c`` is clamped
   so that ``m >= DOWNDATE_KEEP`` (0.1). Otherwise the recursion is exactly E&H's.
2. floor: every conditional variance ``Var(x_k | x_0..x_{k-1}) = 1/U_kk^2`` is kept >= ``cov_floor_k``
   by scaling row k of ``U`` (which keeps the regression of ``x_k`` on ``x_<k`` and only *inflates*
   the covariance, ``C' >= C``). This stops variances collapsing on degenerate data (e.g.
   ``f_t ~ f_{t-1}`` at a high control rate, or an axis that never moves) and bounds the predicted
   force variance below. It is not an eigenvalue floor; it needs no eigendecomposition.

``covs``, ``chol`` and ``precisions`` are computed from ``U`` on access (state properties).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from scipy.stats import chi2

from dynamics.checks import check_finite, check_int_at_least, check_real, check_real_tuple, is_concrete
from dynamics.protocol import ForwardModel, Prediction

DOWNDATE_KEEP = 0.1
"""Smallest factor by which one update may scale a component's variance along the datum's direction."""

_LOG_2PI = math.log(2.0 * math.pi)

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
    vals = check_real_tuple(name, value, dim)
    if not all(v > 0 for v in vals):
        raise ValueError(f"{name} must be finite and > 0, got {vals}")
    return vals


@dataclass(frozen=True)
class IGMMConfig:
    """Static settings of an incremental GMM over D-dimensional data.

    dim:        D, data dimension (9 for the impedance features of `sims.features`, 12 with efferent copy).
    capacity:   C, number of component slots (fixed shapes; creation replaces the weakest when full).
    novelty_p:  a datum is novel when it lies outside the ``novelty_p`` chi-square(D) ellipsoid of
                every component. Default 0.99: at 0.95, 1 datum in 20 drawn from a component already
                learned would spawn a new one (25 spurious components/s at the thesis's 500 Hz).
    sigma_init: std of a new component per dimension (float or D floats, data units); E&H use a
                fraction of each dimension's range (``sigma_init_from_data``). Stored as a tuple.
    v_min, sp_min: a component older than ``v_min`` data that has gathered less than ``sp_min``
                posterior mass is removed. Defaults 20 and 2: after 20 data it must have explained
                at least one more datum than the one that created it.
    cov_floor:  floor on every conditional variance ``Var(x_k | x_<k)`` of every component (float or D
                floats, squared data units); None: ``(0.01 * sigma_init)**2`` per dimension. Must be
                < sigma_init**2. Stored as a tuple.
    """

    dim: int
    capacity: int = 32
    novelty_p: float = 0.99
    sigma_init: float | tuple[float, ...] = 1.0
    v_min: float = 20.0
    sp_min: float = 2.0
    cov_floor: float | tuple[float, ...] | None = None

    def __post_init__(self):
        for name in ("dim", "capacity"):
            object.__setattr__(self, name, check_int_at_least(name, getattr(self, name), 1))
        object.__setattr__(self, "novelty_p", check_real("novelty_p", self.novelty_p, 0.0, 1.0, True, True))
        object.__setattr__(self, "sigma_init", _per_dim("sigma_init", self.sigma_init, self.dim))
        # v_min >= 1: a new component has v = 1
        object.__setattr__(self, "v_min", check_real("v_min", self.v_min, 1.0))
        object.__setattr__(self, "sp_min", check_real("sp_min", self.sp_min, 0.0, low_open=True))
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
    """A mixture with C fixed slots over D dims. Inactive slots hold mu = 0, U = diag(1/sigma_init).

    means:    (C, D) component means.
    inv_chol: (C, D, D) lower-triangular ``U_j`` with positive diagonal, ``C_j^{-1} = U_j^T U_j``.
    sp:       (C,) accumulated posterior mass (0 when inactive); priors are ``sp / sum sp``.
    v:        (C,) age in data seen since creation (0 when inactive).
    active:   (C,) bool.
    count:    () int32, data seen.
    Derived on access (not stored): ``covs`` (C, D, D), ``chol`` (C, D, D) lower Cholesky factors of
    covs, ``precisions`` (C, D, D). Batched states (vmapped trials) work the same.
    """

    means: Array
    inv_chol: Array
    sp: Array
    v: Array
    active: Array
    count: Array

    @property
    def chol(self) -> Array:
        """(..., C, D, D) lower Cholesky factors ``L_j = U_j^{-1}`` of the covariances."""
        eye = jnp.broadcast_to(jnp.eye(self.inv_chol.shape[-1], dtype=self.inv_chol.dtype), self.inv_chol.shape)
        return jax.scipy.linalg.solve_triangular(self.inv_chol, eye, lower=True)

    @property
    def covs(self) -> Array:
        """(..., C, D, D) component covariances ``L L^T`` (symmetric positive definite)."""
        l = self.chol
        return l @ jnp.swapaxes(l, -1, -2)

    @property
    def precisions(self) -> Array:
        """(..., C, D, D) inverse covariances ``U^T U``."""
        u = self.inv_chol
        return jnp.swapaxes(u, -1, -2) @ u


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
    """An empty mixture (no active component) with ``config.capacity`` slots of ``config.dim`` dims.

    params: optional (traced) numeric settings; only ``sigma_init`` is used here.
    """
    if not isinstance(config, IGMMConfig):
        raise ValueError(f"config must be an IGMMConfig, got {type(config).__name__}")
    if params is not None:
        _check_params(params, config)
    sig = jnp.asarray(config.sigma_init if params is None else params.sigma_init, jnp.float32)
    c, d = config.capacity, config.dim
    return IGMMState(
        means=jnp.zeros((c, d), jnp.float32),
        inv_chol=jnp.broadcast_to(jnp.diag(1.0 / sig), (c, d, d)),
        sp=jnp.zeros((c,), jnp.float32),
        v=jnp.zeros((c,), jnp.float32),
        active=jnp.zeros((c,), bool),
        count=jnp.zeros((), jnp.int32),
    )


def _masked_softmax(logits: Array, mask: Array) -> Array:
    """softmax over the last axis restricted to ``mask`` (log-sum-exp); all zeros where none is masked in."""
    safe = jnp.where(mask, logits, jnp.finfo(logits.dtype).min)
    top = jnp.max(safe, axis=-1, keepdims=True)
    e = jnp.where(mask, jnp.exp(safe - top), 0.0)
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
def _log_gauss(inv_chol: Array, means: Array, x: Array) -> tuple[Array, Array, Array]:
    """(log N(x | mu_j, C_j), d_j^2, p_j = U_j (x - mu_j)) for every slot."""
    p = jnp.einsum("cij,cj->ci", inv_chol, x - means)
    d2 = jnp.sum(p * p, axis=-1)
    log_det_u = jnp.sum(jnp.log(jnp.diagonal(inv_chol, axis1=-2, axis2=-1)), axis=-1)
    return -0.5 * d2 + log_det_u - 0.5 * means.shape[-1] * _LOG_2PI, d2, p


def _exclusive_row_cumsum(q: Array) -> Array:
    """Row i of the result is ``sum_{j<i} q[..., j, :]``; q (..., n, m). Unrolled (n is small)."""
    acc = jnp.zeros_like(q[..., 0, :])
    rows = []
    for i in range(q.shape[-2]):
        rows.append(acc)
        acc = acc + q[..., i, :]
    return jnp.stack(rows, axis=-2)


def _update(state: IGMMState, x: Array, params: IGMMParams | None, config: IGMMConfig) -> IGMMState:
    dtype = jnp.float32
    x = jnp.asarray(x, dtype)
    cap, d = config.capacity, config.dim
    if params is None:
        thr = jnp.asarray(config.novelty_threshold, dtype)
        sig = jnp.asarray(config.sigma_init, dtype)
        v_min, sp_min = jnp.asarray(config.v_min, dtype), jnp.asarray(config.sp_min, dtype)
    else:
        thr = chi2_quantile(params.novelty_p, d)
        sig = jnp.asarray(params.sigma_init, dtype)
        v_min, sp_min = jnp.asarray(params.v_min, dtype), jnp.asarray(params.sp_min, dtype)
    u_init = jnp.diag(1.0 / sig)
    u_max = 1.0 / jnp.sqrt(jnp.asarray(config.cov_floor, dtype))  # (D,) largest allowed U_kk

    active = state.active
    u = state.inv_chol
    # (reductions over a last axis of size D vectorise badly under vmap on CPU: einsum/diagonal do not)
    u_diag = jnp.diagonal(u, axis1=-2, axis2=-1)  # (C, D)
    e = x - state.means  # (C, D)
    p = jnp.einsum("cij,cj->ci", u, e)  # U e
    d2 = jnp.sum(p * p, axis=-1)
    log_n = -0.5 * d2 + jnp.sum(jnp.log(u_diag), axis=-1) - 0.5 * d * _LOG_2PI
    novel = jnp.all(jnp.logical_or(~active, d2 > thr))

    # --- update branch (E&H): posteriors in log space ---------------------------------------
    tot_sp = jnp.sum(jnp.where(active, state.sp, 0.0))
    log_prior = jnp.log(jnp.where(active, state.sp, 1.0)) - jnp.log(jnp.where(tot_sp > 0, tot_sp, 1.0))
    post = _masked_softmax(log_prior + log_n, active)  # p(j|x), zeros on inactive slots
    v_u = state.v + active.astype(dtype)
    sp_u = state.sp + post
    w = jnp.where(active, post / jnp.where(active, sp_u, 1.0), 0.0)  # (C,) in [0, 1/2]
    means_u = state.means + w[:, None] * e
    # (1-w) C + w e* e*^T - dmu dmu^T == a C + c e e^T  (e = x - mu_old, e* = (1-w) e, dmu = w e)
    a = jnp.maximum(1.0 - w, 1e-6)
    c = w * ((1.0 - w) ** 2 - w)
    c = jnp.maximum(c, -a * (1.0 - DOWNDATE_KEEP) / jnp.maximum(d2, 1e-30))  # keep m >= DOWNDATE_KEEP
    alpha = c / a
    # C' = a L (I + alpha p p^T) L^T;  U' = N U / sqrt(a) with N = chol(I + alpha p p^T)^{-1}:
    # N_kk = sqrt(t_{k-1}/t_k), N_ik = -alpha p_i p_k / sqrt(t_{i-1} t_i) (i > k), t_k = 1 + alpha sum_{j<=k} p_j^2
    t = 1.0 + alpha[:, None] * jnp.cumsum(p * p, axis=-1)
    t_prev = jnp.concatenate([jnp.ones((cap, 1), dtype), t[:, :-1]], axis=-1)
    inv_sqrt_a = 1.0 / jnp.sqrt(a)[:, None]
    row_diag = jnp.sqrt(t_prev / t) * inv_sqrt_a  # (C, D) multiplies row i of U
    row_below = -alpha[:, None] * p / jnp.sqrt(t_prev * t) * inv_sqrt_a  # multiplies sum_{j<i} p_j U_j,:
    # U lower triangular: sum_{j<i} p_j U_ji = 0, so the new diagonal is row_diag * diag(U)
    new_diag = row_diag * u_diag

    # --- creation branch: first free slot, else the weakest (lowest sp) ----------------------
    slot = jnp.argmin(jnp.where(active, state.sp, -jnp.inf))
    is_new = jnp.arange(cap) == slot
    ok = jnp.all(jnp.isfinite(x))  # a non-finite datum (only possible when traced) changes nothing
    created = novel & is_new & ok  # (C,) slot that takes x
    changed = ~novel & ok  # every slot is updated (inactive ones with w = 0: unchanged)
    means = jnp.where(created[:, None], x, jnp.where(changed, means_u, state.means))
    sp = jnp.where(created, 1.0, jnp.where(changed, sp_u, state.sp))
    v = jnp.where(created, 1.0, jnp.where(changed, v_u, state.v))
    act = active | created

    # --- floor every conditional variance, 1/U_kk^2 >= cov_floor_k, by scaling row k ----------
    scale_upd = jnp.minimum(1.0, u_max / new_diag)
    scale_old = jnp.minimum(1.0, u_max / u_diag)
    # --- pruning: v > v_min and sp < sp_min -----------------------------------------------------
    keep = act & ~((v > v_min) & (sp < sp_min))
    reset = created | ~keep  # slots that hold the initial factor afterwards
    # one fused pass over U: U' = r_d * U + r_b * sum_{j<i} p_j U_j,:  (or U kept / reset)
    below = _exclusive_row_cumsum(p[:, :, None] * u)
    u_upd = (row_diag * scale_upd)[:, :, None] * u + (row_below * scale_upd)[:, :, None] * below
    u = jnp.where(reset[:, None, None], u_init, jnp.where(changed, u_upd, scale_old[:, :, None] * u))
    u = u * jnp.where(reset[:, None], jnp.minimum(1.0, u_max * sig), 1.0)[:, :, None]
    means = jnp.where(keep[:, None], means, 0.0)
    sp = jnp.where(keep, sp, 0.0)
    v = jnp.where(keep, v, 0.0)
    return IGMMState(means, u, sp, v, keep, state.count + 1)


_update_jit = jax.jit(_update, static_argnames=("config",))


def _check_state(state: IGMMState, config: IGMMConfig) -> None:
    if not isinstance(state, IGMMState):
        raise ValueError(f"state must be an IGMMState (from init), got {type(state).__name__}")
    c, d = config.capacity, config.dim
    if jnp.shape(state.means) != (c, d) or jnp.shape(state.inv_chol) != (c, d, d):
        raise ValueError(
            f"state does not match config (capacity={c}, dim={d}): means {jnp.shape(state.means)}, "
            f"inv_chol {jnp.shape(state.inv_chol)} (one trial's state; vmap for a batch)"
        )


def update(state: IGMMState, x: Array, config: IGMMConfig, params: IGMMParams | None = None) -> IGMMState:
    """Learn one datum ``x`` (D,) (Engel & Heinen 2010; see the module docstring). Pure.

    state: from ``init``/``update``; config: static (hashable); params: optional traced numeric
    settings (``default_params(config)``), e.g. a vmapped ``novelty_p`` in a sweep; None uses the
    config's values as compile-time constants (the chi-square quantile then costs nothing per step).
    One datum per call: ``vmap`` over trials, ``lax.scan`` over time. Raises ValueError for a
    concrete ``x`` of the wrong shape or with NaN/inf; a traced non-finite ``x`` (a diverged trial
    inside jit) leaves the mixture unchanged (only ``count`` advances) instead of poisoning it.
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


def _fit(state, xs, params, config):
    return jax.lax.scan(lambda s, x: (_update(s, x, params, config), None), state, xs)[0]


_fit_jit = jax.jit(_fit, static_argnames=("config",))


def fit(state: IGMMState, xs: Array, config: IGMMConfig, params: IGMMParams | None = None) -> IGMMState:
    """Learn the data ``xs`` (T, D) in order, one ``update`` per row, in one ``lax.scan``."""
    if not isinstance(config, IGMMConfig):
        raise ValueError(f"config must be an IGMMConfig, got {type(config).__name__}")
    _check_state(state, config)
    if jnp.ndim(xs) != 2 or jnp.shape(xs)[1] != config.dim:
        raise ValueError(f"xs must have shape (T, {config.dim}), got {jnp.shape(xs)}")
    check_finite("xs", xs)
    if params is not None:
        _check_params(params, config)
    return _fit_jit(state, jnp.asarray(xs, jnp.float32), params, config)


def priors(state: IGMMState) -> Array:
    """Mixture weights ``sp_j / sum sp`` (..., C); zero on inactive slots, all zero when none is active."""
    sp = jnp.where(state.active, state.sp, 0.0)
    tot = jnp.sum(sp, axis=-1, keepdims=True)
    return sp / jnp.where(tot > 0, tot, 1.0)


def num_components(state: IGMMState) -> Array:
    """Number of active components, (...) int32."""
    return jnp.sum(state.active.astype(jnp.int32), axis=-1)


def mixture(state: IGMMState) -> tuple[Array, Array, Array]:
    """``(weights (C,), means (C, D), covs (C, D, D))`` of the state, as ``gmr`` takes them."""
    return priors(state), state.means, state.covs


def log_density(state: IGMMState, x: Array) -> Array:
    """log p(x) of the mixture at one point x (D,) (log-sum-exp); -inf when no component is active."""
    if jnp.shape(x) != jnp.shape(state.means)[-1:]:
        raise ValueError(f"x must have shape {jnp.shape(state.means)[-1:]} (one point; vmap for more), got {jnp.shape(x)}")
    log_n, _, _ = _log_gauss(state.inv_chol, state.means, jnp.asarray(x, jnp.float32))
    w = priors(state)
    return jax.nn.logsumexp(jnp.where(state.active, log_n, -jnp.inf), b=jnp.where(state.active, w, 0.0))


# ----------------------------------------------------------------------------------------------
# Gaussian mixture regression
# ----------------------------------------------------------------------------------------------
def _split(in_idx: Sequence[int], dim: int) -> tuple[tuple[int, ...], tuple[int, ...]]:
    try:
        in_idx = tuple(int(i) for i in in_idx)
    except TypeError as err:
        raise ValueError(f"in_idx must be a static tuple of ints, got {in_idx!r}") from err
    if len(in_idx) == 0 or len(set(in_idx)) != len(in_idx) or any(i < 0 or i >= dim for i in in_idx):
        raise ValueError(f"in_idx must be distinct dimensions in [0, {dim}), at least one, got {in_idx}")
    out_idx = tuple(i for i in range(dim) if i not in in_idx)
    if not out_idx:
        raise ValueError(f"in_idx must leave at least one output dimension of {dim}, got {in_idx}")
    return in_idx, out_idx


def _combine(h: Array, cm: Array, ccov: Array, empty_cov: Array) -> tuple[Array, Array]:
    """Moment-match the conditional mixture: gates h (C,), means cm (C, Do), covs ccov (C, Do, Do)."""
    mean = jnp.sum(h[:, None] * cm, axis=0)
    dev = cm - mean
    cov = jnp.sum(h[:, None, None] * (ccov + dev[:, :, None] * dev[:, None, :]), axis=0)
    cov = 0.5 * (cov + cov.T)
    any_ = jnp.sum(h) > 0
    return jnp.where(any_, mean, 0.0), jnp.where(any_, cov, empty_cov)


def _gmr(weights, means, covs, x_in, in_idx, out_idx, empty_cov):
    ii, oo = jnp.asarray(in_idx), jnp.asarray(out_idx)
    mask = weights > 0
    sig_ii = covs[:, ii][:, :, ii]
    sig_oi = covs[:, oo][:, :, ii]
    sig_oo = covs[:, oo][:, :, oo]
    # weight-0 slots may hold anything: give them an identity block so that nothing NaNs
    sig_ii = jnp.where(mask[:, None, None], sig_ii, jnp.eye(len(in_idx), dtype=covs.dtype))
    l_ii = jnp.linalg.cholesky(sig_ii)
    solve = lambda b: jax.scipy.linalg.solve_triangular(l_ii, b, lower=True)  # noqa: E731
    z = solve((x_in - means[:, ii])[:, :, None])[:, :, 0]  # (C, Di)
    log_marg = (
        -0.5 * jnp.sum(z * z, axis=-1)
        - jnp.sum(jnp.log(jnp.diagonal(l_ii, axis1=-2, axis2=-1)), axis=-1)
        - 0.5 * len(in_idx) * _LOG_2PI
    )
    h = _masked_softmax(jnp.log(jnp.where(mask, weights, 1.0)) + log_marg, mask)
    wmat = solve(jnp.swapaxes(sig_oi, -1, -2))  # L_ii^{-1} Sigma_io (C, Di, Do)
    cm = means[:, oo] + jnp.einsum("cio,ci->co", wmat, z)
    ccov = sig_oo - jnp.einsum("cio,cip->cop", wmat, wmat)
    return _combine(h, cm, ccov, empty_cov)


_gmr_jit = jax.jit(_gmr, static_argnames=("in_idx", "out_idx"))


def gmr(
    weights: Array, means: Array, covs: Array, x_in: Array, in_idx: Sequence[int], empty_cov: Array | None = None
) -> tuple[Array, Array]:
    """Gaussian mixture regression: the moment-matched ``p(x_out | x_in)`` of a mixture over D dims.

    weights: (C,) >= 0 (need not sum to 1; a weight of 0 ignores that component, so pass weights
    already masked); means: (C, D); covs: (C, D, D) symmetric positive definite where weight > 0;
    x_in: (Din,) values of the dimensions ``in_idx`` (a static tuple of Din distinct ints). The
    outputs are the remaining dims in increasing order. Gating is by each component's *marginal*
    density of the input dims, in log space. Returns ``(mean (Dout,), cov (Dout, Dout))``: the
    conditional mixture's mean and total covariance (within-component conditional covariances plus
    the spread of the conditional means). When every weight is 0: mean zeros and ``empty_cov``
    (default identity). One query per call; vmap for more. Concrete inputs are validated.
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
    empty_cov = jnp.eye(len(out_idx), dtype=jnp.float32) if empty_cov is None else jnp.asarray(empty_cov, jnp.float32)
    if empty_cov.shape != (len(out_idx),) * 2:
        raise ValueError(f"empty_cov must have shape ({len(out_idx)}, {len(out_idx)}), got {empty_cov.shape}")
    if is_concrete(covs) and is_concrete(weights):
        sel = np.asarray(covs, np.float64)[np.asarray(weights) > 0]
        if not np.allclose(sel, np.swapaxes(sel, -1, -2), rtol=1e-4, atol=1e-6):
            raise ValueError("covs must be symmetric wherever weights > 0")
        try:
            np.linalg.cholesky(sel)
        except np.linalg.LinAlgError as err:
            raise ValueError("covs must be positive definite wherever weights > 0") from err
    return _gmr_jit(weights, means, covs, x_in, in_idx, out_idx, empty_cov)


def _tri_inv(u: Array) -> Array:
    """Inverse of small lower-triangular (..., n, n) matrices by forward substitution, unrolled over n."""
    n = u.shape[-1]
    rows = []
    for i in range(n):
        e_i = jnp.zeros((n,), u.dtype).at[i].set(1.0)
        r = e_i - (jnp.sum(u[..., i, :i, None] * jnp.stack(rows, axis=-2), axis=-2) if i else 0.0)
        rows.append(r / u[..., i, i][..., None])
    return jnp.stack(rows, axis=-2)


def _initial_out_cov(state: IGMMState, out_idx) -> Array:
    # inactive slots hold U = diag(1/sigma_init); when none is active, slot 0 is one of them
    s = 1.0 / jnp.diagonal(state.inv_chol[0])[jnp.asarray(out_idx)]
    return jnp.diag(s * s)


def _predict(state: IGMMState, x_in: Array, in_idx, out_idx):
    w = priors(state)
    empty = _initial_out_cov(state, out_idx)
    di = len(in_idx)
    if in_idx != tuple(range(di)):
        return _gmr(w, state.means, state.covs, x_in, in_idx, out_idx, empty)
    # leading inputs: with U = L^{-1} (lower), U_ii = L_ii^{-1}; the conditional of the outputs has
    # precision U_oo^T U_oo and mean mu_o - U_oo^{-1} U_oi (x_in - mu_i). No factorisation needed.
    u = state.inv_chol
    u_ii, u_oi, u_oo = u[:, :di, :di], u[:, di:, :di], u[:, di:, di:]
    delta = x_in - state.means[:, :di]
    z = jnp.einsum("cij,cj->ci", u_ii, delta)
    log_marg = (
        -0.5 * jnp.sum(z * z, axis=-1)
        + jnp.sum(jnp.log(jnp.diagonal(u_ii, axis1=-2, axis2=-1)), axis=-1)
        - 0.5 * di * _LOG_2PI
    )
    h = _masked_softmax(jnp.log(jnp.where(state.active, w, 1.0)) + log_marg, state.active)
    v_oo = _tri_inv(u_oo)  # (C, Do, Do) lower: the conditional's Cholesky factor
    r = jnp.einsum("cpi,ci->cp", u_oi, delta)
    cm = state.means[:, di:] - jnp.einsum("cop,cp->co", v_oo, r)
    ccov = jnp.einsum("cop,cqp->coq", v_oo, v_oo)
    return _combine(h, cm, ccov, empty)


_predict_jit = jax.jit(_predict, static_argnames=("in_idx", "out_idx"))


def _check_query(state: IGMMState, x_in, in_idx) -> tuple[tuple[int, ...], tuple[int, ...]]:
    if not isinstance(state, IGMMState):
        raise ValueError(f"state must be an IGMMState (from init), got {type(state).__name__}")
    if jnp.ndim(state.means) != 2:
        raise ValueError(f"state must be one trial's state with means (C, D) (vmap for a batch), got {jnp.shape(state.means)}")
    in_idx, out_idx = _split(in_idx, state.means.shape[-1])
    shape = jnp.shape(x_in)
    if len(shape) == 0 or shape[-1] != len(in_idx):
        raise ValueError(f"x_in must have shape (..., {len(in_idx)}) to match in_idx, got {shape}")
    check_finite("x_in", x_in)
    return in_idx, out_idx


def conditional(state: IGMMState, x_in: Array, in_idx: Sequence[int]) -> tuple[Array, Array]:
    """GMR's moment-matched Gaussian ``p(x_out | x_in)`` of the state's mixture, full covariance.

    Args:
      state: one trial's mixture (means (C, D)); vmap over trials.
      x_in: (Din,) values of the dims ``in_idx``, one query (vmap for more).
      in_idx: static tuple of Din distinct dims; the outputs are the other dims, in increasing order.

    Returns:
      ``(mean (Dout,), cov (Dout, Dout))``, with gates ``h_j ∝ π_j N(x_in | μ_j,i, Σ_j,ii)`` over the
      active components (priors ``π_j = sp_j / Σ sp``):

      .. math::
         m_j = μ_{j,o} + Σ_{j,oi} Σ_{j,ii}^{-1} (x_{in} − μ_{j,i}),\quad
         \mathrm{mean} = Σ_j h_j m_j,\quad
         \mathrm{cov} = Σ_j h_j (Σ_{j,oo} − Σ_{j,oi} Σ_{j,ii}^{-1} Σ_{j,io} + (m_j − \mathrm{mean})(m_j − \mathrm{mean})^T).

      With no active component: mean zeros and the initial covariance ``diag(sigma_init[out]^2)``.
      Leading ``in_idx`` (0..Din-1) need no factorisation (O(C D^2), read off the stored inverse
      Cholesky factors); other ``in_idx`` go through ``gmr``. Concrete ``x_in`` is validated.
    """
    in_idx, out_idx = _check_query(state, x_in, in_idx)
    if jnp.ndim(x_in) != 1:
        raise ValueError(f"x_in must have shape ({len(in_idx)},) (one query; vmap for more), got {jnp.shape(x_in)}")
    return _predict_jit(state, jnp.asarray(x_in, jnp.float32), in_idx, out_idx)


def _prediction(state: IGMMState, x_in: Array, in_idx, out_idx) -> Prediction:
    if x_in.ndim == 1:
        mean, cov = _predict(state, x_in, in_idx, out_idx)
    else:
        lead = x_in.shape[:-1]
        mean, cov = jax.vmap(lambda q: _predict(state, q, in_idx, out_idx))(x_in.reshape(-1, x_in.shape[-1]))
        mean, cov = mean.reshape(lead + mean.shape[-1:]), cov.reshape(lead + cov.shape[-2:])
    var = jnp.diagonal(cov, axis1=-2, axis2=-1)
    return Prediction(mean, var, jnp.zeros_like(var))


_prediction_jit = jax.jit(_prediction, static_argnames=("in_idx", "out_idx"))


def predict(state: IGMMState, x_in: Array, in_idx: Sequence[int]) -> Prediction:
    """GMR prediction of the dims not in ``in_idx`` given their complement ``x_in``, as a `Prediction`.

    Args:
      state: one trial's mixture (means (C, D)); vmap over trials.
      x_in: (..., Din) values of the dims ``in_idx``; leading axes are queries.
      in_idx: static tuple of Din distinct dims (the impedance layout: ``sims.features.IN_IDX``).

    Returns:
      ``Prediction(mean, var, epistemic)``, each (..., Dout): the mean and the diagonal of the
      covariance of `conditional` (the conditional mixture's total variance), epistemic zeros (a single
      mixture has no members to disagree). Concrete ``x_in`` is validated (shape, NaN/inf).
    """
    in_idx, out_idx = _check_query(state, x_in, in_idx)
    return _prediction_jit(state, jnp.asarray(x_in, jnp.float32), in_idx, out_idx)


def as_forward_model(state: IGMMState, in_idx: Sequence[int]) -> ForwardModel:
    """A fitted mixture as a `ForwardModel` (x, u) -> Prediction: GMR given x ‖ u at the dims ``in_idx``.

    Args:
      state: one fitted mixture over D dims (means (C, D)), closed over.
      in_idx: static tuple of dx + du dims that take the entries of ``concatenate([x, u], -1)`` in order;
        the prediction covers the other D − dx − du dims. A mixture fitted on rows [x_t, u_t, x_{t+1}]
        with ``in_idx = range(dx + du)`` predicts the next state.

    Returns:
      ``forward(x (..., dx), u (..., du)) -> Prediction`` (each (..., D − dx − du)), leading axes
      broadcast; pure and jittable, ``predict(state, x ‖ u, in_idx)``.
    """
    if not isinstance(state, IGMMState):
        raise ValueError(f"state must be an IGMMState (from init), got {type(state).__name__}")
    in_idx, _ = _split(in_idx, jnp.shape(state.means)[-1])

    def forward(x: Array, u: Array) -> Prediction:
        x, u = jnp.asarray(x, jnp.float32), jnp.asarray(u, jnp.float32)
        if jnp.ndim(x) == 0 or jnp.ndim(u) == 0 or x.shape[-1] + u.shape[-1] != len(in_idx):
            raise ValueError(f"x (..., dx) and u (..., du) must have dx + du = len(in_idx) = {len(in_idx)}, "
                             f"got {jnp.shape(x)} and {jnp.shape(u)}")
        lead = jnp.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        x_in = jnp.concatenate([jnp.broadcast_to(x, lead + x.shape[-1:]), jnp.broadcast_to(u, lead + u.shape[-1:])], -1)
        return predict(state, x_in, in_idx)

    return forward
