"""`fmplan push`: the push-planning experiments H1–H3 of the thesis's Chapter 3, JSON + PNGs."""

from __future__ import annotations

HELP = "run the push-planning experiments H1 (uncertainty cost vs none), H2 (physics vs GP vs E-MDN), H3 (Alg. 1 vs 2)"


def add_arguments(p) -> None:
    p.add_argument("--experiment", default="h1", choices=("h1", "h2", "h3", "all"), help="which experiment (default h1)")
    p.add_argument("--episodes", type=int, default=None, help="start/goal pairs per setting (default 64; --quick 8)")
    p.add_argument("--max-pushes", type=int, default=None, help="pushes per episode (default 40)")
    p.add_argument("--preset", default="tuned", choices=("tuned", "thesis"), help="planner parameters (default tuned)")
    p.add_argument("--gamma", type=float, default=None, help="uncertainty weight γ (default: the preset's)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="push_out", help="output folder (default push_out)")
    p.add_argument("--quick", action="store_true", help="8 episodes per setting, 4 in H2 (a few minutes on 2 cores)")


def _line(s: dict) -> str:
    import math

    text = (f"  {s['label']:36s} success {s['success_rate']:6.1%}  hole {s['failure_rate']:6.1%}  "
            f"pushes to goal {s['steps_success_mean']:5.1f}  iterations/push {s['iterations_per_step']:4.1f}")
    if math.isfinite(s.get("latency_per_step_s", float("nan"))):
        text += f"  planning {1e3 * s['latency_per_step_s']:.1f} ms/push (one episode)"
    if math.isfinite(s.get("planning_time_per_step_s", float("nan"))):
        text += f", {1e3 * s['planning_time_per_step_s']:.1f} ms/push (batch, amortised)"
    return text


def run(args) -> int:
    from train.experiments.push import PushSetup, run_experiments

    changes = {"preset": args.preset, "gamma": args.gamma, "seed": args.seed}
    if args.episodes is not None:
        changes["episodes"] = args.episodes
    if args.max_pushes is not None:
        changes["max_pushes"] = args.max_pushes
    setup = PushSetup.quick(**changes) if args.quick else PushSetup(**changes)
    names = ["h1", "h2", "h3"] if args.experiment == "all" else [args.experiment]
    results = run_experiments(names, setup, args.out)
    for name, r in results.items():
        print(f"{name}:")
        for arm in r["arms"].values():
            print(_line(arm))
        for fig in r.get("figures", []):
            print(f"  figure -> {args.out}/{fig}")
        print(f"  numbers -> {args.out}/{name}.json")
    return 0
