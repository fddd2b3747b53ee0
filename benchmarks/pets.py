"""PETS baseline: a probabilistic ensemble fitted the way mbrl-lib 0.2.0 fits one, in JAX (issue 25's baseline).

`fit_pets(x, u, x_next, key)` returns a forward model `(x, u) -> dynamics.protocol.Prediction` and a history.
The model sees the same inputs and targets as fmplan's default E-MDN: `StateCoding(dx, du, angle_dims)`'s
features of (x, u) (angles as (cos, sin)) and its wrapped change Δ = x_next − x. Run as a script, it fits a
damped pendulum and prints the held-out one-step error, NLL and fit seconds.

Where it follows mbrl-lib 0.2.0 (facebookresearch/mbrl-lib; file: what):
  * mbrl/models/gaussian_mlp.py `GaussianMLP`: M members, each `num_layers` = 4 hidden layers of 200 SiLU
    units (conf/dynamics_model/gaussian_mlp_ensemble.yaml: use_silu) and a linear head of 2·dx outputs
    (mean, raw log-variance). The log-variance is soft-clamped,
    logvar = max − softplus(max − raw), then logvar = min + softplus(logvar − min),
    with learned bounds min_logvar, max_logvar of shape (dx,) shared by all members, initialised to −10
    and 0.5. Loss (`_nll_loss`): Σ_members mean_{batch, dim} [(μ − y)² e^{−logvar} + logvar]
    + 0.01 (Σ max_logvar − Σ min_logvar); the bracket is mbrl/util/math.py `gaussian_nll(reduce=False)`,
    which is 2 × the Gaussian NLL − log 2π per element.
  * mbrl/models/util.py `truncated_normal_init`: weights N(0, (1 / (2 √fan_in))²) cut at ±2 σ, biases 0.
  * mbrl/models/one_dim_tr_model.py `OneDTransitionRewardModel` (target_is_delta, normalize): the target is
    Δ, inputs are normalised, targets are not. mbrl/util/math.py `Normalizer`: mean and unbiased std
    (ddof 1) per input, a std below eps set to 1; conf/algorithm/pets.yaml normalize_double_precision
    (float64 statistics, eps 1e-12). The statistics are of all the data, validation included
    (mbrl/util/common.py `train_model_and_save_model_and_data` calls `update_normalizer(get_all())`).
  * mbrl/util/common.py `get_basic_buffer_iterators`, mbrl/util/replay_buffer.py `BootstrapIterator`: the
    data shuffled once, the last int(n · val_ratio) rows for validation; each member's training set drawn
    once with replacement (bootstrap_permutes=False), n_train rows; each epoch one shuffled order shared by
    the members, batches of batch_size with the last, shorter batch kept; validation not bootstrapped.
  * mbrl/models/model_trainer.py `ModelTrainer`: torch Adam with weight_decay, i.e. L2 added to the gradient
    before Adam's moments (here optax.add_decayed_weights before optax.adam), on every parameter
    (`model.parameters()`: all weights, all biases and both log-variance bounds), eps 1e-8. The score is each
    member's mean squared error of its mean on the validation set, in Δ units (`GaussianMLP.eval_score`),
    first taken before training as the initial best. An epoch improves when any member's relative
    improvement (best − score) / |best| exceeds improvement_threshold (`train()` default 0.01); then the
    whole ensemble is snapshot, best = min(best, score) member-wise, and the patience count restarts.
    Training stops after `patience` epochs without improvement (25, every conf/overrides/pets_*.yaml but
    inverted pendulum's 50); the last snapshot is loaded at the end (none: the final weights stay). With no
    validation split the training set is scored.
  * lr 1e-3, weight decay 5e-5, batch 32, 5 members: notebooks/pets_example.ipynb
    (`ModelTrainer(optim_lr=1e-3, weight_decay=5e-5)`, model_batch_size 32, ensemble_size 5).

Where it does not:
  * The recipe is issue 25's, not one shipped config: gaussian_mlp_ensemble.yaml has 7 members and fixed
    log-variance bounds (learn_logvar_bounds false); the pets_* overrides use lr 1e-4 to 7.5e-4, weight decay
    3e-5 to 5e-4 and validation_ratio 0 to 0.05; the notebook uses 3 hidden layers and validation 0.05.
  * An epoch cap: mbrl-lib's `train()` has none by default (num_epochs=None); the PETS configs cap each call
    at 25 epochs but retrain from the previous weights after every trial. Here one fit from scratch, ended by
    early stopping or by max_epochs.
  * No elites (PETS's num_elites 5 of 5 members keeps them all), no learned reward, no TS1/TS∞ propagation:
    the model returns moments, mean = x ⊕ mean_m μ_m, var = mean_m σ_m² + epistemic, epistemic = the
    variance of the members' means (`dynamics.emdn.ensemble_moments`), as fmplan's planners consume them.
  * Angles enter as (cos, sin) with wrapped changes (`StateCoding`), where mbrl-lib would take an
    obs_process_fn for the input and plain differences as targets.
  * float32 training; JAX keys for every draw (the same key gives the same fit); the shorter last batch is
    padded and masked (the same mean as mbrl-lib's shorter batch) so that every step has one shape.

    python benchmarks/pets.py [--quick] [--n 2000] [--seed 0] [--out PATH]
"""

