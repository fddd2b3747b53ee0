"""Benchmark: variable-impedance trials in MJX (sims/impedance.py and sims/tasks/).

Measured (median and min/max over repeats; compile time apart):

* controller step for one trial: causal Butterworth + IGMM update + GMR + stiffness law, a jitted
  ``lax.scan`` over a synthetic sensor stream, µs per step (the thesis's robot needed 500 Hz: ≤ 50 µs
  leaves room for the physics); and a whole trial step with MJX (one trial, µs per step);
* the issue's goal: 1024 trials × 3000 steps of the Cartesian linear-spring task with online learning
  and adaptive stiffness (stage 4), wall time (goal ≤ 60 s on the 2-core CPU), as `batch_trials` runs
  it (lax.map over chunks of vmapped trials); the same without a model (physics + controller only);
* the cost of the polishing contact: trial-steps/s of the board scene (one sphere–plane pair, elliptic
  cone, 4 Newton iterations) against the contact-free spring scene, both without a model;
* the 7-DoF arm: trials per second of the linear-spring task (stage 4) with the task-space law.

    python -m benchmarks.impedance [--quick] [--out PATH] [--repeats N] [--trials 1024] [--steps 3000]
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

from train import benchtools as _common  # noqa: E402

GOAL_S = 60.0
GOAL_US = 50.0


def _batch(task, cfg, trials, steps, chunk, params=None):
    import jax
    import jax.numpy as jnp

    from sims import impedance as imp

    fn = imp.batch_trials(imp.make_trial(task, cfg, steps), chunk=chunk)
    keys = jax.random.split(jax.random.PRNGKey(0), trials)
    offs = 0.005 * jax.random.normal(jax.random.PRNGKey(1), (trials, 3)) * jnp.asarray([1.0, 1.0, 1.0])
    p = cfg.params() if params is None else params
    return lambda: _common.block(fn(p, keys, offs)[0])


def controller_step_us(steps: int, repeats: int, capacity: int) -> dict:
    """µs per controller step (filter + IGMM update + GMR + law) for one trial, no physics."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from sims import impedance as imp

    cfg = imp.ImpedanceConfig(igmm=imp.default_igmm_config(capacity=capacity))
    t = np.arange(steps) * 0.002
    x = 0.08 * np.stack([np.cos(np.pi * t), np.sin(np.pi * t), 0 * t + 4], -1)
    v = np.gradient(x, 0.002, axis=0)
    f = -150.0 * (x - np.array([0, 0, 3.75])) + 0.3 * np.random.default_rng(0).normal(size=x.shape)
    xs = tuple(jnp.asarray(a, jnp.float32) for a in (x, v, f))
    params = cfg.params()

    @jax.jit
    def run(xs):
        cs = imp.init_controller(cfg, 0.002)

        def body(cs, a):
            xx, vv, ff = a
            u, cs, _ = imp.controller_step(cs, xx, vv, jnp.ones(3), ff, xx, vv, params, cfg, 0.002)
            return cs, u

        return jax.lax.scan(body, cs, xs)[1]

    r = _common.timed(lambda: _common.block(run(xs)), repeats)
    return {"us_per_step": 1e6 * r["median_s"] / steps, "us_min": 1e6 * r["min_s"] / steps,
            "us_max": 1e6 * r["max_s"] / steps, "compile_s": r["compile_s"], "raw": r}


