"""E-MDN where-data-is-missing uncertainty on any state size: epistemic σ inside a lesion over outside it.

A synthetic d-dimensional system (d = 3, 4, 6 by default): states uniform in the cube [−1, 1]^d less a
*lesion*, the ball around the origin that holds `--lesion-fraction` (10 %) of the cube's volume, actions
uniform in [−1, 1]; x' = x + 0.1·tanh(A x + B u) + 0.005·ε with a fixed random A (d × d), B (1 × d). For
each prior basis asked for, `EMDN(d, 1, prior_basis=...)` (all other arguments the defaults) is fitted on
`--n` transitions with `FitConfig(max_epochs=--epochs)`, and scored by the mean epistemic σ = √(Σ_i
epistemic_i) at states uniform in the lesion (random actions) over the mean at held-out states of the
training distribution ("ratio"; "ratio_core": at states in the ball of half the radius, which in
6-D holds 1/64 of the lesion's volume — most of a 6-D ball lies near its surface; "ratio_deep": at states
deeper in the lesion than the data's mean nearest-neighbour distance). `--push` adds the push world (2500 MJX pushes around a circle r = 1.5 m at (5, 5),
`EMDN(3, 1, components=3, angle_dims=(2,))`, the README's `train.viz.report.lesion_contrast` on a 50 × 50 map).
`--two-link` adds the two-link arm of `train.experiments.two_link` (its 4000 lesioned transitions and fit for
each seed, `EMDN(4, 2, prior_basis=...)`, 300 epochs; `two_link.lesion_contrast` and the held-out one-step
end-effector error `two_link.one_step_error`, as its H1 result reports them).

    python benchmarks/emdn_lesion.py [--quick] [--dims 3 4 6] [--bases auto spline2 fourier none]
                                     [--centres 1024] [--widths 0.35] [--seeds 2] [--push] [--two-link]
                                     [--out results.json]

Basis names: "auto" (the default: spline for ≤ 2 prior dims, additive beyond), "rbf", "additive" (rbf plus a
spline over the pair of dims whose data leave a hole), "spline" (all prior dims, `--spline-nodes` per dim),
"spline2" (the spline over the first two dims only), "fourier", "none".
"""

from __future__ import annotations

import math
import statistics
import sys
import time
from pathlib import Path

# Run as a script, this folder would head sys.path and shadow packages of the same name.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

from train import benchtools  # noqa: E402


def ball_radius(d: int, fraction: float) -> float:
    """Radius of the ball around the origin that holds `fraction` of the cube [−1, 1]^d's volume."""
    unit_ball = math.pi ** (d / 2) / math.gamma(d / 2 + 1)
    return 2.0 * (fraction / unit_ball) ** (1.0 / d)


def lesioned_system(d: int, n: int, seed: int, fraction: float = 0.1):
    """(x, u, x_next) float32 arrays (n, d), (n, 1), (n, d) of the synthetic system, none in the lesion ball."""
    import numpy as np

    rng = np.random.default_rng(1000 + d)  # the system (A, B) depends on d only
    A, B = rng.normal(size=(d, d)) / math.sqrt(d), rng.normal(size=(1, d))
    rng = np.random.default_rng(seed)
    r = ball_radius(d, fraction)
    x = np.zeros((0, d))
    while len(x) < n:
        c = rng.uniform(-1, 1, (2 * n, d))
        x = np.concatenate([x, c[np.linalg.norm(c, axis=1) > r]])
    x = x[:n]
    u = rng.uniform(-1, 1, (n, 1))
    xn = x + 0.1 * np.tanh(x @ A + u @ B) + 0.005 * rng.normal(size=x.shape)
    return tuple(a.astype(np.float32) for a in (x, u, xn))


def inside_states(d: int, n: int, seed: int, fraction: float = 0.1, shrink: float = 1.0):
    """n states uniform in the lesion ball (radius × shrink) ∩ cube, float32 (n, d)."""
    import numpy as np

    rng = np.random.default_rng(seed)
    r = shrink * ball_radius(d, fraction)
    x = np.zeros((0, d))
    while len(x) < n:
        c = rng.uniform(-1, 1, (4 * n, d))
        x = np.concatenate([x, c[np.linalg.norm(c, axis=1) <= r]])
    return x[:n].astype(np.float32)


def data_spacing(x) -> float:
    """Mean distance from each row of x (n, d) to its nearest other row."""
    import numpy as np
    from scipy.spatial import cKDTree

    return float(np.mean(cKDTree(x).query(x, k=2)[0][:, 1]))


