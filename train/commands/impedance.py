"""`fmplan impedance`: the thesis's four-stage variable-impedance experiment on one task, JSON + PNGs."""

from __future__ import annotations

HELP = "run the four-stage variable-impedance experiment (online IGMM + adaptive stiffness) on one MJX task"


def add_arguments(p) -> None:
    from train.experiments.impedance import EE_KINDS, TASK_NAMES

    p.add_argument("--task", required=True, choices=TASK_NAMES, help="which task")
    p.add_argument("--trials", type=int, default=None, help="trials per stage (default 16; --quick 2)")
    p.add_argument("--steps", type=int, default=None, help="2 ms control steps per trial (default 3000; --quick 500)")
    p.add_argument("--ee", default="cartesian", choices=EE_KINDS, help="end-effector (default cartesian)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--record-every", type=int, default=None, help="log every n-th step for the plots")
    p.add_argument("--no-efferent", action="store_true", help="skip the efferent-copy variant (H2)")
    p.add_argument("--no-plots", action="store_true", help="write the JSON only")
    p.add_argument("--out", default="impedance_out", help="output folder (default impedance_out)")
    p.add_argument("--quick", action="store_true", help="tiny sizes (smoke run)")


def run(args) -> int:
    from train.experiments.impedance import ExperimentConfig, format_table, run_experiment, save_experiment, summarise

    changes = {}
    if args.trials is not None:
        changes["trials"] = args.trials
    if args.steps is not None:
        changes["steps"] = args.steps
        changes.setdefault("pretrain_steps", args.steps)
    if args.record_every is not None:
        changes["record_every"] = args.record_every
    if args.no_efferent:
        changes["efferent"] = False
    changes.update(task=args.task, ee=args.ee, seed=args.seed)
    if args.quick:
        config = ExperimentConfig.quick(**changes)
    else:
        if "steps" in changes and "record_every" not in changes and changes["steps"] % 5:
            changes["record_every"] = 1
        config = ExperimentConfig(**changes)
    result = run_experiment(config)
    print(format_table(summarise(result)))
    paths = save_experiment(result, args.out, plots=not args.no_plots)
    for kind, path in paths.items():
        print(f"{kind:>10} -> {path}")
    return 0
