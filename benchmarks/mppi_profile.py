"""Where one MPPI iteration's time goes, fmplan against pytorch_mppi, part by part, in one process (issue 27).

The "user" problem of `benchmarks/mppi_vs_torch.py` (a 5-member (64, 64) tanh MLP ensemble written per sample,
`jax_user_model`, and its batched torch twin `torch_push_dynamics`, the same fitted weights), at T = 20 and
each K of `--samples`, one iteration per command in both (pytorch_mppi's scheme). Parts of the iteration, each
timed on its own, on the inputs the previous part produced from the push task's start state:

  command        fmplan: `planner.step` (validated, jitted); pytorch_mppi: `command()`
  iteration      fmplan only: jit of `step_pure` (the command without its Python-side checks)
  (b) noise      draw ε (K, T, du), v = clip(u + σε): one jit; pytorch_mppi `_compute_perturbed_action_and_noise`
  (c) rollout    the model alone: the T-step scan of `predict_batch` over the K samples, states and σ out
                 (one jit); pytorch_mppi: T calls of its batched dynamics on (K, 4)
  (d) costs      given (c)'s states: the running costs, terminal cost (one jit); pytorch_mppi: its running cost
                 T times, its terminal cost and its action-perturbation cost λ·uᵀΣ⁻¹ε
  (e) update     softmax weights and the weighted update of u (one jit); pytorch_mppi: `_compute_weighting`
                 and the einsum update
  (c+d) fused    fmplan: `mppi.core.rollout_costs` (what the planner runs); pytorch_mppi `_compute_rollout_costs`
  sum b..e, rest the parts' sum and what the command spends beyond it (dispatch, Python, fusion across parts)
  jit floor      fmplan: the dispatch time of a jitted `x + 1` on a scalar, the floor of every jitted part

"sharded": the same with the samples split over the host's CPU devices (`MPPIConfig(shard_samples=True)`,
`--host-devices`, default all cores); torch runs `--torch-threads` (default all cores, as mppi_vs_torch).
Every figure is the median over `--repeats` rounds (the parts are interleaved round by round, each round the
median of a few calls after one warm call), so slow phases of a shared machine hit every part alike; the
`*_min_ms` columns are the fastest round's, the least disturbed by other jobs (torch's threads wait on each
other at every op, so a busy core slows it far more than XLA). The ensemble's products per iteration, K·T·5·2·(5·64 + 64·64 + 64·3)
FLOP, over the rollout's (and the command's) time give GFLOP/s, set against this CPU's float32 2048³ matmul
rate through XLA (`matmul_rate`) and through torch (measured here, at torch's thread count); XLA's own FLOP
count of the rollout is in the JSON too.

    python benchmarks/mppi_profile.py [--quick] [--samples 1024 4096] [--horizon 20] [--repeats 10]
        [--torch-threads 2] [--out f.json]
"""

from __future__ import annotations

import importlib.util
import os
import statistics
import sys
from pathlib import Path

# Run as a script, this folder would head sys.path and benchmarks/mppi.py would shadow the mppi package.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

from train import benchtools

PARTS = ("command", "iteration", "noise", "rollout", "costs", "update", "rollout+costs", "sum b..e", "rest",
         "jit floor")
COLUMNS = ["part", "fmplan_ms", "sharded_ms", "torch_ms", "speedup", "sharded_speedup", "fmplan_min_ms",
           "sharded_min_ms", "torch_min_ms"]
EFFICIENCY = ["planner", "part", "ms", "gflop_per_s", "of_xla_rate", "of_torch_rate", "ms_at_xla_rate"]