def epistemic_ratio(forward, x_in, x_out, seed: int = 0) -> dict:
    """Mean epistemic σ = √(Σ_i epistemic_i) of `forward` at x_in over at x_out (random actions in [−1, 1])."""
    import jax.numpy as jnp
    import numpy as np

    rng = np.random.default_rng(seed)

    def score(x):
        u = rng.uniform(-1, 1, (len(x), 1)).astype(np.float32)
        return float(np.mean(np.sqrt(np.sum(np.asarray(forward(jnp.asarray(x), jnp.asarray(u)).epistemic), -1))))

    a, b = score(x_in), score(x_out)
    return {"inside": a, "outside": b, "ratio": a / b}


def _model(d: int, basis: str, centres: int, width: float, spline_nodes: int, hidden):
    from dynamics.emdn import EMDN

    kw = {} if hidden is None else {"hidden": hidden}
    if basis == "spline2":
        return EMDN(d, 1, prior_basis="spline", prior_dims=(0, 1), **kw)
    if basis == "spline":
        return EMDN(d, 1, prior_basis="spline", prior_nodes=spline_nodes, **kw)
    if basis in ("auto", "rbf", "additive"):
        return EMDN(d, 1, prior_basis=basis, rbf_centres=centres, rbf_width=width, **kw)
    return EMDN(d, 1, prior_basis=basis, **kw)


def _push(args, config, rows):
    import jax

    from dynamics.emdn import EMDN
    from sims.push import Circle, PushConfig, PushWorld, collect
    from train.fitting.emdn import fit
    from train.viz.report import lesion_contrast, uncertainty_map

    n = 300 if args.quick else 2500
    lesion = Circle((5.0, 5.0), 1.5)
    ds = collect(PushWorld(PushConfig()), jax.random.PRNGKey(0), n, lesions=(lesion,))
    hidden = (16,) if args.quick else (64, 64)
    variants = [("spline (default)", {})] + [(f"rbf J={j} w={w}", {"prior_basis": "rbf", "rbf_centres": j, "rbf_width": w})
                                             for j in args.centres for w in args.widths]
    for name, kw in variants:
        model = EMDN(3, 1, components=3, hidden=hidden, angle_dims=(2,), **kw)
        for seed in range(args.seeds):
            t0 = time.perf_counter()
            params, hist = fit(model, ds, jax.random.PRNGKey(1 + seed), config)
            fit_s = time.perf_counter() - t0
            # σ over all of (x, y, θ), as RESULTS.md measured it (the map's default is now the position's)
            c = lesion_contrast(uncertainty_map(model.bind(params), grid=(50, 50), dims=None), [lesion], "epistemic")
            rows.append({"system": "push", "basis": name, "seed": seed, "n": n, "epochs": hist["epochs"],
                         "fit_s": fit_s, "val_nll": min(hist["val_nll"]), **c})
            print(benchtools.table(rows[-1:], COLUMNS).splitlines()[-1], flush=True)


def _two_link(args, rows):
    import jax

    from dynamics.emdn import EMDN
    from train.fitting.emdn import FitConfig, fit
    from train.experiments import two_link as tl

    setup = tl.TwoLinkSetup(n_data=300 if args.quick else 4000, fit_epochs=3 if args.quick else 300)
    for seed in range(args.seeds):
        key = jax.random.key(seed)  # as two_link.h1 splits its key: the same data, fit key and scores
        k_data, k_fit = jax.random.split(jax.random.fold_in(key, 0))
        k_eval = jax.random.fold_in(key, 3)
        world = tl.two_link.two_link_world()
        data = tl.collect_data(setup, k_data, world)
        for basis in args.bases:
            model = EMDN(4, 2, prior_basis="spline", prior_dims=(0, 1)) if basis == "spline2" else \
                EMDN(4, 2, prior_basis=basis)
            t0 = time.perf_counter()
            params, hist = fit(model, data, k_fit, FitConfig(max_epochs=setup.fit_epochs, progress=False))
            fit_s = time.perf_counter() - t0
            f = jax.jit(model.bind(params))
            c = tl.lesion_contrast(f, setup, k_eval)
            err = tl.one_step_error(f, world, setup, jax.random.fold_in(k_eval, 1))
            rows.append({"system": "two-link", "basis": f"{basis} ({model.prior_basis})", "seed": seed,
                         "n": setup.n_data, "epochs": hist["epochs"], "fit_s": fit_s, "val_nll": min(hist["val_nll"]),
                         "inside": c["inside"], "outside": c["outside"], "ratio": c["ratio"],
                         "tip_error_mm": 1e3 * err["tip_error_m"]})
            print(benchtools.table(rows[-1:], COLUMNS).splitlines()[-1], flush=True)


