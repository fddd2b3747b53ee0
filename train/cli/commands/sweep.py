"""`fmplan sweep`: planner or controller parameters over a grid or random samples, in one compiled call."""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass, field

from train.cli.commands import add_force_flag

HELP = "sweep planner (push) or controller (impedance) parameters: one compiled call per shape"
_log = logging.getLogger(__name__)


TARGETS = ("push", "impedance")


@dataclass(frozen=True)
class SweepConfig:
    """The sizes and axes of `fmplan sweep` (the planner and experiment are the sweep targets' defaults:
    `train.experiments.sweeps.push_target`, `train.experiments.sweeps.impedance_target`)."""

    target: str | None = field(default=None, metadata={"help": "what to sweep (also the positional argument)"})
    planner: str = field(default="mppi", metadata={"help": "push: the planner (mppi, kmppi, cem, icem, ps, smppi; "
                                                           "as fmplan tune's --planner)"})
    param: tuple[str, ...] = field(default=(), metadata={
        "help": "name=lo:hi:n or name=v1,v2 (grid = Cartesian product). push: gamma, q_scale, r_scale and the "
                "planner's traced params (mppi, kmppi: temperature|lambda, adapt|delta, noise|noise_std; cem: "
                "noise_std, smoothing, elite_fraction; icem: those and beta; smppi: temperature|lambda, noise_std, "
                "smoothness; ps: noise_std); impedance: k_free, k_max, slope, centre, novelty"})
    shape: tuple[str, ...] = field(default=(), metadata={
        "help": "shape parameter name=v1,v2, one compilation per value: push samples or horizon; impedance "
                "capacity"})
    random: int | None = field(default=None, metadata={"help": "N uniform draws instead of the grid"})
    episodes: int = field(default=64, metadata={"help": "push: episodes per configuration"})
    trials: int = field(default=16, metadata={"help": "impedance: trials per configuration"})
    task: str = field(default="spring", metadata={"help": "impedance task"})
    steps: int | None = field(default=None, metadata={"help": "impedance: control steps per trial (none: the "
                                                               "experiment's)"})
    metric: str | None = field(default=None, metadata={"help": "metric to plot (none: success_rate / rms_mean)"})
    quick: bool = field(default=False, metadata={"help": "small experiment sizes"})
    model: str | None = field(default=None, metadata={
        "help": "push: a model checkpoint (fmplan train: E-MDN or GP of the push pose) instead of collecting and "
                "fitting 2500 pushes", "path": True})
    data: str | None = field(default=None, metadata={
        "help": "push: a data set (fmplan collect): the E-MDN is fitted to it instead of 2500 collected pushes "
                "(with --model: not refitted)", "path": True})
    seed: int = 0


def schema():
    from train.cli.commands import PLANNERS
    from train.cli.config import Part, Schema

    return Schema("sweep", [Part("", SweepConfig())], choices={"target": TARGETS, "planner": PLANNERS})


def add_arguments(p) -> None:
    p.add_argument("positional_target", nargs="?", metavar="{push,impedance}", default=None,
                   help="what to sweep (or --target, or `target` in --config; two different ones are refused)")
    schema().add_arguments(p)
    p.add_argument("--out", default="sweep-out", help="folder for sweep.csv, sweep.json, sweep.png")
    add_force_flag(p, "the files it writes in --out")
    g = p.add_argument_group("processes", "one sweep over several processes (train/sweep.py: jax.distributed)")
    g.add_argument("--processes", type=int, default=1, metavar="N", help="start this many processes on this host (CPU: one "
                   "device each, gloo collectives) and shard the configurations over all of them")
    g.add_argument("--coordinator", default=None, help="host:port of process 0, for a run over several hosts "
                   "(each host: the same command with --num-processes and its --process-id)")
    g.add_argument("--num-processes", type=int, default=None, help="processes in all (with --coordinator)")
    g.add_argument("--process-id", type=int, default=None, help="this process's id, 0 .. N-1 (with --coordinator; "
                   "process 0 writes the outputs)")


