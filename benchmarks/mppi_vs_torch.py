"""fmplan's MPPI against pytorch_mppi on the same problems, same K, T, λ and noise, in one process.

Problems:
  push      the thesis's push task: a 5-member ensemble of (64, 64) tanh MLPs, fitted here to 2500 pushes
            of the MJX push world (the same weights in both planners), cost γ·σ + eᵀQe + uᵀRu with σ the
            members' disagreement; the episode runs in the MJX push world.
  user      the push task with the same ensemble written as a user writes a per-sample model: `model(x, u)`
            on one item, `einsum` over the members, no `dynamics.layers` (fmplan vmaps it over the samples;
            pytorch_mppi runs its batched twin, the push problem's torch dynamics).
  push-bf16 the push problem with the ensemble's (64 × 64) and (64 × 3) products in bfloat16 with float32
            accumulation (`preferred_element_type`; tanh, sums and the planner stay float32), for CPUs
            with bf16 matrix units (AMX, AVX-512 BF16). pytorch_mppi runs its float32 twin, as a user
            runs it. The row also gives the first action's |u_bf16 − u_f32| for the same key, and the
            spread of that action over keys for scale.
  pendulum  pytorch_mppi's own pendulum swing-up (known dynamics, dt = 0.05, |u| ≤ 2) from hanging down.

fmplan runs twice: as is, and with `shard_samples` (the K samples split over the host's CPU devices,
`--host-devices`, default all cores: XLA:CPU alone keeps ~1.2 of 2 cores busy at K = 1024). Both do one MPPI iteration per command (pytorch_mppi's scheme: fmplan with iterations = 1, δ = 0, no
nominal sample), so "ms per command" compares like with like. The episode cost is the summed running
cost of the executed trajectory. Also: the FLOP count of one fmplan iteration (XLA's cost analysis of
the unrolled horizon; the push ensemble's matrix products alone are K·T·5·2·(5·64 + 64·64 + 64·3)), and
the fraction of this machine's measured float32 matmul rate that it reaches.

    python benchmarks/mppi_vs_torch.py [--quick] [--samples 256 1024 ...] [--out results.json]
"""

from __future__ import annotations

import math
import os
import sys
import time
from pathlib import Path

# Run as a script, this folder would head sys.path and benchmarks/mppi.py would shadow the mppi package.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

from train import benchtools as _common  # noqa: E402
import numpy as np  # noqa: E402

HIDDEN = 64
MEMBERS = 5
PUSH_GOAL = (7.0, 7.0, 0.0)
PUSH_START = (2.5, 3.0, 0.0)
Q = (1.0, 1.0, 0.0)
R = (0.17,)
GAMMA = 20.0
PUSH_PROBLEMS = ("push", "user", "push-bf16")


