"""Profiling aid (not a benchmark): what one push of the MJX push world compiles to, per scan unroll.

For each unroll factor: the number of kernels (fusions, custom calls, copies …) XLA runs per
simulation step in the compiled loop body and the loop's trip count — the evidence behind `PushWorld(unroll=...)`. A launch-bound loop shows many tiny kernels per
step; unrolling lets consecutive steps' elementwise work fuse and divides the loop's per-iteration
overhead (on a GPU: the device-to-host copy of the loop condition) by the factor.

    python benchmarks/_hlo_profile.py [--batch 8192] [--unroll 1 2 5 10]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

from train.benchtools import body_kernels  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--batch", type=int, default=8192)
    p.add_argument("--unroll", type=int, nargs="*", default=[1, 2, 5, 10])
    args = p.parse_args(argv)
    import jax
    import jax.numpy as jnp

    from sims.push import PushWorld

    x = jnp.tile(jnp.asarray([5.0, 5.0, 0.0]), (args.batch, 1))
    u = jnp.full((args.batch, 1), 0.2)
    print(f"backend {jax.default_backend()}, batch {args.batch}")
    print("unroll  kernels/iteration  kernels/step  iterations")
    for n in args.unroll:
        world = PushWorld(unroll=n)
        compiled = jax.jit(jax.vmap(world.trajectory)).lower(x, u).compile()
        k = body_kernels(compiled.as_text())
        steps = world.config.push_steps + world.config.settle_steps
        print(f"{n:6d}  {k:17d}  {k / n:12.1f}  {-(-steps // n):10d}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