def _without_processes(argv: list[str]) -> list[str]:
    """argv without `--processes N` / `--processes=N` (the children of a local launch get cluster flags)."""
    out, skip = [], False
    for a in argv:
        if skip:
            skip = False
        elif a == "--processes":
            skip = True
        elif not a.startswith("--processes="):
            out.append(a)
    return out


def _target(args) -> None:
    """Merge the positional target into args.target / config_values; a second, different one is refused (issue 31:
    `sweep push --target impedance` swept impedance without a word)."""
    pos = getattr(args, "positional_target", None)
    if pos is None:
        return
    other = args.config_values.get("target")
    if other is not None and other != pos:
        raise ValueError(f"two targets: {pos!r} (positional) and {other!r} (--target or the config file's target); "
                         "give one")
    args.config_values["target"] = args.target = pos


def run(args) -> int:
    """Join or launch the processes of the run (before JAX's first computation), run the sweep, wait for them."""
    from train.sweep import join_cluster, launch_local

    _target(args)

    cluster = (args.coordinator, args.num_processes, args.process_id)
    if args.processes < 1:
        raise ValueError(f"--processes must be >= 1, got {args.processes}")
    cores = os.cpu_count() or 1
    if args.processes > cores:  # each is one CPU device: more than the cores run no faster and can exhaust the host
        raise ValueError(f"--processes must be at most this machine's {cores} CPU cores, got {args.processes}")
    if args.processes > 1 and any(v is not None for v in cluster):
        raise ValueError("give either --processes (this host) or --coordinator/--num-processes/--process-id")
    if any(v is not None for v in cluster) and any(v is None for v in cluster):
        raise ValueError("a run over several hosts needs all of --coordinator, --num-processes and --process-id")
    children = []
    if args.processes > 1:
        from train.io.provenance import command_line

        coordinator, children = launch_local(_without_processes(command_line()[1:]), args.processes)
        cluster = (coordinator, args.processes, 0)
    try:
        if cluster[0] is not None:
            join_cluster(*cluster)
        rc = _run(args, writes=cluster[2] in (None, 0))
        if cluster[0] is not None:  # every process leaves together (a barrier), before this one waits for its children
            import jax

            jax.distributed.shutdown()
    except BaseException:
        for c in children:  # this process failed: the others would wait for it
            c.kill()
        raise
    for c in children:  # they end with the sweep; one that hangs is stopped
        try:
            c.wait(timeout=120)
        except Exception:
            c.kill()
            c.wait()
    failed = [c.returncode for c in children if c.returncode != 0]
    if failed:
        raise ValueError(f"{len(failed)} of the {len(children)} other processes failed (exit {failed})")
    return rc