# ------------------------------------------------------------------------------------------- models
def fit_push_ensemble(n: int, steps: int, seed: int = 0) -> dict:
    """Fit a 5 x (64, 64) tanh MLP ensemble to pushes of the MJX world; returns numpy weights."""
    import jax
    import jax.numpy as jnp
    import optax

    from sims.push import PushConfig, PushWorld, collect

    world = PushWorld(PushConfig())
    ds = collect(world, jax.random.PRNGKey(seed), n)
    feats = push_features(jnp, ds.x, ds.u)
    delta = ds.x_next - ds.x
    delta = delta.at[:, 2].set(jnp.arctan2(jnp.sin(delta[:, 2]), jnp.cos(delta[:, 2])))
    scale = jnp.std(delta, axis=0) + 1e-6

    def init(key):
        k1, k2, k3 = jax.random.split(key, 3)
        glorot = jax.nn.initializers.glorot_normal()
        return {"w1": glorot(k1, (5, HIDDEN)), "b1": jnp.zeros(HIDDEN), "w2": glorot(k2, (HIDDEN, HIDDEN)),
                "b2": jnp.zeros(HIDDEN), "w3": glorot(k3, (HIDDEN, 3)), "b3": jnp.zeros(3)}

    def mlp(p, f):
        h = jnp.tanh(f @ p["w1"] + p["b1"])
        h = jnp.tanh(h @ p["w2"] + p["b2"])
        return h @ p["w3"] + p["b3"]

    keys = jax.random.split(jax.random.PRNGKey(seed + 1), MEMBERS)
    params = jax.vmap(init)(keys)
    boot = jax.vmap(lambda k: jax.random.randint(k, (n,), 0, n))(keys)  # a bootstrap per member
    opt = optax.adam(3e-3)
    state = jax.vmap(opt.init)(params)

    def loss(p, idx):
        return jnp.mean((mlp(p, feats[idx]) - delta[idx] / scale) ** 2)

    @jax.jit
    def train(params, state):
        def step(carry, _):
            params, state = carry
            g = jax.vmap(jax.grad(loss))(params, boot)
            upd, state = jax.vmap(opt.update)(g, state)
            return (optax.apply_updates(params, upd), state), None

        return jax.lax.scan(step, (params, state), None, length=steps)[0]

    params, _ = train(params, state)
    out = {k: np.asarray(v, np.float32) for k, v in params.items()}
    out["w3"] = out["w3"] * np.asarray(scale, np.float32)  # fold the output scale into the last layer
    out["b3"] = out["b3"] * np.asarray(scale, np.float32)
    return out


def push_features(xp, x, u):
    """(x/10, y/10, cos θ, sin θ, u): the MLP's input, for jax.numpy or torch (xp)."""
    return xp.stack([x[..., 0] / 10.0, x[..., 1] / 10.0, xp.cos(x[..., 2]), xp.sin(x[..., 2]), u[..., 0]], -1)


def jax_push_model(weights, matmul_dtype=None):
    """The hand-laid push ensemble (one item); matmul_dtype "bfloat16": its hidden and output products take
    bf16 inputs and accumulate in float32."""
    import jax.numpy as jnp

    from dynamics.protocol import Prediction

    import jax

    from dynamics.layers import matmul

    w = {k: jnp.asarray(v) for k, v in weights.items()}
    low = jnp.dtype(matmul_dtype) if matmul_dtype else None
    if low is not None:
        w |= {k: w[k].astype(low) for k in ("w2", "w3")}

    def dot(h, wk):  # (M, i) x (M, i, j) -> (M, j), float32 out
        if low is None:
            return jnp.einsum("mi,mij->mj", h, wk)
        return jnp.einsum("mi,mij->mj", h.astype(low), wk, preferred_element_type=jnp.float32)

    def model(x, u):  # one item: x (3,), u (1,) -> Prediction; vmapped by the planner
        f = push_features(jnp, x, u)
        # the 5-input first layer as multiply-adds (dynamics.layers: XLA:CPU's dot is slow at fan-in 5)
        h = jnp.tanh(jax.vmap(matmul, (None, 0))(f, w["w1"]) + w["b1"])
        h = jnp.tanh(dot(h, w["w2"]) + w["b2"])
        d = dot(h, w["w3"]) + w["b3"]  # (M, 3)
        mean = x + jnp.mean(d, 0)
        epi = jnp.var(d, 0)
        return Prediction(mean, epi, epi)

    return model


def jax_user_model(weights):
    """The ensemble as a user writes it: one item, einsum over the members (no hand-laid layers)."""
    import jax.numpy as jnp

    from dynamics.protocol import Prediction

    w = {k: jnp.asarray(v) for k, v in weights.items()}

    def model(x, u):  # x (3,), u (1,) -> Prediction of the next state (3,), σ² the members' variance
        f = push_features(jnp, x, u)
        h = jnp.tanh(jnp.einsum("i,mij->mj", f, w["w1"]) + w["b1"])
        h = jnp.tanh(jnp.einsum("mi,mij->mj", h, w["w2"]) + w["b2"])
        d = jnp.einsum("mi,mij->mj", h, w["w3"]) + w["b3"]  # (M, 3)
        return Prediction(x + jnp.mean(d, 0), jnp.var(d, 0), jnp.var(d, 0))

    return model


