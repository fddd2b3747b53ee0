"""Push world throughput: `sims.push.collect` (MJX, one vmapped call) against native MuJoCo `mujoco.rollout`.

Both step the same MJCF scene (`sims.push.mjcf`) with the same number of simulation steps per push
(push + settle = 200 at dt = 0.01 s). fmplan's table friction is a state-feedback generalised force
computed in JAX each step, which `mujoco.rollout` (open loop) cannot apply: the native column steps the
scene with the push's generalised forces given open loop (through `mjSTATE_QFRC_APPLIED`) and no table
friction, so it measures the simulator's throughput on this scene, not identical trajectories.

    python benchmarks/push_world.py [--quick] [--out results.json]
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

# Run as a script, this folder would head sys.path and benchmarks/mppi.py would shadow the mppi package.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

from train import benchtools as _common  # noqa: E402


def native_rollout(world, n: int, nthread: int, repeats: int) -> dict:
    import mujoco
    import numpy as np
    from mujoco import rollout

    cfg = world.config
    m = world.mj_model
    steps = cfg.push_steps + cfg.settle_steps
    rng = np.random.default_rng(0)
    state_spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    d = mujoco.MjData(m)
    nstate = mujoco.mj_stateSize(m, state_spec)
    init = np.zeros((n, nstate))
    for i in range(n):
        d.qpos[:] = [rng.uniform(1, 9), rng.uniform(1, 9), rng.uniform(-np.pi, np.pi)]
        d.qvel[:] = 0
        mujoco.mj_getState(m, d, init[i], state_spec)
    ctrl = np.zeros((n, steps, m.nv))
    ctrl[:, : cfg.push_steps, 1] = cfg.push_force  # the push, open loop
    datas = [mujoco.MjData(m) for _ in range(nthread)]
    spec = mujoco.mjtState.mjSTATE_QFRC_APPLIED

    def run():
        rollout.rollout(m, datas, init, ctrl, control_spec=spec, persistent_pool=True)

    return _common.timed(run, repeats)


def main(argv=None) -> int:
    args = _common.parser(__doc__.splitlines()[0]).parse_args(argv)
    import jax

    from sims.push import Circle, PushConfig, PushWorld, collect

    world = PushWorld(PushConfig())
    steps = world.config.push_steps + world.config.settle_steps
    sizes = [64, 256] if args.quick else [2500, 65536]
    repeats = 1 if args.quick else args.repeats
    nthread = os.cpu_count() or 1
    lesion = [Circle((5.0, 5.0), 1.5)]
    rows = []
    for n in sizes:
        key = jax.random.PRNGKey(0)
        t_mjx = _common.timed(lambda: _common.block(collect(world, key, n, lesion)), repeats=max(1, repeats // 2 if n > 10000 else repeats))
        t_nat = native_rollout(world, n, nthread, repeats)
        rows.append({
            "n": n,
            "mjx_transitions_per_s": n / t_mjx["median_s"],
            "mjx_steps_per_s": n * steps / t_mjx["median_s"],
            "mjx_compile_s": t_mjx["compile_s"],
            "native_steps_per_s": n * steps / t_nat["median_s"],
            "native_threads": nthread,
            "native_over_mjx": t_mjx["median_s"] / t_nat["median_s"],
            "mjx": t_mjx,
            "native": t_nat,
        })
    cols = ["n", "mjx_transitions_per_s", "mjx_steps_per_s", "mjx_compile_s", "native_steps_per_s", "native_threads", "native_over_mjx"]
    print(_common.table(rows, cols))
    path = _common.write("push_world", args.out, {"steps_per_push": steps, "rows": rows, "quick": args.quick})
    print(f"-> {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
