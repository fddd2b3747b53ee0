"""`fmplan demo`: the whole pipeline on embedded defaults, into a report folder."""

from __future__ import annotations

HELP = "run the main job on embedded defaults and write a report folder (index.html, results.json, PNGs)"


def add_arguments(p) -> None:
    p.add_argument("--out", default="fmplan-report", help="report folder (default fmplan-report/)")
    p.add_argument("--force", action="store_true", help="replace the report folder if it exists")
    p.add_argument("--quick", action="store_true", help="small sizes (about 2 minutes on 2 cores)")


def run(args) -> int:
    from train.demo import run_demo

    index = run_demo(args.out, quick=args.quick, force=args.force)
    print(f"report: {index}")
    return 0
