"""Model zoo: every forward model on every zoo system, with its defaults, on the same data (issue 25).

Systems: `sims.zoo.SYSTEMS` (pendulum, acrobot, two-link and three-link arms, the push world with its raw
action and with `PushEncoding`, a 5-link chain), each with `--n` random transitions outside its lesion to fit
on and `--n-test` held out from the same distribution (`sims.zoo.zoo_data`).

Models, each as a user would build it:
- "emdn": `EMDN(dx, du, angle_dims=..., encoding=...)` with `train.fitting.emdn.FitConfig()`'s defaults;
- "emdn-legacy": the same with the settings before issue 25 (`dynamics.emdn.LEGACY`, `train.fitting.emdn.LEGACY_FIT`),
  the "before" of the defaults;
- "gp": `GP(dx, du, angle_dims=..., encoding=...)`, `train.fitting.gp.fit_dynamics` (500 points, 200 steps);
- "pets": mbrl-lib's PETS ensemble and trainer written in JAX (`benchmarks/pets.py`; 5 × 4 × 200 SiLU,
  learned log-variance bounds, Adam 1e-3, batch 32, a bootstrap per member, early stopping on validation MSE),
  on the default coding's features (an encoding is fmplan's, not mbrl-lib's);
- "knn": the mean change of the 10 nearest training inputs (normalised default-coding features), their
  spread as its variance; it has no epistemic part.

Columns:
- err: mean one-step error |x̂' − x'| over the held-out set, in the system's error dims (all state entries; the
  push world's position, m), angle entries wrapped;
- nll: Gaussian NLL of the held-out change Δ under the `Prediction` (mean, var), all state entries, nats;
- open_loop: the error after `--horizon` (20) steps of the mean prediction fed back, from true starts outside
  the lesion under the true random actions (`sims.zoo.rollout_data`), error dims as err;
- ratio: the lesion ratio, mean epistemic σ inside the lesion / outside it (`sims.zoo.lesion_probes`), σ of a
  state = √(mean over the error dims of epistemic_d / Var_train(Δ_d)), so entries of any unit count alike;
- fit_s: seconds of the fit, compilation included (what a user waits).

    python benchmarks/model_zoo.py [--systems pendulum acrobot ...] [--models emdn gp pets knn] [--seeds 1]
        [--n 2000] [--n-test 500] [--quick] [--out results.json]

`--quick` (the CI smoke): the pendulum, 200 transitions, E-MDN at 3 epochs and hidden (8,), and 10-NN.
"""

from __future__ import annotations

import importlib.util
import sys
import time
from pathlib import Path

# Run as a script, this folder would head sys.path and shadow packages of the same name.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

from train import benchtools  # noqa: E402

COLUMNS = ["system", "model", "seed", "err", "nll", "open_loop", "ratio", "epochs", "fit_s"]
MODELS = ("emdn", "emdn-legacy", "gp", "pets", "knn")
ERROR_DIMS = {"push_raw": (0, 1), "push_encoded": (0, 1)}
"""Per system, the state entries of err, open_loop and ratio (default: all): the push world's position."""


