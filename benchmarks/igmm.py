"""Benchmark: the online force model (dynamics/igmm.py): µs per IGMM update + GMR prediction.

One control step of the thesis's controller does one GMR prediction of f_{t+1} | S_t and one IGMM
update with X_t = [S_{t-1}, f_t] (D = 9; 12 with the efferent copy). Measured, on a realistic
state (the mixture first learns 2000 steps of a noisy circle stream with a spring-like force):

* single trial: a jitted ``lax.scan`` over T steps, µs per step (median over repeats); and the same
  step called once from Python (dispatch included, what a 500 Hz host loop would pay);
* batched: B trials (1024) vmapped over the same scan, trial-steps/s; also ``lax.map`` over chunks of
  trials (``batch_size``) around the vmapped scan, which keeps each chunk's mixtures in cache;
* traced params: the step with ``IGMMParams`` traced (a novelty sweep; the chi-square quantile is
  then computed in the step);
* the bank (`dynamics.igmm_bank`, issue 29): B members of C / B components each, one step = `igmm_bank.step` as
  the controller calls it (the datum scored with each member's cached GMR predictive, the responsible member
  learns, every member's GMR at the next input, the responsibility-weighted prediction), against the single IGMM of C components in the same process (goal: at
  most 2x its cost).

    python -m benchmarks.igmm [--quick] [--out PATH] [--repeats N] [--capacity 8,16,32] [--trials 1024]
        [--bank-members 2,4]
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import numpy as np  # noqa: E402

from train import benchtools as _common  # noqa: E402

GOAL_US = 50.0


def timed(fn, repeats: int) -> dict:
    """``benchtools.timed`` plus process CPU seconds per run (steadier than wall time on a shared machine)."""
    import time

    cpu = []

    def wrapped():
        t0 = time.process_time()
        fn()
        cpu.append(time.process_time() - t0)

    out = _common.timed(wrapped, repeats)
    out["cpu_median_s"] = float(np.median(cpu[1:]))
    return out


def stream(n: int, dim: int, seed: int = 0) -> np.ndarray:
    """(n, dim) features [xdot_{t-1}, f_{t-1}, (u_{t-1},) f_t] along a noisy circle, 500 Hz."""
    rng = np.random.default_rng(seed)
    t = np.arange(n + 1) * 0.002 + rng.uniform(0, 6.0)
    vel = 0.2 * np.stack([np.cos(2 * t), -np.sin(2 * t), 0 * t], -1)
    force = np.stack([5 * np.sin(2 * t), 5 * np.cos(2 * t), 3.0 + 0 * t], -1) + 0.05 * rng.normal(size=(n + 1, 3))
    parts = [vel[:-1], force[:-1]] + ([force[:-1] * 1.1] if dim == 12 else []) + [force[1:]]
    x = np.concatenate(parts, -1)
    return (x + 1e-3 * rng.normal(size=x.shape)).astype(np.float32)


def bench(capacity: int, dim: int, steps: int, trials: int, chunk: int, repeats: int) -> dict:
    import jax
    import jax.numpy as jnp
    from jax import lax

    from dynamics import igmm
    from sims import features

    sig = (0.05,) * 3 + (1.0,) * (dim - 3)
    cfg = igmm.IGMMConfig(dim=dim, capacity=capacity, sigma_init=sig)
    in_idx = features.IN_IDX if dim == features.FEATURE_DIM else features.IN_IDX_EFFERENT
    d_in = len(in_idx)
    warm = igmm.fit(igmm.init(cfg), stream(2000, dim), cfg)
    xs = jnp.asarray(stream(steps, dim, seed=1))

    def make_step(params):  # the public functions, as a controller calls them inside its jitted loop
        def step(s, x):
            mean = igmm.predict(s, x[:d_in], in_idx).mean
            return igmm.update(s, x, cfg, params), mean

        return step

    step = make_step(None)
    run1 = jax.jit(lambda s, xs: lax.scan(step, s, xs))
    single = timed(lambda: _common.block(run1(warm, xs)), repeats)

    one = jax.jit(step)
    n_calls = max(1, steps // 4)

    xs_host = list(np.asarray(xs[:n_calls]))

    def calls():
        s = warm
        for x in xs_host:
            s, m = one(s, x)
        _common.block(m)

    dispatch = timed(calls, repeats)

    base = igmm.default_params(cfg)
    step_p = lambda s, x, p: make_step(base._replace(novelty_p=p))(s, x)  # noqa: E731
    run_p = jax.jit(lambda s, xs, p: lax.scan(lambda c, x: step_p(c, x, p), s, xs))
    traced = timed(lambda: _common.block(run_p(warm, xs, jnp.float32(0.99))), repeats)

    b_steps = max(2, steps // 10)
    sb = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (trials,) + a.shape), warm)
    xb = jnp.asarray(np.stack([stream(b_steps, dim, seed=10 + i) for i in range(trials)]))
    run_b = jax.jit(jax.vmap(lambda s, x: lax.scan(step, s, x)))
    batched = timed(lambda: _common.block(run_b(sb, xb)), repeats)
    run_c = jax.jit(lambda s, x: lax.map(lambda a: lax.scan(step, *a), (s, x), batch_size=chunk))
    chunked = timed(lambda: _common.block(run_c(sb, xb)), repeats)

    us = lambda r, n: 1e6 * r["median_s"] / n  # noqa: E731
    return {
        "capacity": capacity,
        "dim": dim,
        "active_components": int(igmm.num_components(warm)),
        "single_us_per_step": us(single, steps),
        "single_cpu_us_per_step": 1e6 * single["cpu_median_s"] / steps,
        "single_us_min": 1e6 * single["min_s"] / steps,
        "single_us_max": 1e6 * single["max_s"] / steps,
        "single_compile_s": single["compile_s"],
        "python_call_us": us(dispatch, n_calls),
        "traced_params_us_per_step": us(traced, steps),
        "batched_trials": trials,
        "batched_trial_steps_per_s": trials * b_steps / batched["median_s"],
        "batched_us_per_trial_step": us(batched, trials * b_steps),
        "batched_cpu_us_per_trial_step": 1e6 * batched["cpu_median_s"] / (trials * b_steps),
        "batched_compile_s": batched["compile_s"],
        f"chunked{chunk}_trial_steps_per_s": trials * b_steps / chunked["median_s"],
        "raw": {"single": single, "python_calls": dispatch, "traced": traced, "batched": batched, "chunked": chunked},
    }


def bench_bank(capacity: int, members: int, dim: int, steps: int, repeats: int) -> dict:
    """µs per control step of a bank of `members` IGMMs of capacity / members components against one IGMM of
    `capacity`, both a jitted ``lax.scan`` of update + prediction over the same stream, one trial."""
    import jax
    import jax.numpy as jnp
    from jax import lax

    from dynamics import igmm, igmm_bank
    from sims import features

    sig = (0.05,) * 3 + (1.0,) * (dim - 3)
    in_idx = features.IN_IDX if dim == features.FEATURE_DIM else features.IN_IDX_EFFERENT
    d_in = len(in_idx)
    single_cfg = igmm.IGMMConfig(dim=dim, capacity=capacity, sigma_init=sig)
    bank_cfg = igmm_bank.BankConfig(igmm.IGMMConfig(dim=dim, capacity=capacity // members, sigma_init=sig), in_idx,
                                    members=members, spawn_nll=10.0, spawn_after=100)
    xs = jnp.asarray(stream(steps, dim, seed=1))

    def single_step(s, x):
        s = igmm.update(s, x, single_cfg)
        return s, igmm.predict(s, x[:d_in], in_idx).mean

    def bank_step(s, x):  # as the controller calls it: the datum scored with the predictive cached at its S_{t-1}
        s, pred = igmm_bank.step(s, x, x[:d_in], bank_cfg)
        return s, pred.mean

    def bank_two(s, x):  # update, then predict: two GMRs per member (what `step` saves)
        s = igmm_bank.update(s, x, bank_cfg)
        return s, igmm_bank.predict(s, x[:d_in], bank_cfg).mean

    out = {"capacity": capacity, "members": members, "dim": dim}
    warm = igmm_bank.fit(igmm_bank.init(bank_cfg), stream(2000, dim), bank_cfg)
    for name, step, state in (("single", single_step, igmm.fit(igmm.init(single_cfg), stream(2000, dim), single_cfg)),
                              ("bank", bank_step, warm), ("bank_update_predict", bank_two, warm)):
        run = jax.jit(lambda s, xs, step=step: lax.scan(step, s, xs))
        r = timed(lambda: _common.block(run(state, xs)), repeats)
        out[f"{name}_us_per_step"] = 1e6 * r["median_s"] / steps
        out[f"{name}_cpu_us_per_step"] = 1e6 * r["cpu_median_s"] / steps
    out["bank_over_single"] = out["bank_us_per_step"] / out["single_us_per_step"]
    out["update_predict_over_single"] = out["bank_update_predict_us_per_step"] / out["single_us_per_step"]
    return out


def main(argv: list[str] | None = None) -> int:
    p = _common.parser(__doc__.splitlines()[0])
    p.add_argument("--capacity", default="8,16,32", help="comma-separated component capacities")
    p.add_argument("--dims", default="9,12", help="feature dims (9: [xdot, f, f'], 12: with efferent copy)")
    p.add_argument("--steps", type=int, default=2000, help="scan length of the single-trial runs")
    p.add_argument("--trials", type=int, default=1024)
    p.add_argument("--chunk", type=int, default=64, help="trials per lax.map chunk")
    p.add_argument("--bank-members", default="2,4", help="comma-separated bank sizes B (members of C / B each)")
    args = p.parse_args(argv)
    caps = [int(c) for c in args.capacity.split(",")]
    banks = [int(b) for b in args.bank_members.split(",")]
    dims = [int(d) for d in args.dims.split(",")]
    steps, trials, repeats = args.steps, args.trials, args.repeats
    if args.quick:
        caps, dims, steps, trials, repeats, banks = caps[:1], dims[:1], 40, 8, 1, banks[:1]
    rows = []
    for d in dims:
        for c in caps:
            r = bench(c, d, steps, trials, min(args.chunk, trials), repeats)
            rows.append(r)
            print(f"C={c} D={d}: {r['single_us_per_step']:.1f} us/step single, "
                  f"{r['batched_trial_steps_per_s']:.0f} trial-steps/s batched", flush=True)
    cols = ["capacity", "dim", "active_components", "single_us_per_step", "single_us_min", "single_us_max",
            "single_cpu_us_per_step", "python_call_us", "traced_params_us_per_step", "batched_trial_steps_per_s",
            "batched_cpu_us_per_trial_step",
            f"chunked{min(args.chunk, trials)}_trial_steps_per_s", "single_compile_s", "batched_compile_s"]
    print(_common.table([{k: v for k, v in r.items() if k != "raw"} for r in rows], cols))
    bank_rows = [bench_bank(c, b, dims[0], steps, repeats) for c in caps for b in banks if c % b == 0]
    print(_common.table(bank_rows, ["capacity", "members", "dim", "single_us_per_step", "bank_us_per_step",
                                    "bank_over_single", "bank_update_predict_us_per_step",
                                    "update_predict_over_single", "single_cpu_us_per_step", "bank_cpu_us_per_step"]))
    print(f"goal: <= {GOAL_US:.0f} us per update + prediction for one trial; "
          f"load average at the end: {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    path = _common.write("igmm", args.out, {"rows": rows, "bank_rows": bank_rows, "steps": steps, "trials": trials, "quick": args.quick,
                                            "goal_us_per_step": GOAL_US, "load_average": os.getloadavg()})
    print(f"-> {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
