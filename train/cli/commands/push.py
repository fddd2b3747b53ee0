"""`fmplan push`: the push-planning experiments H1–H3 of the thesis's Chapter 3, JSON + PNGs."""

from __future__ import annotations

from dataclasses import dataclass, field

from train.cli.commands import add_force_flag

HELP = ("run the push-planning experiments H1 (uncertainty cost vs none), H2 (physics vs GP vs E-MDN), H3 (Alg. 1 vs 2; "
        "--reality contact: in the contact world, E-MDN and GP, on H2's pairs)")


EXPERIMENT_CHOICES = ("h1", "h2", "h3", "all")


@dataclass(frozen=True)
class PushRun:
    """What `fmplan push` adds to `PushSetup` and the planner."""

    experiment: str = field(default="h1", metadata={"help": "which experiment"})
    quick: bool = field(default=False, metadata={"help": "PushSetup.quick: 8 episodes per setting, 4 in H2 (a few "
                                                         "minutes on 2 cores), under the file's and flags' values"})


def schema():
    from train.cli.config import Part, Schema
    from train.experiments.push_scenario import REALITIES, PushSetup
    from train.experiments.tasks import PUSH_PRESETS, push_preset

    return Schema("push", [
        Part("", PushRun()),
        Part("", PushSetup(), title="setup (train.experiments.push_scenario.PushSetup; --world.*: sims.push.PushConfig)"),
        Part("planner", push_preset("tuned").config,
             title="planner (mppi.MPPIConfig; defaults: the tuned preset's, --preset thesis changes them; H2 plans "
                   "with sigma_at=input, H3 with its early stop: patience 2, tol 0.01, atol 0.1, iterations 10; "
                   "with --reality contact patience 3, the thesis preset's)"),
    ], aliases={"--hole": "world.holes", "--slippery": "world.regions", "--friction": "world.friction"},  # collect's
        choices={"experiment": EXPERIMENT_CHOICES, "preset": PUSH_PRESETS, "planner.sigma_at": ("predicted", "input"),
                 "reality": REALITIES})


def add_arguments(p) -> None:
    schema().add_arguments(p)
    p.add_argument("--out", default="push_out", help="output folder")
    add_force_flag(p, "the files it writes in --out")


def configure(args):
    """(PushRun, the PushSetup whose `planner()` is the configured MPPIConfig) of parsed arguments: defaults
    (PushSetup.quick's with --quick; the preset's planner) < file < flags."""
    from train.cli.config import build
    from train.experiments.push import PlannedSetup
    from train.experiments.tasks import planner_config

    values = args.config_values
    opts = build(PushRun(), values)
    setup = build(PlannedSetup.quick() if opts.quick else PlannedSetup(), values)
    planner = build(planner_config(setup.preset), values, "planner")
    return opts, setup.replace(planner_settings=planner)


def _line(s: dict) -> str:
    import math

    text = (f"  {s['label']:36s} success {s['success_rate']:6.1%}  hole {s['failure_rate']:6.1%}  "
            f"pushes to goal {s['steps_success_mean']:5.1f}  iterations/push {s['iterations_per_step']:4.1f}")
    if math.isfinite(s.get("latency_per_push_s", float("nan"))):
        text += f"  planning to converge {1e3 * s['latency_per_push_s']:.1f} ms/push (one episode)"
    elif math.isfinite(s.get("latency_per_step_s", float("nan"))):
        text += f"  planning {1e3 * s['latency_per_step_s']:.1f} ms/push (one episode)"
    if math.isfinite(s.get("planning_time_per_step_s", float("nan"))):
        text += f", {1e3 * s['planning_time_per_step_s']:.1f} ms/push (batch, amortised)"
    return text


def output_files(names, reality: str) -> list[str]:
    """The files the named experiments write: <name>.json and <name>.png; H3 on the contact reality draws
    one figure per model (h3_emdn.png, h3_gp.png)."""
    out = []
    for n in names:
        figs = ["h3_emdn.png", "h3_gp.png"] if n == "h3" and reality == "contact" else [f"{n}.png"]
        out += [f"{n}.json", *figs]
    return out


def run(args) -> int:
    from train.io.data import check_output_dir

    opts, setup = configure(args)
    names = ["h1", "h2", "h3"] if args.experiment == "all" else [args.experiment]
    from mppi.tune import planner_for_checks
    from train.experiments.push_scenario import h1_world

    from train.experiments.push import planner_overrides

    given = {k.removeprefix("planner.") for k in args.config_values if k.startswith("planner.")}
    for name in names:  # an experiment's own planner fields are not the user's to set (issue 26)
        clash = sorted(given & set(planner_overrides(name, setup.reality)))
        if clash:
            fixed = ", ".join(f"{k}={planner_overrides(name, setup.reality)[k]!r}" for k in clash)
            raise ValueError(f"{name.upper()} sets the planner's {fixed} itself; drop "
                             f"{', '.join('--planner.' + k.replace('_', '-') for k in clash)} (or that key of the "
                             "config file), or run another experiment")
    planner_for_checks("mppi", setup.task(h1_world(setup)), setup.planner())  # before the data are collected
    check_output_dir(args.out, args.force, files=(*output_files(names, setup.reality), "config.toml"))

    from train import logs
    from train.cli.config import config_path, write_config
    from train.experiments.push import run_experiments

    run_setup = setup if logs.bars_enabled() else setup.replace(progress=False)  # -q: no fit bars either
    results = run_experiments(names, run_setup, args.out)
    for name, r in results.items():
        print(f"{name}:")
        for arm in r["arms"].values():
            print(_line(arm))
        for fig in r.get("figures", []):
            print(f"  figure -> {args.out}/{fig}")
        print(f"  numbers -> {args.out}/{name}.json")
    path = write_config(config_path(args.out, folder=True), schema(), [opts, setup, setup.planner_settings])
    print(f"config -> {path} (fmplan push --config {path} repeats the run)")
    return 0
