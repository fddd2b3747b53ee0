"""Push accuracy: held-out end-position error and NLL of the E-MDN, the GP, nearest neighbours and physics.

`--n` (2500) random MJX pushes of the default push world (`collect(PushWorld(), PRNGKey(0), n + 500)`) train
every model; the last 500 are held out. Position error: mean |predicted end position − true| (m). NLL (nats
per push, wrapped change of (x, y, θ)): "gaussian", the diagonal Gaussian of the model's `Prediction` in the
world frame (what a planner sees; the GP's own predictive); "mixture", the E-MDN's `log_prob` (its full
mixture; with the push encoding its across-the-push output, 1.7 µm spread, contributes ≈ −12).

Rows: the E-MDN as the push experiments build it (`push_scenario.push_emdn`: the push encoding), fitted
with `FitConfig(max_epochs=--epochs)` for each `--seeds` key; without heading input; with the default
`StateCoding` (raw u); the GP (`train.fitting.gp.fit_dynamics`, 500 points, 200 steps); 10-nearest neighbours on
(cos θ, sin θ, u) and on the push offset in the push frame; the physics model at the true friction and
at H2's mis-specified 0.45.

    python benchmarks/push_accuracy.py [--quick] [--n 2500] [--epochs 400] [--seeds 3] [--out results.json]
    python benchmarks/push_accuracy.py --system two-link [--variants e300 lin_trig_acc experiment ...] [--seeds 1]
        [--first-seed 0] [--no-gp]

`--quick` (the CI smoke): 100 pushes, 3 epochs, hidden (8,), the push E-MDN, nearest neighbours and the true
physics only.

`--system two-link`: the two-link arm of `train.experiments.two_link` instead, as its H1 fits and scores the
model (for each seed: its lesioned transitions, fit key, `lesion_contrast` and held-out `one_step_error` tip
error), for each `--variants` entry of `TWO_LINK_VARIANTS` (an `EMDN(4, 2, ...)` and a `FitConfig`;
"experiment": the experiment's own, `TwoLinkSetup.fit_config()`; "accurate": `two_link.ACCURATE_FIT`), and the
GP (500 points, 200 steps) on the same data (`--no-gp`: not). NLL: the Gaussian of the 4-D `Prediction` of the
change, nats. Also: the mean one-step error of q (mrad) and q̇ (mrad/s), and the lesion's inside σ (rad). Variants
with an `encoding` use `two_link.ArmEncoding` (its `basis` weights fitted to each seed's data). `--quick`: 300
transitions, 3 epochs, hidden (8,), the experiment's variant only.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

# Run as a script, this folder would head sys.path and shadow packages of the same name.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

from train import benchtools  # noqa: E402

COLUMNS = ["model", "seed", "pos_err_m", "nll_gaussian", "nll_mixture", "epochs", "fit_s"]
TWO_LINK_COLUMNS = ["model", "seed", "tip_err_mm", "q_err_mrad", "qd_err_mrad_s", "nll_gaussian", "lesion_ratio",
                    "lesion_inside", "epochs", "fit_s"]


def _arm(**config) -> dict:
    """An `ArmEncoding` (train.experiments.two_link) as `EMDN(encoding=...)` takes its dict form."""
    return {"name": "two-link", "config": config}


TWO_LINK_VARIANTS = {  # name: (EMDN(4, 2) arguments, FitConfig arguments); "experiment": TwoLinkSetup.fit_config()
    "e300": ({}, {"max_epochs": 300}),  # 300 epochs at the defaults (issue 18's "before" ran LEGACY's, issue 25's since)
    "none300": ({"prior_basis": "none"}, {"max_epochs": 300}),
    "beta0.5_300": ({}, {"max_epochs": 300, "beta_nll": 0.5}),
    "beta1_300": ({}, {"max_epochs": 300, "beta_nll": 1.0}),
    "w128_300": ({"hidden": (128, 128)}, {"max_epochs": 300}),
    "depth3_300": ({"hidden": (64, 64, 64)}, {"max_epochs": 300}),
    "cos300": ({}, {"max_epochs": 300, "schedule": "cosine", "patience": 300}),
    "cos1000": ({}, {"max_epochs": 1000, "schedule": "cosine", "patience": 1000}),
    "cos1000_beta0.5": ({}, {"max_epochs": 1000, "schedule": "cosine", "patience": 1000, "beta_nll": 0.5}),
    "cos2000_beta0.5": ({}, {"max_epochs": 2000, "schedule": "cosine", "patience": 2000, "beta_nll": 0.5}),
    # issue 18, sixth session: the arm's known structure (train.experiments.two_link.ArmEncoding) and the rest
    "res300": ({"encoding": _arm(alpha=0.0)}, {"max_epochs": 300}),  # δq = Δq − q̇ dt
    "shear300": ({"encoding": _arm()}, {"max_epochs": 300}),  # δq = Δq − q̇ dt − 0.055 Δq̇
    "shear_trig300": ({"encoding": _arm(trig=(1,))}, {"max_epochs": 300}),  # + (cos q2, sin q2)
    "plain_trig300": ({"encoding": _arm(dt=0.0, alpha=0.0, trig=(1,))}, {"max_epochs": 300}),
    "shear_trig_depth3_acc": ({"encoding": _arm(trig=(1,)), "hidden": (64, 64, 64)}, "ACCURATE_FIT"),
    "shear_trig_m10_acc": ({"encoding": _arm(trig=(1,)), "members": 10}, "ACCURATE_FIT"),
    "shear_trig_b50_acc": ({"encoding": _arm(trig=(1,))}, {"base": "ACCURATE_FIT", "batch_size": 50}),
    "shear_trig_lr2_acc": ({"encoding": _arm(trig=(1,))}, {"base": "ACCURATE_FIT", "learning_rate": 2e-2}),
    # ... and a least-squares part W φ(x, u) of the step taken out too (ArmEncoding.fitted: W on these data)
    "lin_trig300": ({"encoding": _arm(trig=(1,), basis="linear")}, {"max_epochs": 300}),
    "phys_trig300": ({"encoding": _arm(trig=(1,), basis="physics")}, {"max_epochs": 300}),
    "phys300": ({"encoding": _arm(basis="physics")}, {"max_epochs": 300}),
    "lin_acc": ({"encoding": _arm(basis="linear")}, "ACCURATE_FIT"),
    "lin_trig_acc": ({"encoding": _arm(trig=(1,), basis="linear")}, "ACCURATE_FIT"),  # two_link.accurate_emdn
    "phys_trig_acc": ({"encoding": _arm(trig=(1,), basis="physics")}, "ACCURATE_FIT"),
    "phys_acc": ({"encoding": _arm(basis="physics")}, "ACCURATE_FIT"),
    "phys_trig_a0_acc": ({"encoding": _arm(alpha=0.0, trig=(1,), basis="physics")}, "ACCURATE_FIT"),
    "res_acc": ({"encoding": _arm(alpha=0.0)}, "ACCURATE_FIT"),
    "shear_acc": ({"encoding": _arm()}, "ACCURATE_FIT"),
    "shear_trig_acc": ({"encoding": _arm(trig=(1,))}, "ACCURATE_FIT"),
    "accurate": ({}, "ACCURATE_FIT"),  # train.experiments.two_link.ACCURATE_FIT: cos1000_beta0.5 with batch 100
    "experiment": ({}, None),
}


def position_error(mean, test) -> float:
    import numpy as np

    return float(np.mean(np.linalg.norm(np.asarray(mean)[:, :2] - np.asarray(test.x_next)[:, :2], axis=-1)))


def gaussian_nll(pred, test, coding=None) -> float:
    """Mean NLL of the held-out change under the diagonal Gaussian (mean, var) of a Prediction; the change as
    `coding.delta` takes it (default: the push world's `StateCoding(3, 1, (2,))`, Δθ wrapped)."""
    import numpy as np

    from dynamics.encoding import StateCoding

    c = StateCoding(3, 1, (2,)) if coding is None else coding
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


def two_link(args) -> int:
    """The `--system two-link` table: E-MDN variants and the GP on `train.experiments.two_link`'s data."""
    import dataclasses

    import jax
    import jax.numpy as jnp

    from dynamics.emdn import EMDN
    from dynamics.encoding import StateCoding
    from dynamics.gp import GP, as_forward_model
    from train.fitting.emdn import FitConfig, fit
    from train.experiments import two_link as tl
    from train.fitting.gp import fit_dynamics

    setup = tl.TwoLinkSetup(n_data=300, fit_epochs=3) if args.quick else tl.TwoLinkSetup()
    names = ["experiment"] if args.quick else args.variants
    for name in names:
        if name not in TWO_LINK_VARIANTS:
            raise SystemExit(f"unknown --variants entry {name!r}; known: {', '.join(TWO_LINK_VARIANTS)}")
    rows = []
    world = tl.two_link.two_link_world()
    for seed in range(args.first_seed, args.first_seed + (1 if args.quick else args.seeds)):
        key = jax.random.key(seed)  # as two_link.h1 splits its key: the same data, fit key and scores
        k_data, k_fit = jax.random.split(jax.random.fold_in(key, 0))
        k_eval = jax.random.fold_in(key, 3)
        data = tl.collect_data(setup, k_data, world)
        test = tl.held_out(setup, world, jax.random.fold_in(k_eval, 1))

        tip, coding = tl.two_link.end_effector, StateCoding(4, 2)  # the arm's angles are not wrapped

        def add(name, f, **extra):  # the tip error as `two_link.one_step_error` scores it, on the same transitions
            pred = f(test.x, test.u)
            err = float(jnp.mean(jnp.linalg.norm(tip(pred.mean) - tip(test.x_next), axis=-1)))
            e = jnp.abs(pred.mean - test.x_next)  # the one-step error of each entry, q (rad) and q̇ (rad/s)
            row = {"model": name, "seed": seed, "tip_err_mm": 1e3 * err,
                   "q_err_mrad": 1e3 * float(jnp.mean(e[:, :2])), "qd_err_mrad_s": 1e3 * float(jnp.mean(e[:, 2:])),
                   "nll_gaussian": gaussian_nll(pred, test, coding),
                   **{f"lesion_{k}": v for k, v in tl.lesion_contrast(f, setup, k_eval).items()
                      if k in ("ratio", "inside", "outside")}, **extra}
            rows.append(row)
            print(benchtools.table([row], TWO_LINK_COLUMNS).splitlines()[-1], flush=True)

        for name in names:
            model_kw, fit_kw = TWO_LINK_VARIANTS[name]
            enc = model_kw.get("encoding")
            if isinstance(enc, dict) and enc["config"].get("basis", "none") != "none":  # W fitted to these data
                model_kw = {**model_kw, "encoding": tl.ArmEncoding.fitted(data, **enc["config"])}
            model = EMDN(4, 2, **model_kw)
            if args.quick:
                model = dataclasses.replace(model, hidden=(8,))
            if fit_kw == "ACCURATE_FIT" or isinstance(fit_kw, dict) and fit_kw.get("base") == "ACCURATE_FIT":
                fit_kw = {**tl.ACCURATE_FIT, **{k: v for k, v in (fit_kw if isinstance(fit_kw, dict) else {}).items()
                                                if k != "base"}}
            config = setup.fit_config() if fit_kw is None else FitConfig(**fit_kw, progress=False)
            t0 = time.perf_counter()
            params, history = fit(model, data, k_fit, config)
            fit_s = time.perf_counter() - t0
            add(f"E-MDN {name}", jax.jit(model.bind(params)), epochs=history["epochs"], fit_s=fit_s,
                model_args=model.config_dict(),
                fit_args=dataclasses.asdict(config))
        if not (args.quick or args.no_gp):
            t0 = time.perf_counter()
            state, _ = fit_dynamics(GP(4, 2), data, jax.random.PRNGKey(seed), steps=200, max_points=500,
                                    progress=False)
            fit_s = time.perf_counter() - t0
            gp = as_forward_model(state)
            add("GP (500 points, 200 steps)", lambda x, u: gp(jnp.asarray(x), jnp.asarray(u)), fit_s=fit_s)
    print(benchtools.table(rows, TWO_LINK_COLUMNS), flush=True)
    benchtools.write("push_accuracy_two_link", args.out, {"quick": args.quick, "system": "two-link",
                                                          "n_data": setup.n_data, "rows": rows})
    return 0


def main(argv=None) -> int:
    p = benchtools.parser(__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=2500, help="training pushes")
    p.add_argument("--epochs", type=int, default=400, help="FitConfig.max_epochs (the push experiments' cap)")
    p.add_argument("--seeds", type=int, default=None,
                   help="fit keys of the push experiments' E-MDN (default 3); two-link: data seeds (default 1)")
    p.add_argument("--system", choices=["push", "two-link"], default="push")
    p.add_argument("--first-seed", type=int, default=0, help="two-link: the first data seed")
    p.add_argument("--no-gp", action="store_true", help="two-link: leave the GP's row out (104 s on 2 cores)")
    p.add_argument("--variants", nargs="+", default=["e300", "experiment"],
                   help=f"two-link rows: {', '.join(TWO_LINK_VARIANTS)}")
    args = p.parse_args(argv)
    if args.system == "two-link":
        args.seeds = 1 if args.seeds is None else args.seeds
        return two_link(args)
    args.seeds = 3 if args.seeds is None else args.seeds

    import dataclasses

    import jax
    import jax.numpy as jnp
    import numpy as np

    from dynamics.emdn import EMDN
    from dynamics.gp import GP, as_forward_model
    from sims.push import PushConfig, PushEncoding, PushWorld, batched_step, collect
    from train.fitting.emdn import FitConfig, fit
    from train.experiments.push_scenario import push_emdn
    from train.fitting.gp import fit_dynamics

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
