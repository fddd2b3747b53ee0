"""`fmplan sweep`: planner or controller parameters over a grid or random samples, in one compiled call."""

from __future__ import annotations

HELP = "sweep planner (push) or controller (impedance) parameters: one compiled call per shape"


def add_arguments(p) -> None:
    p.add_argument("target", choices=("push", "impedance"), help="what to sweep")
    p.add_argument("--param", action="append", default=[], metavar="SPEC",
                   help="name=lo:hi:n, name=v1,v2,... (repeatable; grid = Cartesian product). push: gamma, "
                        "temperature|lambda, adapt|delta, noise, q_scale, r_scale; impedance: k_free, k_max, "
                        "slope, centre, novelty")
    p.add_argument("--shape", action="append", default=[], metavar="SPEC",
                   help="shape parameter, one compilation per value: push samples=..., horizon=...; "
                        "impedance capacity=...")
    p.add_argument("--random", type=int, default=None, metavar="N", help="N uniform draws instead of the grid")
    p.add_argument("--episodes", type=int, default=64, help="push: episodes per configuration")
    p.add_argument("--trials", type=int, default=16, help="impedance: trials per configuration")
    p.add_argument("--task", default="spring", help="impedance task")
    p.add_argument("--steps", type=int, default=None, help="impedance: control steps per trial")
    p.add_argument("--metric", default=None, help="metric to plot (default success_rate / rms_mean)")
    p.add_argument("--quick", action="store_true", help="small experiment sizes")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="sweep-out", help="folder for sweep.csv, sweep.json, sweep.png")


def run(args) -> int:
    from train.sweep import (IMPEDANCE_PARAMS, IMPEDANCE_SHAPES, PUSH_PARAMS, PUSH_SHAPES, check_table, check_values,
                             grid_table, impedance_defaults, impedance_target, parse_param, push_setup, push_target,
                             random_table, rows, run_sweep, write_outputs)

    push = args.target == "push"
    known, shape_names = (PUSH_PARAMS, PUSH_SHAPES) if push else (IMPEDANCE_PARAMS, IMPEDANCE_SHAPES)
    specs = [parse_param(s, list(known)) for s in args.param]
    shapes = [parse_param(s, list(shape_names)) for s in args.shape]
    if not specs:
        raise ValueError(f"give at least one --param; known: {', '.join(known)}")
    for s in shapes:
        if any(v != int(v) or v < 1 for v in s.values):
            raise ValueError(f"shape parameter {s.name} needs positive integer values, got {s.values}")
    if push and args.episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {args.episodes}")
    if not push and args.trials < 1:
        raise ValueError(f"--trials must be >= 1, got {args.trials}")
    if args.random is not None and args.random < 1:
        raise ValueError(f"--random must be >= 1, got {args.random}")
    for s in specs:  # the whole range of a random search, not only the values drawn
        check_values(s.name, (s.low, s.high, *s.values), args.target)
    table = random_table(specs, args.random, args.seed) if args.random else grid_table(specs)
    if push:
        check_table(table, "push")
    else:
        defaults, k_bounds = impedance_defaults()
        check_table(table, "impedance", defaults, k_bounds)
        if args.steps is not None and args.steps < 1:
            raise ValueError(f"--steps must be >= 1, got {args.steps}")
    from train.data import check_output_dir

    check_output_dir(args.out, files=("sweep.csv", "sweep.json", "sweep.png"))
    metric = args.metric or ("success_rate" if push else "rms_mean")

    import itertools

    all_rows, timings, model = [], [], None
    shape_grid = list(itertools.product(*(s.values for s in shapes))) or [()]
    for shape_values in shape_grid:
        shape = {s.name: int(v) for s, v in zip(shapes, shape_values)}
        if push:
            if model is None:
                from train.experiments.push import lesion_model

                print("fitting the E-MDN on lesioned pushes ...", flush=True)
                model = lesion_model(push_setup(args.episodes, args.quick, args.seed))
            target = push_target(args.episodes, args.quick, args.seed, model=model, **shape)
        else:
            target = impedance_target(args.trials, args.task, args.steps, args.quick, args.seed, **shape)
        metrics, timing = run_sweep(target.fn, table, target.key)
        timing["per_decision_s"] = timing["run_s"] / (timing["configs"] * target.decisions)
        timings.append({**shape, **timing})
        all_rows += [{**shape, **r} for r in rows(table, metrics)]
        print(f"{shape or 'sweep'}: {timing['configs']} configurations in {timing['run_s']:.1f} s "
              f"(+ {timing['compile_s']:.1f} s compile) on {timing['devices']} device(s)", flush=True)
    meta = {**target.meta, "params": [s.name for s in specs], "shapes": [s.name for s in shapes],
            "timings": timings, "random": args.random, "seed": args.seed}
    paths = write_outputs(args.out, all_rows, meta, [s.name for s in specs], metric)
    print(f"sweep -> {paths['csv']}, {paths['json']}, {paths['png']}")
    return 0