def main(argv: list[str] | None = None) -> int:
    p = _common.parser("variable-impedance trials in MJX: controller µs/step, 1024x3000 spring trials, contact cost, arm")
    p.add_argument("--trials", type=int, default=1024)
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--chunk", type=int, default=None,
                   help="trials vmapped together inside lax.map (default: sims.impedance.default_chunk: 128 on CPU, all on GPU)")
    p.add_argument("--capacity", type=int, default=8, help="IGMM component slots")
    p.add_argument("--arm-trials", type=int, default=16)
    args = p.parse_args(argv)
    if args.quick:
        args.trials, args.steps, args.arm_trials, args.repeats = 8, 100, 2, 1
    import jax

    from sims import ee as ee_mod
    from sims import impedance as imp
    from sims.tasks.polishing import PolishingConfig, PolishingTask
    from sims.tasks.springs import SpringConfig, SpringTask

    rows, raw = [], {}
    reps_long = max(1, min(args.repeats, 3))

    ctrl = controller_step_us(max(args.steps, 200), args.repeats, args.capacity)
    raw["controller_step"] = ctrl
    rows.append({"what": "controller step, one trial (filter+IGMM update+GMR+law)", "value": ctrl["us_per_step"],
                 "unit": "us/step", "spread": f"{ctrl['us_min']:.3g}-{ctrl['us_max']:.3g}",
                 "compile_s": ctrl["compile_s"], "goal": f"<= {GOAL_US:g} us"})

    spring = SpringTask(SpringConfig(kind="linear"))
    chunk = args.chunk if args.chunk is not None else imp.default_chunk(spring.plant)
    stage4 = imp.ImpedanceConfig(igmm=imp.default_igmm_config(capacity=args.capacity))
    nomodel = imp.ImpedanceConfig(stiffness="free", use_model=False, learn=False)

    one = _common.timed(_batch(spring, stage4, 1, args.steps, 1), args.repeats)
    raw["trial_step_single"] = one
    rows.append({"what": "whole trial step with MJX, one trial", "value": 1e6 * one["median_s"] / args.steps,
                 "unit": "us/step", "spread": f"{1e6 * one['min_s'] / args.steps:.3g}-{1e6 * one['max_s'] / args.steps:.3g}",
                 "compile_s": one["compile_s"], "goal": ""})

    for name, cfg in (("spring, online IGMM + adaptive stiffness (stage 4)", stage4), ("spring, no model (stage 2)", nomodel)):
        r = _common.timed(_batch(spring, cfg, args.trials, args.steps, chunk), reps_long)
        raw[name] = r
        rows.append({"what": f"{args.trials} trials x {args.steps} steps, {name}", "value": r["median_s"], "unit": "s",
                     "spread": f"{r['min_s']:.3g}-{r['max_s']:.3g}", "compile_s": r["compile_s"],
                     "goal": f"<= {GOAL_S:g} s" if cfg is stage4 else "",
                     "trial_steps_per_s": args.trials * args.steps / r["median_s"]})

    contact_steps = min(args.steps, 500)
    board = PolishingTask(PolishingConfig())
    board_cfg = imp.ImpedanceConfig(stiffness="free", use_model=False, learn=False, force_axes=board.force_axes,
                                    target_force=board.target_force)
    for name, task, cfg in (("board (1 contact pair)", board, board_cfg), ("spring (no contact)", spring, nomodel)):
        r = _common.timed(_batch(task, cfg, args.trials, contact_steps, chunk), reps_long)
        raw[f"contact cost: {name}"] = r
        rows.append({"what": f"{args.trials} x {contact_steps} steps, {name}, no model", "value": args.trials * contact_steps / r["median_s"],
                     "unit": "trial-steps/s", "spread": f"{args.trials * contact_steps / r['max_s']:.3g}-{args.trials * contact_steps / r['min_s']:.3g}",
                     "compile_s": r["compile_s"], "goal": ""})

    arm = SpringTask(SpringConfig(kind="linear", ee=ee_mod.EEConfig(kind="arm7")))
    arm_cfg = imp.ImpedanceConfig(igmm=imp.default_igmm_config(capacity=args.capacity))
    arm_chunk = imp.default_chunk(arm.plant)  # 1 on CPU: vmapped MJX kinematics of the arm is slow there
    r = _common.timed(_batch(arm, arm_cfg, args.arm_trials, args.steps, arm_chunk), reps_long)
    raw["arm"] = r
    rows.append({"what": f"7-DoF arm, spring stage 4, {args.arm_trials} trials x {args.steps} steps (chunk {arm_chunk})", "value": args.arm_trials / r["median_s"],
                 "unit": "trials/s", "spread": f"{args.arm_trials / r['max_s']:.3g}-{args.arm_trials / r['min_s']:.3g}",
                 "compile_s": r["compile_s"], "goal": "", "trial_steps_per_s": args.arm_trials * args.steps / r["median_s"]})

    print(_common.table(rows, ["what", "value", "unit", "spread", "compile_s", "goal"]))
    try:
        load = open("/proc/loadavg").read().split()[:3]
    except OSError:
        load = None
    path = _common.write("impedance", args.out, {
        "quick": args.quick, "trials": args.trials, "steps": args.steps, "chunk": chunk, "arm_chunk": arm_chunk,
        "capacity": args.capacity, "loadavg_at_end": load, "rows": rows, "raw": raw,
        "note": "the machine may be shared: compare only numbers from one run",
    })
    print(f"-> {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
