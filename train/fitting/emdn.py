"""Fitting an E-MDN ensemble (`dynamics.emdn.EMDN`) to a push data set by maximum likelihood.

All M members train in one compiled step: their parameters are stacked, each member draws its own
shuffle of the training split (and its own bootstrap resample if configured), and Adam (optax)
updates all of them at once — Adam is elementwise, so the summed loss gives every member exactly its
own update. One compiled call runs several epochs (a `lax.scan` over epochs, each a `lax.scan` over
mini-batches, plus the validation pass and each member's early-stopping bookkeeping: its best
parameters so far and its epochs without improvement), at least ~5000 samples per member per call, so
Python runs rarely; the compiled functions are kept per model, config and shapes in `dynamics.compile`.

Loss (`training_loss`): the sum over members of each member's mean Gaussian-mixture negative
log-likelihood (log-sum-exp) of the normalised state change on its own mini-batch (β-NLL weights with
`FitConfig.beta_nll`); the members' randomized-prior terms, fixed functions of the inputs, are evaluated once
per training and validation point before training (`EMDN.prior_means`) and gathered at each step; optionally
adversarial training (Lakshminarayanan et al. 2017): x' = x + ε·sign(∇ₓ loss), with ε =
`adversarial_eps` × each input feature's range over the training data, and the loss on both.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax import Array

from dynamics.checks import (
    INT32_MAX,
    check_bool,
    check_choice,
    check_finite,
    check_positive_int,
    check_real,
    nonfinite_leaf,
)
from dynamics.compile import cached, check_compiled_memory, check_memory
from dynamics.emdn import EMDN, mixture_moments, mixture_nll
from train.logs import progress

LEGACY_FIT = {"val_prior": True, "batch_size": 250, "patience": 25}
"""`FitConfig`'s settings before issue 25 changed them, with which the push and two-link experiments were measured
(they pass these, with `dynamics.emdn.LEGACY`'s model)."""

SCHEDULES = ("constant", "cosine")
"""`FitConfig.schedule`: Adam's step size constant, or cosine-decayed to `FINAL_LR_FRACTION` of it over max_epochs."""

FINAL_LR_FRACTION = 0.01


def optimizer(config: "FitConfig", steps_per_epoch: int) -> optax.GradientTransformation:
    """Adam at `config.learning_rate`, constant or (schedule "cosine") decayed over max_epochs × steps_per_epoch steps."""
    if config.schedule == "cosine":
        lr = optax.cosine_decay_schedule(config.learning_rate, config.max_epochs * steps_per_epoch, FINAL_LR_FRACTION)
        return optax.adam(lr)
    return optax.adam(config.learning_rate)


@dataclasses.dataclass(frozen=True)
class FitConfig:
    """Training settings. The defaults (Adam 1e-2, batch 100, patience 50, validation without the prior) were set
    on the model zoo (benchmarks/model_zoo.py: 2000 transitions of seven systems; they early-stop after 300-900
    epochs); `LEGACY_FIT` holds what they replaced.

    learning_rate: Adam step size.  batch_size: samples per member per step.
    max_epochs: cap on passes over the training split.  patience: epochs without a validation
    improvement (by more than min_delta nats) after which a member stops improving; training ends
    when every member has stalled.  val_fraction: share of the data held out for validation
    (0: no early stopping, run max_epochs).  bootstrap: each member trains on its own resample with
    replacement.  adversarial: add the adversarial-example loss, step adversarial_eps × feature range.
    schedule: "constant" (Adam at learning_rate) or "cosine" (decayed to `FINAL_LR_FRACTION` of it over
    max_epochs; `optimizer`).  beta_nll: β of β-NLL (Seitzer et al. 2022; 0: the plain NLL), each output's
    NLL weighted by stop_grad(σ²)^β (`member_losses`).  val_prior: score a member's validation NLL with its
    randomized-prior term added (its networks' fit plus the prior's residual between the data); False
    (default): without it, the networks' fit alone, as the prior is fixed and the ensemble's mean does not
    depend on it (`EMDN.prior_centred`).  progress: show the fit's progress (`train.logs.progress`: a bar on a
    terminal, a line every 10 % of max_epochs in a log).
    """

    learning_rate: float = 1e-2
    batch_size: int = 100
    max_epochs: int = 1000
    patience: int = 50
    min_delta: float = 1e-3
    val_fraction: float = 0.1
    bootstrap: bool = False
    adversarial: bool = False
    adversarial_eps: float = 0.01
    schedule: str = "constant"
    beta_nll: float = 0.0
    val_prior: bool = False
    progress: bool = True

    def __post_init__(self):
        for name in ("batch_size", "max_epochs", "patience"):  # counts: integers (not inf, 2.5 or True)
            check_positive_int(name, getattr(self, name), INT32_MAX)  # epochs and rows are counted in JAX's int32
        for name in ("learning_rate", "min_delta", "val_fraction", "adversarial_eps", "beta_nll"):
            check_real(name, getattr(self, name))
        for name in ("bootstrap", "adversarial", "val_prior"):
            check_bool(name, getattr(self, name))
        check_choice("schedule", self.schedule, SCHEDULES)
        if not self.learning_rate > 0:
            raise ValueError(f"learning_rate must be > 0, got {self.learning_rate}")
        if self.min_delta < 0:
            raise ValueError(f"min_delta must be >= 0, got {self.min_delta}")
        if not 0.0 <= self.val_fraction < 1.0:
            raise ValueError(f"val_fraction must be in [0, 1), got {self.val_fraction}")
        if self.adversarial_eps < 0:
            raise ValueError(f"adversarial_eps must be >= 0, got {self.adversarial_eps}")
        if not 0.0 <= self.beta_nll <= 1.0:
            raise ValueError(f"beta_nll must be in [0, 1], got {self.beta_nll}")


class _Carry(NamedTuple):
    net: dict
    opt_state: optax.OptState
    best_net: dict
    best_val: Array  # (M,)
    stall: Array  # (M,) epochs since the member last improved


def adversarial_inputs(loss_fn, h: Array, step: Array) -> Array:
    """Fast-gradient-sign adversarial inputs h + step · sign(∇_h loss_fn(h)) (no gradient flows through).

    h: (..., F) normalised inputs; step: (F,) per-feature step (ε × the feature's range).
    """
    g = jax.lax.stop_gradient(jax.grad(loss_fn)(h))
    return jax.lax.stop_gradient(h + step * jnp.sign(g))


def member_losses(model: EMDN, net: dict, fixed: dict, norm: dict, h: Array, y: Array, beta: float = 0.0,
                  prior: Array | None = None) -> Array:
    r"""Each member's mean mixture negative log-likelihood on its own mini-batch (normalised units).

    Args:
      model: the ensemble (its K, prior and σ bounds).
      net, fixed: stacked member parameters, leading axis M on every leaf (``params["net"]``, ``params["fixed"]``).
      norm: the data normalisation ``params["norm"]`` (no member axis).
      h: (M, B, F) normalised input features, member m's batch in row m (``model.encode``).
      y: (M, B, dx) normalised targets, the standardised state change (``model.encode_target``).
      beta: β-NLL's β (Seitzer et al. 2022): with K = 1 each output dimension's Gaussian NLL weighted by
        stop_grad(σ_d^2β); with K > 1 each sample's mixture NLL by stop_grad(mean_d v_d^β), v the member's
        mixture variance (`dynamics.emdn.mixture_moments`); 0 (default): the plain NLL.
      prior: None, or (M, B, dx) the fixed part of the members' means at h (`EMDN.offsets`: the prior terms
        β g_m plus the linear residual's part), precomputed: the same value as computing them, without
        evaluating the basis at every step.

    Returns:
      (M,) nats per sample, in normalised output units (add Σ log out_std for state-change units):

      .. math::
         L_m = -\frac{1}{B} \sum_b w_{mb} \log \sum_k \pi_{mk}(h_{mb})\, \mathcal{N}(y_{mb} \mid \mu_{mk}(h_{mb}), \operatorname{diag} \sigma_{mk}^2(h_{mb})),

      with μ_mk including the member's conditioned randomized prior β g_m (`EMDN.member_apply`).
    """
    def one(n, fx, hh, yy, g):
        if g is None:
            logits, mu, sigma = model.member_apply(n, fx, norm, hh)
        else:
            logits, mu, sigma = model.network(n, norm, hh)
            mu = mu + g[..., None, :]
        nll = mixture_nll(logits, mu, sigma, yy)  # (B,)
        if not beta:
            return jnp.mean(nll)
        var = mixture_moments(logits, mu, sigma)[1]
        if model.components == 1:  # a diagonal Gaussian: Seitzer et al.'s per-dimension weights
            z2 = ((yy - mu[..., 0, :]) / sigma[..., 0, :]) ** 2
            per_dim = 0.5 * z2 + jnp.log(sigma[..., 0, :]) + 0.5 * math.log(2.0 * math.pi)
            nll = jnp.sum(jax.lax.stop_gradient(var**beta) * per_dim, axis=-1)
        else:  # a mixture does not split by dimension: one weight per sample
            nll = nll * jax.lax.stop_gradient(jnp.mean(var**beta, axis=-1))
        return jnp.mean(nll)

    return jax.vmap(one)(net, fixed, h, y, prior)


def training_loss(model: EMDN, net: dict, fixed: dict, norm: dict, h: Array, y: Array,
                  adversarial_step: Array | None = None, beta: float = 0.0,
                  prior: Array | None = None) -> tuple[Array, Array]:
    r"""The E-MDN training objective: the sum over members of each member's mean mixture NLL.

    Args:
      model, net, fixed, norm, h (M, B, F), y (M, B, dx): as in `member_losses`.
      adversarial_step: None, or (F,) the per-feature step ε·range of adversarial training
        (Lakshminarayanan et al. 2017), which adds each member's loss at its fast-gradient-sign inputs
        ``h + step · sign(∇_h Σ_m L_m)`` (`adversarial_inputs`).
      beta, prior: β-NLL's β and the precomputed prior terms, as in `member_losses` (prior is for the clean
        inputs only: the adversarial ones get theirs computed).

    Returns:
      ``(total, per_member)``: total () = Σ_m L_m (each member's gradient is its own, since the members
      share no parameter), per_member (M,) = L_m (+ L_m at the adversarial inputs), nats per sample:

      .. math::
         \mathcal{L} = \sum_{m=1}^{M} L_m(h_m, y_m) \; [+\, L_m(h_m^{adv}, y_m)].
    """
    loss = lambda hh, g=None: member_losses(model, net, fixed, norm, hh, y, beta, g)
    per_member = loss(h, prior)
    if adversarial_step is not None:
        per_member = per_member + loss(adversarial_inputs(lambda hh: jnp.sum(loss(hh)), h, adversarial_step))
    return jnp.sum(per_member), per_member


def check_dataset(dataset, state_dim: int | None = None, action_dim: int | None = None):
    """Validate a Dataset-like (x: (n, dx), u: (n, du), x_next: (n, dx)); return float32 numpy arrays."""
    try:
        x, u, x_next = (np.asarray(a, np.float32) for a in (dataset.x, dataset.u, dataset.x_next))
    except AttributeError:
        raise ValueError("dataset must have fields x, u, x_next") from None
    for name, a in (("x", x), ("u", u), ("x_next", x_next)):
        if a.ndim != 2:
            raise ValueError(f"dataset.{name} must have shape (n, d), got {a.shape}")
        check_finite(f"dataset.{name}", a)
    n = x.shape[0]
    if n == 0:
        raise ValueError("dataset is empty (n = 0)")
    if u.shape[0] != n or x_next.shape != x.shape:
        raise ValueError(f"dataset shapes disagree: x {x.shape}, u {u.shape}, x_next {x_next.shape}")
    if state_dim is not None and x.shape[1] != state_dim:
        raise ValueError(f"dataset.x must have shape (n, {state_dim}), got {x.shape}")
    if action_dim is not None and u.shape[1] != action_dim:
        raise ValueError(f"dataset.u must have shape (n, {action_dim}), got {u.shape}")
    return x, u, x_next


def _compiled(model: EMDN, config: FitConfig, steps: int, batch: int, has_val: bool):
    """The compiled pieces of `fit` for one model, config and batch layout, kept in `dynamics.compile`
    (so that a second fit of the same shapes — another seed, a test — does not compile again).

    Returns (prepare, prepare_warm, epochs, per_call): prepare(k_init, k_prior, x_tr, u_tr, xn_tr, x_va, u_va, xn_va)
    -> (params, (h_tr, y_tr, h_va, y_va, g_tr, g_va)), g the members' prior terms (M, n, dx); prepare_warm(init,
    k_prior, ...) the same from an earlier fit's params (its prior re-conditioned on these data);
    epochs(carry, keys, indices, data) runs per_call epochs.
    """
    return cached(model, ("fit", config, steps, batch, has_val), lambda: _build(model, config, steps, batch, has_val))


def _build(model: EMDN, config: FitConfig, steps: int, batch: int, has_val: bool):
    M = model.members
    opt = optimizer(config, steps)

    def encoded(params, x_tr, u_tr, xn_tr, x_va, u_va, xn_va):
        h_tr, h_va = model.encode(params, x_tr, u_tr), model.encode(params, x_va, u_va)
        # the prior terms are fixed functions of the inputs: evaluated once here, gathered at every step
        return (h_tr, model.encode_target(params, x_tr, xn_tr, u_tr), h_va,
                model.encode_target(params, x_va, xn_va, u_va), model.offsets(params, h_tr),
                model.offsets(params, h_va, prior=config.val_prior))

    @jax.jit
    def prepare(k_init, k_prior, x_tr, u_tr, xn_tr, x_va, u_va, xn_va):  # one call, not dozens of eager ops
        params = model.init(k_init)
        params = model.with_normalisation(params, x_tr, u_tr, xn_tr)
        params = model.condition_prior(params, x_tr, k_prior)
        return params, encoded(params, x_tr, u_tr, xn_tr, x_va, u_va, xn_va)

    @jax.jit
    def prepare_warm(init, k_prior, x_tr, u_tr, xn_tr, x_va, u_va, xn_va):  # a warm start: init's nets, norm, prior
        params = model.condition_prior(init, x_tr, k_prior)
        return params, encoded(params, x_tr, u_tr, xn_tr, x_va, u_va, xn_va)

    def run_epochs(carry: _Carry, keys, indices, data):
        h_tr, y_tr, h_va, y_va, g_tr, g_va, pools, adv_step, fixed, norm = data

        def loss_fn(net, h, y, g):  # h: (M, B, F), y, g: (M, B, dx) -> (scalar, (M,))
            return training_loss(model, net, fixed, norm, h, y, adv_step if config.adversarial else None,
                                 config.beta_nll, g)

        def train_step(carry, idx):  # idx: (M, B) rows of the training split
            net, opt_state = carry
            g = jnp.take_along_axis(g_tr, idx[..., None], axis=1)  # (M, B, dx): member m's prior at its rows
            (_, per_member), grads = jax.value_and_grad(loss_fn, has_aux=True)(net, h_tr[idx], y_tr[idx], g)
            updates, opt_state = opt.update(grads, opt_state, net)
            return (optax.apply_updates(net, updates), opt_state), per_member

        def epoch(carry: _Carry, key):
            keys = jax.random.split(key, M)
            perm = jax.vmap(lambda k, pool: jax.random.permutation(k, pool))(keys, pools)
            idx = perm[:, : steps * batch].reshape(M, steps, batch).transpose(1, 0, 2)
            (net, opt_state), losses = jax.lax.scan(train_step, (carry.net, carry.opt_state), idx)
            val = member_losses(model, net, fixed, norm, jnp.broadcast_to(h_va, (M,) + h_va.shape),
                                jnp.broadcast_to(y_va, (M,) + y_va.shape), prior=g_va)  # (M,)
            better = val < carry.best_val - config.min_delta
            pick = lambda new, old: jnp.where(better.reshape((M,) + (1,) * (new.ndim - 1)), new, old)
            best_net = jax.tree_util.tree_map(pick, net, carry.best_net)
            best_val = jnp.where(better, val, carry.best_val)
            stall = jnp.where(better, 0, carry.stall + 1)
            return _Carry(net, opt_state, best_net, best_val, stall), (jnp.mean(losses, axis=0), val, better)

        def maybe_epoch(carry: _Carry, xs):  # skipped past max_epochs and once every member has stalled
            key, index = xs
            active = index < config.max_epochs
            if has_val:
                active = active & ~jnp.all(carry.stall >= config.patience)
            skip = lambda c, k: (c, (jnp.zeros((M,)), c.best_val, jnp.zeros((M,), bool)))
            carry, out = jax.lax.cond(active, epoch, skip, carry, key)
            return carry, (*out, active)

        return jax.lax.scan(maybe_epoch, carry, (keys, indices))

    # several epochs per compiled call when an epoch is short, so Python runs rarely
    per_call = int(min(50, max(1, math.ceil(5000 / (steps * batch)))))
    return prepare, prepare_warm, jax.jit(run_epochs), per_call


_SMALLER = "use a smaller model (members, hidden, prior basis) or batch_size"


def _check_prepared(params: dict, data: tuple) -> None:
    """Refuse data that float32 cannot normalise: a non-finite mean or std of the inputs or targets (values so
    large that their squares overflow), before any epoch runs."""
    bad = nonfinite_leaf(params)
    if bad is None:
        return
    largest = max(float(np.max(np.abs(a))) for a in data)
    raise ValueError(f"the E-MDN cannot be fitted to these data: its {bad[0]} is not finite in float32 (the "
                     f"largest |value| in x, u, x_next is {largest:.3g}); rescale the data (e.g. to SI units)")


def _check_losses(train: np.ndarray, val: np.ndarray | None, first_epoch: int) -> None:
    """Stop a fit whose training or validation NLL went NaN or inf (a diverged fit), naming the epoch:
    (epochs, M) losses of the epochs from first_epoch."""
    for name, losses in (("training", train), ("validation", val)):
        if losses is None or np.all(np.isfinite(losses)):
            continue
        e = int(np.argmax(~np.all(np.isfinite(losses), axis=-1)))
        raise ValueError(f"the E-MDN fit diverged: its {name} NLL is not finite in epoch {first_epoch + e + 1} "
                         f"(members: {np.round(losses[e], 3).tolist()}); lower the learning rate (--fit.learning-rate), "
                         "check the data's scale or the model's σ bounds (min_std, max_std)")


def _warm_params(fresh: dict, init) -> dict:
    """init (an earlier fit's params) as arrays of fresh's dtypes where it has fresh's structure and shapes (the same
    model's params; fresh may be `jax.eval_shape`'s shapes); ValueError otherwise."""
    leaves = lambda t: jax.tree_util.tree_leaves(t)  # noqa: E731
    same = isinstance(init, dict) and jax.tree_util.tree_structure(init) == jax.tree_util.tree_structure(fresh) and all(
        jnp.shape(a) == tuple(b.shape) for a, b in zip(leaves(init), leaves(fresh)))
    if not same:
        raise ValueError("init must be the params of an earlier fit of this model (the same members and layers)")
    return jax.tree_util.tree_map(lambda a, b: jnp.asarray(a, b.dtype), init, fresh)


def fit(model: EMDN, dataset, key: Array, config: FitConfig = FitConfig(),
        init: dict | None = None, validation=None) -> tuple[dict, dict]:
    """Train all members of `model` on `dataset` (x (n, dx), u (n, du), x_next (n, dx)).

    validation: a held-out data set (x, u, x_next) of its own, for early stopping in place of config.val_fraction's
    split of `dataset` (which then trains on all its rows): e.g. where `dataset` is a resample with repeated rows,
    which a random split would put on both sides.

    init: a warm start, the params of an earlier fit of this model (`train.experiments.learn` refits after each round): its
    networks, normalisation and randomized prior are kept, and the prior is re-conditioned on the new data
    (`EMDN.condition_prior`), so σ shrinks where the new data are and the networks stay valid.

    Returns (params, history): params are each member's best-validation parameters (with the data's
    normalisation); history has per-epoch lists "train_nll" and "val_nll" (mean over members, nats per
    sample in the units of the state change), "val_nll_members" (epochs × M), "best_epoch" (M,),
    "epochs", "seconds" and "n_train"/"n_val". Same key, same data → same result.

    Fewer than 2 distinct (x, u) rows is refused (ValueError); a column that does not vary keeps its own
    units in the normalisation (`dynamics.encoding.Normaliser.fit`), so the model's σ stays honest there.
    Data too large for float32's normalisation, and a fit whose loss goes NaN or inf, stop with a ValueError
    (no parameters are returned, so nothing gets saved); so does a model or data set whose compiled preparation or
    training would need more memory than the machine's limit (`dynamics.compile.check_compiled_memory`), before
    it runs.
    """
    x, u, x_next = check_dataset(dataset, model.state_dim, model.action_dim)
    if validation is not None:
        x_val, u_val, xn_val = check_dataset(validation, model.state_dim, model.action_dim)
    n = x.shape[0]
    distinct = len(np.unique(np.concatenate([x, u], axis=1), axis=0))
    if distinct < 2:
        raise ValueError(f"an E-MDN needs at least 2 distinct (x, u) rows to fit, got {n} row(s) with {distinct} "
                         "distinct: its normalisation and uncertainty would mean nothing")
    if validation is not None:  # all of dataset trains
        n_val, n_tr = x_val.shape[0], n
    else:
        n_val = int(round(config.val_fraction * n)) if config.val_fraction > 0 else 0
        n_val = min(max(n_val, 1), n - 1) if config.val_fraction > 0 else 0
        n_tr = n - n_val
    if n_tr < 1:
        raise ValueError(f"dataset too small to split off validation: n = {n}")
    k_split, k_init, k_boot, k_train, k_prior = jax.random.split(key, 5)
    order = np.asarray(jax.random.permutation(k_split, n))
    tr, va = order[:n_tr], order[n_tr:]

    va = va if n_val else tr[:1]  # without validation, a placeholder row that is never used
    t0 = time.perf_counter()
    M = model.members
    batch = min(config.batch_size, n_tr)
    steps = n_tr // batch
    prepare, prepare_warm, epochs, per_call = _compiled(model, dataclasses.replace(config, progress=False), steps,
                                                        batch, n_val > 0)
    held_out = (x_val, u_val, xn_val) if validation is not None else (x[va], u[va], x_next[va])
    splits = (x[tr], u[tr], x_next[tr], *held_out)
    what = f"the E-MDN ({M} members, hidden {model.hidden}) on {n} transitions"
    if init is None:
        check_compiled_memory(f"preparing {what}", prepare, k_init, k_prior, *splits, hint=_SMALLER)
        params, (h_tr, y_tr, h_va, y_va, g_tr, g_va) = prepare(k_init, k_prior, *splits)
    else:  # the same networks, normalisation and random prior as the earlier fit (a fresh model's shapes only)
        warm = _warm_params(jax.eval_shape(prepare, k_init, k_prior, *splits)[0], init)
        check_compiled_memory(f"preparing {what}", prepare_warm, warm, k_prior, *splits, hint=_SMALLER)
        params, (h_tr, y_tr, h_va, y_va, g_tr, g_va) = prepare_warm(warm, k_prior, *splits)
    _check_prepared(params, (x, u, x_next))
    norm = params["norm"]
    nll_offset = float(jnp.sum(jnp.log(norm["out_std"])))  # normalised -> state-change units
    if config.bootstrap:
        pools = jax.random.randint(k_boot, (M, n_tr), 0, n_tr)
    else:
        pools = jnp.broadcast_to(jnp.arange(n_tr), (M, n_tr))
    adv_step = config.adversarial_eps * (jnp.max(h_tr, axis=0) - jnp.min(h_tr, axis=0))
    data = (h_tr, y_tr, h_va, y_va, g_tr, g_va, pools, adv_step, params["fixed"], norm)

    net = params["net"]
    carry = _Carry(net, optimizer(config, steps).init(net), net, jnp.full((M,), jnp.inf), jnp.zeros((M,), jnp.int32))
    history = {"train_nll": [], "val_nll": [], "val_nll_members": [], "n_train": n_tr, "n_val": n_val}
    best_epoch = np.zeros(M, int)

    n_calls = math.ceil(config.max_epochs / per_call)
    check_memory(f"drawing the keys of {config.max_epochs} epochs", 8 * n_calls * per_call, hint="lower max_epochs")
    epoch_keys = jax.random.split(k_train, (n_calls, per_call))  # works for typed and raw uint32 keys
    check_compiled_memory(f"training {what}", epochs, carry, epoch_keys[0], jnp.arange(per_call), data, hint=_SMALLER)
    with progress(desc="fit E-MDN", total=config.max_epochs, unit="epochs", enabled=config.progress) as bar:
        for c in range(n_calls):
            carry, (tr_loss, val, better, active) = epochs(carry, epoch_keys[c], c * per_call + jnp.arange(per_call),
                                                           data)
            todo = int(np.sum(np.asarray(active)))
            tr_loss, val, better = np.asarray(tr_loss)[:todo], np.asarray(val)[:todo], np.asarray(better)[:todo]
            _check_losses(tr_loss, val if n_val else None, c * per_call)
            if config.adversarial:
                tr_loss = tr_loss / 2.0  # report the clean-plus-adversarial mean per example
            for e in range(todo):
                history["train_nll"].append(float(tr_loss[e].mean()) + nll_offset)
                history["val_nll"].append(float(val[e].mean()) + nll_offset if n_val else math.nan)
                history["val_nll_members"].append((val[e] + nll_offset).tolist() if n_val else [])
                best_epoch[better[e]] = c * per_call + e
            if todo:
                bar.set_postfix(train=f"{history['train_nll'][-1]:.3f}", val=f"{history['val_nll'][-1]:.3f}")
            bar.update(todo)
            if n_val and bool(np.all(np.asarray(carry.stall) >= config.patience)):
                break
    history["seconds"] = time.perf_counter() - t0
    history["epochs"] = len(history["train_nll"])
    history["best_epoch"] = best_epoch.tolist()
    final = carry.best_net if n_val else carry.net
    return {**params, "net": final}, history
