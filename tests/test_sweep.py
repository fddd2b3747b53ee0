"""Sweeps: one compiled call equals the configurations run one by one (also for a non-MPPI planner's knobs),
bad specs fail. Sharding over devices and processes: tests/test_sweep_distributed.py."""

import json

import jax
import numpy as np
import pytest

from train.cli import main
from mppi.search import episodes_fn, evaluate, rows
from train.experiments.sweeps import impedance_target, push_limits, push_params
from train.sweep import grid_table, parse_param, random_table

KNOWN = ["gamma", "temperature"]


def test_parse_grid_list_and_single_values():
    assert parse_param("gamma=0:200:21", KNOWN).values == tuple(np.linspace(0, 200, 21))
    assert parse_param("gamma=1,5,10", KNOWN).values == (1.0, 5.0, 10.0)
    assert parse_param("gamma=3", KNOWN).values == (3.0,)
    assert parse_param("gamma=2:9:1", KNOWN).values == (2.0,)


@pytest.mark.parametrize(
    "spec, message",
    [
        ("gamma=5:1:3", "need lo < hi"),
        ("beta=1:2:3", "unknown parameter 'beta'"),
        ("gamma=1:2:x", "numbers expected"),
        ("gamma=1:2:0", "n must be >= 1"),
        ("gamma=1:2:2.5", "numbers expected"),
        ("gamma", "expected name="),
        ("gamma=nan:1:3", "finite"),
    ],
)
def test_bad_specs_fail_clearly(spec, message):
    with pytest.raises(ValueError, match=message):
        parse_param(spec, KNOWN)


def test_grid_is_the_cartesian_product_and_random_stays_in_range():
    t = grid_table([parse_param("gamma=0:1:3", KNOWN), parse_param("temperature=1,2", KNOWN)])
    assert len(t["gamma"]) == 6
    assert {(g, l) for g, l in zip(t["gamma"], t["temperature"])} == {(g, l) for g in (0, 0.5, 1) for l in (1, 2)}
    r = random_table([parse_param("gamma=10:20:2", KNOWN)], 50, seed=1)
    assert r["gamma"].shape == (50,) and r["gamma"].min() >= 10 and r["gamma"].max() <= 20
    with pytest.raises(ValueError, match="given twice"):
        grid_table([parse_param("gamma=1", KNOWN), parse_param("gamma=2", KNOWN)])


def test_push_params_name_fields_of_the_planner_params_or_the_task_cost_params():
    from mppi import CostParams, MPPIParams

    names = push_params("mppi")
    cost_names = {"gamma", "gamma_scale", "q", "q_scale", "r", "r_scale"}  # each cost field, set or scaled
    assert set(names) == cost_names | {"temperature", "lambda", "adapt", "delta", "noise", "noise_std"}
    for name, (tree, field, how) in names.items():
        fields = {"planner": MPPIParams._fields, "cost": CostParams._fields}[tree]
        assert field in fields and how in ("set", "scale"), name
    # γ, Q and R are the task's (swept in its cost pytree), λ, δ and the noise the planner's
    assert {n for n, (t, _, _) in names.items() if t == "cost"} == cost_names
    assert names["q"] == ("cost", "q", "set") and names["q_scale"] == ("cost", "q", "scale")


def test_every_planner_sweeps_each_of_its_traced_params():
    from mppi.tune import planner_classes

    for name, cls in planner_classes().items():
        names = push_params(name)
        fields = cls.Params._fields if name != "mppi" else ("temperature", "adapt", "noise_std")
        assert {f for t, f, _ in names.values() if t == "planner"} == set(fields), name
        assert {"gamma", "q_scale", "r_scale"} <= set(names) and set(push_limits(name)) == set(names), name
    assert "elite_fraction" in push_params("cem") and "beta" in push_params("icem")
    assert "smoothness" in push_params("smppi") and "temperature" not in push_params("cem")


