"""Benchmark: the sampling-planner family on H1 (push and two-link) at equal compute per decision, and the tuner.

Every planner (`mppi.tune.make_planner`) gets the system's preset shapes — the same K samples, R rollouts,
T steps and P iterations, so the same K·R·(T + 1)·P model calls per decision — and its noise std; the other
knobs are the planners' defaults (CEM: 1/8 elites, α = 0; iCEM: β = 2, 30 % of the elites kept; SMPPI:
λ = the preset's, no smoothness cost; KMPPI: MPPI's update on 4 natural-cubic knots, λ₀ and δ the preset's). Per planner, over the same episodes (pairs across the hole or
hazard, the same keys): success, hazard (failure) and time-out rates with 95 % Wilson intervals
(`train.stats`), steps to goal over the successes against a lower bound (`train.experiments.systems`'s
systems: push — straight line less the tolerance over the longest single push of the data; arm — tip
distance less the tolerance over the longest one-step tip travel of the data), and planning ms per
decision (`mppi.runner.run_episodes`' replay timing). Extra arms: MPPI at 4× K on the push task (does
more compute close the steps gap?), CEM on 4 cubic knots on the arm. `--tune`: CMA-ES (evosax) over MPPI's
noise std and λ on 32 push episodes, the best and the preset scored on 64 held-out pairs. `--latency N`: no
episodes; each arm's closed-loop decision latency instead (one `planner.step` from one state, jitted: the
median of N after a compile call; a controller's ms per decision, where the episode rows' figure is a
64-episode batch's replay time per decision).

    python benchmarks/planners.py [--quick] [--episodes 64] [--systems push two-link] [--tune] [--latency N] [--out PATH]
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import numpy as np  # noqa: E402

from train import benchtools as _common  # noqa: E402

ARMS = {  # system -> [(label, planner, config overrides, samples multiplier)]
    "push": [("mppi", "mppi", {}, 1), ("cem", "cem", {}, 1), ("icem", "icem", {}, 1), ("ps", "ps", {}, 1),
             ("smppi", "smppi", {}, 1), ("kmppi", "kmppi", {}, 1), ("mppi 4xK", "mppi", {}, 4)],
    "two-link": [("mppi", "mppi", {}, 1), ("cem", "cem", {}, 1), ("icem", "icem", {}, 1), ("ps", "ps", {}, 1),
                 ("smppi", "smppi", {}, 1), ("kmppi", "kmppi", {}, 1),
                 ("cem 4 cubic knots", "cem", {"knots": 4, "interpolation": "cubic"}, 1)],
}


QUICK_ARMS = {"push": ("icem",), "two-link": ("cem 4 cubic knots",)}  # --quick: a smoke test (one arm each)


def run_arm(system, label, name, overrides, mult, key, timing: bool = True) -> dict:
    import dataclasses

    from mppi import run_episodes, summarize
    from mppi.tune import make_planner
    from train.stats import with_intervals

    base = dataclasses.replace(system.base, samples=system.base.samples * mult)
    planner = make_planner(name, system.model, system.task, base, **overrides)
    res = run_episodes(system.world_step, planner, system.starts, system.goals, key, system.max_steps,
                       measure_planning=timing)
    s = with_intervals(summarize(res))
    bound = system.lower_bound(system.starts, system.goals)
    succ = np.asarray(res.success)
    calls = base.samples * base.rollouts * (base.horizon + (base.sigma_at == "predicted")) * base.iterations
    return {"arm": label, "planner": name, "overrides": overrides, "samples": base.samples, "model_calls_per_decision": calls,
            **s, "lower_bound_mean": float(bound.mean()),
            "lower_bound_success_mean": float(bound[succ].mean()) if succ.any() else float("nan"),
            "planning_ms_per_decision": 1e3 * s["planning_time_per_step_s"],
            "episodes_detail": {"success": succ.tolist(), "failed": np.asarray(res.failed).tolist(),
                                "steps": np.asarray(res.steps).tolist()}}


def latency_arm(system, label, name, overrides, mult, key, repeats: int) -> dict:
    """One decision's latency: `planner.step` (validated, jitted) from the first start towards its goal."""
    import dataclasses

    from mppi.tune import make_planner

    base = dataclasses.replace(system.base, samples=system.base.samples * mult)
    planner = make_planner(name, system.model, system.task, base, **overrides)
    state = planner.init(key, goal=system.goals[0])
    x = system.starts[0]
    t = _common.timed(lambda: _common.block(planner.step(state, x)[0]), repeats=repeats)
    calls = base.samples * base.rollouts * (base.horizon + (base.sigma_at == "predicted")) * base.iterations
    return {"arm": label, "planner": name, "overrides": overrides, "samples": base.samples,
            "model_calls_per_decision": calls, "decision_ms_median": 1e3 * t["median_s"], "decision_ms_min": 1e3 * t["min_s"],
            "compile_s": t["compile_s"], "repeats": t["repeats"]}


