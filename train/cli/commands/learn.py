"""`fmplan learn`: the model-based loop (act, add, refit, plan again) with four exploration arms, JSON + PNG."""

from __future__ import annotations

from dataclasses import dataclass, field

from train.cli.commands import add_force_flag

HELP = ("learn while acting: rounds of episodes, data and warm-started refits, per exploration arm (random, "
        "PETS's gamma = 0, uncertainty-averse, explore/exploit), with hazard incidents while learning")

QUICK = dict(rounds=2, episodes=4, test_episodes=8, initial=200, sample=400, first_epochs=20, refit_epochs=10,
             offline=False)


@dataclass(frozen=True)
class LearnRun:
    """What `fmplan learn` adds to `train.experiments.learn.LearnConfig`."""

    quick: bool = field(default=False, metadata={"help": "smoke-test sizes (2 rounds of 4 episodes, 8 test "
                                                         "episodes, tiny fits, no offline model), under the file's and "
                                                         "flags' values"})


def schema():
    from train.cli.config import Part, Schema
    from train.experiments.learn import ARMS, SYSTEMS, LearnConfig

    return Schema("learn", [Part("", LearnRun()), Part("", LearnConfig(), title="the loop (train.experiments.learn.LearnConfig)")],
                  choices={"system": SYSTEMS})


def add_arguments(p) -> None:
    schema().add_arguments(p)
    p.add_argument("--out", default="learn_out", help="output folder for learn.json, learn.png and config.toml")
    p.add_argument("--no-plot", action="store_true", help="write no learn.png")
    add_force_flag(p, "the files it writes in --out")


def _line(arm: str, row: dict, rounds: int) -> str:
    lo, hi = row["success_ci95"]
    text = (f"{arm:8s} round {row['round']:2d}/{rounds}: test success {row['success_rate']:6.1%} [{lo:.0%}, {hi:.0%}], "
            f"hazard {row['hazard_rate']:5.1%}; {row['transitions']:6d} transitions")
    if row["round"]:
        text += (f", {row['hazard_incidents']}/{row['learn_episodes']} hazard incidents while learning, fit NLL "
                 f"{row['fit_nll']:.3f}, {row['act_s'] + row['fit_s'] + row['test_s']:.1f} s")
    return text


def run(args) -> int:
    import logging

    from train.cli.config import build, config_path, write_config
    from train.io.data import check_output_dir, write_json
    from train.experiments.learn import LearnConfig

    opts = build(LearnRun(), args.config_values)
    cfg = build(LearnConfig(**QUICK) if opts.quick else LearnConfig(), args.config_values)
    check_output_dir(args.out, args.force, files=("learn.json", "learn.png", "config.toml"))

    from train.experiments.learn import run_loop, summary
    from train.viz.plots import plot_learning
    from train.io.provenance import provenance

    log = logging.getLogger("train.cli.commands.learn")
    result = run_loop(cfg, on_round=lambda arm, row: log.info("%s", _line(arm, row, cfg.rounds)))
    result["summary"] = summary(result)
    result = {"format": "fmplan.learn", "version": 1, **result, "provenance": provenance(cfg.seed)}
    write_json(f"{args.out}/learn.json", result)
    if not args.no_plot:
        plot_learning(result, f"{args.out}/learn.png")
    write_config(config_path(args.out, folder=True), schema(), [opts, cfg])
    print(f"learn on {cfg.system}: {cfg.rounds} rounds of {cfg.episodes} episodes, {result['wall_s']:.0f} s")
    off = result.get("offline")
    if off:
        print(f"  offline model: {off['transitions']} transitions, test success {off['success_rate']:.1%}, "
              f"hazard {off['hazard_rate']:.1%}")
    for arm, s in result["summary"].items():
        reach = s.get("transitions_to_offline_success")
        print(f"  {arm:8s} final success {s['final_success_rate']:6.1%} with {s['final_transitions']} transitions; "
              f"{s['hazard_incidents']} hazard incidents while learning"
              + ("" if not off else f"; offline success reached at {reach} transitions" if reach else
                 "; offline success not reached"))
    print(f"  -> {args.out}/learn.json" + ("" if args.no_plot else f", {args.out}/learn.png"))
    return 0
