"""Push accuracy: held-out end-position error and NLL of the E-MDN, the GP, nearest neighbours and physics.

`--n` (2500) random MJX pushes of the default push world (`collect(PushWorld(), PRNGKey(0), n + 500)`) train
every model; the last 500 are held out. Position error: mean |predicted end position − true| (m). NLL (nats
per push, wrapped change of (x, y, θ)): "gaussian", the diagonal Gaussian of the model's `Prediction` in the
world frame (what a planner sees; the GP's own predictive); "mixture", the E-MDN's `log_prob` (its full
mixture; with the push encoding its across-the-push output, 1.7 µm spread, contributes ≈ −12).

Rows: the E-MDN as the push experiments build it (`push_scenario.push_emdn`: the push encoding), fitted
with `FitConfig(max_epochs=--epochs)` for each `--seeds` key; without heading input; with the default
`StateCoding` (raw u); the GP (`train.gp.fit_dynamics`, 500 points, 200 steps); 10-nearest neighbours on
(cos θ, sin θ, u) and on the push offset in the push frame; the physics model at the true friction and
at H2's mis-specified 0.45.

    python benchmarks/push_accuracy.py [--quick] [--n 2500] [--epochs 400] [--seeds 3] [--out results.json]

`--quick` (the CI smoke): 100 pushes, 3 epochs, hidden (8,), the push E-MDN, nearest neighbours and the true
physics only.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

# Run as a script, this folder would head sys.path and shadow packages of the same name.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

from train import benchtools  # noqa: E402

COLUMNS = ["model", "seed", "pos_err_m", "nll_gaussian", "nll_mixture", "epochs", "fit_s"]


def position_error(mean, test) -> float:
    import numpy as np

    return float(np.mean(np.linalg.norm(np.asarray(mean)[:, :2] - np.asarray(test.x_next)[:, :2], axis=-1)))


def gaussian_nll(pred, test) -> float:
    """Mean NLL of the wrapped held-out change under the diagonal Gaussian (mean, var) of a Prediction."""
    import numpy as np

    from dynamics.encoding import StateCoding

    c = StateCoding(3, 1, (2,))
    m, y = np.asarray(c.delta(test.x, pred.mean)), np.asarray(c.delta(test.x, test.x_next))
    v = np.maximum(np.asarray(pred.var, np.float64), 1e-30)
    return float(np.mean(np.sum(0.5 * (np.log(2 * np.pi * v) + (y - m) ** 2 / v), -1)))


def knn_error(train, test, features, local: bool, k: int = 10) -> float:
    """k-nearest-neighbour regression of the change (world frame, or the push frame) on standardised features."""
    import numpy as np
    from scipy.spatial import cKDTree

    from sims.push import PushEncoding

    enc = PushEncoding()
    y = enc.delta(train.x, train.x_next)
    if local:
        y = enc.to_local(train.x, train.u, y)
    f_tr, f_te = features(train), features(test)
    mu, sd = f_tr.mean(0), f_tr.std(0) + 1e-12
    _, idx = cKDTree((f_tr - mu) / sd).query((f_te - mu) / sd, k=k)
    d = np.asarray(y)[idx].mean(1).astype(np.float32)
    if local:
        d = enc.from_local(test.x, test.u, d, np.zeros_like(d))[0]
    return position_error(enc.compose(test.x, d), test)


def main(argv=None) -> int:
    p = benchtools.parser(__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=2500, help="training pushes")
    p.add_argument("--epochs", type=int, default=400, help="FitConfig.max_epochs (the push experiments' cap)")
    p.add_argument("--seeds", type=int, default=3, help="fit keys of the push experiments' E-MDN")
    args = p.parse_args(argv)

    import dataclasses

    import jax
    import jax.numpy as jnp
    import numpy as np

    from dynamics.emdn import EMDN
    from dynamics.gp import GP, as_forward_model
    from sims.push import PushConfig, PushEncoding, PushWorld, batched_step, collect
    from train.emdn import FitConfig, fit
    from train.experiments.push_scenario import push_emdn
    from train.gp import fit_dynamics

    n, n_test = (100, 28) if args.quick else (args.n, 500)
    hidden = {"hidden": (8,)} if args.quick else {}
    config = FitConfig(max_epochs=3 if args.quick else args.epochs, progress=False)
    world = PushWorld(PushConfig())
    ds = collect(world, jax.random.PRNGKey(0), n + n_test)
    train = type(ds)(*(np.asarray(a)[:n] for a in ds))
    test = type(ds)(*(np.asarray(a)[n:] for a in ds))
    rows = []

    def add(name, seed, pred_mean, pred=None, mixture=None, epochs=None, fit_s=None):
        row = {"model": name, "seed": seed, "pos_err_m": position_error(pred_mean, test),
               "nll_gaussian": None if pred is None else gaussian_nll(pred, test), "nll_mixture": mixture,
               "epochs": epochs, "fit_s": fit_s}
        rows.append({k: v for k, v in row.items() if v is not None})
        print(f"{name}, key {seed}: {row['pos_err_m']:.4f} m", flush=True)

    default = push_emdn()
    models = [("E-MDN, push encoding (push_emdn)", default, range(1 if args.quick else args.seeds)),
              ("E-MDN, push encoding without heading", EMDN(3, 1, encoding=PushEncoding(heading=False)), [0]),
              ("E-MDN, StateCoding (raw u)", EMDN(3, 1, angle_dims=(2,)), [0])]
    for name, model, seeds in models[:1] if args.quick else models:
        if hidden:
            model = dataclasses.replace(model, **hidden)
        for seed in seeds:
            t0 = time.perf_counter()
            params, history = fit(model, train, jax.random.PRNGKey(seed), config)
            fit_s = time.perf_counter() - t0
            pred = model.predict(params, test.x, test.u)
            mixture = -float(jnp.mean(model.log_prob(params, test.x, test.u, test.x_next)))
            add(name, seed, pred.mean, pred, mixture, history["epochs"], fit_s)

    if not args.quick:  # (the GP's code has its own tests; --quick keeps the CI smoke short)
        gp = GP(3, 1, angle_dims=(2,))
        t0 = time.perf_counter()
        state, _ = fit_dynamics(gp, train, jax.random.PRNGKey(0), steps=200, max_points=500, progress=False)
        pred = as_forward_model(state)(jnp.asarray(test.x), jnp.asarray(test.u))
        add("GP (500 points, 200 steps)", 0, pred.mean, pred, fit_s=time.perf_counter() - t0)

    enc = PushEncoding()
    trig_u = lambda d: np.concatenate([np.cos(d.x[:, 2:]), np.sin(d.x[:, 2:]), d.u], -1)
    offset = lambda d: np.asarray(enc.features(d.x, d.u))[:, 4:5]
    rows.append({"model": "10-NN on (cos θ, sin θ, u)", "pos_err_m": knn_error(train, test, trig_u, local=False)})
    rows.append({"model": "10-NN on the push offset, push frame", "pos_err_m": knn_error(train, test, offset, local=True)})
    for mu in (PushConfig().friction,) if args.quick else (PushConfig().friction, 0.45):
        physics = world if mu == PushConfig().friction else PushWorld(PushConfig(friction=mu))
        mean = batched_step(physics)(ds.x, ds.u)[n:]  # all of ds: the shape `collect` compiled
        rows.append({"model": f"physics, friction {mu:g}", "pos_err_m": position_error(mean, test)})
    print(benchtools.table(rows, COLUMNS), flush=True)
    benchtools.write("push_accuracy", args.out, {"quick": args.quick, "n": n, "n_test": n_test,
                                                 "max_epochs": config.max_epochs, "rows": rows})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
