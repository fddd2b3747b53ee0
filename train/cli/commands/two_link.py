"""`fmplan two-link`: H1 on the planar two-link arm (MJX), γ > 0 against γ = 0 round a hazard, JSON."""

from __future__ import annotations

from dataclasses import dataclass, field

from train.cli.commands import add_force_flag

HELP = "run H1 on the two-link arm: MPPI on a lesioned E-MDN with the uncertainty cost (γ > 0) and without (γ = 0)"


@dataclass(frozen=True)
class TwoLinkRun:
    """What `fmplan two-link` adds to `TwoLinkSetup`."""

    quick: bool = field(default=False, metadata={"help": "TwoLinkSetup.quick: 16 episodes per arm (about 2 minutes "
                                                         "on 2 cores), under the file's and flags' values"})


def schema():
    from train.cli.config import Part, Schema
    from train.experiments.two_link import TwoLinkSetup

    return Schema("two-link", [
        Part("", TwoLinkRun()),
        Part("", TwoLinkSetup(), title="setup (train.experiments.two_link.TwoLinkSetup; --planner.*: mppi.MPPIConfig)"),
    ], aliases={"--physics": "physics_arm"}, choices={"planner.sigma_at": ("predicted", "input"), "encoding": ("arm", "none")})


def add_arguments(p) -> None:
    schema().add_arguments(p)
    p.add_argument("--out", default="two_link_out", help="output folder")
    add_force_flag(p, "the files it writes in --out")


def _line(s: dict) -> str:
    lo, hi = s["success_ci95"]
    flo, fhi = s["failure_ci95"]
    return (f"  {s['label']:36s} success {s['success_rate']:6.1%} [{lo:.0%}, {hi:.0%}]  "
            f"hazard {s['failure_rate']:6.1%} [{flo:.0%}, {fhi:.0%}]  timeout {s['timeout_rate']:5.1%}  "
            f"steps to goal {s['steps_success_mean']:5.1f}")


def run(args) -> int:
    from train.io.data import check_output_dir
    from train.experiments.two_link import RESULT_FILE

    check_output_dir(args.out, args.force, files=(RESULT_FILE, "config.toml"))

    from train.experiments.two_link import TwoLinkSetup, h1

    from train.cli.config import build, config_path, write_config

    opts = build(TwoLinkRun(), args.config_values)
    setup = build(TwoLinkSetup.quick() if opts.quick else TwoLinkSetup(), args.config_values)
    from mppi.tune import planner_for_checks
    from train.experiments.tasks import two_link_task

    planner_for_checks("mppi", two_link_task(gamma=1.0), setup.planner)  # before the data are collected and fitted
    r = h1(setup, args.out)
    write_config(config_path(args.out, folder=True), schema(), [opts, setup])
    print(f"two-link h1 ({setup.episodes} episodes, {r['model']['n_data']} lesioned transitions, "
          f"E-MDN fit {r['model']['fit_s']:.0f} s):")
    for arm in r["arms"].values():
        print(_line(arm))
    c, e = r["lesion_contrast"], r["one_step"]
    print(f"  lesion contrast: epistemic σ {c['inside']:.4f} rad inside, {c['outside']:.4f} outside, "
          f"ratio {c['ratio']:.1f}")
    print(f"  one-step end-effector error {1e3 * e['tip_error_m']:.2f} mm (travel {1e3 * e['tip_travel_m']:.1f} mm)")
    print(f"  numbers -> {args.out}/{RESULT_FILE}  ({r['wall_s']:.0f} s)")
    return 0
