"""E-MDN benchmark: training time to early stop, prediction throughput, and where-data-is-missing quality.

1. Training: M = 5 members (K = 3, (64, 64) tanh, spline prior) on 2500 pushes of the MJX push world
   with one lesion (circle r = 1.5 m at (5, 5)), the settings of `fmplan train` — seconds of
   `fit` (compilation included, it is part of what a user waits for), epochs run, over seeds.
2. Quality, per seed, for the plain ensemble (prior_basis="none") and the remedy (spline prior): held-out
   NLL (500 pushes of the training distribution) against a constant-Gaussian baseline, and the mean
   epistemic σ inside the lesion over the mean outside it (50 × 50 map, all three state entries, and
   the position entries only).
3. Prediction: `jit(model.bind(params))` on a batch of K·T = 1024·20 (x, u) pairs (the MPPI use), as
   predictions per second (median and best over repeats: the best is the uncontended figure on a
   shared machine), compile time apart; also `sample`. `--predict-only` times only this, for plain and
   spline-prior models with K = 1 and 3.

    python benchmarks/train_emdn.py [--quick] [--seeds 3] [--batch 20480 ...] [--predict-only] [--out results.json]
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

# Run as a script, this folder would head sys.path and shadow packages of the same name.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

from train import benchtools  # noqa: E402


PRED_COLUMNS = ["model", "batch", "predict_ms", "predict_min_ms", "predict_max_ms", "predictions_per_s",
                "best_predictions_per_s", "compile_s", "sample_ms"]


def _time_predict(model, params, b: int, repeats: int) -> dict:
    """Time jit(model.bind(params)) and jit(model.sample) on b random (x, u) pairs."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    rng = np.random.default_rng(0)
    x = jnp.asarray(np.concatenate([rng.uniform(0, 10, (b, 2)), rng.uniform(-3, 3, (b, 1))], 1), jnp.float32)
    u = jnp.asarray(rng.uniform(0, 1, (b, 1)), jnp.float32)
    fm = jax.jit(model.bind(params))
    samp = jax.jit(lambda k, x, u: model.sample(params, k, x, u))
    t = benchtools.timed(lambda: benchtools.block(fm(x, u)), repeats)
    ts = benchtools.timed(lambda: benchtools.block(samp(jax.random.PRNGKey(0), x, u)), repeats)
    name = f"K={model.components} {model.prior_basis}"
    return {"model": name, "batch": b, "predict_ms": 1e3 * t["median_s"], "predict_min_ms": 1e3 * t["min_s"],
            "predict_max_ms": 1e3 * t["max_s"], "predictions_per_s": b / t["median_s"],
            "best_predictions_per_s": b / t["min_s"], "compile_s": t["compile_s"], "sample_ms": 1e3 * ts["median_s"]}


def _predict_only(args) -> int:
    import jax

    from dynamics.emdn import EMDN

    rows = []
    for k, basis in ((1, "none"), (3, "none"), (1, "spline"), (3, "spline")):
        model = EMDN(3, 1, members=5, components=k, hidden=(16,) if args.quick else (64, 64), angle_dims=(2,),
                     prior_basis=basis)
        params = model.init(jax.random.PRNGKey(0))
        for b in ([256] if args.quick else args.batch):
            rows.append(_time_predict(model, params, b, 5 if args.quick else args.predict_repeats))
    print(benchtools.table(rows, PRED_COLUMNS))
    path = benchtools.write("train_emdn_predict", args.out, {"quick": args.quick, "members": 5, "prediction": rows})
    print(f"-> {path}")
    return 0


def _spread(values):
    return {"median": statistics.median(values), "min": min(values), "max": max(values), "n": len(values)}


