"""`fmplan impedance`: the thesis's four-stage variable-impedance experiment on one task, JSON + PNGs; with
`--task polishing-switch|spring-switch`, the context-switching laps of `train.experiments.impedance_switch`
(`--models single,oracle,bank`)."""

from __future__ import annotations

from dataclasses import dataclass, field

from train.cli.commands import add_force_flag

HELP = "run the four-stage variable-impedance experiment (online IGMM + adaptive stiffness) on one MJX task"


@dataclass(frozen=True)
class ImpedanceRun:
    """What `fmplan impedance` adds to `ExperimentConfig`."""

    quick: bool = field(default=False, metadata={"help": "tiny sizes (ExperimentConfig.quick: 2 trials x 500 steps, "
                                                         "no efferent variant) under the file's and flags' values"})


def schema():
    from train.cli.config import Part, Schema
    from sims.tasks import EE_KINDS, TASK_NAMES
    from train.experiments.impedance import ExperimentConfig
    from train.experiments.impedance_switch import SHARED, SWITCH_TASKS, SwitchConfig

    return Schema("impedance", [
        Part("", ImpedanceRun()),
        Part("", ExperimentConfig(), title="experiment (train.experiments.impedance.ExperimentConfig)"),
        Part("switch", SwitchConfig(), skip=("task",) + SHARED,
             title="--switch.* (the switch tasks' laps and arms: train.experiments.impedance_switch.SwitchConfig)"),
    ], aliases={"--models": "switch.models"}, choices={"task": TASK_NAMES + SWITCH_TASKS, "ee": EE_KINDS})


def add_arguments(p) -> None:
    schema().add_arguments(p)
    p.add_argument("--no-plots", action="store_true", help="write the JSON only")
    p.add_argument("--out", default="impedance_out", help="output folder")
    add_force_flag(p, "the files it writes in --out")


def configure(args):
    """(ImpedanceRun, ExperimentConfig, SwitchConfig or None) of parsed arguments: defaults (quick's with --quick)
    < file < flags. A --steps that the default record_every does not divide logs every step, and --quick's
    pretraining follows --steps, unless those are set too. A switch task's SwitchConfig takes the experiment's
    shared fields (trials, steps, ...) and its own `--switch.*`."""
    from train.cli.config import build
    from train.experiments.impedance import ExperimentConfig
    from train.experiments.impedance_switch import SHARED, SWITCH_TASKS, SwitchConfig

    values = dict(args.config_values)
    opts = build(ImpedanceRun(), values)
    task = values.get("task", "spring")
    if task in SWITCH_TASKS:
        values.pop("task")
        _, exp, _ = configure_experiment(opts, values)
        return opts, exp, build(SwitchConfig(task=task, **{f: getattr(exp, f) for f in SHARED}), values, "switch")
    defaults = SwitchConfig()
    def same(v, d):  # a config file's list is the dataclass's tuple
        return (tuple(v) if isinstance(v, list) else v) == d

    changed = sorted(k for k, v in values.items() if k.startswith("switch.") and
                     not same(v, getattr(defaults, k[len("switch."):])))  # a written config.toml holds the defaults
    if changed:
        raise ValueError(f"{', '.join('--' + k.replace('_', '-') for k in changed)} apply to the switch tasks "
                         f"({', '.join(SWITCH_TASKS)}) only; --task is {task!r}")
    return configure_experiment(opts, values)


def configure_experiment(opts, values):
    """(opts, ExperimentConfig, None) of the values (see `configure`)."""
    from train.cli.config import build
    from train.experiments.impedance import ExperimentConfig

    base = ExperimentConfig.quick(values.get("task", "spring")) if opts.quick else ExperimentConfig()
    if "steps" in values:
        if "record_every" not in values and values["steps"] % base.record_every:
            values["record_every"] = 1
        if "pretrain_steps" not in values and base.pretrain_steps is not None:
            values["pretrain_steps"] = values["steps"]
    return opts, build(base, values), None


def run(args) -> int:
    from train.io.data import check_output_dir

    opts, config, switch = configure(args)
    if switch is not None:
        return run_switch(args, opts, config, switch)
    names = [f"impedance_{config.task}.json"]
    if not args.no_plots:
        names += [f"impedance_{config.task}{s}_{p}.png" for s in ("", "_surface2")
                  for p in ("tracking", "force", "stiffness")]
    check_output_dir(args.out, args.force, files=(*names, "config.toml"))

    from train.cli.config import config_path, write_config
    from train.experiments.impedance import format_table, run_experiment, save_experiment, summarise
    from train.experiments.impedance_switch import SwitchConfig

    result = run_experiment(config)
    print(format_table(summarise(result)))
    paths = save_experiment(result, args.out, plots=not args.no_plots)
    paths["config"] = write_config(config_path(args.out, folder=True), schema(), [opts, config, SwitchConfig()])
    for kind, path in paths.items():
        print(f"{kind:>10} -> {path}")
    return 0


def run_switch(args, opts, config, switch) -> int:
    """The switch task's laps for every arm: the table, `impedance_<task>.json` and its plot, config.toml."""
    from train.cli.config import config_path, write_config
    from train.io.data import check_output_dir
    from train.experiments import impedance_switch as sw

    names = [f"impedance_{switch.task}.json"] + ([] if args.no_plots else [f"impedance_{switch.task}.png"])
    check_output_dir(args.out, args.force, files=(*names, "config.toml"))
    result = sw.run_switch(switch, progress=print)
    print(sw.format_table(sw.summarise(result)))
    paths = sw.save_switch(result, args.out, plots=not args.no_plots)
    paths["config"] = write_config(config_path(args.out, folder=True), schema(), [opts, config, switch])
    for kind, path in paths.items():
        print(f"{kind:>10} -> {path}")
    return 0
