"""`fmplan bench`: run the benchmark scripts of the repository's `benchmarks/` folder."""

from __future__ import annotations

from train.cli.commands import add_force_flag

HELP = "run throughput benchmarks (benchmarks/*.py): print tables, write JSON"


def add_arguments(p) -> None:
    p.add_argument("names", nargs="*", metavar="NAME", help="benchmarks to run (default: all); see --list")
    p.add_argument("--list", action="store_true", help="list the benchmarks and exit")
    p.add_argument("--quick", action="store_true", help="tiny sizes: a smoke test, not a measurement")
    p.add_argument("--out", default="bench-results.json", help="combined JSON of all benchmarks run")
    add_force_flag(p, "--out")


def benchmarks_dir():
    from pathlib import Path

    here = Path(__file__).resolve().parents[3] / "benchmarks"
    if not here.is_dir():
        raise FileNotFoundError("fmplan bench runs the scripts in a checkout's benchmarks/ folder, "
                                f"and there is none at {here}: install fmplan editable from its repository")
    return here


def available() -> dict[str, "Path"]:  # noqa: F821
    return {p.stem: p for p in sorted(benchmarks_dir().glob("*.py")) if not p.stem.startswith("_")}


def run(args) -> int:
    import importlib.util
    import json
    import sys
    import tempfile
    from pathlib import Path

    from train.io.data import write_json
    from train.logs import stage

    found = available()
    if args.list:
        for name, path in found.items():
            doc = (path.read_text().split('"""')[1].strip().splitlines() or [""])[0] if '"""' in path.read_text() else ""
            print(f"{name:20s} {doc}")
        return 0
    from train.io.data import check_output_file

    check_output_file(args.out, args.force)
    names = args.names or list(found)
    unknown = [n for n in names if n not in found]
    if unknown:
        raise ValueError(f"unknown benchmark(s) {unknown}; available: {sorted(found)}")
    combined = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name in names:
            spec = importlib.util.spec_from_file_location(f"fmplan_bench_{name}", found[name])
            module = importlib.util.module_from_spec(spec)
            spec.loader.exec_module(module)
            out = Path(tmp) / f"{name}.json"
            argv = ["--out", str(out)] + (["--quick"] if args.quick else [])
            with stage(f"benchmark {name}", "train.cli.commands"):
                rc = module.main(argv)
            if rc:
                raise RuntimeError(f"benchmark {name} exited with {rc}")
            combined[name] = json.loads(out.read_text())
    from train.io.provenance import provenance

    write_json(args.out, {**combined, "provenance": provenance()} if "provenance" not in found else combined)
    print(f"results -> {args.out}")
    return 0
