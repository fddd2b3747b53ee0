"""Physics throughput: MJX (jit + vmap + scan) against native MuJoCo (`mujoco.rollout`, all threads).

Worlds, each the same MJCF in both engines:
  push    the push world (`sims.push`): MJX runs the full push (JAX Coulomb friction + push force,
          200 steps per push); native runs the same scene with the push force given open loop
          (`mjSTATE_QFRC_APPLIED`) and no table friction, which `mujoco.rollout` cannot apply: the
          physics are not identical, the simulator work per step is the same.
  spring  the Cartesian end-effector pulling the linear spring (`sims.tasks.springs`, a MuJoCo tendon):
          both engines step the identical model with the same constant open-loop force.
Steps per second at batch 1, 64, 1024, 8192 (one scan of `steps` steps per batch element). `--unroll
1 10` repeats the MJX side with the scan unrolled by each factor (`PushWorld(unroll=...)`; speed only).

    python benchmarks/physics.py [--quick] [--batches 1 64 1024 8192] [--unroll 1 10] [--out results.json]
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

# Run as a script, this folder would head sys.path and benchmarks/mppi.py would shadow the mppi package.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

from train import benchtools as _common  # noqa: E402


def native(mj_model, qpos0, qfrc, batch: int, steps: int, nthread: int, repeats: int) -> dict:
    import mujoco
    import numpy as np
    from mujoco import rollout

    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    d = mujoco.MjData(mj_model)
    d.qpos[:] = qpos0
    mujoco.mj_forward(mj_model, d)
    init = np.zeros((batch, mujoco.mj_stateSize(mj_model, spec)))
    mujoco.mj_getState(mj_model, d, init[0], spec)
    init[:] = init[0]
    ctrl = np.broadcast_to(np.asarray(qfrc, float), (batch, steps, mj_model.nv)).copy()
    datas = [mujoco.MjData(mj_model) for _ in range(nthread)]
    return _common.timed(lambda: rollout.rollout(mj_model, datas, init, ctrl, control_spec=mujoco.mjtState.mjSTATE_QFRC_APPLIED,
                                                 persistent_pool=True), repeats)


def mjx_plain(model, qpos0, qfrc, batch: int, steps: int, repeats: int, unroll: int = 1) -> dict:
    import jax
    import jax.numpy as jnp
    from mujoco import mjx

    d0 = mjx.make_data(model).replace(qpos=jnp.asarray(qpos0, jnp.float32), qfrc_applied=jnp.asarray(qfrc, jnp.float32))

    def one(q):
        d = d0.replace(qpos=q)
        return jax.lax.scan(lambda d, _: (mjx.step(model, d), None), d, None, length=steps, unroll=unroll)[0].qpos

    fn = jax.jit(jax.vmap(one))
    q = jnp.broadcast_to(d0.qpos, (batch,) + d0.qpos.shape)
    return _common.timed(lambda: fn(q).block_until_ready(), repeats)


def main(argv=None) -> int:
    p = _common.parser(__doc__.splitlines()[0])
    p.add_argument("--batches", type=int, nargs="*", default=None)
    p.add_argument("--worlds", nargs="*", default=["push", "spring"])
    p.add_argument("--unroll", type=int, nargs="*", default=[1], help="scan unroll factors of the MJX side")
    args = p.parse_args(argv)
    import jax
    import jax.numpy as jnp
    import numpy as np

    batches = args.batches or ([1, 16] if args.quick else [1, 64, 1024, 8192])
    repeats = 1 if args.quick else args.repeats
    nthread = os.cpu_count() or 1
    rows = []
    for world_name in args.worlds:
        if world_name == "push":
            from sims.push import PushConfig, PushWorld

            worlds = {n: PushWorld(PushConfig(), unroll=n) for n in args.unroll}
            world = worlds[args.unroll[0]]
            steps = world.config.push_steps + world.config.settle_steps
            pushes = {n: jax.jit(jax.vmap(w.trajectory)) for n, w in worlds.items()}
            qfrc = np.zeros((steps, 3))
            qfrc[: world.config.push_steps, 1] = world.config.push_force
            for b in batches:
                x = jnp.tile(jnp.asarray([5.0, 5.0, 0.0]), (b, 1))
                u = jnp.full((b, 1), 0.2)
                t_nat = native(world.mj_model, [5.0, 5.0, 0.0], qfrc, b, steps, nthread, repeats)
                for n, push in pushes.items():
                    t_mjx = _common.timed(lambda: push(x, u).block_until_ready(), repeats)
                    rows.append(_row("push", b, steps, t_mjx, t_nat, nthread, n))
                    print(_common.table(rows[-1:], COLS), flush=True)
        elif world_name == "spring":
            from sims.tasks.springs import SpringConfig, SpringTask

            task = SpringTask(SpringConfig())
            plant = task.plant
            steps = 50 if args.quick else 500
            qfrc = np.full(plant.mj_model.nv, 1.0)
            for b in batches:
                t_nat = native(plant.mj_model, task.start_qpos, qfrc, b, steps, nthread, repeats)
                for n in args.unroll:
                    t_mjx = mjx_plain(plant.model, task.start_qpos, qfrc, b, steps, repeats, n)
                    rows.append(_row("spring", b, steps, t_mjx, t_nat, nthread, n))
                    print(_common.table(rows[-1:], COLS), flush=True)
        else:
            raise ValueError(f"unknown world {world_name!r}")
    print(_common.table(rows, COLS))
    path = _common.write("physics", args.out, {"rows": rows, "quick": args.quick})
    print(f"-> {path}")
    return 0


COLS = ["world", "batch", "steps", "unroll", "mjx_steps_per_s", "native_steps_per_s", "mjx_over_native", "mjx_compile_s", "native_threads"]


def _row(world, b, steps, t_mjx, t_nat, nthread, unroll=1):
    return {"world": world, "batch": b, "steps": steps, "unroll": unroll, "mjx_steps_per_s": b * steps / t_mjx["median_s"],
            "native_steps_per_s": b * steps / t_nat["median_s"], "mjx_over_native": t_nat["median_s"] / t_mjx["median_s"],
            "mjx_compile_s": t_mjx["compile_s"], "native_threads": nthread, "mjx": t_mjx, "native": t_nat}


if __name__ == "__main__":
    sys.exit(main())
