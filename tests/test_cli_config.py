"""Run configs (flags from dataclasses, --config files, the resolved config.toml replays a run), provenance,
logging (-v/-q, stage lines) and the MuJoCo-free `fmplan train`."""

from __future__ import annotations

import dataclasses
import json
import logging
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from train.cli import build_parser, main
from train.cli.config import Part, Schema, build, relative_to_folder, resolve_args, to_toml, write_config


def parse(argv):
    args = build_parser(argv).parse_args(argv)
    resolve_args(args)
    return args


# ------------------------------------------------------------------------------------------------ flags
def test_every_planner_and_setup_field_is_a_flag_with_its_default_in_help(capsys):
    from mppi.mppi import MPPIConfig
    from train.cli.commands import push
    from train.experiments.push_scenario import PushSetup

    schema = push.schema()
    assert {f"planner.{f.name}" for f in dataclasses.fields(MPPIConfig)} <= set(schema.leaves)
    assert {f.name for f in dataclasses.fields(PushSetup) if f.name != "world"} <= set(schema.leaves)
    assert "world.friction" in schema.leaves and "world.holes" in schema.leaves
    with pytest.raises(SystemExit):
        main(["push", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "--planner.samples INT K control sequences per iteration (default: 32)" in text
    assert "--max-pushes INT" in text and "(default: 40)" in text


def test_precedence_defaults_quick_file_flags(tmp_path):
    from train.cli.commands import push

    cfg = tmp_path / "run.toml"
    cfg.write_text('episodes = 5\ngamma = 150.0\n[planner]\nsamples = 16\nhorizon = 3\nnoise_std = [0.1]\n'
                   '[world]\nholes = ["circle:2,2,0.5"]\n')
    opts, setup = push.configure(parse(["push", "--quick", "--config", str(cfg), "--planner.samples", "64",
                                        "--experiment", "h3"]))
    p = setup.planner()
    assert (opts.experiment, opts.quick) == ("h3", True)
    assert setup.episodes == 5 and setup.gamma == 150.0 and setup.gp_points == 300  # file; file; quick's default
    assert (p.samples, p.horizon, p.iterations, p.noise_std) == (64, 3, 5, (0.1,))  # flag, file, preset, file
    assert setup.world.holes[0].radius == 0.5
    assert setup.planner(patience=2).patience == 2  # the experiments' own overrides go on top
    _, thesis = push.configure(parse(["push", "--preset", "thesis"]))
    assert thesis.planner().samples == 20 and thesis.planner().sigma_at == "input"  # the preset's planner


def test_impedance_flags_keep_the_old_conveniences():
    from train.cli.commands import impedance

    _, c, _ = impedance.configure(parse(["impedance", "--task", "porridge", "--steps", "61", "--no-efferent"]))
    assert (c.task, c.steps, c.record_every, c.efferent) == ("porridge", 61, 1, False)
    _, q, _ = impedance.configure(parse(["impedance", "--quick", "--steps", "40", "--trials", "1"]))
    assert (q.trials, q.steps, q.pretrain_steps, q.record_every) == (1, 40, 40, 2)
    # a switch task: the experiment's shared flags and its own --switch.* / --models (issue 29)
    _, _, sw = impedance.configure(parse(["impedance", "--task", "spring-switch", "--trials", "3", "--models", "bank",
                                          "--models", "single", "--switch.laps", "0,1,0", "--capacity", "4"]))
    assert (sw.task, sw.trials, sw.models, sw.laps, sw.capacity) == ("spring-switch", 3, ("bank", "single"), (0, 1, 0), 4)
    assert impedance.configure(parse(["impedance", "--task", "spring"]))[2] is None
    with pytest.raises(ValueError, match="apply to the switch tasks"):  # not ignored without a word
        impedance.configure(parse(["impedance", "--task", "spring", "--models", "bank"]))


def test_bad_config_files_are_refused_with_a_message(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("trails = 3\n")
    assert main(["impedance", "--config", str(bad)]) == 2
    assert "unknown configuration key(s) for fmplan impedance: trails (did you mean trials?)" in capsys.readouterr().err
    bad.write_text('trials = "many"\n')
    assert main(["impedance", "--config", str(bad)]) == 2
    assert "trials: expected an integer" in capsys.readouterr().err
    bad.write_text('trials = 0\n')
    assert main(["impedance", "--config", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "trials must be an int > 0 (at most 2147483647), got 0" in capsys.readouterr().err
    bad.write_text('[fmplan]\ncommand = "push"\n')
    assert main(["impedance", "--config", str(bad)]) == 2
    assert "a configuration of `fmplan push`" in capsys.readouterr().err
    yaml_file = tmp_path / "c.yaml"
    yaml_file.write_text("trials: 3\nk_free: 50\n")
    args = parse(["impedance", "--config", str(yaml_file)])
    assert args.config_values == {"trials": 3, "k_free": 50.0}


@dataclasses.dataclass(frozen=True)
class Inner:
    k: int = 1


@dataclasses.dataclass(frozen=True)
class Outer:
    x: float | None = None
    names: tuple[str, ...] = ()
    inner: Inner = Inner()


def test_toml_writer_round_trips_values_tomllib_reads():
    doc = {"a": 1, "b": -2.5e-30, "c": "γ \"q\"\\", "d": [1.0, 2.0], "n": None, "t": True, "inf": float("inf"),
           "sub": {"x": [], "deep": {"y": "z"}}}
    back = tomllib.loads(to_toml(doc, "header\nline"))
    assert back == {**doc, "n": "none"}

    schema = Schema("t", [Part("", Outer())])
    made = build(Outer(), {"x": 2.0, "names": ("a", "b"), "inner.k": 3})
    assert made == Outer(2.0, ("a", "b"), Inner(3))
    assert schema.document([made]) == {"x": 2.0, "names": ["a", "b"], "inner": {"k": 3}}


# ------------------------------------------------------------------------------------------------ replay
def _tiny_dataset(path):
    from dynamics.data import Dataset
    from train.io.data import save_dataset

    rng = np.random.default_rng(0)
    x = np.concatenate([rng.uniform(0, 10, (48, 2)), rng.uniform(-3, 3, (48, 1))], 1).astype(np.float32)
    u = rng.uniform(0, 1, (48, 1)).astype(np.float32)
    save_dataset(path, Dataset(x, u, x + rng.normal(0, 0.2, x.shape).astype(np.float32)), {"seed": 0})


def test_the_written_config_replays_the_run_and_logs_its_stages(tmp_path, caplog):
    from train.io.checkpoint import load_model

    _tiny_dataset(tmp_path / "d.npz")
    first = tmp_path / "a.ckpt"
    caplog.set_level(logging.DEBUG)
    assert main(["-v", "train", "--data", str(tmp_path / "d.npz"), "--out", str(first), "--emdn.members", "2",
                 "--components", "1", "--emdn.hidden", "4", "--epochs", "3", "--emdn.prior-basis", "none",
                 "--fit.batch-size", "16", "--seed", "3"]) == 0
    messages = [r.getMessage() for r in caplog.records]
    assert any(m.startswith("fit the E-MDN (2 members, 3 epochs at most)") and m.endswith("...") for m in messages)
    assert any(m.startswith("fit the E-MDN") and " s, epochs " in m for m in messages)  # the end line, timed
    assert any(r.levelno == logging.DEBUG and "configuration values" in r.getMessage() for r in caplog.records)
    written = tmp_path / "a.config.toml"
    doc = tomllib.loads(written.read_text())
    assert doc["seed"] == 3 and doc["emdn"]["members"] == 2 and doc["fit"]["max_epochs"] == 3

    caplog.clear()
    second = tmp_path / "b.ckpt"
    assert main(["-q", "train", "--config", str(written), "--out", str(second)]) == 0
    assert not [r for r in caplog.records if r.levelno < logging.WARNING and r.name.startswith(("train", "fmplan"))]
    (m1, p1), (m2, p2) = load_model(first), load_model(second)
    assert m1 == m2
    import jax

    for a, b in zip(jax.tree_util.tree_leaves(p1), jax.tree_util.tree_leaves(p2)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert tomllib.loads((tmp_path / "b.config.toml").read_text()) == doc


def test_demo_writes_config_and_provenance_and_replays_its_sizes(tmp_path, monkeypatch):
    from train.experiments import demo

    for stage in ("data_and_model", "heatmap", "h1", "h3", "impedance", "videos"):
        if hasattr(demo.Demo, stage):
            monkeypatch.setattr(demo.Demo, stage, lambda self: None)
    assert main(["demo", "--quick", "--seed", "7", "--out", str(tmp_path / "r")]) == 0
    index = tmp_path / "r" / "index.html"
    results = json.loads((index.parent / "results.json").read_text())
    assert results["provenance"]["seed"] == 7
    args = parse(["demo", "--config", str(index.parent / "config.toml")])
    assert build(demo.DemoSizes(), args.config_values) == demo.DemoSizes(quick=True, seed=7)


# ------------------------------------------------------------------------------------------------ provenance
def test_provenance_names_versions_devices_commit_seed_and_command(tmp_path):
    from train.io.data import to_json
    from train.io.provenance import git_state, provenance, set_command

    set_command(["fmplan", "push", "--quick"])
    try:
        p = provenance(seed=5)
    finally:
        set_command(None)
    for key in ("fmplan", "jax", "jaxlib", "mujoco", "mujoco_mjx", "backend", "devices", "git_commit", "git_dirty",
                "seed", "command", "date"):
        assert key in p, key
    assert p["seed"] == 5 and p["command"] == ["fmplan", "push", "--quick"] and p["devices"]
    assert json.loads(to_json(p)) == p  # strict JSON
    head = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                          cwd=str(__import__("pathlib").Path(__file__).resolve().parents[1]))
    if head.returncode == 0:
        assert p["git_commit"] == head.stdout.strip()
    assert git_state(tmp_path) == {"git_commit": None, "git_dirty": None}  # no checkout: tolerated


def test_sweep_json_carries_provenance(tmp_path):
    from train.sweep import write_outputs

    rows = [{"gamma": 0.0, "success_rate": 0.5}, {"gamma": 1.0, "success_rate": 0.75}]
    write_outputs(tmp_path, rows, {"seed": 2}, ["gamma"], "success_rate")
    doc = json.loads((tmp_path / "sweep.json").read_text(), parse_constant=lambda c: pytest.fail(c))
    assert doc["provenance"]["seed"] == 2 and doc["provenance"]["fmplan"]


# ------------------------------------------------------------------------------------------------ imports
def test_train_and_load_dataset_import_no_mujoco(tmp_path):
    _tiny_dataset(tmp_path / "d.npz")
    code = ("import sys, contextlib, io\n"
            "from train.cli import main\n"
            "with contextlib.redirect_stdout(io.StringIO()):\n"
            "    try:\n        main(['train', '--help'])\n    except SystemExit:\n        pass\n"
            "from train.io.data import load_dataset\n"
            f"load_dataset({str(tmp_path / 'd.npz')!r})\n"
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('mujoco', 'sims')))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().splitlines()[-1] == "[]"


# ------------------------------------------------------------------------------------------------ issue 30 (6)
def test_paths_in_a_config_file_are_relative_to_its_folder_and_flags_to_the_working_directory(tmp_path, monkeypatch):
    """Issue 30 (6): a config naming `data = "good.npz"` failed with "no such file" when run from another folder."""
    elsewhere, here = tmp_path / "elsewhere", tmp_path / "here"
    elsewhere.mkdir()
    here.mkdir()
    (elsewhere / "config.toml").write_text('data = "good.npz"\n[emdn]\nmembers = 2\n')
    (here / "good.npz").write_bytes(b"")
    monkeypatch.chdir(here)
    args = parse(["train", "--config", str(elsewhere / "config.toml")])
    assert args.config_values["data"] == str(elsewhere / "good.npz") and args.data == str(elsewhere / "good.npz")
    args = parse(["train", "--config", str(elsewhere / "config.toml"), "--data", "good.npz"])
    assert args.data == "good.npz"  # a flag: the working directory's
    (elsewhere / "abs.json").write_text(json.dumps({"model": str(here / "m.ckpt"), "data": "../here/good.npz"}))
    args = parse(["heatmap", "--config", str(elsewhere / "abs.json")])
    assert args.model == str(here / "m.ckpt") and Path(args.data).resolve() == (here / "good.npz").resolve()
    monkeypatch.chdir(elsewhere)  # a relative --config: relative to its own (relative) folder
    assert parse(["train", "--config", "config.toml"]).data == "good.npz"
    (elsewhere / "empty.toml").write_text('data = ""\n')
    with pytest.raises(ValueError, match="data: an empty file name"):
        parse(["train", "--config", "empty.toml"])
    assert "Paths in it (data) are relative to its folder" in _help("train")
    assert "Paths in it (model, data) are relative to its folder" in _help("heatmap")


def _help(command):
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf), pytest.raises(SystemExit):
        main([command, "--help"])
    return " ".join(buf.getvalue().split())


def test_the_written_config_stores_paths_relative_to_its_folder_and_replays_from_elsewhere(tmp_path, monkeypatch):
    """`fmplan train --data good.npz --out runs/m.ckpt` writes `data = "../good.npz"` in runs/m.config.toml (and
    says so in its header); `fmplan train --config runs/m.config.toml` then finds the data from any folder."""
    from train.io.checkpoint import load_model

    monkeypatch.chdir(tmp_path)
    _tiny_dataset(tmp_path / "good.npz")
    argv = ["--emdn.members", "2", "--components", "1", "--emdn.hidden", "4", "--epochs", "2",
            "--emdn.prior-basis", "none", "--fit.batch-size", "16"]
    (tmp_path / "runs").mkdir()  # fmplan makes no parent folders of an output file
    assert main(["-q", "train", "--data", "good.npz", "--out", "runs/m.ckpt", *argv]) == 0
    text = (tmp_path / "runs" / "m.config.toml").read_text()
    assert tomllib.loads(text)["data"] == "../good.npz"
    assert "Paths (data) are relative to this file's folder" in " ".join(text.replace("#", " ").split())
    other = tmp_path / "other"
    other.mkdir()
    monkeypatch.chdir(other)
    assert main(["-q", "train", "--config", str(tmp_path / "runs" / "m.config.toml"), "--out", "again.ckpt"]) == 0
    assert tomllib.loads((other / "again.config.toml").read_text())["data"] == "../good.npz"
    (m1, p1), (m2, p2) = load_model(tmp_path / "runs" / "m.ckpt"), load_model(other / "again.ckpt")
    assert m1 == m2
    import jax

    for a, b in zip(jax.tree_util.tree_leaves(p1), jax.tree_util.tree_leaves(p2)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert "relative to its folder, those of flags to the working directory" in _help("train")
    assert Path(relative_to_folder(tmp_path / "good.npz", tmp_path / "a" / "b")).as_posix() == "../../good.npz"


def test_version_and_top_level_help_import_no_jax():
    """`fmplan --version` and `fmplan --help` start without JAX (issue 31: every command took ~3 s to start; now
    ~0.2 s for these two on this CPU); a subprocess, so that this test process's imports do not count."""
    import subprocess
    import sys

    code = ("import sys, contextlib, io\nfrom train.cli import main\n"
            "for argv in (['--version'], ['--help']):\n"
            "    with contextlib.suppress(SystemExit), contextlib.redirect_stdout(io.StringIO()):\n"
            "        main(argv)\n"
            "print('jax' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "False"


def test_what_the_bad_input_run_found_in_the_config_layer(tmp_path, capsys):
    """tests/test_bad_inputs.py found these: a TOML syntax error reported without the file's name, an empty
    `--config ""` ignored, a fixed-length value of the wrong length raising IndexError, floats beyond float32
    accepted (1e39 is inf where JAX computes) and NaN or inf in a field whose dataclass does not check it."""
    broken = tmp_path / "broken.toml"
    broken.write_text("n = = 1\n")
    assert main(["collect", "--config", str(broken)]) == 2
    assert f"{broken}: not a readable config file: Invalid value" in capsys.readouterr().err
    assert main(["collect", "--config", "", "--out", str(tmp_path / "d.npz")]) == 2
    assert "an empty file name, not a config file" in capsys.readouterr().err
    for flag, message in (("--world.table-size=1,1,1", "expected 2 values, got 3"),
                          ("--world.friction=1e39", "1e+39 is beyond the float32 range of JAX"),
                          ("--world.friction=1e-50", "below the smallest float32 of JAX")):
        with pytest.raises(SystemExit):
            main(["collect", flag, "--out", str(tmp_path / "d.npz")])
        assert message in capsys.readouterr().err
    (tmp_path / "big.json").write_text('{"world": {"friction": ' + "9" * 400 + "}}")
    assert main(["collect", "--config", str(tmp_path / "big.json"), "--out", str(tmp_path / "d.npz")]) == 2
    assert "beyond the float32 range" in capsys.readouterr().err
    # a field its dataclass lets NaN through (ExperimentConfig.start_noise): refused by `build`, naming it
    assert main(["impedance", "--start-noise", "nan", "--out", str(tmp_path / "o")]) == 2
    assert "start_noise must be finite, got nan" in capsys.readouterr().err
    assert not (tmp_path / "d.npz").exists() and not (tmp_path / "o").exists()