import dataclasses
import functools
import math
import sys
import time
from pathlib import Path
from typing import Callable, NamedTuple

# Run as a script, this folder would head sys.path and shadow packages of the same name.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import flax.linen as nn  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import optax  # noqa: E402
from jax import Array  # noqa: E402

from dynamics import layers  # noqa: E402
from dynamics.checks import check_int_at_least  # noqa: E402
from dynamics.data import Dataset  # noqa: E402
from dynamics.emdn import ensemble_moments  # noqa: E402
from dynamics.encoding import StateCoding  # noqa: E402
from dynamics.protocol import Prediction  # noqa: E402

MIN_LOGVAR_INIT = -10.0
MAX_LOGVAR_INIT = 0.5
BOUND_WEIGHT = 0.01  # the weight of Σ max_logvar − Σ min_logvar in the loss
NORMALIZER_EPS = 1e-12  # mbrl-lib's Normalizer in double precision


@dataclasses.dataclass(frozen=True)
class PETSConfig:
    """The ensemble and its training (defaults: the module docstring says where in mbrl-lib each comes from).

    members: M.  hidden: widths of the SiLU layers.  lr, weight_decay: Adam's step and its coupled L2.
    batch_size: rows per member per step.  val_fraction: share of the rows held out for early stopping
    (0: score the training set).  patience: epochs without improvement before training stops.
    improvement_threshold: relative drop of a member's validation MSE that counts as an improvement.
    max_epochs: cap on epochs.  bootstrap: each member trains on its own resample with replacement (False:
    on a permutation of the training rows, mbrl-lib's bootstrap_permutes).
    """

    members: int = 5
    hidden: tuple[int, ...] = (200, 200, 200, 200)
    lr: float = 1e-3
    weight_decay: float = 5e-5
    batch_size: int = 32
    val_fraction: float = 0.1
    patience: int = 25
    improvement_threshold: float = 0.01
    max_epochs: int = 1000
    bootstrap: bool = True

    def __post_init__(self):
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        for name in ("members", "batch_size", "patience", "max_epochs"):
            check_int_at_least(name, getattr(self, name), 1)
        if not self.hidden or min(self.hidden) < 1:
            raise ValueError(f"hidden must be a non-empty tuple of widths >= 1, got {self.hidden}")
        if not (self.lr > 0 and self.weight_decay >= 0 and self.improvement_threshold >= 0):
            raise ValueError("lr must be > 0, weight_decay and improvement_threshold >= 0")
        if not 0.0 <= self.val_fraction < 1.0:
            raise ValueError(f"val_fraction must be in [0, 1), got {self.val_fraction}")