def torch_push_dynamics(weights, torch, device="cpu"):
    """pytorch_mppi dynamics on the augmented state (x, y, θ, σ): σ of the last prediction rides along so
    that the running cost can read it (pytorch_mppi's cost sees only states and actions)."""
    w = {k: torch.tensor(v, device=device) for k, v in weights.items()}

    def dynamics(state, action):
        x = state[:, :3]
        f = push_features(torch, x, action)
        h = torch.tanh(torch.einsum("ki,mij->mkj", f, w["w1"]) + w["b1"][:, None])
        h = torch.tanh(torch.einsum("mki,mij->mkj", h, w["w2"]) + w["b2"][:, None])
        d = torch.einsum("mki,mij->mkj", h, w["w3"]) + w["b3"][:, None]  # (M, K, 3)
        mean = x + d.mean(0)
        sigma = torch.sqrt(torch.clamp(d.var(0, unbiased=False).sum(-1), min=1e-12))
        return torch.cat([mean, sigma[:, None]], -1)

    return dynamics


def pendulum_step(xp, state, u):
    """pytorch_mppi's pendulum example (g = 10, m = l = 1, dt = 0.05); state (..., 2), u (..., 1)."""
    g, m, l, dt = 10.0, 1.0, 1.0, 0.05
    u = xp.clip(u[..., 0], -2.0, 2.0)
    th, thdot = state[..., 0], state[..., 1]
    newthdot = thdot + (-3 * g / (2 * l) * xp.sin(th + math.pi) + 3.0 / (m * l**2) * u) * dt
    newthdot = xp.clip(newthdot, -8.0, 8.0)
    newth = th + newthdot * dt
    return xp.stack([((newth + math.pi) % (2 * math.pi)) - math.pi, newthdot], -1)


def pendulum_cost(xp, state):
    th = ((state[..., 0] + math.pi) % (2 * math.pi)) - math.pi
    return th**2 + 0.1 * state[..., 1] ** 2


# ------------------------------------------------------------------------------------------- planners
def fmplan_planner(problem: str, K: int, T: int, weights=None, shard: bool = False, unroll: int = 1):
    import jax.numpy as jnp

    from mppi.mppi import MPPI, MPPIConfig
    from mppi.task import QuadraticTask

    # sigma_at="input": the running cost of step j sees σ of the prediction that produced x_{j+1}, as in
    # pytorch_mppi, whose cost reads the σ that the dynamics appended to the new state (and T model calls)
    common = dict(samples=K, horizon=T, iterations=1, adapt=0.0, temperature=1.0, patience=0, include_nominal=False,
                  sigma_at="input", shard_samples=shard, unroll=unroll)
    if problem in PUSH_PROBLEMS:
        # running γ·σ + eᵀQe + uᵀRu, terminal eᵀQe, e = x − goal with θ wrapped; σ = sqrt(Σ epistemic var);
        # u clipped to [0, 1] (not periodic: pytorch_mppi clips); the goal is set by `planner.init(goal=...)`
        task = QuadraticTask(state_dim=3, action_dim=1, u_min=(0.0,), u_max=(1.0,), u_init=(0.5,), angle_dims=(2,),
                             q=Q, r=R, gamma=GAMMA, uncertainty="epistemic")
        model = {"push": lambda: jax_push_model(weights), "user": lambda: jax_user_model(weights),
                 "push-bf16": lambda: jax_push_model(weights, "bfloat16")}[problem]()
        return MPPI(model, task, MPPIConfig(noise_std=0.3, **common))
    cfg = MPPIConfig(noise_std=1.0, **common)
    return MPPI(lambda x, u: pendulum_step(jnp, x, u), lambda x, u, s: pendulum_cost(jnp, x), None, cfg,
                state_dim=2, action_dim=1, u_min=(-2.0,), u_max=(2.0,), u_init=(0.0,))


