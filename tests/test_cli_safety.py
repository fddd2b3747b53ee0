"""Trust (issue 15): what `--force` may remove, outputs checked before the work, a user's files never replaced
without `--force` (issue 30), sweep values the planner refuses, a traced bad λ failing visibly, file modes and
strict JSON. No fits: the expensive calls are replaced by functions that fail the test if they are reached."""

from __future__ import annotations

import dataclasses
import json
import os
import stat
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import train.io.data as tdata
from train.cli import main
from train.io.data import MANIFEST_NAME, Manifest, check_output_dir, check_output_file, prepare_output_dir, write_json


def _boom(*a, **k):
    raise AssertionError("the work started before the output check")


@pytest.fixture
def no_work(monkeypatch, tmp_path_factory):
    """Every command's expensive first step (collect, fit, load, run) made to fail the test if reached."""
    bench = tmp_path_factory.mktemp("benchmarks")
    (bench / "fake.py").write_text("def main(argv):\n    raise AssertionError('a benchmark ran before the output check')\n")
    monkeypatch.setattr("train.cli.commands.bench.benchmarks_dir", lambda: bench)
    import sims.push
    import train.io.checkpoint
    import train.experiments.two_link as tl
    import train.experiments.impedance as ie
    import train.experiments.push as pe
    import mppi.search as search
    import train.experiments.sweeps as sw

    for obj, name in ((sims.push, "collect"), (tl, "h1"), (pe, "run_experiments"), (pe, "lesion_model"), (ie, "run_experiment"),
                      (search, "evaluate"), (sw, "push_target"), (sw, "impedance_target"), (tdata, "load_dataset"),
                      (train.io.checkpoint, "load_model"), (train.io.checkpoint, "read_header")):
        monkeypatch.setattr(obj, name, _boom)
    monkeypatch.setattr("train.experiments.demo._run", _boom)


def _fails_fast(argv, capsys, message):
    """Exit 2 naming `message`, before the work (the work is replaced by a failing stand-in: `no_work`). Not timed:
    speed is measured in benchmarks, not asserted in tests."""
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 2, err
    assert message in err, err
    return err


# ----------------------------------------------------------------------------- 1. --force removes only ours
def _fake_demo(monkeypatch, names=("results.json", "index.html", "sub/h1.json")):
    """train.experiments.demo._run replaced by one that writes `names` through the atomic writer (as the stages do)."""

    def run(folder, quick, seed, write_config=None):
        for n in names:
            write_json(folder / n, {"n": n})
        return folder / "index.html"

    monkeypatch.setattr("train.experiments.demo._run", run)


def test_force_replaces_only_listed_files_and_refuses_a_folder_with_a_user_file(tmp_path, monkeypatch, capsys):
    out = tmp_path / "report"
    _fake_demo(monkeypatch, ("results.json", "index.html", "sub/h1.json", "old.png"))
    assert main(["demo", "--out", str(out)]) == 0
    listed = json.loads((out / MANIFEST_NAME).read_text())
    assert listed["format"] == "fmplan.manifest"
    assert listed["files"] == ["index.html", "old.png", "results.json", "sub/h1.json"]
    _fails_fast(["demo", "--out", str(out)], capsys, "--force")  # exists, no --force

    # --force: the previous run's files go (old.png is not written again), the new run's are listed
    _fake_demo(monkeypatch, ("results.json", "index.html"))
    assert main(["demo", "--out", str(out), "--force"]) == 0
    assert sorted(p.relative_to(out).as_posix() for p in out.rglob("*")) == [MANIFEST_NAME, "index.html", "results.json"]
    assert json.loads((out / MANIFEST_NAME).read_text())["files"] == ["index.html", "results.json"]

    # a file fmplan did not write: refused, naming it, and nothing is removed
    (out / "notes.txt").write_text("mine")
    (out / "mine").mkdir()
    (out / "mine" / "data.csv").write_text("1,2")
    monkeypatch.setattr("train.experiments.demo._run", _boom)
    err = _fails_fast(["demo", "--out", str(out), "--force"], capsys, "notes.txt")
    assert "mine/data.csv" in err and "did not write" in err
    assert (out / "notes.txt").read_text() == "mine" and (out / "mine" / "data.csv").read_text() == "1,2"
    assert (out / "results.json").exists() and (out / MANIFEST_NAME).exists()


def test_force_refuses_folders_without_a_manifest_or_with_a_bad_one(tmp_path, capsys, no_work):
    old = tmp_path / "old_report"  # a results.json but no manifest (a user's folder, or an older fmplan)
    old.mkdir()
    (old / "results.json").write_text("{}")
    (old / "keep.txt").write_text("keep")
    _fails_fast(["demo", "--out", str(old), "--force"], capsys, f"has no {MANIFEST_NAME}")
    assert sorted(p.name for p in old.iterdir()) == ["keep.txt", "results.json"]

    bad = tmp_path / "bad"
    bad.mkdir()
    write_json(bad / MANIFEST_NAME, {"format": "fmplan.manifest", "version": 1, "files": ["../outside.txt"]})
    (tmp_path / "outside.txt").write_text("x")
    _fails_fast(["demo", "--out", str(bad), "--force"], capsys, "outside its folder")
    assert (tmp_path / "outside.txt").exists()
    (bad / MANIFEST_NAME).write_text("{not json")
    _fails_fast(["demo", "--out", str(bad), "--force"], capsys, "unreadable fmplan manifest")

    afile = tmp_path / "report.txt"
    afile.write_text("x")
    _fails_fast(["demo", "--out", str(afile), "--force"], capsys, "is an existing file")
    assert afile.read_text() == "x"


