"""MPPI speed: ms per iteration and per push decision at K ∈ {256, 1024, 4096, 16384}, T = 20, on this machine.

Models (`--model`):
  mlp   a 5-member ensemble of (64, 64) tanh MLPs (4 → 64 → 64 → 6; weights stacked on a member axis and
        evaluated with einsum): pose change and log-variance per member; the Prediction is the ensemble
        mean, the eq. 3.5 variance and the members' disagreement as epistemic part. This is the model
        size of the issue's target (one iteration at K = 1024, T = 20 in ≤ 14 ms on 2 cores).
  emdn  fmplan's E-MDN (`dynamics.emdn.EMDN`, 5 × (64, 64), with its randomized spline prior), untrained
        (timing does not depend on the weights), normalised on random pushes.
Cost: the thesis's eq. 3.11/3.12 with γ > 0 (`mppi.QuadraticTask` on the push pose). A *decision* is `--iterations`
fixed iterations (the scan path) plus the shift; "ms/iteration" is one decision's time divided by its
iterations; "1-iteration step" is a decision of one iteration (the fixed cost of a decision included).
GFLOP/s counts the ensemble's matmuls only (2·MACs·K·(T + 1) per iteration: T steps and the σ lookahead).
`--fused B …` adds rows of the mlp model as a `dynamics.fused.TanhEnsemble` (same weights and Prediction; the
T + 1 model steps of a rollout one Pallas kernel of B samples per program, `--num-warps` Triton warps), with
"rollout_ms" (the K rollouts' costs alone), "kernel_ms" (the kernel alone), "cost_rel_err" (‖S_fused − S_xla‖ /
‖S_xla‖ on random controls) and "kernels_per_iteration" (kernels of the iteration loop's body, the only loop
left). `--unroll` unrolls the horizon scan (each value a row); "kernels/step" is the number of kernels XLA runs per
horizon step of the compiled decision (`train.benchtools.body_kernels` of the horizon loop over the
unroll; on a GPU every kernel is a launch). `--closed-loop` adds, per row, a closed-loop decision: one
jitted call of a 1-iteration decision and the push world's step on its action (the plan executed), and the
same through the public `planner.step` (validation included) followed by `world.step`.
`--problems N …` replaces the rows above by a throughput curve: N independent planning problems (N start poses,
each its own planner state and key, as episodes × parameter rows are in a sweep) decided in one compiled call of
the decision vmapped over N, at the first `--samples` K; "decisions_per_s" = N / the call's time. An N whose
compiled call XLA plans beyond the device's memory is recorded as skipped. The knee is the smallest N that reaches
half the curve's best rate.

    python benchmarks/mppi.py [--quick] [--model mlp emdn] [--samples 256 1024 ...] [--unroll 1 20]
                              [--closed-loop] [--fused 16 64] [--num-warps 4] [--problems 1 16 256 ...]
                              [--out results.json]
"""

from __future__ import annotations

import sys
import time
import traceback
from pathlib import Path

# Run as a script, this folder would head sys.path and this file would shadow the mppi package.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

from train import benchtools  # noqa: E402

MEMBERS, HIDDEN, IN_DIM, OUT_DIM = 5, 64, 4, 6


