"""A bank of IGMM force models switched by their prediction errors: contexts learned without forgetting.

The thesis's limitation (Section 6.3): on the two-surface polishing task the one IGMM learned on surface 1
is overwritten on surface 2, so going back to surface 1 means learning it again. Here B IGMMs
(`dynamics.igmm`, each of fixed capacity) share the stream of data ``X_t = [S_{t-1}, f_t]``, and each
member's *responsibility* comes from how well it has recently predicted the force, as in paired
forward models of motor control (Wolpert & Kawato 1998, MOSAIC):

* every member b scores the datum by its GMR predictive ``p_b(f_t | S_{t-1})`` (`igmm.conditional`'s
  moment-matched Gaussian): ``ℓ_b = min(−log N(f_t; m_b, Σ_b), score_cap)`` nats (the cap: a member that does
  not explain a context is as wrong at 20 nats as at 300, and recovers as fast when its context returns);
* the scores are low-pass filtered, ``L_b ← L_b + α (ℓ_b − L_b)`` with ``α = 1 − exp(−1 / window)``
  (a member's first score is taken as it is);
* responsibilities are the soft-max of the filtered negative log-likelihoods at temperature τ (nats),
  ``r_b = exp(−L_b / τ) / Σ_a exp(−L_a / τ)`` over the active members (log-sum-exp);
* only the responsible member learns: the datum goes to ``argmax_b r_b`` (`igmm.update`), so a context
  the others explain leaves their mixtures untouched;
* the prediction is the responsibility-weighted mixture of the members' GMR predictions:
  ``mean = Σ_b r_b m_b``, ``var = Σ_b r_b (diag Σ_b + (m_b − mean)²)``, and its epistemic part the members'
  disagreement ``Σ_b r_b (m_b − mean)²``;
* a member is spawned when no member has explained the data for ``spawn_after`` data in a row (every active
  member's filtered NLL above ``spawn_nll``): a context seen before wins back within about a window of data,
  before a spawn. It starts empty in a free slot; with all B slots taken it recycles the least used one
  (lowest accumulated responsibility), never the member that is responsible now. It enters with the filtered
  NLL ``spawn_nll − τ``, below every other member's, so it learns the datum that spawned it and the data after
  it until the filter has measured it.

The oracle (`update(..., context=c)`, `predict(..., context=c)`): the true context names the member, which
alone learns and predicts; the upper bound of any gating, at the bank's capacity.

A bank of one is the single IGMM exactly: its responsibility is 1, it learns every datum, nothing is ever
spawned (a spawn could only recycle the responsible member), and its prediction is the member's own.
Everything is pure and of fixed shapes: `init`, `update` and `predict` jit, vmap over trials and run
inside ``lax.scan``, as the single IGMM does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from dynamics import igmm
from dynamics.checks import check_finite, check_int_at_least, check_real, is_concrete
from dynamics.protocol import Prediction


@dataclass(frozen=True)
class BankConfig:
    """Static settings of a bank of IGMMs.

    igmm: every member's `IGMMConfig` (dim D, capacity C, ...).
    in_idx: the datum's input dims (``S_{t-1}``; the impedance layout's ``sims.features.IN_IDX``); the
      others are the predicted force.
    members: B, the most members at once (fixed shapes; a spawn beyond B recycles the least used).
    temperature: τ of the responsibilities' soft-max, nats (> 0): a member whose filtered NLL is τ lower is
      e times as responsible.
    window: the NLL filter's time constant, in data (> 0; α = 1 − exp(−1/window)).
    spawn_nll: the filtered NLL (nats) above which a member no longer explains the data; None: never spawn
      (the bank is then one IGMM).
    spawn_after: how many data in a row no member explains before one is spawned (>= 1).
    score_cap: the largest score ℓ_b, nats; None: spawn_nll + 4 τ where spawn_nll is set, else no cap.
    """

    igmm: igmm.IGMMConfig
    in_idx: tuple[int, ...]
    members: int = 4
    temperature: float = 1.0
    window: float = 50.0
    spawn_nll: float | None = None
    spawn_after: int = 50
    score_cap: float | None = None

    def __post_init__(self):
        if not isinstance(self.igmm, igmm.IGMMConfig):
            raise ValueError(f"igmm must be an IGMMConfig, got {type(self.igmm).__name__}")
        in_idx, _ = igmm._split(self.in_idx, self.igmm.dim)
        object.__setattr__(self, "in_idx", in_idx)
        for name in ("members", "spawn_after"):
            object.__setattr__(self, name, check_int_at_least(name, getattr(self, name), 1))
        for name in ("temperature", "window"):
            object.__setattr__(self, name, check_real(name, getattr(self, name), 0.0, low_open=True))
        for name in ("spawn_nll", "score_cap"):
            if getattr(self, name) is not None:
                object.__setattr__(self, name, check_real(f"{name} (nats, or None)", getattr(self, name)))
        if self.score_cap is not None and self.spawn_nll is not None and self.score_cap <= self.spawn_nll:
            raise ValueError(f"score_cap must exceed spawn_nll, got {self.score_cap} <= {self.spawn_nll}")

    @property
    def cap(self) -> float:
        """The score cap in effect (score_cap, its default, or inf)."""
        if self.score_cap is not None:
            return self.score_cap
        return math.inf if self.spawn_nll is None else self.spawn_nll + 4.0 * self.temperature

    @property
    def out_idx(self) -> tuple[int, ...]:
        """The predicted dims: those not in in_idx, in increasing order."""
        return igmm._split(self.in_idx, self.igmm.dim)[1]


class BankState(NamedTuple):
    """B member slots; batched states (vmapped trials) carry leading axes.

    members: `IGMMState` with a leading (B,) axis on every field.
    active: (B,) bool.  nll: (B,) filtered NLL L_b, nats (0 where inactive).  fresh: (B,) bool, not scored yet
      (its first score is taken as it is; a spawned member starts at spawn_nll − τ instead).
    usage: (B,) accumulated responsibility Σ_t r_b.  unexplained: () int32, data in a row no member explained.
    spawned: () int32, members spawned so far (the first member is not counted).  count: () int32, data seen.
    cache_mean: (B, Do), cache_cov: (B, Do, Do): every member's GMR predictive at the last `step`'s query (at
      `init`, the empty members' own, which is the same at every input); `step` scores the next datum with it.
    """

    members: igmm.IGMMState
    active: Array
    nll: Array
    fresh: Array
    usage: Array
    unexplained: Array
    spawned: Array
    count: Array
    cache_mean: Array
    cache_cov: Array


def init(config: BankConfig) -> BankState:
    """A bank with one active, empty member (slot 0) and B − 1 free slots."""
    if not isinstance(config, BankConfig):
        raise ValueError(f"config must be a BankConfig, got {type(config).__name__}")
    b = config.members
    empty = igmm.init(config.igmm)
    members = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (b,) + a.shape), empty)
    mean, cov = jax.vmap(lambda m: igmm._predict(m, jnp.zeros(len(config.in_idx), jnp.float32), config.in_idx,
                                                 config.out_idx))(members)
    return BankState(members, jnp.arange(b) == 0, jnp.zeros(b, jnp.float32), jnp.ones(b, bool),
                     jnp.zeros(b, jnp.float32), jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32),
                     jnp.zeros((), jnp.int32), mean, cov)


def _member_predictions(state: BankState, s_in: Array, config: BankConfig) -> tuple[Array, Array]:
    """Every member's GMR moments at s_in (Din,): means (B, Do), covs (B, Do, Do)."""
    return jax.vmap(lambda m: igmm._predict(m, s_in, config.in_idx, config.out_idx))(state.members)


def scores(state: BankState, x: Array, config: BankConfig) -> Array:
    """ℓ_b = −log N(f; m_b, Σ_b) (B,) nats of the datum x (D,) under each member's GMR predictive of its
    output dims given its input dims; +inf for inactive members (and where a predictive is degenerate)."""
    x = jnp.asarray(x, jnp.float32)
    mean, cov = _member_predictions(state, x[jnp.asarray(config.in_idx)], config)
    return _nll(state, mean, cov, x[jnp.asarray(config.out_idx)])


def _nll(state: BankState, mean: Array, cov: Array, f: Array) -> Array:
    """−log N(f; mean_b, cov_b) (B,) of the output f (Do,); +inf for inactive members or a degenerate cov."""
    r = f - mean
    chol = jnp.linalg.cholesky(cov)
    z = jax.scipy.linalg.solve_triangular(chol, r[..., None], lower=True)[..., 0]
    logdet = 2.0 * jnp.sum(jnp.log(jnp.diagonal(chol, axis1=-2, axis2=-1)), -1)
    nll = 0.5 * (jnp.sum(z * z, -1) + logdet + r.shape[-1] * math.log(2.0 * math.pi))
    return jnp.where(state.active & jnp.isfinite(nll), nll, jnp.inf)


def responsibilities(state: BankState, config: BankConfig) -> Array:
    """r_b = softmax(−L_b / τ) over the active members (B,), zeros elsewhere; they sum to 1."""
    return igmm._masked_softmax(-state.nll / config.temperature, state.active)


def _spawn(state: BankState, winner: Array, config: BankConfig) -> BankState:
    """Count the data no member explains; after spawn_after in a row put an empty member in a free slot, or the
    least used one other than the winner, at filtered NLL spawn_nll − τ. Otherwise only the count changes."""
    best = jnp.min(jnp.where(state.active, state.nll, jnp.inf))
    unexplained = jnp.where(best > config.spawn_nll, state.unexplained + 1, 0)
    fire = unexplained >= config.spawn_after
    taken = jnp.where(state.active, state.usage, -1.0)  # a free slot first (usage −1), then the least used
    slot = jnp.argmin(jnp.where(jnp.arange(config.members) == winner, jnp.inf, taken))
    fire = fire & (slot != winner)  # a bank of one has no other slot
    empty = igmm.init(config.igmm)
    members = jax.tree_util.tree_map(lambda a, e: a.at[slot].set(jnp.where(fire, e, a[slot])), state.members, empty)
    pick = fire & (jnp.arange(config.members) == slot)
    return state._replace(
        members=members, active=state.active | pick,
        nll=jnp.where(pick, jnp.float32(config.spawn_nll - config.temperature), state.nll),
        fresh=state.fresh & ~pick,
        usage=jnp.where(pick, 0.0, state.usage), unexplained=jnp.where(fire, 0, unexplained),
        spawned=state.spawned + fire.astype(jnp.int32))


def _update(state: BankState, x: Array, config: BankConfig, params: igmm.IGMMParams | None,
            context: Array | None = None) -> BankState:
    return _learn(state, x, scores(state, x, config), config, params, context)


def _learn(state: BankState, x: Array, ell: Array, config: BankConfig, params, context) -> BankState:
    """The update given the datum's scores ell (B,): filter, maybe spawn, the responsible member learns."""
    alpha = 1.0 - math.exp(-1.0 / config.window)
    ell = jnp.minimum(ell, config.cap)
    nll = jnp.where(state.active, jnp.where(state.fresh, ell, state.nll + alpha * (ell - state.nll)), 0.0)
    # without a cap, a degenerate score (inf) must not poison the filter: it counts as a large finite NLL
    nll = jnp.where(jnp.isfinite(nll), nll, jnp.float32(1e30))
    state = state._replace(nll=jnp.where(state.active, nll, 0.0), fresh=state.fresh & ~state.active)
    if context is not None:  # the oracle: the context names the member, which is active from its first datum
        r = jax.nn.one_hot(context, config.members, dtype=jnp.float32)
        state = state._replace(active=state.active | (r > 0))
    elif config.spawn_nll is not None and config.members > 1:
        state = _spawn(state, jnp.argmax(responsibilities(state, config)), config)
    if context is None:
        r = responsibilities(state, config)
    w = jnp.argmax(r)
    member = jax.tree_util.tree_map(lambda a: a[w], state.members)
    member = igmm._update(member, jnp.asarray(x, jnp.float32), params, config.igmm)
    members = jax.tree_util.tree_map(lambda a, m: a.at[w].set(m), state.members, member)
    return state._replace(members=members, usage=state.usage + r, count=state.count + 1)


_update_jit = jax.jit(_update, static_argnames=("config",))


def _check(state: BankState, config: BankConfig) -> None:
    if not isinstance(config, BankConfig):
        raise ValueError(f"config must be a BankConfig, got {type(config).__name__}")
    if not isinstance(state, BankState):
        raise ValueError(f"state must be a BankState (from init), got {type(state).__name__}")
    want = (config.members, config.igmm.capacity, config.igmm.dim)
    if jnp.shape(state.members.means) != want:
        raise ValueError(f"state must be one trial's bank with member means {want} (vmap for a batch), got "
                         f"{jnp.shape(state.members.means)}")


def update(state: BankState, x: Array, config: BankConfig, params: igmm.IGMMParams | None = None,
           context: Array | int | None = None) -> BankState:
    """Learn one datum x (D,): score it under every member, filter, maybe spawn, and let the responsible member
    learn it (module docstring). params: optional traced `IGMMParams` for the learning member. context: None, or
    the oracle's context id in [0, B) (int32, may be traced): that member is responsible (r one-hot) and learns,
    nothing is spawned; the scores are still filtered. Pure; vmap over trials, ``lax.scan`` over time. A concrete
    x of the wrong shape or with NaN/inf, or a concrete context out of range, is refused."""
    _check(state, config)
    if jnp.shape(x) != (config.igmm.dim,):
        raise ValueError(f"x must have shape ({config.igmm.dim},) (one datum; vmap for more), got {jnp.shape(x)}")
    check_finite("x", x)
    if context is not None:
        context = _check_context(context, config)
    return _update_jit(state, x, config, params, context)


def _check_context(context, config: BankConfig) -> Array:
    """The oracle's context id as int32; a concrete one must be in [0, members)."""
    if jnp.shape(context) != ():
        raise ValueError(f"context must be a scalar member index, got shape {jnp.shape(context)}")
    if is_concrete(context) and not 0 <= int(context) < config.members:
        raise ValueError(f"context must be in [0, {config.members}), got {int(context)}")
    return jnp.asarray(context, jnp.int32)


def _fit(state, xs, config, params):
    return jax.lax.scan(lambda s, x: (_update(s, x, config, params), None), state, xs)[0]


_fit_jit = jax.jit(_fit, static_argnames=("config",))


def fit(state: BankState, xs: Array, config: BankConfig, params: igmm.IGMMParams | None = None) -> BankState:
    """Learn the data xs (T, D) in order, one `update` per row, in one ``lax.scan``."""
    _check(state, config)
    if jnp.ndim(xs) != 2 or jnp.shape(xs)[1] != config.igmm.dim:
        raise ValueError(f"xs must have shape (T, {config.igmm.dim}), got {jnp.shape(xs)}")
    check_finite("xs", xs)
    return _fit_jit(state, jnp.asarray(xs, jnp.float32), config, params)


def _predict(state: BankState, s_in: Array, config: BankConfig, context: Array | None = None) -> Prediction:
    mean, cov = _member_predictions(state, s_in, config)
    return _mix(state, mean, cov, config, context)


def _mix(state: BankState, mean: Array, cov: Array, config: BankConfig, context) -> Prediction:
    """The responsibility-weighted mixture of the members' moments mean (B, Do), cov (B, Do, Do)."""
    r = responsibilities(state, config) if context is None else jax.nn.one_hot(context, config.members)
    mix = jnp.sum(r[:, None] * mean, 0)
    spread = jnp.sum(r[:, None] * (mean - mix) ** 2, 0)
    var = jnp.sum(r[:, None] * jnp.diagonal(cov, axis1=-2, axis2=-1), 0) + spread
    return Prediction(mix, var, spread)


_predict_jit = jax.jit(_predict, static_argnames=("config",))


def predict(state: BankState, s_in: Array, config: BankConfig, context: Array | int | None = None) -> Prediction:
    """The responsibility-weighted GMR prediction of the output dims at s_in (Din,) (module docstring):
    Prediction(mean, var, epistemic) (Do,) each, epistemic the members' disagreement. context: the oracle's
    member index (`update`), whose prediction it then is; None: the responsibilities."""
    _check(state, config)
    if jnp.shape(s_in) != (len(config.in_idx),):
        raise ValueError(f"s_in must have shape ({len(config.in_idx)},) (one query; vmap for more), got {jnp.shape(s_in)}")
    check_finite("s_in", s_in)
    if context is not None:
        context = _check_context(context, config)
    return _predict_jit(state, jnp.asarray(s_in, jnp.float32), config, context)


def _step(state: BankState, x: Array, s_next: Array, config: BankConfig, params, context, learn) -> tuple:
    ell = _nll(state, state.cache_mean, state.cache_cov, x[jnp.asarray(config.out_idx)])
    learned = _learn(state, x, ell, config, params, context)
    state = jax.tree_util.tree_map(lambda n, o: jnp.where(learn, n, o), learned, state)
    mean, cov = _member_predictions(state, s_next, config)
    return state._replace(cache_mean=mean, cache_cov=cov), _mix(state, mean, cov, config, context)


_step_jit = jax.jit(_step, static_argnames=("config",))


def step(state: BankState, x: Array, s_next: Array, config: BankConfig, params: igmm.IGMMParams | None = None,
         context: Array | int | None = None, learn: Array | bool = True) -> tuple[BankState, Prediction]:
    """One control step: learn the datum x (D,) as `update` does, then predict at s_next (Din,) as `predict` does,
    with one GMR per member instead of two: x is scored with the members' predictive cached by the previous
    `step` (whose query was x's input part, S_{t-1}; at `init`, the empty members' own), and the new predictive
    at s_next is cached for the next. So a run of `step`s equals `update` then `predict` at each datum, provided
    each x's input part is the previous call's s_next (the controller's layout guarantees it). learn: False (may
    be traced) leaves the members, filter and counts as they are and only predicts (the controller's first step).
    Returns (state, Prediction (Do,) each)."""
    _check(state, config)
    if jnp.shape(x) != (config.igmm.dim,) or jnp.shape(s_next) != (len(config.in_idx),):
        raise ValueError(f"x must have shape ({config.igmm.dim},) and s_next ({len(config.in_idx)},) (one step; vmap "
                         f"for more), got {jnp.shape(x)}, {jnp.shape(s_next)}")
    check_finite("x", x)
    check_finite("s_next", s_next)
    if context is not None:
        context = _check_context(context, config)
    return _step_jit(state, jnp.asarray(x, jnp.float32), jnp.asarray(s_next, jnp.float32), config, params, context,
                     jnp.asarray(learn, bool))