def test_manifest_lists_each_file_before_it_is_written_and_crash_leftovers_are_ours(tmp_path):
    out = tmp_path / "r"
    (out).mkdir()  # an existing empty folder needs no --force
    m = prepare_output_dir(out, force=False)
    seen = []
    with m:
        tdata.atomic_write_text(out / "a.txt", "a")
        seen.append(json.loads((out / MANIFEST_NAME).read_text())["files"])
        tdata.atomic_write_text(tmp_path / "elsewhere.txt", "x")  # outside the folder: not listed
    tdata.atomic_write_text(out / "b.txt", "b")  # after the run: not listed
    assert seen == [["a.txt"]] and m.files == ["a.txt"]
    (out / ".a.txt.abc123.tmp").write_text("half")  # what a killed atomic write of a.txt leaves
    with pytest.raises(FileExistsError, match="b.txt"):
        check_output_dir(out, force=True, fresh=True)
    (out / "b.txt").unlink()
    prepare_output_dir(out, force=True)
    assert sorted(p.name for p in out.iterdir()) == []  # a.txt, its leftover and the manifest removed
    assert (tmp_path / "elsewhere.txt").exists()


# ----------------------------------------------------------------------------- 2. outputs checked first
def test_every_command_checks_its_outputs_before_the_work(tmp_path, capsys, no_work):
    d = tmp_path / "adir"
    d.mkdir()
    f = tmp_path / "afile"
    f.write_text("x")
    data = tmp_path / "data.npz"
    data.write_bytes(b"not read")
    ckpt = tmp_path / "m.ckpt"
    ckpt.write_bytes(b"not read")
    cases = [
        (["collect", "--out", str(d)], "is an existing folder"),
        (["collect", "--out", str(tmp_path / "d.npz"), "--plot", str(d)], "is an existing folder"),
        (["collect", "--out", str(tmp_path / "d.npz"), "--plot", str(tmp_path / "d.npz")], "another file of this command"),
        (["collect", "--out", str(f / "d.npz")], "is a file, not a folder"),
        (["train", "--data", str(data), "--out", str(d)], "is an existing folder"),
        (["train", "--data", str(data), "--out", str(data)], "another file of this command"),
        (["heatmap", "--model", str(ckpt), "--out", str(d)], "is an existing folder"),
        (["heatmap", "--model", str(ckpt), "--out", str(ckpt)], "another file of this command"),
        (["push", "--out", str(f)], "is an existing file"),
        (["impedance", "--task", "spring", "--out", str(f)], "is an existing file"),
        (["sweep", "push", "--param", "gamma=0,1", "--out", str(f)], "is an existing file"),
        (["sweep", "impedance", "--param", "k_free=100,200", "--out", str(f)], "is an existing file"),
        (["bench", "--out", str(d)], "is an existing folder"),
        (["demo", "--out", str(f)], "is an existing file"),
        (["two-link", "--out", str(f)], "is an existing file"),
    ]
    # a file the command writes inside its folder is an existing folder there
    for sub, argv in (("h1.json", ["push"]), ("config.toml", ["two-link"]), ("impedance_spring.json", ["impedance", "--task", "spring"]),
                      ("sweep.csv", ["sweep", "push", "--param", "gamma=0,1"])):
        folder = tmp_path / f"out_{argv[0]}"
        (folder / sub).mkdir(parents=True)
        cases.append(([*argv, "--out", str(folder)], "is an existing folder"))
    # the resolved config written beside the results (train.cli.config.config_path) is an output too
    (tmp_path / "c.config.toml").mkdir()
    cases.append((["collect", "--out", str(tmp_path / "c.npz")], "c.config.toml is an existing folder"))
    (tmp_path / "out_push2" / "config.toml").mkdir(parents=True)
    cases.append((["push", "--out", str(tmp_path / "out_push2")], "config.toml is an existing folder"))
    for argv, message in cases:
        _fails_fast(argv, capsys, message)


def test_an_unwritable_parent_is_refused_first(tmp_path, capsys, no_work, monkeypatch):
    locked = tmp_path / "locked"
    locked.mkdir()
    real = os.access
    monkeypatch.setattr(tdata.os, "access", lambda p, mode: False if str(p) == str(locked) else real(p, mode))
    data = tmp_path / "data.npz"
    data.write_bytes(b"not read")
    _fails_fast(["train", "--data", str(data), "--out", str(locked / "m.ckpt")], capsys, "is not writable")
    _fails_fast(["push", "--out", str(locked)], capsys, "is not writable")
    _fails_fast(["demo", "--out", str(locked / "report")], capsys, "is not writable")
    with pytest.raises(ValueError, match="does not exist"):  # issue 31: no parent folder is made
        check_output_file(tmp_path / "ok" / "x.json")
    assert check_output_file(tmp_path / "x.json") == tmp_path / "x.json"


# ----------------------------------------------------------------------------- 2b. a user's files are not replaced
USER = b"user data"


def _foreign(*paths):
    """Write a file fmplan did not write at each path (folders made); returns the paths."""
    for path in paths:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(USER)
    return paths


def _untouched(*paths):
    assert [path.read_bytes() for path in paths] == [USER] * len(paths)


def _fake_collect(monkeypatch):
    """sims.push's world and collect made instant: ten random pushes, a different set per seed."""
    import sims.push
    from dynamics.data import Dataset

    def collect(world, key, n, lesions=()):
        rng = np.random.default_rng(int(jax.random.randint(key, (), 0, 2**30)))
        x = rng.uniform(0, 1, (n, 3)).astype(np.float32)
        return Dataset(jnp.asarray(x), jnp.asarray(rng.uniform(0, 1, (n, 1)), jnp.float32), jnp.asarray(x + 0.1))

    monkeypatch.setattr(sims.push, "PushWorld", lambda config: None)
    monkeypatch.setattr(sims.push, "collect", collect)