COLUMNS = ["system", "basis", "seed", "n", "epochs", "fit_s", "val_nll", "inside", "outside", "ratio", "ratio_core",
           "ratio_deep", "tip_error_mm"]


def main(argv=None) -> int:
    p = benchtools.parser(__doc__.splitlines()[0])
    p.add_argument("--dims", type=int, nargs="*", default=[3, 4, 6])
    p.add_argument("--bases", nargs="+", default=["auto"])
    p.add_argument("--centres", type=int, nargs="+", default=None, help="rbf_centres values (default: EMDN's)")
    p.add_argument("--widths", type=float, nargs="+", default=None, help="rbf_width values (default: EMDN's)")
    p.add_argument("--spline-nodes", type=int, default=12, help="prior_nodes of the all-dims 'spline' basis")
    p.add_argument("--n", type=int, default=2500, help="training transitions per system")
    p.add_argument("--epochs", type=int, default=1000, help="FitConfig.max_epochs (early stopping as by default)")
    p.add_argument("--seeds", type=int, default=1)
    p.add_argument("--lesion-fraction", type=float, default=0.1)
    p.add_argument("--push", action="store_true", help="also the push world (spline default vs the rbf variants)")
    p.add_argument("--two-link", action="store_true", help="also the two-link arm (each --bases entry, --seeds seeds)")
    args = p.parse_args(argv)

    import jax

    from dynamics.emdn import EMDN
    from train.fitting.emdn import FitConfig, fit

    args.centres = args.centres or [EMDN.rbf_centres]  # the dataclass defaults
    args.widths = args.widths or [EMDN.rbf_width]
    n = 200 if args.quick else args.n
    config = FitConfig(max_epochs=3 if args.quick else args.epochs, progress=False)
    hidden = (8,) if args.quick else None
    dims = [3] if args.quick else args.dims
    if args.quick:
        args.centres, args.bases = [64], ["auto"]
    rows = []
    print("  ".join(COLUMNS), flush=True)
    for d in dims:
        x, u, xn = lesioned_system(d, n + 1000, seed=0, fraction=args.lesion_fraction)
        ds = type("Data", (), {"x": x[:n], "u": u[:n], "x_next": xn[:n]})
        x_in = inside_states(d, 1000, seed=1, fraction=args.lesion_fraction)
        x_core = inside_states(d, 1000, seed=1, fraction=args.lesion_fraction, shrink=0.5)
        spacing = data_spacing(x[:n])
        r = ball_radius(d, args.lesion_fraction)
        x_deep = inside_states(d, 1000, seed=1, fraction=args.lesion_fraction, shrink=max(1.0 - spacing / r, 0.05))
        print(f"{d}-D: lesion radius {r:.3f}, data spacing {spacing:.3f} (mean nearest-neighbour distance)", flush=True)
        for basis in args.bases:
            variants = [(j, w) for j in args.centres for w in args.widths] if basis in ("auto", "rbf") else [(0, 0.0)]
            for j, w in variants:
                model = _model(d, basis, j or EMDN.rbf_centres, w or EMDN.rbf_width, args.spline_nodes, hidden)
                name = basis + (f" ({model.prior_basis} J={j} w={w})" if basis in ("auto", "rbf") else "")
                for seed in range(1 if args.quick else args.seeds):
                    t0 = time.perf_counter()
                    params, hist = fit(model, ds, jax.random.PRNGKey(seed), config)
                    fit_s = time.perf_counter() - t0
                    c = epistemic_ratio(model.bind(params), x_in, x[n:], seed=2)
                    c["ratio_core"] = epistemic_ratio(model.bind(params), x_core, x[n:], seed=2)["ratio"]
                    c["ratio_deep"] = epistemic_ratio(model.bind(params), x_deep, x[n:], seed=2)["ratio"]
                    rows.append({"system": f"{d}-D", "basis": name, "seed": seed, "n": n, "epochs": hist["epochs"],
                                 "fit_s": fit_s, "val_nll": min(hist["val_nll"]), **c})
                    print(benchtools.table(rows[-1:], COLUMNS).splitlines()[-1], flush=True)
    if args.push:
        _push(args, config, rows)
    if args.two_link:
        _two_link(args, rows)
    print(benchtools.table(rows, COLUMNS))
    summary = {}
    for r in rows:
        summary.setdefault(f"{r['system']} {r['basis']}", []).append(r["ratio"])
    for k, v in summary.items():
        print(f"{k}: ratio median {statistics.median(v):.2f} (min {min(v):.2f}, n {len(v)})")
    path = benchtools.write("emdn_lesion", args.out, {"quick": args.quick, "lesion_fraction": args.lesion_fraction,
                                                      "rows": rows})
    print(f"-> {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
