"""`fmplan demo`: the whole pipeline on embedded defaults, into a report folder."""

from __future__ import annotations

HELP = "run the main job on embedded defaults and write a report folder (index.html, results.json, PNGs)"


def schema():
    """The demo's configuration (`train.experiments.demo.DemoSizes`) as `fmplan demo --config` reads it and its
    config.toml records it."""
    from train.cli.config import Part, Schema
    from train.experiments.demo import DemoSizes

    return Schema("demo", [Part("", DemoSizes())])


def add_arguments(p) -> None:
    schema().add_arguments(p)  # --quick: small sizes (about 2 minutes on 2 cores); --seed
    p.add_argument("--out", default="fmplan-report", help="report folder")
    p.add_argument("--force", action="store_true", help="replace the report folder if it exists")


def run(args) -> int:
    from train.cli.config import build, write_config
    from train.experiments.demo import DemoSizes, run_demo

    sizes = build(DemoSizes(), args.config_values)
    index = run_demo(args.out, quick=sizes.quick, force=args.force, seed=sizes.seed,
                     write_config=lambda path, s: write_config(path, schema(), [s]))
    print(f"report: {index} (config: {index.parent / 'config.toml'})")
    return 0
