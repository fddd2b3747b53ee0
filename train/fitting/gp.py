"""Fitting a GP (`dynamics.gp`) by maximising its log marginal likelihood over log-hyperparameters.

Every optimiser step factorises one N × N kernel matrix per output: O(N³) time and O(N²) memory,
with N = min(n, max_points). At N = 500 a step takes ~0.1 s on a 2-core CPU, at N = 2500 (the
thesis's data set) ~100× that; hence the subsample. Inputs and outputs are standardised first, and
the hyperparameters start at ℓ = 1, s² = 1, σ_n² = 0.1 in those units (a column that does not vary in the
data is left in its own units: `dynamics.encoding.Normaliser.fit`).
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax import Array

from dynamics.checks import check_finite, check_int_at_least, check_real, nonfinite_leaf
from dynamics.compile import check_compiled_memory
from dynamics.encoding import Normaliser
from dynamics.gp import DEFAULT_JITTER, GP, GPState, Hyper, log_marginal_likelihood, posterior
from train import logs
from train.fitting.emdn import check_dataset

MIN_POINTS = 2
"""The fewest training points a GP's hyperparameters can be fitted to (`fit`'s max_points)."""


def _check_fitted(gp: GPState, best: float) -> None:
    """Refuse a fit that never had a finite loss, or whose posterior is not finite (data too large for float32)."""
    bad = nonfinite_leaf(gp)
    if not np.isfinite(best) or bad is not None:
        where = f"its posterior's {bad[0]} is not finite" if bad is not None else "its loss was never finite"
        raise ValueError(f"the GP fit diverged: {where}; check the data's scale (rescale to SI units) and min_noise")


def fit(
    x: Array,
    y: Array,
    key: Array,
    steps: int = 200,
    max_points: int = 500,
    learning_rate: float = 0.05,
    min_noise: float = 1e-4,
    jitter: float = DEFAULT_JITTER,
    progress: bool = True,
) -> tuple[GPState, dict]:
    """Fit GP hyperparameters to x: (n, d), y: (n, dy) and return (posterior, history).

    A random subsample of max_points rows (all if n <= max_points) is used; Adam (optax) with
    `learning_rate` runs `steps` steps on the negative log marginal likelihood summed over outputs,
    over log ℓ, log s², log σ_n² (σ_n² floored at `min_noise`, normalised units). The returned state
    is the posterior on the subsample with the hyperparameters of the best step (a fit without a finite step, or
    with a non-finite posterior, is refused: ValueError). progress: `train.logs.progress`. history: "nll"
    (per step, nats per point, summed over outputs), "points", "seconds".

    Degenerate data: fewer than 2 distinct input rows is refused (ValueError); a column that does not vary
    is not normalised (`dynamics.encoding.Normaliser.fit`), so a constant output keeps a noise
    σ >= sqrt(min_noise) in its own units rather than 1e-6 of them. steps, max_points: integers (steps >= 0, max_points >= 2);
    learning_rate, min_noise > 0 and jitter >= 0, finite.
    """
    x, y = np.asarray(x, np.float32), np.asarray(y, np.float32)
    if x.ndim != 2 or y.ndim != 2 or x.shape[0] != y.shape[0]:
        raise ValueError(f"x must be (n, d) and y (n, dy) with the same n, got {x.shape}, {y.shape}")
    if x.shape[0] == 0:
        raise ValueError("dataset is empty (n = 0)")
    check_finite("x", x)
    check_finite("y", y)
    check_int_at_least("steps", steps, 0)
    check_int_at_least("max_points", max_points, MIN_POINTS)
    for name, v in (("learning_rate", learning_rate), ("min_noise", min_noise)):
        check_real(name, v, 0.0, low_open=True)
    check_real("jitter", jitter, 0.0)
    n, d = x.shape
    dy = y.shape[1]
    if n > max_points:
        rows = np.sort(np.asarray(jax.random.choice(key, n, (max_points,), replace=False)))
        x, y = x[rows], y[rows]
    distinct = len(np.unique(x, axis=0))
    if distinct < 2:
        raise ValueError(f"a GP needs at least 2 distinct input points to fit its hyperparameters, got {n} "
                         f"point(s) with {distinct} distinct input(s)")
    in_norm, out_norm = Normaliser.fit(x), Normaliser.fit(y)
    z, t = in_norm.apply(jnp.asarray(x)), out_norm.apply(jnp.asarray(y))
    log_min_noise = float(np.log(min_noise))

    def unpack(p) -> Hyper:
        return Hyper(jnp.exp(p["log_ls"]), jnp.exp(p["log_sv"]), jnp.exp(jnp.maximum(p["log_nv"], log_min_noise)))

    def loss(p):
        return -jnp.sum(log_marginal_likelihood(z, t, unpack(p), jitter)) / z.shape[0]

    opt = optax.adam(learning_rate)

    @jax.jit
    def chunk(p, state):
        def step(carry, _):
            p, state = carry
            val, g = jax.value_and_grad(loss)(p)
            upd, state = opt.update(g, state, p)
            return (optax.apply_updates(p, upd), state), (val, p)

        return jax.lax.scan(step, (p, state), None, length=10)

    p = {
        "log_ls": jnp.zeros((dy, d), jnp.float32),
        "log_sv": jnp.zeros((dy,), jnp.float32),
        "log_nv": jnp.full((dy,), float(np.log(0.1)), jnp.float32),
    }
    state = opt.init(p)
    check_compiled_memory(f"fitting a GP on {z.shape[0]} points", chunk, p, state, hint="lower max_points")

    t0 = time.perf_counter()
    history = {"nll": [], "points": int(z.shape[0])}
    best, best_p = float(loss(p)), p
    done = 0
    with logs.progress(desc="fit GP", total=steps, unit="steps", enabled=progress) as bar:
        while done < steps:
            (p, state), (vals, ps) = chunk(p, state)
            vals = np.asarray(vals)[: steps - done]
            history["nll"].extend(vals.tolist())
            finite = np.isfinite(vals)
            if finite.any():
                i = int(np.nanargmin(np.where(finite, vals, np.nan)))
                if not vals[i] >= best:  # also where the start's loss was NaN
                    best, best_p = float(vals[i]), jax.tree_util.tree_map(lambda a: a[i], ps)
            done += len(vals)
            bar.set_postfix(nll=f"{vals[-1]:.3f}")
            bar.update(len(vals))
            if not finite.all():
                break  # the factorisation failed (NaN); keep the best finite step
    history["seconds"] = time.perf_counter() - t0
    gp = posterior(x, y, unpack(best_p), in_norm=in_norm, out_norm=out_norm, jitter=jitter)
    _check_fitted(gp, best)
    return gp, history


def fit_dynamics(model: GP, dataset, key: Array, steps: int = 200, max_points: int = 500, **kwargs) -> tuple[GPState, dict]:
    """`fit` on a push data set (x (n, dx), u (n, du), x_next (n, dx)) with the model's encoding:
    features of (x, u) -> wrapped state change. Returns (state bound to `model`, history)."""
    x, u, x_next = check_dataset(dataset, model.state_dim, model.action_dim)
    z, delta = model.data(x, u, x_next)
    state, history = fit(z, delta, key, steps, max_points, **kwargs)
    return model.attach(state), history
