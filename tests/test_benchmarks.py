"""Benchmarks run in CI as a smoke test at tiny sizes: each prints its table and writes its JSON.

Speed is never asserted here; the figures that matter are in benchmarks/RESULTS.md.
"""

import json

import pytest

from train.cli import main
from train.commands.bench import available

NAMES = sorted(available())


def test_every_benchmark_is_listed():
    assert {"push_world", "physics", "mppi", "mppi_vs_torch", "train_emdn", "igmm", "impedance"} <= set(NAMES)


@pytest.mark.parametrize("name", NAMES)
def test_benchmark_smoke(name, tmp_path):
    out = tmp_path / "bench.json"
    assert main(["bench", name, "--quick", "--out", str(out)]) == 0
    doc = json.loads(out.read_text())[name]
    assert doc["benchmark"] == name
    assert doc["machine"]["cpu_count"] >= 1 and "jax" in doc["machine"]["versions"]


def test_mppi_vs_torch_runs_fmplan_side_without_the_peer(tmp_path):
    out = tmp_path / "b.json"
    import importlib.util

    spec = importlib.util.spec_from_file_location("b", available()["mppi_vs_torch"])
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.main(["--quick", "--no-torch", "--problems", "pendulum", "--samples", "32", "--out", str(out)]) == 0
    rows = json.loads(out.read_text())["rows"]
    assert rows and rows[0]["fmplan_ms"] > 0 and "torch_ms" not in rows[0]


def test_unknown_benchmark_is_an_error(capsys):
    assert main(["bench", "nope", "--quick"]) == 2
    assert "unknown benchmark" in capsys.readouterr().err