def mlp_weights(key, members: int = MEMBERS, hidden: int = HIDDEN):
    """((W1, b1), (W2, b2), (W3, b3)) of a random (64, 64) tanh MLP ensemble: W (M, n_in, n_out), b (M, n_out)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    ks = jax.random.split(key, 3)

    def dense(k, n_in, n_out):
        return (jax.random.normal(k, (members, n_in, n_out), jnp.float32) / np.sqrt(n_in),
                jnp.zeros((members, n_out), jnp.float32))

    return dense(ks[0], IN_DIM, hidden), dense(ks[1], hidden, hidden), dense(ks[2], hidden, OUT_DIM)


def mlp_fused(key, block: int, num_warps: int = 4):
    """The `mlp_ensemble` model (same weights, same Prediction) as a `dynamics.fused.TanhEnsemble`: its
    horizon rollout is one Pallas kernel of `block` samples per program."""
    from dynamics.fused import TanhEnsemble, gaussian_residual_head

    return TanhEnsemble(mlp_weights(key), 3, 1, head=gaussian_residual_head(scale=0.1, var_scale=1e-3),
                        block=block, num_warps=num_warps)


def mlp_ensemble(key, members: int = MEMBERS, hidden: int = HIDDEN):
    """model(x (..., 3), u (..., 1)) -> Prediction of a random (64, 64) tanh MLP ensemble."""
    import jax.numpy as jnp

    from dynamics.protocol import Prediction

    (W1, b1), (W2, b2), (W3, b3) = mlp_weights(key, members, hidden)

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


def emdn_model(key):
    """The push experiments' E-MDN (`push_emdn`: the push encoding) with fresh weights, normalised and
    prior-conditioned on 2500 random pushes."""
    import jax
    import jax.numpy as jnp

    from train.experiments.push_scenario import push_emdn

    model = push_emdn()
    k1, k2, k3 = jax.random.split(key, 3)
    x = jax.random.uniform(k2, (2500, 3), jnp.float32) * jnp.array([10.0, 10.0, 6.28]) - jnp.array([0, 0, 3.14])
    u = jax.random.uniform(k3, (2500, 1), jnp.float32)
    x_next = x + 0.3 * jax.random.normal(k3, x.shape)
    params = model.init(k1)
    params = model.with_normalisation(params, x, u, x_next)
    params = model.condition_prior(params, x, k2)
    return model.bind(params)


def flops_per_iteration(K: int, T: int, members: int = MEMBERS, hidden: int = HIDDEN) -> float:
    macs = members * (IN_DIM * hidden + hidden * hidden + hidden * OUT_DIM)
    return 2.0 * macs * K * (T + 1)


def closed_loop(planner, state, x0, repeats: int) -> dict:
    """ms of one closed-loop decision: the plan and the push world's step on its action, as one jitted
    call ("fused") and through the public `planner.step` + a jitted `world.step` ("public")."""
    import jax

    from sims.push import PushConfig, PushWorld

    world = PushWorld(PushConfig())
    params = planner.default_params()

    @jax.jit
    def decide(state, x):
        u, state, _ = planner.step_pure(state, x, params)
        return world.step(x, u), state

    wstep = jax.jit(world.step)
    fused = benchtools.timed(lambda: benchtools.block(decide(state, x0)), repeats=repeats)

    def public():
        u, _, _ = planner.step(state, x0)
        return benchtools.block(wstep(x0, u))

    pub = benchtools.timed(public, repeats=repeats)
    return {"closed_loop_fused_ms": 1e3 * fused["median_s"], "closed_loop_fused_ms_min": 1e3 * fused["min_s"],
            "closed_loop_public_ms": 1e3 * pub["median_s"], "closed_loop_public_ms_min": 1e3 * pub["min_s"]}


def rollout_check(model, task, K: int, T: int, repeats: int) -> dict:
    """ms of the K rollouts' costs alone (`mppi.core.rollout_costs`, T + 1 model steps) and, for a fused model,
    of its kernel alone (`rollout_horizon`), with the costs' relative error against the same weights through
    XLA (`mlp_ensemble`), on fresh random controls."""
    import jax
    import jax.numpy as jnp

    from mppi import core

    x0 = jnp.array([2.0, 5.0, 0.3], jnp.float32)
    cost = core.resolve_cost(task, goal=jnp.array([6.5, 0.5, 0.0], jnp.float32))
    v = jax.random.uniform(jax.random.key(7), (K, T, 1), jnp.float32)
    costs = jax.jit(lambda v, m: core.rollout_costs(m, task, x0, v, cost, jax.random.key(0)), static_argnums=1)
    out = {"rollout_ms": 1e3 * benchtools.timed(lambda: benchtools.block(costs(v, model)), repeats=repeats)["median_s"]}
    if hasattr(model, "rollout_horizon"):
        ref = costs(v, mlp_ensemble(jax.random.key(0)))
        out["cost_rel_err"] = float(jnp.linalg.norm(costs(v, model) - ref) / jnp.linalg.norm(ref))
        xs = jnp.broadcast_to(x0, (K, 3))
        vt = jnp.swapaxes(jnp.concatenate([v, v[:, -1:]], 1), 0, 1)  # (T + 1, K, 1), as rollout_costs calls it
        kern = jax.jit(model.rollout_horizon)
        out["kernel_ms"] = 1e3 * benchtools.timed(lambda: benchtools.block(kern(xs, vt)), repeats=repeats)["median_s"]
    return out


def bench_one(model_name: str, K: int, T: int, iterations: int, repeats: int, unroll: int = 1,
              with_closed_loop: bool = False, fused_block: int | None = None, num_warps: int = 4) -> dict:
    import jax
    import jax.numpy as jnp

    from mppi.mppi import MPPI, MPPIConfig
    from mppi.task import QuadraticTask

    if fused_block is not None:
        model = mlp_fused(jax.random.key(0), fused_block, num_warps)
    else:
        model = mlp_ensemble(jax.random.key(0)) if model_name == "mlp" else emdn_model(jax.random.key(0))
    goal = jnp.array([6.5, 0.5, 0.0], jnp.float32)
    x0 = jnp.array([2.0, 5.0, 0.3], jnp.float32)
    row = {"model": model_name if fused_block is None else f"mlp-fused/b{fused_block}w{num_warps}", "K": K, "T": T,
           "P": iterations, "unroll": unroll}
    # the push pose (x, y, θ) and action u ∈ [0, 1] (clipped), σ the epistemic σ of the whole pose
    task = QuadraticTask(state_dim=3, action_dim=1, u_min=(0.0,), u_max=(1.0,), u_init=(0.5,), angle_dims=(2,),
                         q=(1.0, 1.0, 0.1), r=(0.17,), gamma=115.0)
    if model_name == "mlp":
        row |= rollout_check(model, task, K, T, repeats)
    for label, P in (("step1", 1), ("decision", iterations)):
        cfg = MPPIConfig(samples=K, horizon=T, iterations=P, temperature=1.0, adapt=0.1, noise_std=0.2,
                         unroll=unroll)
        planner = MPPI(model, task, cfg)
        state = planner.init(jax.random.key(1), goal=goal)
        params = planner.default_params()
        t0 = time.perf_counter()
        exe = jax.jit(planner.step_pure).lower(state, x0, params).compile()
        compile_s = time.perf_counter() - t0
        if label == "step1":
            row["kernels_per_step"] = (benchtools.body_kernels(exe.as_text()) / unroll
                                       if unroll < T and fused_block is None else float("nan"))
        else:  # the iteration loop's body (the only loop when the horizon is fused)
            row["kernels_per_iteration"] = benchtools.body_kernels(exe.as_text()) if fused_block else float("nan")
            if with_closed_loop:
                row |= closed_loop(planner, state, x0, repeats)
        t = benchtools.timed(lambda: benchtools.block(exe(state, x0, params)), repeats=repeats)
        row[f"{label}_ms"] = 1e3 * t["median_s"]
        row[f"{label}_ms_min"] = 1e3 * t["min_s"]
        row[f"{label}_ms_max"] = 1e3 * t["max_s"]
        row[f"{label}_compile_s"] = compile_s
    row["ms_per_iteration"] = row["decision_ms"] / iterations
    row["ms_per_iteration_min"] = row["decision_ms_min"] / iterations
    mlp = model_name == "mlp"
    row["gflops"] = flops_per_iteration(K, T) / 1e9 / (row["ms_per_iteration"] / 1e3) if mlp else float("nan")
    return row


def problems_curve(model_name: str, K: int, T: int, iterations: int, Ns: list[int], repeats: int) -> list[dict]:
    """Rows of decisions per second against N: N independent decisions of `iterations` iterations at K, T in one
    jitted call (`planner.step_pure` vmapped over the N start poses and planner states)."""
    import jax
    import jax.numpy as jnp

    from dynamics.compile import check_compiled_memory
    from mppi.mppi import MPPI, MPPIConfig
    from mppi.task import QuadraticTask

    model = mlp_ensemble(jax.random.key(0)) if model_name == "mlp" else emdn_model(jax.random.key(0))
    task = QuadraticTask(state_dim=3, action_dim=1, u_min=(0.0,), u_max=(1.0,), u_init=(0.5,), angle_dims=(2,),
                         q=(1.0, 1.0, 0.1), r=(0.17,), gamma=115.0)
    cfg = MPPIConfig(samples=K, horizon=T, iterations=iterations, temperature=1.0, adapt=0.1, noise_std=0.2)
    planner = MPPI(model, task, cfg)
    goal = jnp.array([6.5, 0.5, 0.0], jnp.float32)
    params = planner.default_params()
    decide = jax.jit(jax.vmap(planner.step_pure, in_axes=(0, 0, None)))
    rows = []
    for N in Ns:
        row = {"model": model_name, "K": K, "T": T, "P": iterations, "N": N}
        states = jax.vmap(lambda k: planner.init(k, goal=goal))(jax.random.split(jax.random.key(1), N))
        x0 = jax.random.uniform(jax.random.key(2), (N, 3), jnp.float32) * jnp.array([4.0, 8.0, 1.0]) + 1.0
        t0 = time.perf_counter()
        try:
            check_compiled_memory(f"{N} problems", decide, states, x0, params)
        except (ValueError, MemoryError) as e:
            print(f"{model_name} N={N}: skipped ({e})", flush=True)
            rows.append(row | {"skipped": str(e)[:500]})
            continue
        benchtools.block(decide(states, x0, params))
        row["compile_s"] = time.perf_counter() - t0
        t = benchtools.timed(lambda: benchtools.block(decide(states, x0, params)), repeats=repeats)
        row |= {"call_ms": 1e3 * t["median_s"], "call_ms_min": 1e3 * t["min_s"],
                "decisions_per_s": N / t["median_s"], "us_per_decision": 1e6 * t["median_s"] / N}
        print(f"{model_name} N={N:6d} K={K}: {row['call_ms']:9.3f} ms a call, {row['decisions_per_s']:12.0f} "
              f"decisions/s", flush=True)
        rows.append(row)
    rates = [r["decisions_per_s"] for r in rows if "decisions_per_s" in r]
    if rates:
        knee = next(r["N"] for r in rows if r.get("decisions_per_s", 0.0) >= 0.5 * max(rates))
        for r in rows:
            r["knee_N"] = knee
    return rows


def main(argv=None) -> int:
    p = benchtools.parser(__doc__.splitlines()[0])
    p.add_argument("--model", nargs="+", default=["mlp", "emdn"], choices=("mlp", "emdn"))
    p.add_argument("--samples", nargs="+", type=int, default=None, help="K values (default 256 1024 4096 16384)")
    p.add_argument("--horizon", type=int, default=20)
    p.add_argument("--iterations", type=int, default=5, help="iterations per decision")
    p.add_argument("--unroll", nargs="+", type=int, default=[1], help="horizon scan unroll factors (a row each)")
    p.add_argument("--closed-loop", action="store_true", help="also time a closed-loop decision (plan + world step)")
    p.add_argument("--fused", nargs="*", type=int, default=None, metavar="BLOCK",
                   help="also the mlp model as a dynamics.fused.TanhEnsemble (its horizon one Pallas kernel), a row "
                        "per block size (default 64)")
    p.add_argument("--num-warps", nargs="+", type=int, default=[4], help="Triton warps per program of --fused")
    p.add_argument("--problems", nargs="+", type=int, default=None, metavar="N",
                   help="instead: decisions per second of N independent problems in one call, a row per N")
    p.set_defaults(repeats=10)
    args = p.parse_args(argv)
    if args.problems is not None:
        if min(args.problems) < 1:
            p.error("--problems values must be >= 1")
        Ns, K = ([1, 4], 16) if args.quick else (args.problems, (args.samples or [256])[0])
        T, P = (4, 2) if args.quick else (args.horizon, args.iterations)
        rows = [r for name in args.model for r in problems_curve(name, K, T, P, Ns, 2 if args.quick else args.repeats)]
        print(benchtools.table(rows, ["model", "N", "K", "T", "P", "call_ms", "us_per_decision", "decisions_per_s",
                                      "compile_s", "knee_N"]))
        path = benchtools.write("mppi_problems", args.out, {"rows": rows, "notes": __doc__})
        print(f"wrote {path}")
        return 0
    if args.quick:
        Ks, T, P, repeats = [64], 4, 2, 2
    else:
        Ks, T, P, repeats = args.samples or [256, 1024, 4096, 16384], args.horizon, args.iterations, args.repeats
    rows = []
    for name in args.model:
        for K in Ks:
            for unroll in args.unroll:
                rows.append(bench_one(name, K, T, P, repeats if K < 16384 else max(3, repeats // 3), min(unroll, T),
                                      args.closed_loop))
                r = rows[-1]
                print(f"{name:5s} K={K:6d} unroll={unroll}: {r['ms_per_iteration']:8.3f} ms/iteration (min "
                      f"{r['ms_per_iteration_min']:.3f}), {r['decision_ms']:8.2f} ms/decision of {P}, 1-iteration step "
                      f"{r['step1_ms']:.3f} ms", flush=True)
        if name == "mlp" and args.fused is not None:
            for K in Ks:
                for block in args.fused or [64]:
                    for warps in args.num_warps:
                        try:
                            rows.append(bench_one(name, K, T, P, repeats, 1, args.closed_loop, block, warps))
                        except Exception as e:  # a kernel that does not build here: recorded, the others still run
                            traceback.print_exc()
                            rows.append({"model": f"mlp-fused/b{block}w{warps}", "K": K, "T": T, "P": P,
                                         "error": f"{type(e).__name__}: {e}"[:2000]})
                            continue
                        r = rows[-1]
                        print(f"{r['model']} K={K:6d}: {r['ms_per_iteration']:8.3f} ms/iteration (min "
                              f"{r['ms_per_iteration_min']:.3f}), kernel {r['kernel_ms']:.3f} ms, costs rel. err "
                              f"{r['cost_rel_err']:.2e}", flush=True)
    cols = ["model", "K", "T", "P", "unroll", "ms_per_iteration", "ms_per_iteration_min", "decision_ms", "step1_ms",
            "rollout_ms", "kernel_ms", "cost_rel_err", "kernels_per_step", "kernels_per_iteration", "gflops"]
    if args.closed_loop:
        cols += ["closed_loop_fused_ms", "closed_loop_public_ms"]
    print(benchtools.table(rows, cols))
    path = benchtools.write("mppi", args.out, {"rows": rows, "notes": __doc__})
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
