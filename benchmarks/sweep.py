"""Benchmark: a planning-parameter sweep as one compiled call against the same configurations one by one.

The push sweep of `fmplan sweep push --param gamma=0:200:21 --episodes 64` (H1's problem, the E-MDN
planner, every configuration on the same episodes). Batched: `mppi.search.evaluate`, the P
configurations vmapped into one compiled call. One by one: the same per-configuration function jitted
alone, compiled once (γ is a traced argument, so no recompiles) and called P times — the most
favourable way to do separate runs; separate `fmplan` processes would also pay a compile and the
data + model setup each, both of which are reported. The two ways must give the same metrics up to
float rounding: closed-loop push episodes amplify rounding (a different reduction order in the
batched products) into the occasional different episode, so rates can differ by a few episodes; the
per-metric largest differences are printed and stored.

`--batched-only` skips the one-by-one runs (e.g. on a GPU lease, where only the batched time is wanted).

    python benchmarks/sweep.py [--quick] [--values 21] [--episodes 64] [--target push|impedance] [--batched-only]
                               [--out PATH]
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import numpy as np  # noqa: E402

from train import benchtools as _common  # noqa: E402


def main(argv=None) -> int:
    p = _common.parser(__doc__.splitlines()[0])
    p.add_argument("--values", type=int, default=None, help="configurations P (default 21; --quick 3)")
    p.add_argument("--episodes", type=int, default=None, help="episodes or trials per configuration (default 64)")
    p.add_argument("--target", choices=("push", "impedance"), default="push")
    p.add_argument("--batched-only", action="store_true", help="skip the one-by-one runs")
    args = p.parse_args(argv)

    import jax

    from mppi import search
    from train.experiments import sweeps as targets

    P = args.values or (3 if args.quick else 21)
    E = args.episodes or (2 if args.quick else 64)
    t0 = time.perf_counter()
    if args.target == "push":
        name, lo, hi = "gamma", 0.0, 200.0
        target = targets.push_target(E, quick=args.quick)
    else:
        name, lo, hi = "k_free", 100.0, 1000.0
        target = targets.impedance_target(E, quick=args.quick, steps=100 if args.quick else None)
    setup_s = time.perf_counter() - t0
    values = np.linspace(lo, hi, P).astype(np.float32)
    table = {name: values}

    metrics, timing = search.evaluate(target.fn, table, target.key)
    batched_row = {"way": f"batched: one call of {P} configurations", "compile_s": timing["compile_s"],
                   "run_s": timing["run_s"], "total_s": timing["compile_s"] + timing["run_s"]}
    if args.batched_only:
        print(_common.table([batched_row], ["way", "compile_s", "run_s", "total_s"]))
        print(f"{args.target}: {P} values of {name} x {E} episodes on {timing['devices']} device(s); setup "
              f"(data + model) {setup_s:.1f} s")
        path = _common.write("sweep", args.out, {
            "rows": [batched_row], "target": args.target, "param": name, "values": values.tolist(), "episodes": E,
            "setup_s": setup_s, "metrics": {k: np.asarray(v).tolist() for k, v in metrics.items()},
            "meta": target.meta, "quick": args.quick})
        print(f"-> {path}")
        return 0

    one = jax.jit(target.fn)
    t0 = time.perf_counter()
    compiled = one.lower({name: jax.numpy.float32(values[0])}, target.key).compile()
    one_compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    singles = [jax.block_until_ready(compiled({name: jax.numpy.float32(v)}, target.key)) for v in values]
    loop_s = time.perf_counter() - t0
    one_by_one = {k: np.asarray([s[k] for s in singles]) for k in metrics}
    diffs = {k: float(np.max(np.abs(one_by_one[k] - metrics[k]))) for k in metrics}
    diff = max(diffs.values())

    rows = [
        batched_row,
        {"way": f"one by one: {P} calls, one compile", "compile_s": one_compile_s, "run_s": loop_s,
         "total_s": one_compile_s + loop_s},
    ]
    speedup_run = loop_s / timing["run_s"]
    speedup_total = rows[1]["total_s"] / rows[0]["total_s"]
    print(_common.table(rows, ["way", "compile_s", "run_s", "total_s"]))
    print(f"{args.target}: {P} values of {name} x {E} episodes; setup (data + model) {setup_s:.1f} s")
    print(f"batching speed-up: {speedup_run:.2f}x on run time, {speedup_total:.2f}x with compilation")
    print("largest difference batched vs one by one, per metric: " + ", ".join(f"{k} {v:.3g}" for k, v in diffs.items()))
    path = _common.write("sweep", args.out, {
        "rows": rows, "target": args.target, "param": name, "values": values.tolist(), "episodes": E,
        "setup_s": setup_s, "speedup_run": speedup_run, "speedup_total": speedup_total, "max_abs_diff": diff,
        "max_abs_diff_per_metric": diffs, "metrics": {k: np.asarray(v).tolist() for k, v in metrics.items()},
        "metrics_one_by_one": {k: v.tolist() for k, v in one_by_one.items()}, "meta": target.meta, "quick": args.quick})
    print(f"-> {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