def torch_planner(problem: str, K: int, T: int, weights=None, device: str = "cpu"):
    import torch
    from pytorch_mppi import MPPI as TorchMPPI

    common = dict(num_samples=K, horizon=T, lambda_=1.0, device=device, sample_null_action=False)
    t = lambda v: torch.tensor(v, device=device)  # noqa: E731
    if problem in PUSH_PROBLEMS:
        goal = t(PUSH_GOAL)
        q, r = t(Q), t(R)

        def err(s):
            e = s[..., :3] - goal
            return torch.cat([e[..., :2], torch.atan2(torch.sin(e[..., 2:3]), torch.cos(e[..., 2:3]))], -1)

        def running(state, action):
            e = err(state)
            return GAMMA * state[:, 3] + (e * e * q).sum(-1) + (action * action * r).sum(-1)

        def terminal(states, actions):
            e = err(states[..., -1, :])
            return (e * e * q).sum(-1).reshape(-1)

        return TorchMPPI(torch_push_dynamics(weights, torch, device), running, 4, t([[0.09]]),
                         terminal_state_cost=terminal, u_min=t([0.0]), u_max=t([1.0]), u_init=t([0.5]), **common)
    return TorchMPPI(lambda s, a: pendulum_step(torch, s, a), lambda s, a: pendulum_cost(torch, s), 2,
                     t([[1.0]]), u_min=t([-2.0]), u_max=t([2.0]), u_init=t([0.0]), **common)


# ------------------------------------------------------------------------------------------- episodes
def run_fmplan(problem, planner, steps, world_step, seed: int = 0):
    import jax
    import jax.numpy as jnp

    push = problem in PUSH_PROBLEMS
    if push:
        x = jnp.asarray(PUSH_START, jnp.float32)
        goal = np.asarray(PUSH_GOAL)
    else:
        x = jnp.asarray([math.pi, 0.0], jnp.float32)
    state = planner.init(jax.random.PRNGKey(seed), goal=PUSH_GOAL if push else None)
    u, _, _ = planner.step(state, x)  # compile
    jax.block_until_ready(u)
    times, cost = [], 0.0
    for _ in range(steps):
        t0 = time.perf_counter()
        u, state, _ = planner.step(state, x)
        u = jax.block_until_ready(u)
        times.append(time.perf_counter() - t0)
        x = world_step(x, u)
        xn = np.asarray(x)
        cost += float(((xn[:2] - goal[:2]) ** 2).sum() if push else pendulum_cost(np, xn))
    return times, cost


def first_action_agreement(planner, reference, x0, seeds: int) -> dict:
    """The first command's action of `planner` against `reference` (same keys 0..seeds−1, from x0): mean
    |u − u_ref|, and the mean |u_ref(key a) − u_ref(key b)| over key pairs (the sampling's own spread)."""
    import itertools

    import jax

    def first(p, seed):
        return float(np.asarray(p.step(p.init(jax.random.PRNGKey(seed), goal=PUSH_GOAL), x0)[0])[0])

    u = [first(planner, e) for e in range(max(seeds, 2))]
    ref = [first(reference, e) for e in range(max(seeds, 2))]
    spread = [abs(a - b) for a, b in itertools.combinations(ref, 2)]
    return {"action_diff_vs_f32": float(np.mean(np.abs(np.subtract(u, ref)))),
            "action_spread_over_keys": float(np.mean(spread))}