@pytest.mark.parametrize("which", ["out", "config", "plot"])
def test_collect_refuses_to_replace_a_file_fmplan_did_not_write(tmp_path, capsys, no_work, which):
    """Issue 30: `fmplan collect --n 10 --out mine.npz` replaced the user's mine.npz, its mine.config.toml (a
    name the user never gave) and `--plot mine.png`; each is refused before the work, naming --force."""
    out, config, plot = tmp_path / "mine.npz", tmp_path / "mine.config.toml", tmp_path / "mine.png"
    (mine,) = _foreign({"out": out, "config": config, "plot": plot}[which])
    err = _fails_fast(["collect", "--n", "10", "--out", str(out), "--plot", str(plot)], capsys, "--force")
    assert str(mine) in err and "not written by fmplan" in err
    _untouched(mine)
    assert sorted(tmp_path.iterdir()) == [mine]  # nothing else written either


def test_collect_force_replaces_a_users_files_and_its_own_are_replaced_without(tmp_path, capsys, monkeypatch):
    from train.io.data import load_dataset, written_by_fmplan

    _fake_collect(monkeypatch)
    out, config, plot = _foreign(tmp_path / "mine.npz", tmp_path / "mine.config.toml", tmp_path / "mine.png")
    argv = ["collect", "--n", "10", "--out", str(out), "--plot", str(plot)]
    assert main([*argv, "--force"]) == 0, capsys.readouterr().err
    assert all(written_by_fmplan(f) for f in (out, config, plot))
    first = out.read_bytes()
    assert main([*argv, "--seed", "1"]) == 0, capsys.readouterr().err  # fmplan's own files: no --force needed
    assert out.read_bytes() != first and load_dataset(out)[1]["seed"] == 1
    assert "seed = 1" in config.read_text() and written_by_fmplan(plot)


def test_every_single_file_output_refuses_a_users_file_before_the_work(tmp_path, capsys, no_work):
    """The same for train, heatmap, view --gif and bench --out (and the configs beside train's and heatmap's)."""
    data, ckpt, ep = _foreign(tmp_path / "data.npz", tmp_path / "m.ckpt", tmp_path / "a.episode.npz")  # not read
    cases = [
        (["train", "--data", str(data), "--out", str(tmp_path / "mine.ckpt")], tmp_path / "mine.ckpt"),
        (["train", "--data", str(data), "--out", str(tmp_path / "t.ckpt")], tmp_path / "t.config.toml"),
        (["heatmap", "--model", str(ckpt), "--out", str(tmp_path / "map.png")], tmp_path / "map.png"),
        (["heatmap", "--model", str(ckpt), "--out", str(tmp_path / "h.pdf")], tmp_path / "h.config.toml"),
        (["view", str(ep), "--gif", str(tmp_path / "mine.gif")], tmp_path / "mine.gif"),
        (["bench", "--out", str(tmp_path / "mine.json")], tmp_path / "mine.json"),
    ]
    for argv, mine in cases:
        _foreign(mine)
        err = _fails_fast(argv, capsys, "--force")
        assert str(mine) in err
        _untouched(mine)


def test_folder_commands_refuse_a_users_file_at_one_of_their_names_and_leave_others_alone(tmp_path, capsys, no_work):
    spring = ["impedance", "--task", "spring"]
    cases = [(["push"], "h1.json"), (["push"], "config.toml"), (spring, "impedance_spring.json"),
             (spring, "impedance_spring_force.png"), (["two-link"], "two_link_h1.json"),
             (["sweep", "push", "--param", "gamma=0,1"], "sweep.csv"), (["tune"], "tune.json")]
    for argv, name in cases:
        folder = tmp_path / f"out_{argv[0]}_{name}"
        mine, notes = _foreign(folder / name, folder / "notes.txt")
        err = _fails_fast([*argv, "--out", str(folder)], capsys, "--force")
        assert str(mine) in err and "notes.txt" not in err  # only the files it writes are checked
        _untouched(mine, notes)


def test_push_force_replaces_a_users_file_in_its_folder_and_a_rerun_replaces_its_own(tmp_path, capsys, monkeypatch):
    from train.io.data import written_by_fmplan
    from train.experiments import push as pe

    runs = []

    def run_experiments(names, setup, out):
        runs.append(out)
        pe.write_result(Path(out), "h1", {"format": pe.RESULT_FORMAT, "run": len(runs)})
        return {}

    monkeypatch.setattr(pe, "run_experiments", run_experiments)
    folder = tmp_path / "push_out"
    h1, config, notes = _foreign(folder / "h1.json", folder / "config.toml", folder / "notes.txt")
    assert main(["push", "--out", str(folder), "--force"]) == 0, capsys.readouterr().err
    assert json.loads(h1.read_text())["run"] == 1 and written_by_fmplan(config)
    assert main(["push", "--out", str(folder)]) == 0, capsys.readouterr().err
    assert json.loads(h1.read_text())["run"] == 2
    _untouched(notes)  # --force replaces the files the command writes, nothing else


def test_savers_refuse_a_users_file_unless_forced_and_replace_their_own(tmp_path):
    """The Python API: train.io.checkpoint.save_model, train.io.data.save_dataset, train.viz.render.save_episode, write_gif."""
    from dynamics.data import Dataset
    from dynamics.gp import GP, Hyper, posterior
    from train.viz import render
    from train.io.checkpoint import read_header, save_model
    from train.io.data import load_dataset, save_dataset, written_by_fmplan

    rng = np.random.default_rng(0)
    gp = GP(3, 1, (2,))
    state = gp.attach(posterior(rng.normal(size=(8, 5)).astype(np.float32), rng.normal(size=(8, 3)).astype(np.float32),
                                Hyper(np.ones(5), 1.0, 0.1)))
    x = rng.uniform(0, 1, (10, 3)).astype(np.float32)
    ds = Dataset(x, rng.uniform(0, 1, (10, 1)).astype(np.float32), x + 0.1)
    ep = render.Episode("push", np.zeros((3, 3), np.float32), {}, {})
    frames = np.zeros((2, 4, 4, 3), np.uint8)
    savers = {"model.ckpt": lambda p, **k: save_model(p, gp, state, {"run": k.pop("run")}, **k),
              "data.npz": lambda p, **k: save_dataset(p, ds, {"run": k.pop("run")}, **k),
              "a.episode.npz": lambda p, **k: render.save_episode(p, dataclasses.replace(ep, meta={"run": k.pop("run")}),
                                                                  **k),
              "a.gif": lambda p, **k: render.write_gif(p, frames + k.pop("run"), **k)}
    for name, save in savers.items():
        (mine,) = _foreign(tmp_path / name)
        with pytest.raises(FileExistsError, match="pass --force"):
            save(mine, run=1)
        _untouched(mine)
        assert save(mine, run=1, force=True) == mine and written_by_fmplan(mine)
        before = mine.read_bytes()
        save(mine, run=2)  # its own file: replaced without force
        assert mine.read_bytes() != before
    assert read_header(tmp_path / "model.ckpt")["meta"] == {"run": 2}
    assert load_dataset(tmp_path / "data.npz")[1] == {"run": 2}


