"""Issue 28: what costs the learning loop its success at the first warm refit. Every arm, random actions too, falls
from 66-77 % to 31-45 % test success in round 1 (benchmarks/RESULTS.md, "Learning while acting"). This refits the
push loop's first model in several ways and tests each on the loop's 64 held-out pairs with the loop's γ rule
(γ₀σ̄₀ / σ̄ inside the lesion), so that the refit's parts can be told apart:

- "first fit": the loop's round-0 model (300 epochs at the fit's step size on the 500 random transitions);
- "re-condition only": the warm refit's preparation alone (the prior re-conditioned on a resample, one epoch at a
  negligible step size);
- "warm, initial rows": the loop's refit (a 2000-row resample, 100 epochs at 1e-3, warm) on the initial rows only;
- "warm, initial rows, lr L": the same at other step sizes;
- "warm, initial + round 1": the loop's refit on the initial rows plus one round of random episodes (the random
  arm's round 1);
- "cold, initial + round 1": a fresh fit of the first fit's length on the same rows, not resampled.

    python benchmarks/_loop_refit.py [--out F.json]     (on a GPU: XLA_FLAGS=--xla_gpu_deterministic_ops=true)
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from dynamics.data import Dataset  # noqa: E402
from train.experiments import learn  # noqa: E402
from train.fitting.emdn import fit  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--test-episodes", type=int, default=64)
    ap.add_argument("--first-fits", type=int, default=0, help="also refit the first model cold with this many other keys")
    ap.add_argument("--only", nargs="*", default=[], help="run only the variants whose names contain one of these")
    ap.add_argument("--out")
    a = ap.parse_args(argv)
    cfg = learn.LearnConfig(system="push", seed=a.seed, test_episodes=a.test_episodes)
    k_sys, k_test, k_learn = jax.random.split(jax.random.key(cfg.seed), 3)  # as run_loop draws them
    system = learn.build_system(cfg, k_sys)
    starts, goals = (jnp.asarray(v) for v in system.pairs(cfg.test_episodes, jax.random.fold_in(k_test, 0)))
    keys = jax.random.split(jax.random.fold_in(k_test, 1), cfg.test_episodes)
    run = learn.planner_episodes(system, system.task)
    task = system.task
    sigma_fn = jax.jit(lambda p, x, u: task.sigma(system.model.predict(p, x, u)))
    lesion_x = jnp.asarray(system.lesion_x)
    lesion_u = jax.random.uniform(jax.random.fold_in(k_test, 2), (lesion_x.shape[0], task.action_dim), jnp.float32,
                                  jnp.asarray(task.u_min), jnp.asarray(task.u_max))
    sigma0 = float(jnp.mean(sigma_fn(system.params0, lesion_x, lesion_u)))

    rows = []

    def test(name, params, seconds=0.0, nll=None):
        s = float(jnp.mean(sigma_fn(params, lesion_x, lesion_u)))
        gamma = system.gamma * sigma0 / max(s, 1e-12)
        ep = run(params, starts, goals, keys, task.default_params()._replace(gamma=jnp.asarray(gamma, jnp.float32)))
        r = {"variant": name, "success": float(np.mean(np.asarray(ep.success))),
             "hazard": float(np.mean(np.asarray(ep.failed))), "sigma_inside": s, "gamma": gamma, "fit_s": seconds,
             "fit_nll": nll}
        rows.append(r)
        print(f"{name:34s} success {100 * r['success']:5.1f} %  hazard {100 * r['hazard']:5.1f} %  "
              f"σ̄ inside {s:.3f}  γ {gamma:6.1f}  fit {seconds:5.1f} s  nll {nll}", flush=True)

    def refit(name, data, k, epochs=cfg.refit_epochs, init=system.params0, lr=cfg.refit_learning_rate, sample=True,
              val=0.0):
        if a.only and not any(o in name for o in a.only):
            return
        t0 = time.perf_counter()
        d = learn.resample(data, cfg.sample, jax.random.fold_in(k, 2)) if sample else data
        if val:  # held-out rows, early stopping, each member's best-validation params
            config = dataclasses.replace(system.fit_config, max_epochs=epochs, patience=10, val_fraction=val,
                                         progress=False,
                                         learning_rate=system.fit_config.learning_rate if lr is None else lr)
            params, hist = fit(system.model, d, jax.random.fold_in(k, 3), config, init=init)
        else:
            params, hist = learn._fit(system.model, d, jax.random.fold_in(k, 3), system.fit_config, epochs, init=init,
                                      learning_rate=lr)
        test(name, params, time.perf_counter() - t0, hist["train_nll"][-1])

    k1 = jax.random.fold_in(jax.random.fold_in(k_learn, 0), 1)  # the random arm's round 1
    if not a.only or any(o in "first fit" for o in a.only):
        test("first fit", system.params0)
    for i in range(a.first_fits):  # the spread of the first fit itself: other keys, the same data and epochs
        refit(f"first fit, key {i + 1}", system.initial, jax.random.key(100 + i), epochs=cfg.first_epochs, init=None,
              lr=None, sample=False)
    refit("re-condition only", system.initial, k1, epochs=1, lr=1e-9)
    refit("warm, initial rows", system.initial, k1)
    for lr in (1e-4, 1e-5):
        refit(f"warm, initial rows, lr {lr:g}", system.initial, k1, lr=lr)
    refit("warm, initial rows, not resampled", system.initial, k1, sample=False)
    refit("warm, initial rows, validated", system.initial, k1, sample=False, val=0.2)
    ep_starts, _ = (jnp.asarray(v) for v in system.pairs(cfg.episodes, jax.random.fold_in(k1, 0)))
    ep = learn.random_episodes(system)(ep_starts, jax.random.split(jax.random.fold_in(k1, 1), cfg.episodes))
    x, u, xn = learn.transitions(ep)
    both = Dataset(*(np.concatenate([np.asarray(p), q]) for p, q in zip(system.initial, (x, u, xn))))
    inside = np.asarray(~jax.vmap(system.safe)(jnp.asarray(x)))
    print(f"round 1's random episodes add {x.shape[0]} transitions to {system.initial.x.shape[0]}, {inside.sum()} of "
          f"them within the hole's margin; {int(np.sum(np.asarray(ep.failed)))} of {cfg.episodes} episodes fell in")
    refit("warm, initial + round 1", both, k1)
    refit("warm, initial + round 1, lr 1e-5", both, k1, lr=1e-5)
    refit("warm, initial + round 1, validated", both, k1, sample=False, val=0.2)
    refit("cold, initial + round 1", both, k1, epochs=cfg.first_epochs, init=None, lr=None, sample=False)
    if a.out:
        Path(a.out).write_text(json.dumps({"device": str(jax.devices()[0]), "sigma0": sigma0, "rows": rows},
                                          indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