def run_torch(problem, planner, steps, world_step, device: str = "cpu", seed: int = 0):
    import torch

    torch.manual_seed(seed)
    push = problem in PUSH_PROBLEMS
    if push:
        x = np.asarray(PUSH_START, np.float32)
        goal = np.asarray(PUSH_GOAL)
        state = lambda x: torch.tensor([*x, 0.0], device=device)  # noqa: E731
    else:
        x = np.asarray([math.pi, 0.0], np.float32)
        state = lambda x: torch.tensor(x, device=device)  # noqa: E731
    planner.command(state(x))  # warm up
    planner.reset()
    times, cost = [], 0.0
    for _ in range(steps):
        t0 = time.perf_counter()
        u = planner.command(state(x))
        if device != "cpu":
            torch.cuda.synchronize()
        times.append(time.perf_counter() - t0)
        x = np.asarray(world_step(x, u.cpu().numpy().astype(np.float32)))
        cost += float(((x[:2] - goal[:2]) ** 2).sum() if push else pendulum_cost(np, x))
    return times, cost


def matmul_rate() -> float:
    """This machine's float32 matmul rate through XLA, FLOP/s (2048^3 product, median of 5)."""
    import jax
    import jax.numpy as jnp

    a = jax.random.normal(jax.random.PRNGKey(0), (2048, 2048), jnp.float32)
    f = jax.jit(lambda a: a @ a)
    t = _common.timed(lambda: f(a).block_until_ready(), 5)
    return 2 * 2048**3 / t["median_s"]


def iteration_flops(planner, x) -> float | None:
    """XLA's FLOP count of one iteration of `planner`. Its cost analysis counts a loop body once, whatever
    the trip count, so pass a planner whose horizon scan is fully unrolled (`fmplan_planner(unroll=T)`)."""
    import jax

    state = planner.init(jax.random.PRNGKey(0))
    try:
        cost = jax.jit(planner.step_pure).lower(state, x, planner.default_params()).compile().cost_analysis()
        cost = cost[0] if isinstance(cost, (list, tuple)) else cost
        return float(cost.get("flops", float("nan")))
    except Exception:  # cost analysis is best effort on some backends
        return None


def use_host_devices(n: int) -> None:
    """Split this host's CPU into n XLA devices (for `shard_samples`). XLA reads XLA_FLAGS when its CPU backend
    starts (the first computation), not when jax is imported: call this before anything is computed."""
    if n > 1 and "device_count" not in os.environ.get("XLA_FLAGS", ""):
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") +
                                   f" --xla_force_host_platform_device_count={n}").strip()


