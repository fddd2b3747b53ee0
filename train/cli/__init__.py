"""The `fmplan` command line: one subcommand per module in `train/cli/commands/`."""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys

# name -> module under train.cli.commands. Each module defines HELP, add_arguments(parser), run(args) -> int.
# A command whose add_arguments calls `train.cli.config.Schema.add_arguments` takes --config FILE and flags made
# from its dataclasses; `main` merges them (`train.cli.config.resolve_args`) before `run`.
COMMANDS: dict[str, str] = {
    "demo": "train.cli.commands.demo",
    "collect": "train.cli.commands.collect",
    "impedance": "train.cli.commands.impedance",
    "train": "train.cli.commands.train_model",
    "heatmap": "train.cli.commands.heatmap",
    "sweep": "train.cli.commands.sweep",
    "tune": "train.cli.commands.tune",
    "bench": "train.cli.commands.bench",
    "push": "train.cli.commands.push",
    "two-link": "train.cli.commands.two_link",
    "learn": "train.cli.commands.learn",
    "view": "train.cli.commands.view",
}

# -v / -q, before or after the command's name
_VERBOSITY = argparse.ArgumentParser(add_help=False)
_VERBOSITY.add_argument("-v", "--verbose", action="store_const", const=1, dest="verbosity", default=argparse.SUPPRESS,
                        help="debug lines too")
_VERBOSITY.add_argument("-q", "--quiet", action="store_const", const=-1, dest="verbosity", default=argparse.SUPPRESS,
                        help="warnings and errors only (no progress lines or bars)")


def _command_of(argv: list[str]) -> str | None:
    """The subcommand named in argv (the first word that is not an option), if any."""
    for a in argv:
        if not a.startswith("-"):
            return a if a in COMMANDS else None
    return None


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The parser; only the command named in argv gets its arguments (so that `fmplan train` imports no
    simulator and `fmplan --help` nothing heavy). argv None: every command's arguments."""
    parser = argparse.ArgumentParser(
        prog="fmplan", parents=[_VERBOSITY],
        description="Learn forward models of robot manipulation with their uncertainty; plan and control with them.",
        epilog="Run commands take --config FILE (TOML; YAML with PyYAML) and write their resolved config.toml "
               "beside the results; `fmplan COMMAND --config that-file` repeats the run.")
    from dynamics._version import __version__

    parser.add_argument("--version", action="version", version=f"fmplan {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    wanted = _command_of(argv) if argv is not None else None
    for name, module_name in COMMANDS.items():
        if argv is not None and name != wanted:
            module = importlib.import_module(module_name)  # HELP only: command modules import lazily
            sub.add_parser(name, help=module.HELP)
            continue
        module = importlib.import_module(module_name)
        p = sub.add_parser(name, help=module.HELP, description=module.HELP, parents=[_VERBOSITY])
        module.add_arguments(p)
        _show_defaults(p)
        p.set_defaults(_run=module.run)
    return parser


def _show_defaults(parser: argparse.ArgumentParser) -> None:
    """Append "(default: X)" to every option's help that does not state its default (`--out`, `--processes`):
    the value shown is the one argparse uses. Flags, none-defaults and suppressed options are left as they are."""
    for action in parser._actions:
        d = action.default
        if (action.help in (None, argparse.SUPPRESS) or "(default" in action.help or d is None or d is False
                or d is argparse.SUPPRESS or action.nargs == 0):
            continue
        shown = ",".join(map(str, d)) if isinstance(d, (list, tuple)) else d
        action.help = f"{action.help} (default: {shown})"


DETERMINISTIC_GPU = "--xla_gpu_deterministic_ops=true"
"""The XLA flag that the commands (all but `bench`) add to XLA_FLAGS: GPU reductions and scatters in a fixed order,
so that one seed gives one result on a GPU too. Without it, a learning loop's first fit and test gave 66-77 %
success for the same seed on an H100; with it, two runs on an H200 were identical, at no measurable cost (90 s each
with it, 93 s without; benchmarks/RESULTS.md). A user's own `--xla_gpu_deterministic_ops=...` in XLA_FLAGS is kept."""


def deterministic_gpu(environ=os.environ) -> None:
    """Add `DETERMINISTIC_GPU` to environ's XLA_FLAGS unless they name the option already. XLA reads the flags when
    its first backend starts, so this runs before any JAX computation (it changes nothing on a CPU)."""
    flags = environ.get("XLA_FLAGS", "")
    if "xla_gpu_deterministic_ops" not in flags:
        environ["XLA_FLAGS"] = f"{flags} {DETERMINISTIC_GPU}".strip()


def main(argv: list[str] | None = None) -> int:
    from train import logs
    from train.io import provenance

    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    logs.configure(getattr(args, "verbosity", 0))
    provenance.set_command(["fmplan", *argv])
    if args.command is None:
        parser.print_help()
        return 2
    if args.command != "bench":  # the benchmarks time XLA's defaults, as a user's own script gets them
        deterministic_gpu()
    try:
        if getattr(args, "_config_schema", None) is not None:
            from train.cli.config import resolve_args

            values = resolve_args(args)
            logging.getLogger("fmplan").debug("fmplan %s: configuration values from --config and flags: %s",
                                              args.command, values)
        return int(args._run(args) or 0)
    except (ValueError, OSError) as err:  # OSError: a file or folder the system refused (permissions, a full disk)
        text = f"{err.filename}: {err.strerror}" if isinstance(err, OSError) and err.strerror and err.filename else err
        print(f"fmplan {args.command}: error: {text}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
