"""Issue 31 (the newcomer's path, round two): every --help default is the library's, help text is whole and has
units, one lesion spelling with push's aliases, sweep/tune take --model/--data, and flags are refused before the
data are collected and the model fitted."""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import os
import re

import numpy as np
import pytest

from train.cli import COMMANDS, build_parser, main
from train.cli.config import resolve_args


def _subparser(name: str) -> argparse.ArgumentParser:
    parser = build_parser([name])
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices[name]


def _help_of(parser: argparse.ArgumentParser) -> dict[str, str]:
    """{--flag: its help text, one line} for every option of a command."""
    return {opt: " ".join((a.help or "").split()) for a in parser._actions for opt in a.option_strings}


def _library_default(command: str, part, sub: str):
    """The default the library itself declares for the field `sub` of the part's class (its dataclass field's
    default, as a user calling the class gets it; the push commands' planner: the tuned preset's, as their help
    title says)."""
    from train.experiments.tasks import planner_config

    if part.key == "planner" and command in ("push", "tune", "sweep"):
        obj = planner_config("tuned")
        for name in sub.split("."):
            obj = getattr(obj, name)
        return obj
    first, *rest = sub.split(".")
    f = next(f for f in dataclasses.fields(type(part.default)) if f.name == first)
    value = f.default_factory() if f.default is dataclasses.MISSING else f.default
    for name in rest:  # inside a nested config: the values of the declared default
        value = getattr(value, name)
    return value


def _parse_shown(leaf, text: str):
    """The default text of a help line read back through the flag's own parser."""
    if text == "none":
        return () if leaf.repeat else None
    if leaf.repeat:
        items = text.split(",") if "," in text and ":" not in text else [text]
        return tuple(leaf.parse(t) for t in items if t)
    return leaf.parse(text)


def _same(a, b) -> bool:
    if isinstance(a, (tuple, list)) and isinstance(b, (tuple, list)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, float) or isinstance(b, float):
        return a is not None and b is not None and np.isclose(float(a), float(b))
    return a == b


SCHEMA_COMMANDS = [n for n, m in COMMANDS.items() if hasattr(importlib.import_module(m), "schema")]


@pytest.mark.parametrize("command", SCHEMA_COMMANDS)
def test_every_help_default_is_the_one_the_library_uses(command):
    """Each flag's "(default: X)" read back through its parser equals the library class's own default for
    that field, and a run without flags builds exactly the shown defaults."""
    from train.cli.config import build

    schema = importlib.import_module(COMMANDS[command]).schema()
    helps = _help_of(_subparser(command))
    checked = 0
    for part, paths in zip(schema.parts, schema.part_paths):
        built = build(part.default, {}, part.key) if part.key else build(part.default, {})
        assert built == part.default
        for path in paths:
            sub = path[len(part.key) + 1:] if part.key else path
            text = helps["--" + path.replace("_", "-")].removesuffix("; repeat the flag for more")
            assert "(default: " in text and text.endswith(")"), (command, path, text)
            default_text = text.rsplit("(default: ", 1)[1][:-1]
            shown = _parse_shown(schema.leaves[path], default_text)
            assert _same(shown, _library_default(command, part, sub)), (command, path, default_text)
            checked += 1
    assert checked == len(schema.leaves)


@pytest.mark.parametrize("command", list(COMMANDS))
def test_help_is_whole_one_entry_per_flag_with_every_default_shown(command):
    """No help text cut with "...", every option with a value states its default (--out, --processes)."""
    parser = _subparser(command)
    for a in parser._actions:
        text = " ".join((a.help or "").split())
        assert not re.search(r"\w \.\.\.|\.\.\. \(default|\.\.\.$", text), (a.option_strings, text)
        if a.option_strings and a.default not in (None, False, argparse.SUPPRESS) and a.nargs != 0:
            assert "(default" in text, (a.option_strings, text)
    helps = _help_of(parser)
    if "--out" in helps:
        assert "(default: " in helps["--out"]
    if command == "sweep":
        assert "(default: 1)" in helps["--processes"]


def test_push_lengths_have_units():
    helps = _help_of(_subparser("push"))
    for flag in ("--pos-tol", "--pair-radius", "--hole-radius", "--waypoint-tol", "--path-margin", "--h2-min-distance"):
        assert "(m)" in helps[flag], (flag, helps[flag])


# --------------------------------------------------------------------------------------------- one spelling
def _push_setup(argv):
    from train.cli.commands.push import configure

    args = build_parser(["push", *argv]).parse_args(["push", *argv])
    resolve_args(args)
    return configure(args)[1]


def test_push_takes_the_lesion_as_collect_and_heatmap_do_and_their_aliases(tmp_path):
    from sims.push import Circle

    setup = _push_setup(["--lesion", "circle:4.5,5,1.4", "--friction", "0.5", "--hole", "rect:0,0,1,1"])
    assert setup.lesion == Circle((4.5, 5.0), 1.4)
    assert setup.world.friction == 0.5 and len(setup.world.holes) == 1
    metavars = {c: next(a.metavar for a in _subparser(c)._actions if "--lesion" in a.option_strings)
                for c in ("push", "collect", "heatmap")}
    assert all("circle:cx,cy,r" in m for m in metavars.values()), metavars
    with pytest.raises(ValueError, match="lesion must be a disc"):
        _push_setup(["--lesion", "rect:1,1,2,2"])
    # a config file written before: lesion = [cx, cy, r]
    cfg = tmp_path / "old.toml"
    cfg.write_text("lesion = [5.0, 5.0, 1.5]\n")
    assert _push_setup(["--config", str(cfg)]).lesion == Circle((5.0, 5.0), 1.5)