def soft_bound_logvar(raw: Array, min_logvar: Array, max_logvar: Array) -> Array:
    """mbrl-lib's soft clamp of a raw log-variance r (..., d) into (min_logvar, max_logvar), each (d,):

    .. math:: l = l_{max} - \\mathrm{softplus}(l_{max} - r), \\qquad
              l \\leftarrow l_{min} + \\mathrm{softplus}(l - l_{min}).
    """
    logvar = max_logvar - jax.nn.softplus(max_logvar - raw)
    return min_logvar + jax.nn.softplus(logvar - min_logvar)


def nll_terms(mean: Array, logvar: Array, y: Array) -> Array:
    """mbrl-lib's per-element Gaussian NLL term (μ − y)² e^{−logvar} + logvar, any shape.

    It is 2 × (−log N(y | μ, e^{logvar})) − log 2π, elementwise.
    """
    return (mean - y) ** 2 * jnp.exp(-logvar) + logvar


def ensemble_loss(mean_m: Array, logvar_m: Array, y_m: Array, weight: Array, min_logvar: Array,
                  max_logvar: Array) -> Array:
    """The training loss of one step, as `GaussianMLP._nll_loss`.

    mean_m, logvar_m, y_m: (M, B, d) each member's outputs and targets on its own batch; weight: (B,) 1 for a
    row, 0 for padding; min_logvar, max_logvar: (d,). Returns ()

    .. math:: \\sum_m \\frac{1}{d \\sum_b w_b} \\sum_{b, j} w_b [(\\mu - y)^2 e^{-l} + l]_{mbj}
              + 0.01 (\\textstyle\\sum_j l^{max}_j - \\sum_j l^{min}_j).
    """
    terms = nll_terms(mean_m, logvar_m, y_m)
    per_member = jnp.sum(terms * weight[:, None], axis=(1, 2)) / (jnp.sum(weight) * terms.shape[-1])
    return jnp.sum(per_member) + BOUND_WEIGHT * (jnp.sum(max_logvar) - jnp.sum(min_logvar))


class _Member(nn.Module):
    """One member: SiLU layers of widths `hidden` ("hidden_i"), then 2·out outputs ("head": mean, raw log-variance)."""

    hidden: tuple[int, ...]
    out: int

    @nn.compact
    def __call__(self, h: Array) -> Array:
        for i, width in enumerate(self.hidden):
            h = jax.nn.silu(nn.Dense(width, dot_general=layers.dot_general, name=f"hidden_{i}")(h))
        return nn.Dense(2 * self.out, name="head")(h)


def init_params(key: Array, config: PETSConfig, features: int, d: int) -> dict:
    """Fresh parameters: {"net": `_Member` parameters stacked on a leading M axis, "min_logvar", "max_logvar": (d,)}.

    mbrl-lib's `truncated_normal_init`: each kernel (fan_in, fan_out) ~ N(0, σ²) cut at ±2σ, σ = 1 / (2 √fan_in),
    biases 0; the bounds start at −10 and 0.5. (All kernels come from one draw: flax's `init`, or a draw per
    layer, takes seconds to compile.)
    """
    M, widths = config.members, (features,) + config.hidden + (2 * d,)
    names = [f"hidden_{i}" for i in range(len(config.hidden))] + ["head"]
    z = jax.random.truncated_normal(key, -2.0, 2.0, (M * sum(a * b for a, b in zip(widths[:-1], widths[1:])),))
    net, start = {}, 0
    for name, fan_in, fan_out in zip(names, widths[:-1], widths[1:]):
        kernel = z[start:start + M * fan_in * fan_out].reshape(M, fan_in, fan_out) / (2.0 * math.sqrt(fan_in))
        net[name] = {"kernel": kernel, "bias": jnp.zeros((M, fan_out))}
        start += M * fan_in * fan_out
    return {"net": net, "min_logvar": jnp.full((d,), MIN_LOGVAR_INIT), "max_logvar": jnp.full((d,), MAX_LOGVAR_INIT)}


