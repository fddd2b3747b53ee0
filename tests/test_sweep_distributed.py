"""The sweep across processes and devices: `fmplan sweep --processes 2` (two CPU processes joined by
jax.distributed with gloo collectives, started by the command itself, each with three host devices, so the rows
are sharded over 6 devices, 4 rows padded to 6) gives the rows of the one-process, one-device run.

The grid and sizes are test_sweep.py's, so the one-device run is the program that file compiles (the run's XLA
cache, conftest.py)."""

import json
import os
import signal
import subprocess
import sys

import jax
import pytest

from mppi.search import evaluate, rows
from train.experiments.sweeps import impedance_target
from train.sweep import grid_table, join_cluster, parse_param

ARGS = ["sweep", "impedance", "--param", "k_free=100,400", "--param", "slope=0.5,3", "--trials", "2", "--steps", "60",
        "--quick"]


def _fmplan(argv, timeout=150):
    """Run `python -m train.cli ARGV` in its own process group; on a timeout kill the group (the children too)."""
    env = dict(os.environ, JAX_PLATFORMS="cpu", XLA_FLAGS="--xla_force_host_platform_device_count=3")
    proc = subprocess.Popen([sys.executable, "-m", "train.cli", *argv], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
        pytest.fail(f"fmplan {' '.join(argv)} did not finish in {timeout} s:\n{err[-3000:]}")
    return proc.returncode, out, err


def test_two_processes_give_the_rows_of_one(tmp_path):
    rc, out, err = _fmplan([*ARGS, "--processes", "2", "--out", str(tmp_path / "two")])
    assert rc == 0, err[-3000:]
    doc = json.loads((tmp_path / "two" / "sweep.json").read_text())
    timing = doc["meta"]["timings"][0]
    assert timing["processes"] == 2 and timing["devices"] == 6  # three CPU devices per process, 4 rows padded to 6
    # the same sweep in this one process
    t = impedance_target(trials=2, task="spring", steps=60, quick=True)
    names = ["k_free", "slope"]
    table = grid_table([parse_param("k_free=100,400", names), parse_param("slope=0.5,3", names)])
    metrics, info = evaluate(t.fn, table, t.key)
    assert info["processes"] == 1 and info["devices"] == len(jax.devices()) == 1
    one = rows(table, metrics)
    assert ([(r["k_free"], r["slope"]) for r in doc["rows"]] == [(r["k_free"], r["slope"]) for r in one]
            == [(100.0, 0.5), (100.0, 3.0), (400.0, 0.5), (400.0, 3.0)])
    for two_row, one_row in zip(doc["rows"], one):
        for name, value in one_row.items():
            assert two_row[name] == pytest.approx(value, rel=1e-5, abs=1e-7), name
    # and the swept stiffness acts (the rows are not all one configuration)
    assert one[2]["mean_stiffness"] > one[0]["mean_stiffness"]  # k_free 400 against 100


@pytest.mark.parametrize("argv, message", [
    (["--processes", "0"], "--processes must be >= 1"),
    (["--processes", "2", "--coordinator", "127.0.0.1:1234"], "either --processes"),
    (["--coordinator", "127.0.0.1:1234"], "needs all of"),
])
def test_bad_process_flags_fail_clearly(tmp_path, capsys, argv, message):
    from train.cli import main

    assert main([*ARGS, *argv, "--out", str(tmp_path / "o")]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("args, message", [
    (("localhost", 2, 0), "host:port"), (("localhost:0", 2, 0), "host:port"),
    (("localhost:1234", 0, 0), "num_processes"), (("localhost:1234", 2, 2), "process_id"),
])
def test_join_cluster_refuses_bad_addresses_and_ids(args, message):
    with pytest.raises(ValueError, match=message):
        join_cluster(*args)