# --------------------------------------------------------------------------------------- refused first
@pytest.fixture
def no_model_work(monkeypatch):
    """Collecting data, fitting the push model and running any experiment fail the test if reached."""
    import train.experiments.systems as systems
    import train.experiments.two_link as tl
    import train.experiments.push as pe
    import train.experiments.push_scenario as ps
    import mppi.search as search
    import train.experiments.sweeps as sw

    def boom(*a, **k):
        raise AssertionError("the work started before the flags were checked")

    for obj, name in ((ps, "lesion_model"), (pe, "lesion_model"), (pe, "run_experiments"), (systems, "build_system"),
                      (sw, "push_target"), (search, "evaluate"), (ps, "collect_data"), (tl, "h1")):
        monkeypatch.setattr(obj, name, boom)


@pytest.mark.parametrize("argv, message", [
    (["tune", "--param", "noise_std=1:0"], "low < high"),
    (["tune", "--param", "bogus=0:1"], "unknown parameter 'bogus'"),
    (["tune", "--system", "two-link", "--param", "noise_std=1:0"], "low < high"),
    (["tune", "--model", "m.ckpt"], "--model needs --data too"),
    (["tune", "--system", "two-link", "--data", "d.npz"], "are for --system push"),
    (["sweep", "push", "--param", "gamma=0,1", "--shape", "samples=1"], "samples must be >= 2"),
    (["sweep", "impedance", "--param", "k_free=100,200", "--data", "d.npz"], "the push sweep's"),
    (["push", "--planner.noise-std", "1,2"], "noise_std must have 1 entries"),
    (["two-link", "--planner.noise-std", "1,2,3"], "noise_std must have 2 entries"),
    (["push", "--experiment", "h2", "--planner.sigma-at", "predicted"], "H2 sets the planner's sigma_at='input' itself"),
    (["push", "--experiment", "all", "--planner.patience", "5"], "H3 sets the planner's patience=2"),
])
def test_bad_flags_are_refused_before_any_data_or_fit(argv, message, tmp_path, capsys, monkeypatch, no_model_work):
    monkeypatch.chdir(tmp_path)
    rc = main([*argv, "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2 and message in err, err
    assert not (tmp_path / "o").exists()


def test_given_model_checks_its_files_and_keeps_the_data(tmp_path):
    from dynamics.data import Dataset
    from train.io.data import save_dataset
    from train.experiments.push_scenario import PushSetup, given_model

    rng = np.random.default_rng(0)
    wrong = Dataset(*(rng.normal(size=(20, d)).astype(np.float32) for d in (2, 1, 2)))
    save_dataset(tmp_path / "wrong.npz", wrong)
    with pytest.raises(ValueError, match="push data have 3 states"):
        given_model(PushSetup(), data_path=tmp_path / "wrong.npz")
    with pytest.raises(ValueError, match="give a model checkpoint, a data set or both"):
        given_model(PushSetup())


def test_sweep_plans_with_a_given_checkpoint_and_fits_nothing(tmp_path, capsys, monkeypatch):
    """`fmplan collect` → `fmplan train` → `fmplan sweep push --model`: the sweep's model is the checkpoint (no
    collection, no fit), and sweep.json names it."""
    import json

    import train.experiments.push_scenario as ps

    monkeypatch.chdir(tmp_path)
    assert main(["collect", "--n", "60", "--out", "d.npz"]) == 0
    assert main(["train", "--data", "d.npz", "--emdn.members", "2", "--fit.max-epochs", "2", "--out", "m.ckpt"]) == 0

    def boom(*a, **k):
        raise AssertionError("the sweep refitted its model")

    monkeypatch.setattr(ps, "lesion_model", boom)
    monkeypatch.setattr(ps, "train_emdn", boom)
    rc = main(["sweep", "push", "--model", "m.ckpt", "--param", "gamma=0,5", "--episodes", "2", "--quick",
               "--out", "sw"])
    assert rc == 0, capsys.readouterr().err
    meta = json.loads((tmp_path / "sw" / "sweep.json").read_text())
    text = json.dumps(meta)
    assert "m.ckpt" in text and len(meta["rows"]) == 2


def test_commands_ask_xla_for_deterministic_gpu_ops_and_keep_a_users_choice(tmp_path, monkeypatch):
    from train.cli import DETERMINISTIC_GPU, deterministic_gpu

    env = {"XLA_FLAGS": "--xla_force_host_platform_device_count=2"}
    deterministic_gpu(env)
    assert env["XLA_FLAGS"] == f"--xla_force_host_platform_device_count=2 {DETERMINISTIC_GPU}"
    deterministic_gpu(env)  # once only
    assert env["XLA_FLAGS"].count("xla_gpu_deterministic_ops") == 1
    mine = {"XLA_FLAGS": "--xla_gpu_deterministic_ops=false"}
    deterministic_gpu(mine)
    assert mine == {"XLA_FLAGS": "--xla_gpu_deterministic_ops=false"}
    # a command sets it before its work (here: `view` refusing a missing file), `bench` leaves XLA's defaults
    monkeypatch.delenv("XLA_FLAGS", raising=False)
    assert main(["view", str(tmp_path / "missing.episode.npz")]) == 2
    assert DETERMINISTIC_GPU in os.environ["XLA_FLAGS"]
    monkeypatch.delenv("XLA_FLAGS")
    assert main(["bench", "--list"]) == 0
    assert "XLA_FLAGS" not in os.environ