def test_written_by_fmplan_knows_each_format_it_writes_and_nothing_else(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from train.io.data import atomic_save_figure, written_by_fmplan
    from train.sweep import write_outputs

    fig = plt.figure()
    ours = [atomic_save_figure(fig, tmp_path / f"f.{ext}") for ext in ("png", "pdf", "svg", "eps")]
    ours.append(write_json(tmp_path / "r.json", {"provenance": {"fmplan": "1.0"}}))
    rows = [{"gamma": 0.0, "success_rate": 0.5}, {"gamma": 1.0, "success_rate": 0.75}]
    write_outputs(tmp_path / "sw", rows, {"seed": 0}, ["gamma"], "success_rate")
    ours += [tmp_path / "sw" / n for n in ("sweep.csv", "sweep.json", "sweep.png")]
    theirs = [tmp_path / f"u.{ext}" for ext in ("png", "pdf", "svg")]
    for p in theirs:
        fig.savefig(p)  # matplotlib's own metadata
    plt.close(fig)
    theirs += [write_json(tmp_path / "u.json", {"format": "other", "provenance": {}}), *_foreign(tmp_path / "u.npz")]
    np.savez(tmp_path / "v.npz", header=np.frombuffer(b'{"format": "theirs"}', np.uint8))
    (tmp_path / "t.ckpt").write_bytes(b"FMPLAN-MODEL\n\x05")  # truncated
    (tmp_path / "c.toml").write_text('# fmplan collect: not written by it\nn = 3\n')
    theirs += [tmp_path / "v.npz", tmp_path / "t.ckpt", tmp_path / "c.toml", tmp_path / "missing.png"]
    assert [p.name for p in ours if not written_by_fmplan(p)] == []
    assert [p.name for p in theirs if written_by_fmplan(p)] == []
    csv = tmp_path / "sw" / "sweep.csv"
    check_output_dir(csv.parent, files=("sweep.csv", "sweep.json", "sweep.png"))  # a rerun needs no --force
    csv.write_text(csv.read_text() + "2.0,1.0\n")  # edited by the user: no longer the file sweep.json vouches for
    with pytest.raises(FileExistsError, match="sweep.csv exists and was not written by fmplan"):
        check_output_dir(csv.parent, files=("sweep.csv",))


# ----------------------------------------------------------------------------- 3. sweep values refused
@pytest.mark.parametrize(
    "argv, message",
    [
        (["push", "--param", "temperature=-1,1"], "temperature (the temperature λ of MPPI) must be > 0, got -1"),
        (["push", "--param", "lambda=0:1:3"], "lambda (the temperature λ of MPPI) must be > 0, got 0"),
        (["push", "--param", "temperature=1e-50"], "must be > 0 (in float32), got 1e-50"),
        (["push", "--param", "noise=0,0.5"], "noise (the std of the control noise of MPPI) must be > 0"),
        (["push", "--param", "noise=-0.3"], "noise (the std of the control noise of MPPI) must be > 0"),
        (["push", "--param", "gamma=-5:5:3"], "gamma (the uncertainty weight γ) must be >= 0, got -5"),
        (["push", "--param", "delta=0:1.5:4"], "delta (the temperature adaptation δ of MPPI) must be in [0, 1]"),
        (["push", "--param", "adapt=-0.1"], "adapt (the temperature adaptation δ of MPPI) must be in [0, 1]"),
        (["push", "--param", "q_scale=-1"], "q_scale (the scale of the state cost Q) must be >= 0"),
        (["push", "--param", "gamma=1e39"], "gamma: 1e+39 is beyond float32 range"),
        (["push", "--param", "gamma=nan"], "finite"),
        (["push", "--param", "gamma=0:inf:3"], "finite"),
        (["push", "--param", "temperature=-1:10", "--random", "4"], "temperature (the temperature λ of MPPI) must be > 0"),
        (["impedance", "--param", "k_free=2000"], "k_free must lie in the controller's k_bounds [100, 1000]"),
        (["impedance", "--param", "k_max=50,500"], "k_max must lie in the controller's k_bounds"),
        (["impedance", "--param", "k_free=500", "--param", "k_max=200"], "need k_free <= k_max in every row"),
        (["impedance", "--param", "slope=0"], "slope (the stiffness law's logistic slope (1/N)) must be > 0"),
        (["impedance", "--param", "centre=-1"], "centre (the stiffness law's logistic centre (N)) must be >= 0"),
        (["impedance", "--param", "novelty=1"], "novelty (the IGMM's novelty probability) must be in (0, 1)"),
        (["impedance", "--param", "k_free=100", "--steps", "0"], "--steps must be >= 1"),
    ],
)
def test_sweep_values_the_planner_refuses_stop_the_sweep_before_it_starts(tmp_path, capsys, no_work, argv, message):
    out = tmp_path / "sw"
    _fails_fast(["sweep", *argv, "--out", str(out)], capsys, message)
    assert not out.exists()


def test_a_traced_bad_temperature_or_noise_falls_back_visibly():
    """Under jit + vmap over λ (a sweep through the API, no check_table): λ ≤ 0, NaN, zero noise or δ > 1 give
    finite actions — the warm start's, u_init here — flagged as fallbacks (issue 30): no episode fails, every
    applied step of the bad rows falls back; a valid λ plans as before."""
    from mppi import MPPI, MPPIConfig
    from mppi.core import FALLBACK_PARAMS
    from mppi.runner import make_episode_batch
    from mppi.search import evaluate

    world = lambda x, u: x + 0.5 * jnp.clip(u, -1.0, 1.0)  # noqa: E731
    planner = MPPI(world, lambda x, u, s: jnp.sum((x - 2.0) ** 2), None,
                   MPPIConfig(samples=16, horizon=3, iterations=2, noise_std=0.5, patience=0),
                   state_dim=1, action_dim=1, u_min=(-1.0,), u_max=(1.0,))
    batch = make_episode_batch(world, planner, 4)
    starts, goals = jnp.zeros((2, 1)), jnp.full((2, 1), 2.0)
    keys = jax.random.split(jax.random.key(0), 2)
    base, cost = planner.default_params(), planner.default_cost()

    def fn(v, key):
        p = base._replace(temperature=v["temperature"], noise_std=base.noise_std * v["noise"], adapt=v["adapt"])
        res = batch(starts, goals, keys, p, cost)
        return {"failed": jnp.mean(res.failed.astype(jnp.float32)), "nan_actions": jnp.mean(jnp.isnan(res.actions)),
                "valid": planner.params_valid(p).astype(jnp.float32),
                "fallback": jnp.sum(res.fallback_steps) / jnp.sum(res.steps)}

    table = {"temperature": np.array([1.0, -1.0, 0.0, np.nan, 1.0, 1.0], np.float32),
             "noise": np.array([1.0, 1.0, 1.0, 1.0, 0.0, 1.0], np.float32),
             "adapt": np.array([0.1, 0.1, 0.1, 0.1, 0.1, 1.5], np.float32)}
    m, _ = evaluate(fn, table, None)
    np.testing.assert_array_equal(m["valid"], [1, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(m["failed"], [0, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(m["nan_actions"], [0, 0, 0, 0, 0, 0])  # every row runs its 4 steps
    np.testing.assert_array_equal(m["fallback"], [0, 1, 1, 1, 1, 1])
    # a single decision under jit: u_init (the middle of the bounds), NaN cost, the reason
    state = planner.init(jax.random.key(1))
    u, _, info = jax.jit(planner.step_pure)(state, jnp.zeros(1), base._replace(temperature=jnp.float32(-1)))
    np.testing.assert_array_equal(np.asarray(u), [0.0])
    assert int(info.fallback) == FALLBACK_PARAMS and np.isnan(float(info.best_cost))


# ----------------------------------------------------------------------------- done by others: verified here
def test_files_follow_the_umask_and_json_is_strict(tmp_path):
    old = os.umask(0o027)
    try:
        p = write_json(tmp_path / "r.json", {"a": float("nan"), "b": [np.float32(np.inf), 1.5], "c": np.int64(3)})
    finally:
        os.umask(old)
    assert stat.S_IMODE(p.stat().st_mode) == 0o640
    text = p.read_text()
    assert "NaN" not in text and "Infinity" not in text
    assert json.loads(text, parse_constant=lambda c: pytest.fail(f"non-strict token {c}")) == {
        "a": None, "b": [None, 1.5], "c": 3}
    with Manifest(tmp_path / "m"):
        pass
    assert json.loads((tmp_path / "m" / MANIFEST_NAME).read_text())["files"] == []


# ----------------------------------------------------------------------------- 4. degenerate data, empty batches
def test_gp_refuses_too_few_distinct_points_and_keeps_a_constant_output_honest():
    from dynamics.gp import GP, predict
    from train.fitting.gp import fit

    rng = np.random.default_rng(0)
    gp = GP(2, 1)
    xs, us = rng.normal(size=(12, 2)).astype(np.float32), rng.normal(size=(12, 1)).astype(np.float32)
    z, delta = gp.data(jnp.asarray(xs), jnp.asarray(us), jnp.asarray(xs + np.c_[np.sin(xs[:, :1]), np.zeros((12, 1))]))
    z, delta = np.asarray(z), np.asarray(delta)  # (12, 3), (12, 2); the second state entry never changes
    for zz, dd in ((z[:1], delta[:1]), (np.repeat(z[:1], 5, 0), np.repeat(delta[:1], 5, 0))):
        with pytest.raises(ValueError, match="at least 2 distinct input points"):
            fit(zz, dd, jax.random.key(0), steps=10, progress=False)
    for kwargs, message in (({"steps": float("inf")}, "steps must be an int >= 0"), ({"steps": 2.5}, "steps must be an int >= 0"),
                            ({"max_points": 1}, "max_points must be an int >= 2"),
                            ({"learning_rate": float("nan")}, "learning_rate must be a finite number > 0"),
                            ({"min_noise": 0.0}, "min_noise must be a finite number > 0"),
                            ({"jitter": float("inf")}, "jitter must be a finite number >= 0")):
        with pytest.raises(ValueError, match=message):
            fit(z, delta, jax.random.key(0), **{"steps": 10, **kwargs}, progress=False)
    state, _ = fit(z, delta, jax.random.key(0), steps=10, progress=False)
    _, var = predict(state, jnp.asarray(np.r_[z[:2], z[:2] + 5.0]))
    assert np.all(np.sqrt(np.asarray(var[:, 1])) >= 0.9e-2)  # >= sqrt(min_noise) in the output's units, not 1e-6
    # empty batches: empty results, no ZeroDivisionError
    m, v = predict(state, jnp.zeros((0, 3)))
    assert m.shape == v.shape == (0, 2)
    p = gp.predict(gp.attach(state), jnp.zeros((0, 2)), jnp.zeros((0, 1)))
    assert p.mean.shape == p.var.shape == p.epistemic.shape == (0, 2)


def test_igmm_empty_batches_and_a_batch_where_one_point_is_meant():
    from dynamics import igmm

    cfg = igmm.IGMMConfig(dim=3, capacity=4, sigma_init=(1.0, 1.0, 1.0))
    state = igmm.fit(igmm.init(cfg), jnp.asarray(np.random.default_rng(1).normal(size=(20, 3)), jnp.float32), cfg)
    p = igmm.predict(state, jnp.zeros((0, 2)), (0, 1))
    assert p.mean.shape == p.var.shape == (0, 1)
    p = igmm.as_forward_model(state, (0, 1))(jnp.zeros((0, 1)), jnp.zeros((0, 1)))
    assert p.mean.shape == (0, 1)
    with pytest.raises(ValueError, match=r"x must have shape \(3,\) \(one point; vmap for more\)"):
        igmm.log_density(state, jnp.zeros((0, 3)))


def test_emdn_refuses_too_few_distinct_rows_and_bad_fit_configs_and_keeps_flat_columns_honest():
    from dynamics.data import Dataset
    from dynamics.emdn import EMDN
    from dynamics.encoding import Normaliser
    from train.fitting.emdn import FitConfig, fit

    for field, value, message in (("max_epochs", float("inf"), "max_epochs must be an int > 0 .at most 2147483647., got inf"),
                                  ("max_epochs", 10.0, "max_epochs must be an int > 0"),
                                  ("batch_size", 2.5, "batch_size must be an int > 0"),
                                  ("patience", True, "patience must be an int > 0"),
                                  ("learning_rate", float("nan"), "learning_rate must be a finite number"),
                                  ("min_delta", float("nan"), "min_delta must be a finite number"),
                                  ("min_delta", -1.0, "min_delta must be >= 0"),
                                  ("val_fraction", float("inf"), "val_fraction must be a finite number"),
                                  ("bootstrap", "yes", "bootstrap must be True or False")):
        with pytest.raises(ValueError, match=message):
            FitConfig(**{field: value})
    model = EMDN(2, 1, members=2, components=1, hidden=(4,), prior_nodes=5)
    rng = np.random.default_rng(0)
    x = rng.uniform(0, 1, (6, 2)).astype(np.float32)
    u = rng.uniform(0, 1, (6, 1)).astype(np.float32)
    for rows in ([0], [0, 0, 0, 0]):
        ds = Dataset(jnp.asarray(x[rows]), jnp.asarray(u[rows]), jnp.asarray(x[rows] + 0.1))
        with pytest.raises(ValueError, match="at least 2 distinct"):
            fit(model, ds, jax.random.key(0), FitConfig(max_epochs=1, progress=False))
    # a column that does not vary keeps its units (std 1), not a 1e-6 floor that would claim σ ≈ 1e-6
    norm = Normaliser.fit(jnp.asarray([[1.0, 5.0, 0.0], [2.0, 5.0, 0.0], [3.0, 5.0, 0.0]]))
    np.testing.assert_allclose(np.asarray(norm.std), [np.std([1.0, 2.0, 3.0]), 1.0, 1.0], rtol=1e-6)
    xn = x + np.c_[rng.normal(0, 0.1, (6, 1)), np.zeros((6, 1))].astype(np.float32)  # Δ of entry 1 always 0
    p = model.with_normalisation(model.init(jax.random.key(0)), x, u, xn)
    assert float(p["norm"]["out_std"][1]) == 1.0
    pred = model.predict(p, jnp.asarray(x[:2]), jnp.asarray(u[:2]))
    assert np.all(np.sqrt(np.asarray(pred.var[:, 1])) >= 0.9 * model.min_std)
    # empty batches
    pred = model.predict(p, jnp.zeros((0, 2)), jnp.zeros((0, 1)))
    assert pred.mean.shape == pred.var.shape == pred.epistemic.shape == (0, 2)


# ----------------------------------------------------------------------------- issue 30 class 3: degenerate settings
def _refused(argv, capsys, message, *absent):
    """`main(argv)` exits 2 (a returned 2, or argparse's SystemExit(2) for a flag it refuses) naming `message`,
    and writes none of the `absent` paths (not timed: a loaded machine made a 10 s bound flaky)."""
    try:
        rc = main(argv)
    except SystemExit as exit_:
        rc = exit_.code
    err = capsys.readouterr().err
    assert rc == 2, err
    assert message in err, err
    assert "Traceback" not in err
    assert [p for p in absent if Path(p).exists()] == []
    return err


def _tiny_data(path, scale: float = 1.0):
    """A 40-transition push-shaped dataset (x (40, 3), u (40, 1)) written by fmplan's saver."""
    from dynamics.data import Dataset

    rng = np.random.default_rng(0)
    x = rng.uniform(0, 1, (40, 3)).astype(np.float32)
    u = rng.uniform(0, 1, (40, 1)).astype(np.float32)
    return tdata.save_dataset(path, Dataset(scale * x, u, scale * (x + 0.1 * u)), {"seed": 0})


@pytest.mark.parametrize("argv, message", [
    # the examples
    (["train", "--emdn.max-std", "inf"], "max_std must be a finite number > 0, got inf"),
    (["train", "--emdn.prior-scale", "nan"], "prior_scale must be a finite number >= 0, got nan"),
    (["train", "--fit.max-epochs", "0"], "max_epochs must be an int > 0 (at most 2147483647), got 0"),
    (["train", "--emdn.hidden", ""], "hidden must list at least one hidden layer width"),
    (["collect", "--world.friction", "0"], "friction 0 (of the table or a patch): a pushed box would slide for ever"),
    (["collect", "--seed", "-1"], "seed must be >= 0 and at most 4294967295 (an integer), got -1"),
    (["push", "--gp-points", "1"], "gp_points must be >= 2"),
    # variants: σ bounds, a slippery patch, a box still sliding when its pose is read, the GP's subsample, a seed
    (["train", "--emdn.min-std", "0"], "min_std must be a finite number > 0, got 0.0"),
    (["train", "--emdn.members", "0"], "members must be >= 1 and at most 2147483647 (an integer), got 0"),
    (["train", "--model", "gp", "--gp.max-points", "1"], "max_points must be >= 2 and at most 2147483647 (an integer), got 1"),
    (["collect", "--slippery", "circle:5,5,1@0"], "friction 0 (of the table or a patch)"),
    (["collect", "--world.settle-time", "0.01"], "slides up to 0.06 s after the push, longer than settle_time 0.01 s"),
    (["push", "--world.friction", "0"], "a pushed box would slide for ever"),
    (["two-link", "--seed", "4294967296"], "seed must be >= 0 and at most 4294967295 (an integer)"),
])
def test_degenerate_settings_are_refused_before_the_work_and_nothing_is_written(tmp_path, capsys, no_work, argv, message):
    """Issue 30 (3): each setting was accepted (and `--emdn.max-std inf` trained to a NaN validation NLL and saved
    the checkpoint); now every one is refused before the data are read or collected, and no output is written."""
    data = _tiny_data(tmp_path / "d.npz")
    out = tmp_path / ("m.ckpt" if argv[0] == "train" else "out.npz" if argv[0] == "collect" else "out")
    extra = ["--data", str(data)] if argv[0] == "train" else []
    _refused([*argv, *extra, "--out", str(out)], capsys, message, out, out.with_name(out.stem + ".config.toml"))


def test_mjx_world_without_actuators_or_degrees_of_freedom_is_refused():
    from sims.mjx_world import MJXWorld

    no_actuator = "<mujoco><worldbody><body><joint type='hinge'/><geom size='0.1'/></body></worldbody></mujoco>"
    with pytest.raises(ValueError, match=r"no actuators \(nu = 0\)"):
        MJXWorld(no_actuator)
    no_joint = "<mujoco><worldbody><body><geom size='0.1'/></body></worldbody><actuator/></mujoco>"
    with pytest.raises(ValueError, match=r"no (actuators|degrees of freedom)"):
        MJXWorld(no_joint)


def test_fit_on_huge_values_and_a_diverging_fit_stop_with_a_message_and_write_nothing(tmp_path, capsys):
    """In Python, `fit` on values whose squares overflow float32 returned non-finite parameters without a word;
    now it says so before any epoch. A fit whose loss goes non-finite (Adam at lr 1e30) stops naming the epoch,
    and `fmplan train` writes no checkpoint and no config."""
    from dynamics.data import Dataset
    from dynamics.emdn import EMDN
    from train.fitting.emdn import FitConfig, fit

    rng = np.random.default_rng(0)
    x = rng.uniform(0, 1, (40, 3)).astype(np.float32)
    u = rng.uniform(0, 1, (40, 1)).astype(np.float32)
    model = EMDN(3, 1, members=2, hidden=(8,), angle_dims=(2,))
    for scale in (1e30, 1e20):  # the issue's, and one whose square is beyond float32
        with pytest.raises(ValueError, match=r"not finite in float32 .* rescale the data"):
            fit(model, Dataset(scale * x, u, scale * (x + u)), jax.random.key(0), FitConfig(max_epochs=2, progress=False))
    data = _tiny_data(tmp_path / "d.npz")
    out = tmp_path / "m.ckpt"
    err = _refused(["train", "--data", str(data), "--out", str(out), "--emdn.members", "2", "--emdn.hidden", "8",
                    "--fit.max-epochs", "20", "--lr", "1e30"], capsys, "the E-MDN fit diverged: its training NLL is "
                   "not finite in epoch", out, tmp_path / "m.config.toml")
    assert "--fit.learning-rate" in err


# ----------------------------------------------------------------------------- issue 30 class 4: messages, not tracebacks
def _tiny_gp_checkpoint(path):
    from dynamics.gp import GP, Hyper, posterior
    from train.io.checkpoint import save_model

    rng = np.random.default_rng(0)
    gp = GP(3, 1, (2,))
    state = posterior(rng.normal(size=(8, 5)).astype(np.float32), rng.normal(size=(8, 3)).astype(np.float32),
                      Hyper(np.ones(5), 1.0, 0.1))
    return save_model(path, gp, gp.attach(state), {})


@pytest.mark.parametrize("argv, message", [
    (["collect", "--n", "99999999999999999999999"], "is beyond the 32-bit integers of JAX, [-2147483648, 2147483647]"),
    (["collect", "--seed", "18446744073709551617"], "seed must be >= 0 and at most 4294967295 (an integer)"),
    (["sweep", "push", "--param", "gamma=0,1", "--episodes", "2147483648"], "beyond the 32-bit integers of JAX"),
    (["train", "--data", "d.npz", "--fit.patience", "9223372036854775808"], "beyond the 32-bit integers of JAX"),
])
def test_integers_beyond_their_range_are_refused_up_front_naming_the_limit(tmp_path, capsys, no_work, argv, message,
                                                                          monkeypatch):
    """`--n 99999999999999999999999` failed deep in JAX's MLIR layer, `--seed 18446744073709551617` with an
    OverflowError in JAX's PRNG; flags and config files now refuse integers beyond their range, naming it."""
    monkeypatch.chdir(tmp_path)
    _tiny_data(tmp_path / "d.npz")
    _refused([*argv, "--out", str(tmp_path / "out")], capsys, message, tmp_path / "out")
    (tmp_path / "c.toml").write_text("n = 99999999999999999999999\n")  # the same in a config file
    _refused(["collect", "--config", str(tmp_path / "c.toml"), "--out", str(tmp_path / "o.npz")], capsys,
             "n: 99999999999999999999999 is beyond the 32-bit integers of JAX", tmp_path / "o.npz")


def test_a_heat_map_the_machine_cannot_hold_is_refused_with_the_estimate_and_the_limit(tmp_path, capsys, monkeypatch):
    """`fmplan heatmap --grid 20000` tried to allocate terabytes and died out of memory; XLA's own estimate of the
    compiled map is now checked against half the machine's RAM first. Variant: a GP fit whose kernel matrices
    exceed a (lowered) limit."""
    from dynamics import compile as dc

    ckpt = _tiny_gp_checkpoint(tmp_path / "m.ckpt")
    out = tmp_path / "map.png"
    err = _refused(["heatmap", "--model", str(ckpt), "--grid", "20000", "--out", str(out)], capsys,
                   "a 20000 x 20000 uncertainty map needs about", out, tmp_path / "map.config.toml")
    assert "of this machine's" in err and "limit" in err and "use a smaller grid" in err
    from train.fitting.gp import fit

    monkeypatch.setattr(dc, "memory_limit", lambda: (10_000, "a test's limit"))
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match=r"fitting a GP on 50 points needs about .* more than the 10 kB limit "
                                         r"\(a test's limit\); lower max_points"):
        fit(rng.normal(size=(50, 2)), rng.normal(size=(50, 1)), jax.random.key(0), steps=10, progress=False)


def test_a_folder_or_another_kind_of_file_is_named_never_a_traceback_or_unpickling_advice(tmp_path, capsys):
    """`fmplan heatmap --model folder.npz` raised IsADirectoryError; `fmplan view model.ckpt` passed on numpy's
    advice to load the file "unsafely" with allow_pickle. Both now say what the path is."""
    folder = tmp_path / "some_folder.npz"
    folder.mkdir()
    ckpt = _tiny_gp_checkpoint(tmp_path / "model.ckpt")
    _refused(["heatmap", "--model", str(folder), "--out", str(tmp_path / "h.png")], capsys,
             "some_folder.npz is a folder, not a model checkpoint", tmp_path / "h.png")
    err = _refused(["view", str(ckpt)], capsys, "model.ckpt: not an episode file")
    assert "it is a model checkpoint (from fmplan train)" in err and "pickle" not in err
    # variants: a folder as the dataset or the config file; an .npz of Python objects (numpy's pickle advice)
    _refused(["train", "--data", str(folder), "--out", str(tmp_path / "m2.ckpt")], capsys, "is a folder, not",
             tmp_path / "m2.ckpt")
    _refused(["collect", "--config", str(folder), "--out", str(tmp_path / "d.npz")], capsys,
             "is a folder, not a config file", tmp_path / "d.npz")
    np.savez(tmp_path / "objects.npz", a=np.array([{"x": 1}], dtype=object))
    err = _refused(["view", str(tmp_path / "objects.npz")], capsys, "objects.npz: not an episode file")
    assert "never reads" in err and "allow_pickle" not in err and "unsafely" not in err


# ----------------------------------------------------------------------------- issue 30 class 7: progress in a log
def test_a_fit_off_a_terminal_logs_a_few_plain_lines_and_none_with_quiet(tmp_path, capsys):
    """A fit with stderr not a TTY printed a tqdm redraw every few epochs (hundreds of '\\r' in a CI log); now it
    logs the start, every 10 % and the end, and nothing at -q."""
    data = _tiny_data(tmp_path / "d.npz")
    argv = ["train", "--data", str(data), "--emdn.members", "2", "--emdn.hidden", "8", "--fit.max-epochs", "200",
            "--patience", "1000"]
    assert main([*argv, "--out", str(tmp_path / "a.ckpt")]) == 0
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if "fit E-MDN:" in line]
    assert "\r" not in err
    assert "fit E-MDN: 0/200 epochs" in lines[0] and "fit E-MDN: done, 200/200 epochs" in lines[-1]
    assert 3 <= len(lines) <= 11, lines  # start, at most nine tenths, end
    assert all("%" in line for line in lines[1:-1])
    assert main(["-q", *argv, "--out", str(tmp_path / "b.ckpt")]) == 0
    assert "fit E-MDN" not in capsys.readouterr().err


def test_progress_is_a_bar_on_a_terminal_and_lines_elsewhere(monkeypatch, caplog):
    """The one rule (`train.logs.progress`): a tqdm bar where stderr is a terminal, else `ProgressLines`; off when
    the caller turns it off."""
    import io
    import logging

    from train import logs

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    monkeypatch.setattr("sys.stderr", Terminal())
    assert not isinstance(logs.progress(range(3), desc="x", enabled=True), logs.ProgressLines)
    monkeypatch.setattr("sys.stderr", io.StringIO())
    assert logs.progress(range(3), desc="x", enabled=False).disable  # tqdm's no-op bar
    with caplog.at_level(logging.INFO, logger="train"):
        with logs.progress(desc="steps", total=1000, unit="steps", enabled=True) as bar:
            for _ in range(1000):
                bar.update(1)
            bar.set_postfix(loss="0.5")
        assert [r.getMessage().split(",")[0] for r in caplog.records] == [
            "steps: 0/1000 steps", *(f"steps: {k}00/1000 steps (" + f"{k}0 %)" for k in range(1, 10)),
            "steps: done"]
        assert caplog.records[-1].getMessage().endswith("loss 0.5")


def test_collect_refuses_a_plot_format_and_a_missing_parent_before_the_work(tmp_path, capsys):
    """issue 31: `collect --plot p.xyz` was refused after d.npz was written; `--out /nonexistent/x.npz` created
    /nonexistent. Both are refused now before anything is simulated or written."""
    from train.cli import main

    assert main(["collect", "--n", "10", "--out", str(tmp_path / "d.npz"), "--plot", str(tmp_path / "p.xyz")]) == 2
    assert "matplotlib cannot write .xyz" in capsys.readouterr().err and not any(tmp_path.iterdir())
    missing = tmp_path / "no" / "such"
    assert main(["collect", "--n", "10", "--out", str(missing / "x.npz")]) == 2
    assert "does not exist" in capsys.readouterr().err and not (tmp_path / "no").exists()
    assert main(["push", "--quick", "--out", str(missing / "push_out")]) == 2  # a folder output's parent too
    assert not (tmp_path / "no").exists()
