"""The `fmplan` command line: one subcommand per module in `train/commands/`."""

from __future__ import annotations

import argparse
import importlib
import sys

# name -> module under train.commands. Each module defines HELP, add_arguments(parser), run(args) -> int.
COMMANDS: dict[str, str] = {
    "demo": "train.commands.demo",
    "collect": "train.commands.collect",
    "impedance": "train.commands.impedance",
    "train": "train.commands.train_model",
    "heatmap": "train.commands.heatmap",
    "sweep": "train.commands.sweep",
    "bench": "train.commands.bench",
    "push": "train.commands.push",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="fmplan",
        description="Learn forward models of robot manipulation with their uncertainty; plan and control with them.",
    )
    from dynamics._version import __version__

    parser.add_argument("--version", action="version", version=f"fmplan {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, module_name in COMMANDS.items():
        module = importlib.import_module(module_name)
        p = sub.add_parser(name, help=module.HELP, description=module.HELP)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    try:
        return int(args._run(args) or 0)
    except (ValueError, FileNotFoundError, FileExistsError) as err:
        print(f"fmplan {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
