"""Benchmark: ms per MPPI iteration and per push decision at K ∈ {256, 1024, 4096, 16384}, T = 20.

The model is a stand-in for the E-MDN of issue 3 with the same cost per call: an ensemble of 5 tanh MLPs
(4 → 64 → 64 → 6, weights stacked on a leading member axis, evaluated with einsum), whose outputs are a
pose change and a log-variance per member; the Prediction is the ensemble mean, the eq. 3.5 variance and
the variance of the members' means as epistemic part. Cost: the thesis's eq. 3.11/3.12 with γ > 0.

`python -m benchmarks.mppi [--quick] [--out PATH] [--repeats N] [--samples 256,1024]` prints a table and
writes JSON (machine, versions, date; per K: compile time, median and IQR over repeats of one iteration
and of one decision of `--iterations` iterations, and the FLOP estimate per iteration).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import sys
import time

import numpy as np

MEMBERS, HIDDEN, IN_DIM, OUT_DIM = 5, 64, 4, 6


def stand_in_ensemble(key, members: int = MEMBERS, hidden: int = HIDDEN):
    """(model(x (3,), u (1,)) -> Prediction, params) of a random (64, 64) tanh MLP ensemble."""
    import jax
    import jax.numpy as jnp

    from dynamics.protocol import Prediction

    ks = jax.random.split(key, 3)

    def dense(k, n_in, n_out):
        return jax.random.normal(k, (members, n_in, n_out), jnp.float32) / np.sqrt(n_in), jnp.zeros((members, n_out), jnp.float32)

    W1, b1 = dense(ks[0], IN_DIM, hidden)
    W2, b2 = dense(ks[1], hidden, hidden)
    W3, b3 = dense(ks[2], hidden, OUT_DIM)

    def model(x, u):
        h = jnp.concatenate([x, u], axis=-1)
        h = jnp.tanh(jnp.einsum("...i,mij->...mj", h, W1) + b1)
        h = jnp.tanh(jnp.einsum("...mi,mij->...mj", h, W2) + b2)
        out = jnp.einsum("...mi,mij->...mj", h, W3) + b3
        mu = x[..., None, :] + 0.1 * out[..., :3]  # (..., M, 3)
        var_m = jnp.exp(jnp.clip(out[..., 3:], -10.0, 2.0)) * 1e-3
        mean = jnp.mean(mu, axis=-2)
        epi = jnp.var(mu, axis=-2)
        var = jnp.mean(var_m + mu**2, axis=-2) - mean**2
        return Prediction(mean, jnp.maximum(var, epi), epi)

    return model


def flops_per_iteration(K: int, T: int, members: int = MEMBERS, hidden: int = HIDDEN) -> float:
    """Multiply-adds ×2 of the ensemble's matmuls over K samples and T steps (the dominant term)."""
    macs = members * (IN_DIM * hidden + hidden * hidden + hidden * OUT_DIM)
    return 2.0 * macs * K * T


def _timeit(fn, repeats: int) -> list[float]:
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def bench_one(K: int, T: int, iterations: int, repeats: int, unroll: int = 1) -> dict:
    import jax
    import jax.numpy as jnp

    from mppi.costs import push_cost
    from mppi.mppi import MPPI, MPPIConfig

    model = stand_in_ensemble(jax.random.key(0))
    goal = jnp.array([6.5, 0.5, 0.0], jnp.float32)
    x0 = jnp.array([2.0, 5.0, 0.3], jnp.float32)
    res = {"samples": K, "horizon": T, "iterations": iterations, "unroll": unroll,
           "gflop_per_iteration": flops_per_iteration(K, T) / 1e9}
    for label, P in (("iteration", 1), ("decision", iterations)):
        cfg = MPPIConfig(samples=K, horizon=T, iterations=P, temperature=1.0, adapt=0.1, noise_std=0.2,
                         q=(1.0, 1.0, 0.1), r=(0.17,), gamma=115.0, unroll=unroll)
        planner = MPPI(model, *push_cost(), config=cfg)
        state = planner.init(jax.random.key(1), goal=goal)
        params = planner.default_params()
        step = jax.jit(planner.step_pure)
        t0 = time.perf_counter()
        exe = step.lower(state, x0, params).compile()
        res[f"{label}_compile_s"] = time.perf_counter() - t0
        jax.block_until_ready(exe(state, x0, params))  # warm-up
        times = _timeit(lambda: jax.block_until_ready(exe(state, x0, params)), repeats)
        ms = np.asarray(times) * 1e3
        res[f"{label}_ms_median"] = float(np.median(ms))
        res[f"{label}_ms_iqr"] = [float(np.percentile(ms, 25)), float(np.percentile(ms, 75))]
        res[f"{label}_ms_min"] = float(ms.min())
    res["ms_per_iteration_in_decision"] = res["decision_ms_median"] / iterations
    res["gflops_achieved"] = res["gflop_per_iteration"] / (res["ms_per_iteration_in_decision"] / 1e3)
    return res


def machine() -> dict:
    import jax

    info = {"platform": platform.platform(), "processor": platform.processor(), "python": sys.version.split()[0],
            "cpu_count": os.cpu_count(), "jax": jax.__version__, "devices": [str(d) for d in jax.devices()],
            "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")}
    try:
        info["loadavg_1min"] = os.getloadavg()[0]
    except OSError:
        pass
    try:
        import jaxlib

        info["jaxlib"] = jaxlib.__version__
    except Exception:  # pragma: no cover
        pass
    return info


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="tiny sizes (CI smoke test)")
    ap.add_argument("--out", default=None, help="JSON output path")
    ap.add_argument("--repeats", type=int, default=None)
    ap.add_argument("--samples", default=None, help="comma-separated K values")
    ap.add_argument("--horizon", type=int, default=20)
    ap.add_argument("--iterations", type=int, default=8, help="iterations per decision")
    ap.add_argument("--unroll", type=int, default=1)
    args = ap.parse_args(argv)
    if args.quick:
        Ks, T, repeats, P = [64], 5, 3, 2
    else:
        Ks = [256, 1024, 4096, 16384]
        T, repeats, P = args.horizon, 15, args.iterations
    if args.samples:
        Ks = [int(k) for k in args.samples.split(",")]
    if args.repeats:
        repeats = args.repeats
    rows = []
    print(f"{'K':>6} {'T':>3} {'ms/iter (1-it step)':>20} {'ms/iter (in decision)':>22} {'ms/decision':>12} "
          f"{'P':>3} {'GFLOP/s':>8} {'compile s':>9}")
    for K in Ks:
        r = bench_one(K, T, P, repeats if K < 16384 else max(3, repeats // 3), args.unroll)
        rows.append(r)
        print(f"{K:>6} {T:>3} {r['iteration_ms_median']:>20.2f} {r['ms_per_iteration_in_decision']:>22.2f} "
              f"{r['decision_ms_median']:>12.2f} {P:>3} {r['gflops_achieved']:>8.1f} {r['decision_compile_s']:>9.1f}")
    result = {"benchmark": "mppi", "machine": machine(), "model": f"{MEMBERS} x ({HIDDEN}, {HIDDEN}) tanh MLP ensemble (stand-in E-MDN)",
              "results": rows}
    if args.out:
        from pathlib import Path

        path = Path(args.out)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(json.dumps(result, indent=2))
        os.replace(tmp, path)
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