def tune_arm(system, episodes: int, key, generations: int, population: int) -> dict:
    import jax

    from mppi.tune import episodes_objective, make_planner, tune

    planner = make_planner("mppi", system.model, system.task, system.base)
    space = {"noise_std": (0.05, 1.0), "temperature": (0.1, 10.0)}
    objective = episodes_objective(system.world_step, planner, system.starts[:episodes], system.goals[:episodes],
                                   jax.random.fold_in(key, 3), system.max_steps, list(space))
    held = episodes_objective(system.world_step, planner, system.held_starts, system.held_goals,
                              jax.random.fold_in(key, 103), system.max_steps, list(space))
    defaults = {"noise_std": float(system.base.std(1)[0]), "temperature": float(system.base.temperature)}
    r = tune(objective, space, key, method="cmaes", generations=generations, population=population, held_out=held,
             defaults=defaults)
    return {"planner": "mppi", "space": {k: list(v) for k, v in space.items()}, "tuning_episodes": episodes,
            "held_out_episodes": int(system.held_starts.shape[0]), "defaults": defaults, **r.to_dict()}


def main(argv=None) -> int:
    p = _common.parser(__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=None, help="episodes per arm (default 64; --quick 4)")
    p.add_argument("--systems", nargs="+", default=["push", "two-link"], choices=["push", "two-link"])
    p.add_argument("--arms", nargs="+", default=None, help="only these arm labels")
    p.add_argument("--tune", action="store_true", help="also the CMA-ES tuner on the push task")
    p.add_argument("--no-timing", action="store_true", help="skip the planning-time replay (halves an arm's time)")
    p.add_argument("--latency", type=int, default=0, metavar="N",
                   help="no episodes: each arm's decision latency, the median of N jitted planner.step calls")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)

    import dataclasses

    import jax

    from train.experiments.systems import build_system

    E = args.episodes or (4 if args.quick else 64)
    payload = {"seed": args.seed, "episodes": E, "quick": args.quick, "systems": {}}
    for sys_name in args.systems:
        t0 = time.perf_counter()
        system = build_system(sys_name, E, 4 if args.quick else 64, args.seed, quick=args.quick)
        setup_s = time.perf_counter() - t0
        if args.quick:
            base = dataclasses.replace(system.base, samples=16, rollouts=min(2, system.base.rollouts), iterations=2)
            system = system._replace(max_steps=3, base=base)
        key = jax.random.fold_in(jax.random.key(args.seed), 3)
        rows = []
        for label, name, overrides, mult in ARMS[sys_name]:
            if (args.arms and label not in args.arms) or (args.quick and label not in QUICK_ARMS[sys_name]):
                continue
            t1 = time.perf_counter()
            if args.latency:
                row = latency_arm(system, label, name, overrides, mult, key, args.latency)
            else:
                row = run_arm(system, label, name, overrides, mult, key, timing=not args.no_timing)
            row["arm_wall_s"] = time.perf_counter() - t1
            rows.append(row)
            payload["systems"][sys_name] = {"meta": system.meta, "setup_s": setup_s, "arms": rows}
            _common.write("planners", args.out, payload)  # after every arm: a cut-off run keeps what it measured
            if args.latency:
                print(f"{sys_name} {label}: {row['decision_ms_median']:.2f} ms/decision (median of {row['repeats']}; "
                      f"compile {row['compile_s']:.1f} s)", flush=True)
                continue
            print(f"{sys_name} {label}: success {row['success_rate']:.3f} hazard {row['failure_rate']:.3f} steps "
                  f"{row['steps_success_mean']:.1f} (bound {row['lower_bound_success_mean']:.1f}) "
                  f"{row['planning_ms_per_decision']:.2f} ms/decision ({row['arm_wall_s']:.0f} s)", flush=True)
        entry = {"meta": system.meta, "setup_s": setup_s, "arms": rows}
        if args.tune and sys_name == "push":
            gens, pop = (2, 4) if args.quick else (4, 8)
            entry["tune"] = tune_arm(system, min(32, E), jax.random.key(args.seed), gens, pop)
            t = entry["tune"]
            print(f"tune: best {t['best']} score {t['best_score']:.3f}; held-out {t['held_out']} vs preset "
                  f"{t['default_held_out']} ({t['wall_s']:.0f} s)", flush=True)
        payload["systems"][sys_name] = entry
        cols = ["arm", "success_rate", "failure_rate", "timeout_rate", "steps_success_mean", "lower_bound_success_mean",
                "planning_ms_per_decision", "model_calls_per_decision"]
        if args.latency:
            cols = ["arm", "decision_ms_median", "decision_ms_min", "compile_s", "model_calls_per_decision"]
        print(_common.table(rows, cols))
    path = _common.write("planners", args.out, payload)
    print(f"-> {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