def test_a_sweep_of_cem_knobs_equals_separate_runs():
    """The push sweep's function (`episodes_fn`) over CEM's α and elite fraction, one compiled call, row by row
    equal to `mppi.run_episodes` with those params (a tiny integrator problem: the same code path as push)."""
    import jax.numpy as jnp

    from mppi import MPPIConfig, QuadraticTask, make_episode_batch, run_episodes, summarize
    from mppi.tune import make_planner

    step = lambda x, u: x + u  # noqa: E731
    task = QuadraticTask(state_dim=2, action_dim=2, u_min=(-0.5, -0.5), u_max=(0.5, 0.5), q=(1.0, 1.0), r=(0.0, 0.0),
                         reach_tol=0.1, position_dims=(0, 1), position_bounds=((-5.0, -5.0), (5.0, 5.0)))
    cem = make_planner("cem", step, task, MPPIConfig(samples=16, horizon=4, iterations=2, noise_std=0.3))
    starts = jnp.asarray([[0.0, 0.0], [1.0, -1.0], [-1.0, 0.5]])
    goals = jnp.asarray([[2.0, 1.0], [-1.0, 1.0], [1.0, 2.0]])
    keys = jax.random.split(jax.random.key(5), 3)
    known = list(push_params("cem"))
    table = grid_table([parse_param("smoothing=0,0.7", known), parse_param("elite_fraction=0.125,0.5", known)])
    fn = episodes_fn(make_episode_batch(step, cem, 10), cem.default_params(), cem.default_cost(), starts, goals, keys,
                     push_params("cem"), 10)
    metrics, timing = evaluate(fn, table, None)
    assert timing["configs"] == 4
    steps = []
    for i, row in enumerate(rows(table, metrics)):
        p = cem.default_params()._replace(smoothing=jnp.float32(row["smoothing"]),
                                          elite_fraction=jnp.float32(row["elite_fraction"]))
        res = run_episodes(step, cem, starts, goals, jax.random.key(5), 10, params=p, measure_planning=False)
        s = summarize(res)  # run_episodes splits its key into the episodes' keys as above
        assert row["success_rate"] == pytest.approx(s["success_rate"])
        assert row["failure_rate"] == pytest.approx(s["failure_rate"])
        succ = np.asarray(res.success)
        if succ.any():
            assert row["steps_success_mean"] == pytest.approx(np.asarray(res.steps)[succ].mean())
        else:  # no success: no mean (issue 31: it read 0.0)
            assert np.isnan(row["steps_success_mean"])
        steps.append(np.asarray(res.states))
    assert metrics["success_rate"].max() > 0
    assert not np.allclose(steps[0], steps[3])  # the knobs act


def test_two_different_targets_are_refused_before_the_work(tmp_path, capsys):
    """`sweep push --target impedance` swept impedance without a word (issue 31); now: exit 2, nothing written."""
    from train.cli import main

    assert main(["sweep", "push", "--target", "impedance", "--param", "gamma=0,1", "--out", str(tmp_path / "o")]) == 2
    assert "two targets" in capsys.readouterr().err and not (tmp_path / "o").exists()


def test_a_mean_over_no_success_is_written_empty_and_null(tmp_path):
    """sweep.csv leaves steps_success_mean empty, and sweep.json null, where no episode succeeded (issue 31)."""
    import csv
    import json

    from train.sweep import write_outputs

    out = [{"gamma": 0.0, "success_rate": 0.0, "steps_success_mean": float("nan")},
           {"gamma": 1.0, "success_rate": 0.5, "steps_success_mean": 12.0}]
    paths = write_outputs(tmp_path, out, {"seed": 0}, ["gamma"], "success_rate")
    table = list(csv.DictReader(open(paths["csv"])))
    assert table[0]["steps_success_mean"] == "" and float(table[1]["steps_success_mean"]) == 12.0
    assert [r["steps_success_mean"] for r in json.load(open(paths["json"]))["rows"]] == [None, 12.0]


@pytest.fixture(scope="module")
def spring_target():
    return impedance_target(trials=2, task="spring", steps=60, quick=True)


