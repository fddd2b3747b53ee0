"""Where an MPPI decision's GPU time goes: a `jax.profiler` trace of `--calls` decisions (K = 1024, T = 20, 5
iterations, the models of `benchmarks/mppi.py`), read back with `jax.profiler.ProfileData`, kernels grouped by
name with their count and summed device time per decision. Issue 27, goal 1: which kernels of the E-MDN's
≈ 0.6 ms iteration cost the time, and how much of a step is the gap between launches.

    python benchmarks/_kernel_trace.py [--model emdn mlp] [--unroll 1 4] [--fused 16] [--samples 1024] [--calls 20]
                                       [--top 25] [--out F.json]
"""

from __future__ import annotations

import argparse
import collections
import glob
import json
import sys
import tempfile
from pathlib import Path

sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

import importlib.util  # noqa: E402

_spec = importlib.util.spec_from_file_location("mppi_bench", Path(__file__).with_name("mppi.py"))
mppi_bench = importlib.util.module_from_spec(_spec)  # benchmarks/mppi.py: its models (the name mppi is the package's)
_spec.loader.exec_module(mppi_bench)


def device_events(trace_dir: str):
    """[(name, duration ns, start ns)] of the GPU planes' kernel events in the trace under trace_dir."""
    files = glob.glob(f"{trace_dir}/**/*.xplane.pb", recursive=True)
    if not files:
        raise SystemExit(f"no .xplane.pb under {trace_dir}")
    data = jax.profiler.ProfileData.from_file(files[0])
    out = []
    if not any(p.name.startswith("/device:GPU") for p in data.planes):
        print("no GPU plane; planes:", [p.name for p in data.planes])
    for plane in data.planes:
        if not plane.name.startswith("/device:GPU"):
            continue
        for line in plane.lines:
            if "stream" not in line.name.lower() and "kernel" not in line.name.lower():
                continue
            for ev in line.events:
                out.append((ev.name, ev.duration_ns, ev.start_ns))
    return out


def trace_one(name: str, K: int, calls: int, top: int, unroll: int = 1, fused: int | None = None) -> dict:
    from mppi.mppi import MPPI, MPPIConfig
    from mppi.task import QuadraticTask

    if fused is not None:
        model, name = mppi_bench.mlp_fused(jax.random.key(0), fused), f"mlp-fused/b{fused}"
    else:
        model = mppi_bench.mlp_ensemble(jax.random.key(0)) if name == "mlp" else mppi_bench.emdn_model(jax.random.key(0))
    task = QuadraticTask(state_dim=3, action_dim=1, u_min=(0.0,), u_max=(1.0,), u_init=(0.5,), angle_dims=(2,),
                         q=(1.0, 1.0, 0.1), r=(0.17,), gamma=115.0)
    planner = MPPI(model, task, MPPIConfig(samples=K, horizon=20, iterations=5, temperature=1.0, adapt=0.1,
                                           noise_std=0.2, unroll=unroll))
    state = planner.init(jax.random.key(1), goal=jnp.array([6.5, 0.5, 0.0], jnp.float32))
    x0, params = jnp.array([2.0, 5.0, 0.3], jnp.float32), planner.default_params()
    exe = jax.jit(planner.step_pure).lower(state, x0, params).compile()
    for _ in range(3):
        jax.block_until_ready(exe(state, x0, params))
    with tempfile.TemporaryDirectory() as d:
        with jax.profiler.trace(d):
            for _ in range(calls):
                jax.block_until_ready(exe(state, x0, params))
        events = device_events(d)
    by = collections.defaultdict(lambda: [0, 0])
    for n, dur, _ in events:
        by[n][0] += 1
        by[n][1] += dur
    busy = sum(d for _, d, _ in events)
    span = (max(s + d for _, d, s in events) - min(s for _, _, s in events)) if events else 0
    rows = sorted(({"kernel": n[:90], "per_decision": c / calls, "us_per_decision": t / calls / 1e3}
                   for n, (c, t) in by.items()), key=lambda r: -r["us_per_decision"])
    res = {"model": name, "unroll": unroll, "K": K, "calls": calls, "kernels_per_decision": len(events) / calls,
           "busy_us_per_decision": busy / calls / 1e3, "span_us_per_decision": span / calls / 1e3,
           "kernels": rows[:top]}
    print(f"== {name} K={K} unroll {unroll}: {res['kernels_per_decision']:.0f} kernels a decision, GPU busy "
          f"{res['busy_us_per_decision']:.0f} us of a {res['span_us_per_decision']:.0f} us span per decision")
    for r in rows[:top]:
        print(f"  {r['us_per_decision']:8.1f} us  {r['per_decision']:6.1f}x  {r['kernel']}")
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", nargs="+", default=["emdn", "mlp"], choices=["emdn", "mlp"])
    ap.add_argument("--samples", type=int, default=1024)
    ap.add_argument("--calls", type=int, default=20)
    ap.add_argument("--top", type=int, default=25)
    ap.add_argument("--unroll", nargs="+", type=int, default=[1], help="horizon scan unroll factors (a trace each)")
    ap.add_argument("--fused", nargs="*", type=int, default=[], metavar="BLOCK",
                    help="also trace the mlp as dynamics.fused.TanhEnsemble at these block sizes (GPU only)")
    ap.add_argument("--out")
    a = ap.parse_args(argv)
    res = [trace_one(m, a.samples, a.calls, a.top, unroll=u) for m in a.model for u in a.unroll]
    res += [trace_one("mlp", a.samples, a.calls, a.top, fused=b) for b in a.fused]
    if a.out:
        Path(a.out).write_text(json.dumps({"device": str(jax.devices()[0]), "rows": res}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
