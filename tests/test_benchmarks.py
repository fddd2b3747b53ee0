"""Benchmarks in CI: every script loads and parses its flags; a few cheap ones run end to end at tiny sizes
(each prints its table and writes its JSON). FMPLAN_BENCH_SMOKE=all runs every benchmark end to end
(about 7 min of compiles on 2 cores, which the 15-minute suite cannot hold).

Speed is never asserted here; the figures that matter are in benchmarks/RESULTS.md.
"""

import importlib.util
import json
import os

import pytest

from train.cli import main
from train.cli.commands.bench import available

NAMES = sorted(available())
CHEAP = ["model_zoo"]  # end to end in CI: 20 s (igmm 33 s and emdn_lesion 16 s more on 2 cores: in SMOKE=all)
SMOKE = NAMES if os.environ.get("FMPLAN_BENCH_SMOKE") == "all" else [n for n in CHEAP if n in NAMES]


def _load(name):
    spec = importlib.util.spec_from_file_location(f"fmplan_bench_test_{name}", available()[name])
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize("name", NAMES)
def test_benchmark_loads_and_parses_its_flags(name, capsys):
    """The script imports, has main(argv) and an argparse CLI with --quick and --out (what `fmplan bench` passes)."""
    mod = _load(name)
    with pytest.raises(SystemExit) as e:
        mod.main(["--help"])
    assert e.value.code == 0
    usage = capsys.readouterr().out
    assert "--quick" in usage and "--out" in usage, usage


def test_every_benchmark_is_listed():
    assert {"push_world", "physics", "mppi", "mppi_vs_torch", "mppi_profile", "train_emdn", "igmm", "impedance"} <= set(NAMES)


@pytest.mark.parametrize("name", SMOKE)
def test_benchmark_smoke(name, tmp_path):
    out = tmp_path / "bench.json"
    assert main(["bench", name, "--quick", "--out", str(out)]) == 0
    doc = json.loads(out.read_text())[name]
    assert doc["benchmark"] == name
    assert doc["machine"]["cpu_count"] >= 1 and "jax" in doc["machine"]["versions"]


def test_mppi_vs_torch_runs_fmplan_side_without_the_peer(tmp_path):
    out = tmp_path / "b.json"
    mod = _load("mppi_vs_torch")
    assert mod.main(["--quick", "--no-torch", "--problems", "pendulum", "--samples", "32", "--out", str(out)]) == 0
    rows = json.loads(out.read_text())["rows"]
    assert rows and rows[0]["fmplan_ms"] > 0 and "torch_ms" not in rows[0]


def test_unknown_benchmark_is_an_error(capsys):
    assert main(["bench", "nope", "--quick"]) == 2
    assert "unknown benchmark" in capsys.readouterr().err