def test_sweep_rows_equal_configurations_run_one_by_one(spring_target):
    table = grid_table([parse_param("k_free=100,400", ["k_free", "slope"]), parse_param("slope=0.5,3", ["k_free", "slope"])])
    metrics, timing = evaluate(spring_target.fn, table, spring_target.key)
    assert timing["configs"] == 4
    single = jax.jit(spring_target.fn)
    for i, row in enumerate(rows(table, metrics)):
        one = single({k: np.float32(v[i]) for k, v in table.items()}, spring_target.key)
        for name, value in one.items():
            assert row[name] == pytest.approx(float(value), rel=1e-5, abs=1e-7)
    # and the parameters act: a stiffer free-space law tracks better and is stiffer
    by = {(r["k_free"], r["slope"]): r for r in rows(table, metrics)}
    assert by[(400.0, 0.5)]["rms_mean"] < by[(100.0, 0.5)]["rms_mean"]
    assert by[(400.0, 0.5)]["mean_stiffness"] > by[(100.0, 0.5)]["mean_stiffness"]


@pytest.mark.parametrize(
    "argv, message",
    [
        (["push", "--param", "gamma=5:1:3"], "need lo < hi"),
        (["push", "--param", "zeta=0:1:3"], "unknown parameter"),
        (["push", "--param", "gamma=0:200:21", "--episodes", "0"], "--episodes must be >= 1"),
        (["impedance", "--param", "k_free=100:200:2", "--trials", "0"], "--trials must be >= 1"),
        (["push"], "at least one --param"),
        (["push", "--planner", "cem", "--param", "temperature=1"], "unknown parameter 'temperature'"),
        (["push", "--planner", "cem", "--param", "elite_fraction=0:0.5:3"], "elite_fraction (the elite fraction of CEM)"),
        (["push", "--planner", "smppi", "--param", "smoothness=-1"], "smoothness (the smoothness weight of SMPPI)"),
        (["impedance", "--planner", "cem", "--param", "k_free=100"], "--planner is the push sweep's"),
    ],
)
def test_cli_rejects_bad_sweeps_and_writes_nothing(tmp_path, capsys, argv, message):
    out = tmp_path / "sweep"
    assert main(["sweep", *argv, "--out", str(out)]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_cli_impedance_sweep_writes_csv_json_and_plot(tmp_path):
    out = tmp_path / "sw"
    # the grid of test_sweep_rows_equal_configurations_run_one_by_one: the same program, compiled once in a run
    rc = main(["sweep", "impedance", "--param", "k_free=100,400", "--param", "slope=0.5,3", "--trials", "2",
               "--steps", "60", "--quick", "--out", str(out)])
    assert rc == 0
    doc = json.loads((out / "sweep.json").read_text())
    assert [(r["k_free"], r["slope"]) for r in doc["rows"]] == [(100.0, 0.5), (100.0, 3.0), (400.0, 0.5), (400.0, 3.0)]
    csv_lines = (out / "sweep.csv").read_text().strip().splitlines()
    assert len(csv_lines) == 5 and "rms_mean" in csv_lines[0]
    assert (out / "sweep.png").read_bytes()[:4] == b"\x89PNG"


def test_a_sweep_that_cannot_fit_is_refused_before_it_runs(spring_target, monkeypatch):
    """XLA's own plan of the one call against the memory limit (issue 31: `--param gamma=0:1:100000` died out of
    memory with a traceback); here the limit is lowered to 1 kB so that 4 configurations exceed it."""
    import dynamics.compile as dc

    monkeypatch.setattr(dc, "memory_limit", lambda: (1000, "a test's limit"))
    table = grid_table([parse_param("k_free=100,400", ["k_free", "slope"]), parse_param("slope=0.5,3", ["k_free", "slope"])])
    with pytest.raises(ValueError, match=r"a sweep of 4 configurations in one call needs about .* more than the 1 kB limit"):
        evaluate(spring_target.fn, table, spring_target.key)