def _peer():
    """benchmarks/mppi_vs_torch.py as a module (this folder is no package)."""
    spec = importlib.util.spec_from_file_location("fmplan_bench_mppi_vs_torch", Path(__file__).with_name("mppi_vs_torch.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def ensemble_flops(K: int, T: int, fan_in: int = 5, hidden: int = 64, out: int = 3, members: int = 5) -> float:
    """FLOP of the ensemble's matrix products in one iteration: K samples × T steps × members × 2·(weights)."""
    return float(K * T * members * 2 * (fan_in * hidden + hidden * hidden + hidden * out))


def torch_matmul_rate(torch, n: int = 2048, repeats: int = 5) -> float:
    """This machine's float32 n³ matmul rate through torch at its current thread count, FLOP/s (median)."""
    a = torch.randn(n, n, dtype=torch.float32)
    t = benchtools.timed(lambda: torch.mm(a, a), repeats)
    return 2 * n**3 / t["median_s"]


# ------------------------------------------------------------------------------------------- fmplan
def fmplan_parts(planner, x0, goal, shard: bool) -> dict:
    """The parts of one fmplan MPPI iteration as separately jitted functions, each a blocking thunk on the
    outputs of the part before it (`planner`: `fmplan_planner(...)`; x0 (dx,), goal (dx,))."""
    import jax
    import jax.numpy as jnp
    from jax import lax

    from dynamics.protocol import predict_batch
    from mppi import core
    from mppi.mppi import sample_weights

    cfg, task = planner.config, planner.task
    K, T, du, dx = cfg.samples, cfg.horizon, task.action_dim, task.state_dim
    bounds = core.task_bounds(task)
    params = planner.default_params()
    state = planner.init(jax.random.PRNGKey(0), goal=goal)
    cost = state.cost
    constrain = lambda a, spec: a
    if shard and len(jax.local_devices()) > 1:
        from jax.sharding import Mesh, NamedSharding, PartitionSpec

        mesh = Mesh(jax.local_devices(), ("samples",))
        constrain = lambda a, spec: lax.with_sharding_constraint(a, NamedSharding(mesh, PartitionSpec(*spec)))

    @jax.jit
    def noise(key, u, std):  # (b): (K, T, du) admissible samples around u
        eps = jax.random.normal(key, (K, T, du), jnp.float32) * std
        return constrain(jnp.clip(u[None] + eps, bounds.lo, bounds.hi), ("samples",))

    @jax.jit
    def rollout(x0, v):  # (c): the model alone -> states (T, K, dx), σ (T, K)
        v = constrain(v, ("samples",))

        def body(x, u_t):
            pred = predict_batch(planner.model, x, u_t)
            return pred.mean, (pred.mean, task.sigma(pred))

        _, (xs, sig) = lax.scan(body, jnp.broadcast_to(x0, (K, dx)), jnp.swapaxes(v, 0, 1), unroll=cfg.unroll)
        return xs, sig

    @jax.jit
    def costs(xs, v, sig, cost):  # (d): S (K,) given the states
        run = jax.vmap(jax.vmap(task.running_cost, in_axes=(0, 0, 0, None)), in_axes=(0, 0, 0, None))
        S = jnp.sum(run(xs, jnp.swapaxes(v, 0, 1), sig, cost), axis=0)
        S = S + jax.vmap(task.terminal_cost, in_axes=(0, None))(xs[-1], cost)
        return jnp.nan_to_num(S, nan=core.BIG_COST, posinf=core.BIG_COST, neginf=-core.BIG_COST)

    @jax.jit
    def update(S, v, lam):  # (e): the weights and the new sequence
        w = sample_weights(S, lam)
        return jnp.clip(jnp.einsum("k,ktd->td", w, v), bounds.lo, bounds.hi), jnp.min(S), jnp.mean(S)

    @jax.jit
    def fused(x0, v, cost, key):  # (c+d) as the planner runs it
        return core.rollout_costs(planner.model, task, x0, constrain(v, ("samples",)), cost, key,
                                  sigma_at=cfg.sigma_at, unroll=cfg.unroll)

    step_jit = jax.jit(planner.step_pure)
    floor = jax.jit(lambda a: a + 1)
    x0 = jnp.asarray(x0, jnp.float32)
    key = jax.random.PRNGKey(1)
    v = noise(key, state.u, params.noise_std)
    xs, sig = rollout(x0, v)
    S = costs(xs, v, sig, cost)
    one = jnp.float32(0.0)
    b = jax.block_until_ready
    return {
        "command": lambda: b(planner.step(state, x0)),
        "iteration": lambda: b(step_jit(state, x0, params)),
        "noise": lambda: b(noise(key, state.u, params.noise_std)),
        "rollout": lambda: b(rollout(x0, v)),
        "costs": lambda: b(costs(xs, v, sig, cost)),
        "update": lambda: b(update(S, v, params.temperature)),
        "rollout+costs": lambda: b(fused(x0, v, cost, key)),
        "jit floor": lambda: b(floor(one)),
    }


def rollout_xla_flops(planner, T: int) -> float | None:
    """XLA's FLOP count of the rollout: its cost analysis of one model call over the K samples, times T."""
    import jax
    import jax.numpy as jnp

    from dynamics.protocol import predict_batch

    K, dx, du = planner.config.samples, planner.task.state_dim, planner.task.action_dim
    try:
        f = jax.jit(lambda x, u: predict_batch(planner.model, x, u))
        cost = f.lower(jnp.zeros((K, dx)), jnp.zeros((K, du))).compile().cost_analysis()
        cost = cost[0] if isinstance(cost, (list, tuple)) else cost
        return float(cost.get("flops", float("nan"))) * T
    except Exception:  # noqa: BLE001 (cost analysis is best effort)
        return None


# ------------------------------------------------------------------------------------------- pytorch_mppi
def torch_parts(tp, torch, x0) -> dict:
    """The parts of one pytorch_mppi iteration (`tp`: `torch_planner(...)`, x0 the (3,) start), each a thunk on
    the outputs of the part before it, read off its `_command` (pytorch_mppi 0.9.1)."""
    state = torch.tensor([*x0, 0.0], dtype=torch.float32)
    tp.reset()
    tp.state = state
    tp._compute_perturbed_action_and_noise()
    perturbed, noise = tp.perturbed_action.clone(), tp.noise.clone()
    K, T = perturbed.shape[:2]

    def rollout():  # (c): T calls of the batched dynamics
        s, out = state.view(1, -1).expand(K, -1), []
        for t in range(T):
            s = tp.F(s, perturbed[:, t])
            out.append(s)
        return out

    states = rollout()
    stacked = torch.stack(states, 1)[None]  # (1, K, T, nx), as pytorch_mppi stores them

    def costs():  # (d): running, terminal and action-perturbation costs given the states
        c = torch.zeros(K)
        for t in range(T):
            c = c + tp._running_cost_fn(states[t], perturbed[:, t], t).reshape(K)
        c = c + tp._terminal_state_cost_fn(stacked, perturbed[None])
        return c + torch.sum(tp.U * tp._compute_action_cost(noise), dim=(1, 2))

    cost_total = costs()

    def update():  # (e): the weights and the new sequence (tp.U left as it is)
        omega = tp._compute_weighting(cost_total)
        return (tp.U + torch.einsum("k,ktn->tn", omega, noise))[0]

    def fused():
        tp.state = state
        return tp._compute_rollout_costs(perturbed)

    return {"command": lambda: tp.command(state), "noise": tp._compute_perturbed_action_and_noise,
            "rollout": rollout, "costs": costs, "update": update, "rollout+costs": fused}


# ------------------------------------------------------------------------------------------- timing
def interleaved(thunks: dict, rounds: int, per_round: int) -> dict:
    """Time every thunk round by round (each round: `benchtools.timed(thunk, per_round)`, its median), so that a
    slow phase of a shared machine hits every thunk alike. -> {name: {"median_ms", "min_ms", "max_ms", "compile_s"}}."""
    compile_s = {name: benchtools.timed(fn, 1)["compile_s"] for name, fn in thunks.items()}
    per = {name: [] for name in thunks}
    for _ in range(rounds):
        for name, fn in thunks.items():
            per[name].append(benchtools.timed(fn, per_round)["median_s"])
    return {name: {"median_ms": 1e3 * statistics.median(t), "min_ms": 1e3 * min(t), "max_ms": 1e3 * max(t),
                   "compile_s": compile_s[name]} for name, t in per.items()}


def main(argv=None) -> int:
    p = benchtools.parser(__doc__.splitlines()[0])
    p.set_defaults(repeats=10)
    p.add_argument("--samples", type=int, nargs="*", default=None, help="K (default 1024 4096; --quick 64 256)")
    p.add_argument("--horizon", type=int, default=20)
    p.add_argument("--no-torch", action="store_true", help="fmplan only (e.g. where torch is absent)")
    p.add_argument("--torch-threads", type=int, default=os.cpu_count() or 1,
                   help="torch's intra-op threads (default all cores, as mppi_vs_torch)")
    p.add_argument("--host-devices", type=int, default=os.cpu_count() or 1,
                   help="CPU devices for fmplan's sharded run (XLA_FLAGS; only before JAX's first computation)")
    args = p.parse_args(argv)
    load_before = os.getloadavg()
    peer = _peer()
    peer.use_host_devices(args.host_devices)

    import jax
    import numpy as np

    try:
        import pytorch_mppi  # noqa: F401
        import torch

        torch.set_num_threads(args.torch_threads)
        have_torch = not args.no_torch
    except ImportError:
        have_torch = False

    Ks = args.samples or ([64, 256] if args.quick else [1024, 4096])
    T = 5 if args.quick else args.horizon
    rounds, per_round = (2, 2) if args.quick else (args.repeats, 3)
    n_dev = len(jax.local_devices())
    xla_rate = peer.matmul_rate()
    torch_rate = torch_matmul_rate(torch) if have_torch else None
    weights = peer.fit_push_ensemble(256 if args.quick else 2500, 50 if args.quick else 1500)
    x0, goal = np.asarray(peer.PUSH_START, np.float32), np.asarray(peer.PUSH_GOAL, np.float32)
    results = []
    for K in Ks:
        flops = ensemble_flops(K, T)
        planners = {"fmplan": peer.fmplan_planner("user", K, T, weights)}
        if n_dev > 1 and K % n_dev == 0:
            planners["sharded"] = peer.fmplan_planner("user", K, T, weights, shard=True)
        thunks = {}
        for name, planner in planners.items():
            thunks |= {(name, part): fn for part, fn in fmplan_parts(planner, x0, goal, name == "sharded").items()}
        if have_torch:
            tp = peer.torch_planner("user", K, T, weights)
            thunks |= {("torch", part): fn for part, fn in torch_parts(tp, torch, x0).items()}
        timed = interleaved(thunks, rounds, per_round)
        ms, low = ({who: {part: t[stat] for (w, part), t in timed.items() if w == who} for who in (*planners, "torch")}
                   for stat in ("median_ms", "min_ms"))
        for m in (*ms.values(), *low.values()):
            if "rollout" in m:
                m["sum b..e"] = sum(m[k] for k in ("noise", "rollout", "costs", "update"))
                m["rest"] = m["command"] - m["sum b..e"]
        rows = []
        for part in PARTS:
            row = {"part": part} | {f"{who}_ms": m[part] for who, m in ms.items() if part in m}
            row |= {f"{who}_min_ms": m[part] for who, m in low.items() if part in m}
            if part not in ("rest", "jit floor") and "torch_ms" in row:
                for who, col in (("fmplan", "speedup"), ("sharded", "sharded_speedup")):
                    if row.get(f"{who}_ms"):
                        row[col] = row["torch_ms"] / row[f"{who}_ms"]
            rows.append(row)
        efficiency = []
        for who, m in ms.items():
            for part in ("rollout", "command"):
                if part not in m:
                    continue
                rate = flops / (m[part] / 1e3)
                efficiency.append({"planner": who, "part": part, "ms": m[part], "gflop_per_s": rate / 1e9,
                                   "of_xla_rate": rate / xla_rate, "of_torch_rate": rate / torch_rate if torch_rate else None,
                                   "ms_at_xla_rate": 1e3 * flops / xla_rate})
        results.append({"K": K, "T": T, "ensemble_flops": flops,
                        "rollout_xla_flops": rollout_xla_flops(planners["fmplan"], T), "rows": rows,
                        "efficiency": efficiency,
                        "timings": {f"{w}/{part}": t for (w, part), t in timed.items()}})
        print(f"\nuser problem, K = {K}, T = {T}: ensemble products {flops:.3g} FLOP per iteration "
              f"({f'sharded over {n_dev} devices' if 'sharded' in planners else 'no sharded run'})")
        print(benchtools.table(rows, COLUMNS))
        print(benchtools.table(efficiency, EFFICIENCY), flush=True)
    print(f"\nfloat32 2048³ matmul rate: XLA {xla_rate / 1e9:.1f} GFLOP/s"
          + (f", torch ({torch.get_num_threads()} threads) {torch_rate / 1e9:.1f} GFLOP/s" if torch_rate else ""))
    path = benchtools.write("mppi_profile", args.out, {
        "results": results, "xla_matmul_flops_per_s": xla_rate, "torch_matmul_flops_per_s": torch_rate,
        "torch_threads": torch.get_num_threads() if have_torch else None, "host_devices": n_dev,
        "have_torch": have_torch, "quick": args.quick, "rounds": rounds, "calls_per_round": per_round,
        "load_average_before": load_before, "load_average_after": os.getloadavg()})
    print(f"-> {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