def main(argv=None) -> int:
    p = benchtools.parser(__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=3, help="training runs (different seeds) per variant")
    p.add_argument("--batch", type=int, nargs="+", default=[1024 * 20], help="prediction batch sizes")
    p.add_argument("--predict-only", action="store_true",
                   help="only the prediction timing, on untrained weights (the cost does not depend on them)")
    p.add_argument("--predict-repeats", type=int, default=30, help="repeats of each prediction timing")
    args = p.parse_args(argv)
    if args.predict_only:  # needs neither MuJoCo nor data
        return _predict_only(args)

    import jax
    import jax.numpy as jnp
    import numpy as np
    from scipy import stats

    from dynamics.emdn import EMDN
    from dynamics.encoding import StateCoding
    from sims.push import Circle, PushConfig, PushWorld, collect
    from train.fitting.emdn import FitConfig, fit
    from train.viz.report import lesion_contrast, uncertainty_map

    quick = args.quick
    n_train, n_test = (300, 100) if quick else (2500, 500)
    seeds = 1 if quick else args.seeds
    batches = [256] if quick else args.batch
    hidden = (16,) if quick else (64, 64)
    config = FitConfig(learning_rate=1e-2, batch_size=250, max_epochs=5 if quick else 1000, progress=False)
    lesion = Circle((5.0, 5.0), 1.5)

    t0 = time.perf_counter()
    ds = collect(PushWorld(PushConfig()), jax.random.PRNGKey(0), n_train + n_test, lesions=(lesion,))
    jax.block_until_ready(ds)
    collect_s = time.perf_counter() - t0

    class Split:
        def __init__(self, sl):
            self.x, self.u, self.x_next = (np.asarray(a)[sl] for a in ds)

    train, test = Split(slice(0, n_train)), Split(slice(n_train, None))
    coding = StateCoding(3, 1, (2,))
    d_tr = np.asarray(coding.delta(train.x, train.x_next))
    d_te = np.asarray(coding.delta(test.x, test.x_next))
    baseline = float(-stats.norm.logpdf(d_te, d_tr.mean(0), d_tr.std(0)).sum(-1).mean())

    rows, quality, models = [], {}, {}
    for variant, basis in (("plain", "none"), ("spline prior", "spline")):
        model = EMDN(3, 1, members=5, components=3, hidden=hidden, angle_dims=(2,), prior_basis=basis)
        runs = []
        for seed in range(seeds):
            t0 = time.perf_counter()
            params, hist = fit(model, train, jax.random.PRNGKey(100 + seed), config)
            jax.block_until_ready(params)
            seconds = time.perf_counter() - t0
            nll = -float(jnp.mean(jax.jit(model.log_prob)(params, test.x, test.u, test.x_next)))
            # σ over all of (x, y, θ), as RESULTS.md measured it (the map's default is now the position's)
            umap = uncertainty_map(model.bind(params), grid=(50, 50), dims=None)
            umap_xy = uncertainty_map(model.bind(params), grid=(50, 50), dims=(0, 1))
            c, cxy = lesion_contrast(umap, [lesion]), lesion_contrast(umap_xy, [lesion])
            runs.append({"seconds": seconds, "epochs": hist["epochs"], "heldout_nll": nll,
                         "ratio": c["ratio"], "inside": c["inside"], "outside": c["outside"], "ratio_xy": cxy["ratio"]})
            models[variant] = (model, params)
        quality[variant] = {k: _spread([r[k] for r in runs]) for k in runs[0]}
        q = quality[variant]
        rows.append({"variant": variant, "fit_s": q["seconds"]["median"], "fit_s_min": q["seconds"]["min"],
                     "fit_s_max": q["seconds"]["max"], "epochs": q["epochs"]["median"],
                     "heldout_nll": q["heldout_nll"]["median"], "baseline_nll": baseline,
                     "lesion_ratio": q["ratio"]["median"], "ratio_min": q["ratio"]["min"],
                     "ratio_xy": q["ratio_xy"]["median"]})
    print(f"collect {n_train + n_test} pushes: {collect_s:.1f} s (compilation included)")
    print(benchtools.table(rows, ["variant", "fit_s", "fit_s_min", "fit_s_max", "epochs", "heldout_nll",
                                  "baseline_nll", "lesion_ratio", "ratio_min", "ratio_xy"]))

    model, params = models["spline prior"]
    pred_rows = []
    for b in batches:
        pred_rows.append(_time_predict(model, params, b, 5 if quick else args.predict_repeats))
    print(benchtools.table(pred_rows, PRED_COLUMNS))
    path = benchtools.write("train_emdn", args.out, {
        "quick": quick, "n_train": n_train, "n_test": n_test, "members": 5, "components": 3, "hidden": list(hidden),
        "collect_s": collect_s, "fit_config": {k: getattr(config, k) for k in config.__dataclass_fields__},
        "training": rows, "quality": quality, "prediction": pred_rows,
        "note": "fit seconds include compilation; the 2-core machine may be shared with other jobs",
    })
    print(f"-> {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