def _run(args, writes: bool = True) -> int:
    import itertools

    from mppi.search import evaluate, rows
    from train.experiments.sweeps import (IMPEDANCE_METRICS, IMPEDANCE_PARAMS, IMPEDANCE_SHAPES, PUSH_METRICS,
                                          PUSH_SHAPES, check_param, check_table, impedance_defaults, impedance_target,
                                          push_params, push_setup, push_target)
    from train.sweep import grid_table, parse_param, random_table, write_outputs

    if args.target not in TARGETS:
        raise ValueError(f"give what to sweep: fmplan sweep {{{','.join(TARGETS)}}} (or target in --config), "
                         f"got {args.target!r}")
    push = args.target == "push"
    if not push and (args.model or args.data):
        raise ValueError("--model / --data are the push sweep's; the impedance sweep learns online")
    if not push and args.planner != "mppi":
        raise ValueError(f"--planner is the push sweep's; the impedance sweep has no planner, got {args.planner!r}")
    known, shape_names = (push_params(args.planner), PUSH_SHAPES) if push else (IMPEDANCE_PARAMS, IMPEDANCE_SHAPES)
    metrics = PUSH_METRICS if push else IMPEDANCE_METRICS
    if args.metric is not None and args.metric not in metrics:  # plotted after the sweep: a typo would cost it all
        raise ValueError(f"--metric must be one of the {args.target} sweep's metrics {metrics}, got {args.metric!r}")
    if not push:
        from sims.tasks import TASK_NAMES

        if args.task not in TASK_NAMES:
            raise ValueError(f"--task must be one of the impedance tasks {TASK_NAMES}, got {args.task!r}")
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
        check_param(s.name, (s.low, s.high, *s.values), args.target, args.planner)
    table = random_table(specs, args.random, args.seed) if args.random else grid_table(specs)
    if push:
        check_table(table, "push", planner=args.planner)
    else:
        defaults, k_bounds = impedance_defaults()
        check_table(table, "impedance", defaults, k_bounds)
        if args.steps is not None and args.steps < 1:
            raise ValueError(f"--steps must be >= 1, got {args.steps}")
    if push:  # the planner of every shape, before the model is fitted (issue 31: samples=1 was refused after 34 s)
        from mppi.tune import planner_for_checks
        from train.experiments.push_scenario import h1_world

        setup = push_setup(args.episodes, args.quick, args.seed)
        for shape_values in itertools.product(*(s.values for s in shapes)):
            planner_for_checks(args.planner, setup.task(h1_world(setup)),
                          setup.planner(**{s.name: int(v) for s, v in zip(shapes, shape_values)}))
    from train.io.data import check_output_dir

    check_output_dir(args.out, args.force, files=("sweep.csv", "sweep.json", "sweep.png", "config.toml"))
    metric = args.metric or ("success_rate" if push else "rms_mean")

    from train.cli.config import build, config_path, write_config
    from train.logs import progress

    config = build(SweepConfig(), args.config_values)
    all_rows, timings, model = [], [], None
    if push and (args.model or args.data):
        from train.experiments.push_scenario import given_model

        model = given_model(push_setup(args.episodes, args.quick, args.seed), args.model, args.data)
    shape_grid = list(itertools.product(*(s.values for s in shapes))) or [()]
    for shape_values in progress(shape_grid, desc="sweep shapes", unit="shape"):
        shape = {s.name: int(v) for s, v in zip(shapes, shape_values)}
        if push:
            if model is None:
                from train.experiments.push import lesion_model

                _log.info("the push sweep's model: the E-MDN on lesioned pushes")
                model = lesion_model(push_setup(args.episodes, args.quick, args.seed))
            target = push_target(args.episodes, args.quick, args.seed, model=model, planner=args.planner, **shape)
        else:
            target = impedance_target(args.trials, args.task, args.steps, args.quick, args.seed, **shape)
        metrics, timing = evaluate(target.fn, table, target.key)
        timing["per_decision_s"] = timing["run_s"] / (timing["configs"] * target.decisions)
        timings.append({**shape, **timing})
        all_rows += [{**shape, **r} for r in rows(table, metrics)]
        _log.info("%s: %d configurations in %.1f s (+ %.1f s compile) on %d device(s)", shape or "sweep",
                  timing["configs"], timing["run_s"], timing["compile_s"], timing["devices"])
    meta = {**target.meta, "model_file": args.model, "data_file": args.data, "params": [s.name for s in specs],
            "shapes": [s.name for s in shapes],
            "timings": timings, "random": args.random, "seed": args.seed}
    if not writes:  # another process of a multi-process run: process 0 writes the outputs
        return 0
    paths = write_outputs(args.out, all_rows, meta, [s.name for s in specs], metric)
    paths["config"] = write_config(config_path(args.out, folder=True), schema(), [config])
    print(f"sweep -> {paths['csv']}, {paths['json']}, {paths['png']}; config -> {paths['config']}")
    return 0