def member_outputs(config: PETSConfig, params: dict, h: Array, shared: bool = True) -> tuple[Array, Array]:
    """Every member's mean and bounded log-variance of Δ.

    params: {"net": member parameters stacked on a leading M axis, "min_logvar", "max_logvar": (d,)};
    h: (..., F) normalised features, the same for every member (shared) or (M, ..., F) one row set per member.
    Returns (mean (M, ..., d), logvar (M, ..., d)).
    """
    d = params["min_logvar"].shape[-1]
    member = _Member(config.hidden, d)
    out = jax.vmap(lambda p, hh: member.apply({"params": p}, hh), in_axes=(0, None if shared else 0))(params["net"], h)
    return out[..., :d], soft_bound_logvar(out[..., d:], params["min_logvar"], params["max_logvar"])


class _Carry(NamedTuple):
    params: dict
    opt_state: optax.OptState
    best_params: dict
    best_score: Array  # (M,) each member's best validation MSE
    stall: Array  # () epochs since the last improvement
    improved_ever: Array  # () whether best_params holds a snapshot


@functools.lru_cache(maxsize=16)
def _build(config: PETSConfig, features: int, d: int, n: int, n_va: int):
    """Jitted (prepare, run_epochs, per_call) for one config and data layout, kept so a refit does not recompile.

    prepare(key, h (n, F), delta (n, d)) -> (carry, data, epoch keys (n_calls, per_call)): the split, the members'
    bootstrap rows, fresh parameters and their initial validation score, in one call rather than many eager ops.
    """
    M, n_tr = config.members, n - n_va
    batch = min(config.batch_size, n_tr)
    steps = -(-n_tr // batch)  # the last batch may be short: padded and masked
    pad = steps * batch - n_tr
    per_call = int(min(50, max(1, math.ceil(20000 / (steps * batch)))))  # ~20k rows per member per call
    n_calls = math.ceil(config.max_epochs / per_call)
    tx = optax.chain(optax.add_decayed_weights(config.weight_decay), optax.adam(config.lr, eps=1e-8))

    def scores(params, h_va, y_va):  # (M,) each member's validation MSE in Δ units
        mean, _ = member_outputs(config, params, h_va)
        return jnp.mean((mean - y_va) ** 2, axis=(1, 2))

    @jax.jit
    def prepare(key, h, delta):
        k_split, k_init, k_boot, k_train = jax.random.split(key, 4)
        order = jax.random.permutation(k_split, n)
        tr, va = order[:n_tr], (order[n_tr:] if n_va else order[:n_tr])  # no validation: score the training set
        if config.bootstrap:  # mbrl-lib's BootstrapIterator: n_train rows per member, with replacement
            pools = jax.random.randint(k_boot, (M, n_tr), 0, n_tr)
        else:  # bootstrap_permutes: a permutation per member
            pools = jax.vmap(lambda k: jax.random.permutation(k, n_tr))(jax.random.split(k_boot, M))
        data = (h[tr], delta[tr], h[va], delta[va], pools)
        params = init_params(k_init, config, features, d)
        carry = _Carry(params, tx.init(params), params, scores(params, h[va], delta[va]), jnp.zeros((), jnp.int32),
                       jnp.zeros((), bool))
        return carry, data, jax.random.split(k_train, (n_calls, per_call))

    def loss_fn(params, h, y, w):  # h (M, B, F), y (M, B, d), w (B,)
        mean, logvar = member_outputs(config, params, h, shared=False)
        return ensemble_loss(mean, logvar, y, w, params["min_logvar"], params["max_logvar"])

    def epoch(carry: _Carry, key, data):
        h_tr, y_tr, h_va, y_va, pools = data
        order = jnp.concatenate([jax.random.permutation(key, n_tr), jnp.zeros((pad,), jnp.int32)])
        weight = jnp.concatenate([jnp.ones((n_tr,)), jnp.zeros((pad,))]).reshape(steps, batch)

        def step(c, xs):
            params, opt_state = c
            pos, w = xs
            rows = pools[:, pos]  # (M, B): member m's rows at these positions of the shared order
            loss, grads = jax.value_and_grad(loss_fn)(params, h_tr[rows], y_tr[rows], w)
            updates, opt_state = tx.update(grads, opt_state, params)
            return (optax.apply_updates(params, updates), opt_state), loss

        (params, opt_state), losses = jax.lax.scan(step, (carry.params, carry.opt_state),
                                                   (order.reshape(steps, batch), weight))
        score = scores(params, h_va, y_va)
        improved = jnp.any((carry.best_score - score) / jnp.abs(carry.best_score) > config.improvement_threshold)
        best_params = jax.tree_util.tree_map(lambda new, old: jnp.where(improved, new, old), params, carry.best_params)
        carry = _Carry(params, opt_state, best_params,
                       jnp.where(improved, jnp.minimum(carry.best_score, score), carry.best_score),
                       jnp.where(improved, 0, carry.stall + 1), carry.improved_ever | improved)
        return carry, (jnp.mean(losses), jnp.mean(score), improved)

    @jax.jit
    def run_epochs(carry: _Carry, keys, indices, data):
        def maybe_epoch(c: _Carry, xs):  # skipped past max_epochs and once patience has run out
            key, index = xs
            active = (index < config.max_epochs) & (c.stall < config.patience)
            skip = lambda c, k: (c, (jnp.zeros(()), jnp.zeros(()), jnp.zeros((), bool)))  # noqa: E731
            c, out = jax.lax.cond(active, lambda c, k: epoch(c, k, data), skip, c, key)
            return c, (*out, active)

        return jax.lax.scan(maybe_epoch, carry, (keys, indices))

    return prepare, run_epochs, per_call


@functools.partial(jax.jit, static_argnums=0)
def _encode(coding: StateCoding, x: Array, u: Array, x_next: Array) -> tuple[Array, Array]:
    """The E-MDN's inputs and targets: features (n, F) and wrapped changes Δ (n, dx)."""
    return coding.features(x, u), coding.delta(x, x_next)


def _normaliser(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """mbrl-lib's Normalizer (double precision) of v (n, F): mean and unbiased std, a std < 1e-12 set to 1."""
    v = np.asarray(v, np.float64)
    mean = v.mean(axis=0)
    std = v.std(axis=0, ddof=1) if len(v) > 1 else np.ones(v.shape[1])
    std = np.where(std < NORMALIZER_EPS, 1.0, std)
    return mean.astype(np.float32), std.astype(np.float32)


def fit_pets(x, u, x_next, key: Array, config: PETSConfig = PETSConfig(),
             angle_dims: tuple[int, ...] = ()) -> tuple[Callable[[Array, Array], Prediction], dict]:
    """Fit the ensemble to n transitions: x (n, dx), u (n, du), x_next (n, dx), float32 (numpy or jax).

    Returns (model, history). model(x (..., dx), u (..., du)) -> `Prediction` with (..., dx) mean =
    x ⊕ mean_m μ_m, var = mean_m σ_m² + epistemic, epistemic = mean_m (μ_m − mean)² (leading axes broadcast;
    pure, jitted, callable inside another jit). history: "epochs" run, "seconds" of the fit (compilation
    included), per-epoch lists "val_mse" (members' mean validation MSE of Δ) and "train_loss" (mbrl-lib's
    loss, mean over steps),
    "best_epoch" (0-based epoch of the weights returned; None when no epoch improved on the initial
    weights, whose final state is then returned), "n_train", "n_val". The same key gives the same result.
    """
    from train.fitting.emdn import check_dataset

    t0 = time.perf_counter()
    x, u, x_next = check_dataset(Dataset(x, u, x_next))
    n, dx = x.shape
    coding = StateCoding(dx, u.shape[1], tuple(angle_dims))
    feats, delta = (np.asarray(a) for a in _encode(coding, x, u, x_next))
    mean_in, std_in = _normaliser(feats)  # of all rows, validation included, as mbrl-lib does
    n_va = int(n * config.val_fraction)
    n_tr = n - n_va
    if n_tr < 1:
        raise ValueError(f"no training rows left: n = {n}, val_fraction = {config.val_fraction}")

    prepare, run_epochs, per_call = _build(config, feats.shape[1], dx, n, n_va)
    carry, data, keys = prepare(key, (feats - mean_in) / std_in, delta)
    history = {"val_mse": [], "train_loss": [], "best_epoch": None, "n_train": n_tr, "n_val": n_va}
    for c in range(keys.shape[0]):
        carry, (loss, score, improved, active) = run_epochs(carry, keys[c], c * per_call + jnp.arange(per_call), data)
        todo = int(np.sum(np.asarray(active)))
        history["train_loss"] += np.asarray(loss)[:todo].tolist()
        history["val_mse"] += np.asarray(score)[:todo].tolist()
        for e in np.flatnonzero(np.asarray(improved)[:todo]):
            history["best_epoch"] = int(c * per_call + e)
        if todo < per_call or int(carry.stall) >= config.patience:
            break
    params = carry.best_params if bool(carry.improved_ever) else carry.params
    params = jax.block_until_ready(params)
    history["epochs"] = len(history["val_mse"])
    history["seconds"] = time.perf_counter() - t0

    mean_in, std_in = jnp.asarray(mean_in), jnp.asarray(std_in)

    @jax.jit
    def model(x: Array, u: Array) -> Prediction:
        x, u = jnp.asarray(x, jnp.float32), jnp.asarray(u, jnp.float32)
        lead = jnp.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        x = jnp.broadcast_to(x, lead + x.shape[-1:])
        mean_m, logvar_m = member_outputs(config, params, (coding.features(x, u) - mean_in) / std_in)
        mean, var, epistemic = ensemble_moments(mean_m, jnp.exp(logvar_m))
        return Prediction(coding.compose(x, mean), var, epistemic)

    return model, history


# ------------------------------------------------------------------------------------------------ the script


def pendulum(n: int, seed: int, noise: tuple[float, float] = (0.002, 0.02)) -> Dataset:
    """n random transitions of a damped, torqued pendulum: x = (θ rad, ω rad/s), u = (τ,) in [−2, 2], dt 0.05 s,
    θ̈ = −10 sin θ − 0.1 ω + τ (semi-implicit Euler), Gaussian noise of σ `noise` on the change of (θ, ω)."""
    rng = np.random.default_rng(seed)
    th, om = rng.uniform(-np.pi, np.pi, n), rng.uniform(-6.0, 6.0, n)
    tau = rng.uniform(-2.0, 2.0, n)
    om_next = om + 0.05 * (-10.0 * np.sin(th) - 0.1 * om + tau) + noise[1] * rng.normal(size=n)
    th_next = th + 0.05 * om_next + noise[0] * rng.normal(size=n)
    th_next = np.mod(th_next + np.pi, 2 * np.pi) - np.pi
    f = lambda *a: np.stack(a, -1).astype(np.float32)  # noqa: E731
    return Dataset(f(th, om), f(tau), f(th_next, om_next))


def main(argv: list[str] | None = None) -> int:
    from train import benchtools

    p = benchtools.parser(__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=2000, help="training transitions")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    n, config = args.n, PETSConfig()
    if args.quick:
        n, config = 200, PETSConfig(members=2, hidden=(32, 32), max_epochs=3)
    train, test = pendulum(n, args.seed), pendulum(500, args.seed + 1)
    model, hist = fit_pets(*train, jax.random.PRNGKey(args.seed), config, angle_dims=(0,))
    pred = model(test.x, test.u)
    err = np.asarray(StateCoding(2, 1, (0,)).delta(pred.mean, test.x_next))  # wrapped error (θ, ω)
    var = np.asarray(pred.var)
    nll = float(np.mean(np.sum(0.5 * (np.log(2 * np.pi * var) + err**2 / var), axis=-1)))
    row = {"n": n, "epochs": hist["epochs"], "best_epoch": hist["best_epoch"], "fit_s": hist["seconds"],
           "one_step_l2": float(np.mean(np.linalg.norm(err, axis=-1))), "nll": nll,
           "sigma_theta": float(np.sqrt(np.mean(var[:, 0]))), "sigma_omega": float(np.sqrt(np.mean(var[:, 1])))}
    print(benchtools.table([row], list(row)))
    path = benchtools.write("pets", args.out, {"rows": [row], "config": dataclasses.asdict(config),
                                               "quick": args.quick, "seed": args.seed,
                                               "system": "pendulum, noise σ (0.002, 0.02)"})
    print(f"-> {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
