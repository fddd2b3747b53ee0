"""One module per `fmplan` subcommand; each defines HELP, add_arguments(parser) and run(args) -> int.

Heavy imports (jax, mujoco) happen inside run(), so that `fmplan --help` is instant.
"""

PLANNERS = ("mppi", "kmppi", "cem", "icem", "ps", "smppi")  # `mppi.tune.planner_classes`: fmplan tune's and sweep's


def add_force_flag(p, what: str) -> None:
    """`--force`: replace the command's existing output files (`what`) that fmplan did not write; those it wrote
    are replaced without it (`train.io.data.check_output_file`)."""
    p.add_argument("--force", action="store_true",
                   help=f"replace {what} even where an existing file was not written by fmplan "
                        "(files that fmplan wrote are replaced without --force)")
