"""Contact push world throughput: native `mujoco.rollout` on host threads against MJX, and how far they agree.

Both push the same random batch (starts uniform on the table, actions uniform) through
`sims.push_contact.PushContactWorld` (push 1 s + settle 1 s at dt = 5 ms: 400 physics steps a push):
`native_push` with 1 and all host threads, and `mjx_push` (one jit-compiled vmap, compile timed apart).
Agreement: the largest and median position and heading differences between the two on that batch.

    python benchmarks/push_contact.py [--quick] [--out results.json]

--quick (the test suite's smoke run): 8 pushes, native only (MJX's ~20-30 s compile is left to
tests/test_push_contact.py, which checks the two agree).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

# Run as a script, this folder would head sys.path and benchmarks/mppi.py would shadow the mppi package.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

from train import benchtools as _common  # noqa: E402


def main(argv=None) -> int:
    p = _common.parser(__doc__.splitlines()[0])
    p.add_argument("--sizes", type=int, nargs="+", default=None, help="batch sizes (default 64 256; --quick 8)")
    args = p.parse_args(argv)
    import jax
    import numpy as np

    from sims.push import PushConfig
    from sims.push_contact import CONTACT_FRICTION, PushContactWorld

    config = PushConfig(friction=CONTACT_FRICTION)
    sizes = args.sizes or ([8] if args.quick else [64, 256])
    threads = sorted({1, os.cpu_count() or 1})
    rows, agreement = [], []
    for n in sizes:
        rng = np.random.default_rng(n)
        x = np.concatenate([rng.uniform(1, 9, (n, 2)), rng.uniform(-np.pi, np.pi, (n, 1))], 1).astype(np.float32)
        u = rng.uniform(0, 1, (n, 1)).astype(np.float32)
        native = None
        for t in threads:
            world = PushContactWorld(config, threads=t)
            steps = world.push_steps + world.settle_steps
            r = _common.timed(lambda: world.native_push(x, u), args.repeats)
            native = world.native_push(x, u)
            rows.append({"backend": f"native, {t} thread(s)", "pushes": n, **r,
                         "pushes_per_s": n / r["median_s"], "steps_per_s": n * steps / r["median_s"]})
        if args.quick:
            continue
        world = PushContactWorld(config, backend="mjx")
        r = _common.timed(lambda: _common.block(world.mjx_push(x, u)), args.repeats)
        rows.append({"backend": "mjx", "pushes": n, **r, "pushes_per_s": n / r["median_s"],
                     "steps_per_s": n * steps / r["median_s"]})
        pose, _ = world.mjx_push(x, u)
        dpos = np.linalg.norm(pose[:, :2] - native[0][:, :2], axis=1)
        dth = np.abs(np.angle(np.exp(1j * (pose[:, 2] - native[0][:, 2]))))
        travel = np.linalg.norm(native[0][:, :2] - x[:, :2], axis=1)
        agreement.append({"pushes": n, "pos_diff_median_m": float(np.median(dpos)), "pos_diff_max_m": float(dpos.max()),
                          "pos_diff_p95_m": float(np.quantile(dpos, 0.95)), "theta_diff_median_rad": float(np.median(dth)),
                          "theta_diff_max_rad": float(dth.max()), "mean_travel_m": float(travel.mean())})
    print(_common.table(rows, ["backend", "pushes", "compile_s", "median_s", "min_s", "max_s", "pushes_per_s", "steps_per_s"]))
    if agreement:
        print()
        print(_common.table(agreement, list(agreement[0])))
    path = _common.write("push_contact", args.out, {"quick": args.quick, "rows": rows, "agreement": agreement,
                                                      "jax_backend": jax.default_backend()})
    print(f"-> {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