def main(argv=None) -> int:
    p = _common.parser(__doc__.splitlines()[0])
    p.add_argument("--samples", type=int, nargs="*", default=None)
    p.add_argument("--horizon", type=int, default=20)
    p.add_argument("--episodes", type=int, default=None, help="episodes per planner and K (default 3; --quick 1)")
    p.add_argument("--problems", nargs="*", default=["push", "user", "push-bf16", "pendulum"],
                   choices=("push", "user", "push-bf16", "pendulum"))
    p.add_argument("--no-torch", action="store_true", help="fmplan only (e.g. where torch is absent)")
    p.add_argument("--torch-device", default="cpu", help="torch device for pytorch_mppi (cpu or cuda)")
    p.add_argument("--host-devices", type=int, default=os.cpu_count() or 1,
                   help="CPU devices for fmplan's sharded run (XLA_FLAGS; only before JAX's first computation)")
    args = p.parse_args(argv)
    use_host_devices(args.host_devices)

    import jax
    import jax.numpy as jnp

    try:
        import pytorch_mppi  # noqa: F401
        import torch

        torch.set_num_threads(os.cpu_count() or 1)
        have_torch = not args.no_torch
    except ImportError:
        have_torch = False

    Ks = args.samples or ([64, 256] if args.quick else [256, 1024, 4096, 16384])
    T = 5 if args.quick else args.horizon
    steps = {"push": 3 if args.quick else 12, "pendulum": 5 if args.quick else 60}
    steps["user"] = steps["push-bf16"] = steps["push"]
    rate = matmul_rate()
    push = any(problem in PUSH_PROBLEMS for problem in args.problems)  # the ensemble and the MJX world
    weights = fit_push_ensemble(256 if args.quick else 2500, 50 if args.quick else 1500) if push else None

    from sims.push import PushConfig, PushWorld

    push_step = jax.jit(PushWorld(PushConfig()).step) if push else None
    pend_step = jax.jit(lambda x, u: pendulum_step(jnp, x, u))
    world_steps = {"push": push_step, "user": push_step, "push-bf16": push_step, "pendulum": pend_step}
    rows = []
    E = args.episodes or (1 if args.quick else 3)

    def episodes(problem, run, planner, *extra):
        """E episodes (seeds 0..E-1): every command's time and the mean and std of the episode costs."""
        times, costs = [], []
        for e in range(E):
            t, c = run(problem, planner, steps[problem], *extra, seed=e)
            times += t
            costs.append(c)
        return times, float(np.mean(costs)), float(np.std(costs))

    def figures(prefix, times, cost, cost_sd):
        return {f"{prefix}_ms": 1e3 * float(np.median(times)), f"{prefix}_ms_min": 1e3 * min(times),
                f"{prefix}_ms_max": 1e3 * max(times), f"{prefix}_episode_cost": cost, f"{prefix}_episode_cost_sd": cost_sd}

    n_dev = len(jax.local_devices())
    for problem in args.problems:
        for K in Ks:
            planner = fmplan_planner(problem, K, T, weights)
            x0 = jnp.asarray(PUSH_START if problem in PUSH_PROBLEMS else (math.pi, 0.0), jnp.float32)
            flops = iteration_flops(fmplan_planner(problem, K, T, weights, unroll=T), x0)
            row = {"problem": problem, "K": K, "T": T, "episodes": E, "flops_per_iter": flops}
            row |= figures("fmplan", *episodes(problem, run_fmplan, planner, world_steps[problem]))
            row["matmul_fraction"] = (flops / (row["fmplan_ms"] / 1e3) / rate) if flops else None
            if problem == "push-bf16":
                row |= first_action_agreement(planner, fmplan_planner("push", K, T, weights), x0, E)
            if n_dev > 1 and K % n_dev == 0:
                sp = fmplan_planner(problem, K, T, weights, shard=True)
                row |= figures("sharded", *episodes(problem, run_fmplan, sp, world_steps[problem])) | {"devices": n_dev}
            if have_torch:
                tp = torch_planner(problem, K, T, weights, args.torch_device)
                step = world_steps[problem]
                ws = lambda x, u: np.asarray(step(jnp.asarray(x), jnp.asarray(u)))  # noqa: E731 (numpy in, numpy out)
                row |= figures("torch", *episodes(problem, run_torch, tp, ws, args.torch_device))
                row["speedup"] = row["torch_ms"] / row["fmplan_ms"]
                if "sharded_ms" in row:
                    row["sharded_speedup"] = row["torch_ms"] / row["sharded_ms"]
            rows.append(row)
            print(f"{problem} K={K}: fmplan {row['fmplan_ms']:.2f} ms" +
                  (f", sharded {row['sharded_ms']:.2f} ms" if "sharded_ms" in row else "") +
                  (f", torch {row['torch_ms']:.2f} ms" if have_torch else ""), flush=True)
    cols = ["problem", "K", "T", "fmplan_ms", "sharded_ms", "torch_ms", "speedup", "sharded_speedup",
            "fmplan_episode_cost", "sharded_episode_cost", "torch_episode_cost", "flops_per_iter", "matmul_fraction",
            "action_diff_vs_f32", "action_spread_over_keys"]
    print(_common.table(rows, cols))
    print(f"measured float32 matmul rate: {rate / 1e9:.1f} GFLOP/s")
    path = _common.write("mppi_vs_torch", args.out, {"rows": rows, "matmul_flops_per_s": rate, "quick": args.quick,
                                                     "host_devices": n_dev,
                                                     "steps_per_episode": steps, "have_torch": have_torch})
    print(f"-> {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