def _pets():
    """benchmarks/pets.py as a module (this folder is no package)."""
    spec = importlib.util.spec_from_file_location("fmplan_bench_pets", Path(__file__).with_name("pets.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def knn_model(train, coding, k: int = 10):
    """A k-nearest-neighbour forward model: (x, u) -> Prediction with the mean and variance of the k nearest
    training changes (features normalised by the training data); epistemic zeros."""
    import jax
    import jax.numpy as jnp

    from dynamics.encoding import Normaliser
    from dynamics.protocol import Prediction

    z = coding.features(train.x, train.u)
    norm = Normaliser.fit(z)
    zt, dt = norm.apply(z), coding.delta(train.x, train.x_next)

    @jax.jit
    def forward(x, u):
        q = norm.apply(coding.features(x, u))
        d2 = jnp.sum(q**2, -1, keepdims=True) - 2 * q @ zt.T + jnp.sum(zt**2, -1)
        idx = jax.lax.top_k(-d2, k)[1]
        nb = dt[idx]  # (..., k, dx)
        mean = jnp.mean(nb, -2)
        return Prediction(coding.compose(x, mean), jnp.var(nb, -2) + 1e-12, jnp.zeros_like(mean))

    return forward


def fit_model(name: str, zsys, train, key, quick: bool):
    """Fit model `name` on `train` -> (forward (x, u) -> Prediction, epochs or None, seconds)."""
    import jax

    from dynamics import EMDN, GP
    from dynamics.emdn import LEGACY
    from dynamics.encoding import StateCoding
    from train.fitting.emdn import LEGACY_FIT, FitConfig, fit
    from train.fitting.gp import fit_dynamics

    dx, du = zsys.state_dim, zsys.action_dim
    t0 = time.perf_counter()
    epochs = None
    if name in ("emdn", "emdn-legacy"):
        legacy = name == "emdn-legacy"
        kw = {**(LEGACY if legacy else {}), **({"hidden": (8,)} if quick else {})}
        fit_kw = {**(LEGACY_FIT if legacy else {}), **({"max_epochs": 3} if quick else {})}
        model = EMDN(dx, du, angle_dims=zsys.angle_dims, encoding=zsys.encoding, **kw)
        params, hist = fit(model, train, key, FitConfig(progress=False, **fit_kw))
        forward, epochs = model.bind(params), hist["epochs"]
    elif name == "gp":
        model = GP(dx, du, angle_dims=zsys.angle_dims, encoding=zsys.encoding)
        state, _ = fit_dynamics(model, train, key, steps=5 if quick else 200, progress=False)
        forward = model.bind(state)
    elif name == "pets":
        pets = _pets()
        config = pets.PETSConfig(hidden=(8,), max_epochs=3) if quick else pets.PETSConfig()
        forward, hist = pets.fit_pets(train.x, train.u, train.x_next, key, config, angle_dims=zsys.angle_dims)
        epochs = hist["epochs"]
    elif name == "knn":
        forward = knn_model(train, StateCoding(dx, du, zsys.angle_dims))
    else:
        raise ValueError(f"model must be one of {MODELS}, got {name!r}")
    jax.block_until_ready(forward(train.x[:2], train.u[:2]).mean)
    return forward, epochs, time.perf_counter() - t0


def evaluate(forward, zsys, train, test, probes, rollouts) -> dict:
    """err, nll, open_loop and ratio (module docstring) of `forward` on one system's held-out data."""
    import jax.numpy as jnp
    import numpy as np

    from dynamics.encoding import StateCoding

    coding = StateCoding(zsys.state_dim, zsys.action_dim, zsys.angle_dims)
    dims = list(ERROR_DIMS.get(zsys.name, range(zsys.state_dim)))
    pred = forward(test.x, test.u)
    z = coding.delta(pred.mean, test.x_next)  # x' − x̂', angles wrapped
    err = float(jnp.mean(jnp.linalg.norm(z[:, dims], axis=-1)))
    nll = float(jnp.mean(0.5 * jnp.sum(z**2 / pred.var + jnp.log(2 * np.pi * pred.var), -1)))
    xs, us = rollouts
    x = xs[:, 0]
    for t in range(us.shape[1]):
        x = forward(x, us[:, t]).mean
    open_loop = float(jnp.mean(jnp.linalg.norm(coding.delta(x, xs[:, -1])[:, dims], axis=-1)))
    scale = jnp.var(coding.delta(train.x, train.x_next), axis=0)[jnp.asarray(dims)]
    sigma = lambda p: jnp.mean(jnp.sqrt(jnp.mean(p.epistemic[:, dims] / scale, -1)))  # noqa: E731
    x_in, u_in, x_out, u_out = probes
    inside, outside = float(sigma(forward(x_in, u_in))), float(sigma(forward(x_out, u_out)))
    ratio = inside / outside if outside > 0 else None
    return {"err": err, "nll": nll, "open_loop": open_loop, "ratio": ratio, "sigma_in": inside, "sigma_out": outside}


def main(argv=None) -> int:
    p = benchtools.parser(__doc__.splitlines()[0])
    p.add_argument("--systems", nargs="+", default=None, help="sims.zoo.SYSTEMS names (default: all)")
    p.add_argument("--models", nargs="+", default=list(MODELS), choices=MODELS)
    p.add_argument("--seeds", type=int, default=1, help="fit keys 0..seeds-1 (the data are key 0's)")
    p.add_argument("--n", type=int, default=2000, help="training transitions per system")
    p.add_argument("--n-test", type=int, default=500, help="held-out transitions per system")
    p.add_argument("--horizon", type=int, default=20, help="steps of the open-loop error")
    args = p.parse_args(argv)
    for name in ("seeds", "n", "n_test", "horizon"):
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be >= 1")

    import jax

    from sims import zoo

    systems = args.systems or list(zoo.SYSTEMS)
    bad = [s for s in systems if s not in zoo.SYSTEMS]
    if bad:
        p.error(f"unknown system(s) {bad}; choose from {list(zoo.SYSTEMS)}")
    models, n, n_test, seeds = args.models, args.n, args.n_test, args.seeds
    if args.quick:
        systems, models, n, n_test, seeds = ["pendulum"], ["emdn", "knn"], 200, 50, 1
    rows = []
    print("  ".join(COLUMNS), flush=True)
    for name in systems:
        zsys = zoo.system(name)
        train, test = zoo.zoo_data(zsys, jax.random.key(0), n, n_test)
        probes = zoo.lesion_probes(zsys, jax.random.key(1), 50 if args.quick else 1000)
        rollouts = zoo.rollout_data(zsys, jax.random.key(2), 20 if args.quick else 200, args.horizon)
        for model in models:
            for seed in range(1 if model == "knn" else seeds):
                forward, epochs, fit_s = fit_model(model, zsys, train, jax.random.key(100 + seed), args.quick)
                row = {"system": name, "model": model, "seed": seed, "epochs": epochs, "fit_s": fit_s, "n": n,
                       **evaluate(forward, zsys, train, test, probes, rollouts)}
                rows.append(row)
                print(benchtools.table(rows[-1:], COLUMNS).splitlines()[-1], flush=True)
    print(benchtools.table(rows, COLUMNS))
    path = benchtools.write("model_zoo", args.out, {"quick": args.quick, "n": n, "n_test": n_test,
                                                    "horizon": args.horizon, "rows": rows})
    print(f"-> {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
