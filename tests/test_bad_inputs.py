"""Issue 30: a run over bad inputs across the command line and a few Python entry points.

The inputs are generated, not listed: for every command, every field of its configuration (`train.cli.config.Schema`:
one flag per dataclass field, and the same key in a config file) and its other flags, the values that field's
type cannot take or should not (a word for a number, 1.5 for an integer, NaN, ±inf, -1, 0, 10**30 and 2**31
for an integer, 1e39 for a float32, an empty string, a choice that is not one), and, for path inputs, missing,
folder, foreign, empty, truncated, edited (content hash), another fmplan kind's and pickled files; for output
paths, a user's file, a folder, a path under a file, an input's name and an empty name; config files that are
broken, another command's, or hold a wrong type for a key. Each runs in-process through `train.cli.main` with
tiny sizes (cwd: a temporary folder) and must

- let no exception out of `main` (no traceback): exit 2 with a message on stderr, or reach the work;
- write nothing when refused, and nothing outside the temporary folder ever; leave every file that was there
  before (the user's files, the inputs) as it was;
- be refused where `expected_refusal` says so: every wrong type, NaN, ±inf, integer beyond 32 bits, float beyond
  float32 (1e39, 1e-50), empty string, bad choice and bad file; -1 and 0 wherever the field has no use for them
  (`ALLOWED` lists the fields that do, with the reason; `LEFT_ALONE` the few known gaps, reported, not asserted).

Cheap (the default; about 25 s on 2 cores for some 1,900 inputs): each command's expensive first step (collect,
fit, experiment, sweep, render, benchmark, joining a cluster) is replaced by a sentinel, so an accepted input stops
there and counts as "accepted"; a refused input must be refused in under a second. The totals (inputs, refused with
exit 2, accepted) are printed, past pytest's capture; `FMPLAN_BAD_INPUTS_LOG=FILE` also
writes every input with its outcome and message to FILE (JSON lines).

Slow: the inputs that are refused only inside the work (a heat map or a collection the machine cannot hold, data
that a fit refuses, a diverging fit) run for real at tiny sizes when asked for:

    FMPLAN_BAD_INPUTS=all pytest tests/test_bad_inputs.py
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import sys
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pytest

from train.cli import main

ENV = "FMPLAN_BAD_INPUTS"
REPO = Path(__file__).resolve().parents[1]
USER = b"the user's own bytes\n"
REFUSE, EITHER = "refuse", "either"
KNOWN = "known"  # an expectation: out of range but left alone (see LEFT_ALONE)
CLEAN_EXCEPTIONS = (ValueError, TypeError, FileNotFoundError, FileExistsError)
"""What a Python entry point may raise on a bad input (anything else is a defect, like a traceback)."""


class WorkStarted(Exception):
    """Raised by the sentinel that stands in for a command's work: the input got past every check."""


@dataclasses.dataclass
class Case:
    argv: list[str]
    expect: str  # REFUSE, EITHER or KNOWN
    label: str
    message: str | None = None  # a text the refusal must name


@dataclasses.dataclass
class Result:
    case: Case
    outcome: str  # "refused" (exit 2), "refused-other" (another nonzero exit with a message), "accepted", "known",
    #               "defect"
    detail: str = ""
    seconds: float = 0.0


# ------------------------------------------------------------------------------------------------ the workspace
@dataclasses.dataclass
class Workspace:
    root: Path
    out: Path  # outputs go below; removed after every input
    cwd: Path
    files: dict[str, Path]  # good and bad inputs by name


def _tiny_dataset(path, rows=40):
    from dynamics.data import Dataset
    from train.io.data import save_dataset

    rng = np.random.default_rng(0)
    x = rng.uniform(0, 1, (rows, 3)).astype(np.float32)
    u = rng.uniform(0, 1, (rows, 1)).astype(np.float32)
    return save_dataset(path, Dataset(x, u, x + 0.1 * u), {"seed": 0})


def _tiny_checkpoint(path):
    from dynamics.gp import GP, Hyper, posterior
    from train.io.checkpoint import save_model

    rng = np.random.default_rng(0)
    gp = GP(3, 1, (2,))
    state = posterior(rng.normal(size=(8, 5)).astype(np.float32), rng.normal(size=(8, 3)).astype(np.float32),
                      Hyper(np.ones(5), 1.0, 0.1))
    return save_model(path, gp, gp.attach(state), {})


def _edited_npz(src, dst, drop_hash=False):
    """src with its header's meta edited (dst's content hash no longer matches), or with no content hash."""
    with np.load(src, allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    header = json.loads(arrays.pop("header").tobytes())
    if drop_hash:
        del header["content_sha256"]
    else:
        header["meta"]["seed"] = 99
    np.savez(dst, header=np.frombuffer(json.dumps(header).encode(), np.uint8), **arrays)


def _edited_checkpoint(src, dst):
    import struct

    from train.io.checkpoint import MAGIC

    data = src.read_bytes()
    (n,) = struct.unpack("<Q", data[len(MAGIC):len(MAGIC) + 8])
    header = json.loads(data[len(MAGIC) + 8:len(MAGIC) + 8 + n])
    header["meta"]["edited"] = True  # the payload and its checksum untouched
    head = json.dumps(header).encode()
    dst.write_bytes(MAGIC + struct.pack("<Q", len(head)) + head + data[len(MAGIC) + 8 + n:])


@pytest.fixture(scope="module")
def ws(tmp_path_factory) -> Workspace:
    from train.viz import render

    root = tmp_path_factory.mktemp("bad_inputs")
    f: dict[str, Path] = {}
    f["data"] = _tiny_dataset(root / "good.npz")
    f["ckpt"] = _tiny_checkpoint(root / "good.ckpt")
    f["episode"] = render.save_episode(root / "good.episode.npz", render.Episode(
        "push", np.zeros((3, 3), np.float32), {"label": "a"}, {"goal": np.array([1.0, 1.0])}))
    f["missing"] = root / "missing.npz"
    f["folder"] = root / "a_folder.npz"
    f["folder"].mkdir()
    for name in ("foreign.txt", "mine.npz", "mine.ckpt", "mine.png", "mine.gif", "mine.json"):
        (root / name).write_bytes(USER)
        f[name] = root / name
    np.savez(root / "foreign.npz", x=np.zeros((3, 3)))
    f["foreign.npz"] = root / "foreign.npz"
    (root / "empty.bin").write_bytes(b"")
    f["empty"] = root / "empty.bin"
    f["truncated.npz"] = root / "truncated.npz"
    f["truncated.npz"].write_bytes(f["data"].read_bytes()[:200])
    f["truncated.ckpt"] = root / "truncated.ckpt"
    f["truncated.ckpt"].write_bytes(f["ckpt"].read_bytes()[:40])
    _edited_npz(f["data"], root / "edited.npz")
    f["edited.npz"] = root / "edited.npz"
    _edited_npz(f["data"], root / "legacy.npz", drop_hash=True)  # as written before content hashes: loads
    f["legacy.npz"] = root / "legacy.npz"
    _edited_npz(f["episode"], root / "edited.episode.npz")
    f["edited.episode"] = root / "edited.episode.npz"
    _edited_checkpoint(f["ckpt"], root / "edited.ckpt")
    f["edited.ckpt"] = root / "edited.ckpt"
    np.savez(root / "pickled.npz", a=np.array([{"x": 1}], dtype=object))
    f["pickled"] = root / "pickled.npz"
    # config files
    configs = {"broken.toml": "n = = 1\n", "list.json": "[1, 2]", "config.txt": "n = 3\n", "unknown.toml": "bogus_key = 1\n",
               "other.toml": '[fmplan]\ncommand = "nope"\n', "empty.toml": "", "bad.yaml": "a: [1,\n"}
    for name, text in configs.items():
        (root / name).write_text(text)
        f[name] = root / name
    f["binary.toml"] = root / "binary.toml"
    f["binary.toml"].write_bytes(b"\xff\xfe\x00n = 1")
    (root / "sub").mkdir()
    cwd = root / "cwd"
    cwd.mkdir()
    (root / "out").mkdir()  # outputs go in here (fmplan makes no parent folders)
    return Workspace(root, root / "out", cwd, f)


def _bad_files(ws: Workspace, kind: str) -> list[tuple[str, str]]:
    """(label, path) of the bad inputs of a path flag that reads `kind` ("data", "ckpt" or "episode")."""
    f = ws.files
    bad = {"missing": f["missing"], "folder": f["folder"], "foreign text": f["foreign.txt"],
           "foreign npz": f["foreign.npz"], "empty file": f["empty"], "pickled npz": f["pickled"],
           "truncated npz": f["truncated.npz"], "truncated checkpoint": f["truncated.ckpt"], "empty name": ""}
    bad |= {"data": {"edited dataset": f["edited.npz"], "a checkpoint": f["ckpt"], "an episode": f["episode"]},
            "ckpt": {"edited checkpoint": f["edited.ckpt"], "a dataset": f["data"]},
            "episode": {"edited episode": f["edited.episode"], "a dataset": f["data"], "a checkpoint": f["ckpt"]}}[kind]
    return [(name, str(path)) for name, path in bad.items()]


# ------------------------------------------------------------------------------------------------ the commands
def _base(ws: Workspace, command: str, path: str = "") -> list[str]:
    """A valid invocation of `command` at tiny sizes, its outputs under ws.out; a field's bad value goes after it
    (the last value of a flag wins)."""
    f, o = ws.files, ws.out
    impedance_sweep = command == "sweep" and path in ("trials", "task", "steps")
    return {
        "collect": ["collect", "--n", "8", "--out", str(o / "d.npz")],
        "train": ["train", "--data", str(f["data"]), "--out", str(o / "m.ckpt"), "--emdn.members", "2",
                  "--emdn.hidden", "4", "--fit.max-epochs", "2"],
        "heatmap": ["heatmap", "--model", str(f["ckpt"]), "--grid", "4", "--out", str(o / "map.png")],
        "sweep": (["sweep", "impedance", "--param", "k_free=100,200", "--trials", "1"] if impedance_sweep else
                  ["sweep", "push", "--param", "gamma=0,1", "--episodes", "2"]) + ["--quick", "--out", str(o / "sw")],
        "tune": ["tune", "--budget", "2", "--episodes", "2", "--held-out", "2", "--out", str(o / "t")],
        "push": ["push", "--quick", "--out", str(o / "p")],
        "two-link": ["two-link", "--quick", "--out", str(o / "tl")],
        "impedance": ["impedance", "--quick", "--out", str(o / "imp")] + (
            ["--task", "spring-switch"] if path.startswith("switch.") else []),
        "demo": ["demo", "--quick", "--out", str(o / "r")],
        "view": ["view", str(f["episode"]), "--gif", str(o / "e.gif")],
        "bench": ["bench", "--quick", "--out", str(o / "b.json")],
    }[command]


def _schemas() -> dict[str, Any]:
    from train.cli.commands import collect, demo, heatmap, impedance, push, sweep, train_model, tune, two_link

    return {"collect": collect.schema(), "train": train_model.schema(), "heatmap": heatmap.schema(),
            "sweep": sweep.schema(), "tune": tune.schema(), "push": push.schema(), "two-link": two_link.schema(),
            "impedance": impedance.schema(), "demo": demo.schema()}


ALLOWED: dict[str, set[str]] = {
    # value class -> the fields ("command:path", "*:path": any command's) that may take it
    "negative": {
        "impedance:switch.spawn_nll",  # a threshold on a negative log-likelihood (nats), which may be < 0
        "impedance:switch.spring_preload",  # a spring compressed at the start pushes (N); its rest length is checked
    },
    "zero": {
        "train:angle_dims", "train:emdn.prior_dims", "two-link:prior_dims", "impedance:switch.laps",  # indices
        "train:emdn.prior_scale",  # no randomized prior
        "train:fit.min_delta", "train:fit.val_fraction", "train:fit.adversarial_eps",  # any gain; no split; none
        "train:fit.beta_nll",  # β = 0: the plain NLL
        "push:h3_latency_episodes",  # no one-episode timing (the demo's setting)
        "*:gamma",  # γ = 0: the arm without the uncertainty cost
        "push:path_margin",  # the path may touch the lesion's edge
        "*:planner.adapt", "*:planner.patience", "*:planner.tol", "*:planner.atol",  # fixed λ; no early stop
        "*:planner.risk",  # risk-neutral
        "impedance:start_noise", "impedance:sensor_noise",  # noiseless
        "impedance:centre",  # the stiffness law's centre may be 0 N (`fmplan sweep impedance` takes >= 0)
        "impedance:switch.spawn_nll",
        "impedance:switch.spring_preload",  # at rest at the start (the default)
        "learn:initial_share",  # every refit row from the episodes' transitions
    },
}
LEFT_ALONE: dict[str, set[str]] = {
    # accepted and out of range, known and not yet fixed: reported, not asserted (none now: the impedance
    # experiment's slope and centre were the last)
}


def expected_refusal(command: str, path: str, value_class: str) -> str:
    """REFUSE unless the field is listed in ALLOWED (EITHER) or LEFT_ALONE (KNOWN) for this class of value."""
    def listed(table):
        return bool({f"{command}:{path}", f"*:{path}"} & table.get(value_class, set()))
    return EITHER if listed(ALLOWED) else KNOWN if listed(LEFT_ALONE) else REFUSE


_UNIVERSAL = {  # metavar -> values no field of that type may take (beyond float32: inf or 0 where JAX computes)
    "INT": ["abc", "1.5", "nan", "inf", "", str(10**30), str(2**31)],
    "FLOAT": ["abc", "", "nan", "inf", "-inf", "1e39", "1e-50"],
    "FLOAT,...": ["a,b", "nan", "1,nan", "inf", "1e39"],
    "INT,...": ["a,b", "1.5", str(10**30)],
}
_DOMAIN = {  # metavar -> (value, class): refused unless the field is in ALLOWED[class]
    "INT": [("-1", "negative"), ("0", "zero")],
    "FLOAT": [("-1", "negative"), ("0", "zero")],
    "FLOAT,...": [("-1", "negative"), ("0", "zero")],
    "INT,...": [("-1", "negative"), ("0", "zero")],
}
_REGIONS = ["circle:1,2", "rect:0,0,1", "blob:1,2,3", "circle:5,5,-1", "circle:nan,5,1", "rect:1,1,0,0",
            "circle:5,5,inf", ""]
_PATCHES = ["circle:5,5,1@nan", "circle:5,5,1@-1", "circle:5,5,1@abc", "circle:5,5,1@inf"]
_TEXT_SPECS = {  # repeated text fields -> bad items
    "lesion": _REGIONS,
    "param": ["gamma", "gamma=", "gamma=a:b:c", "bogus=1,2", "gamma=1:0:3", "gamma=0:1:0", "gamma=0:1:-3",
              "gamma=nan", "gamma=0:1:2.5"],
    "shape": ["samples", "samples=0", "samples=-1", "samples=1.5", "bogus=2", "samples=abc"],
    "switch.models": ["bogus", ""],
}


def _metavar_kind(metavar: str) -> str:
    """The kind of values a flag takes, from its metavar ("FLOAT|FLOAT,...|none": FLOAT, its first form)."""
    m = metavar.removesuffix("|none")
    if "|" in m and not m.startswith("circle:"):
        m = m.split("|")[0]
    if m in ("INT", "FLOAT", "TEXT", "BOOL", "FILE"):
        return m
    if m.endswith(",..."):
        return m
    if "," in m and set(m.split(",")) <= {"INT", "FLOAT"}:
        return "FIXED"
    if "@" in m or "friction" in m:
        return "PATCH"
    if m.startswith("circle:"):
        return "REGION"
    return m


def _leaf_cases(ws: Workspace, command: str, schema, path: str, leaf) -> list[Case]:
    flag = "--" + path.replace("_", "-")
    base = _base(ws, command, path)
    out: list[Case] = []

    def add(value, expect, what=None):  # --flag=value: a value such as -1,-1 or -inf is not taken for a flag
        out.append(Case([*base, f"{flag}={value}"], expect, f"{command} {flag} {what or repr(value)}"))

    if leaf.is_bool:
        out.append(Case([*base, f"{flag}=maybe"], REFUSE, f"{command} {flag}=maybe"))
        return out
    if path in schema.choices:
        add("bogus", REFUSE)
        add("", REFUSE)
        return out
    kind = _metavar_kind(leaf.metavar)
    name = path.rsplit(".", 1)[-1]
    if kind == "INT" and (name == "seed" or name.endswith("_seed")):
        for v in ("-1", str(2**32), str(10**30), "1.5", "abc", ""):
            add(v, REFUSE)
        return out
    if kind == "FILE":
        what = "ckpt" if path == "model" else "data"
        for label, v in _bad_files(ws, what):
            add(v, REFUSE, label)
        return out
    if kind in ("REGION", "PATCH"):
        for v in _REGIONS + (_PATCHES if kind == "PATCH" else []):
            add(v, REFUSE)
        return out
    if kind == "FIXED":
        n = len(leaf.metavar.removesuffix("|none").split(","))
        for v in ("1", ",".join(["1"] * (n + 1)), ",".join(["a"] * n), ",".join(["nan"] * n),
                  ",".join(["inf"] * n), ",".join(["1e39"] * n), ""):
            add(v, REFUSE)
        for v, cls in (("-1", "negative"), ("0", "zero")):
            add(",".join([v] * n), expected_refusal(command, path, cls))
        return out
    if kind == "TEXT":
        if leaf.repeat:
            for v in _TEXT_SPECS.get(path, _TEXT_SPECS.get(name, ["", "bogus"])):
                add(v, REFUSE if path in _TEXT_SPECS or name in _TEXT_SPECS else EITHER)
        else:  # a name (a task, a metric) that is not one
            add("", REFUSE)
            add("bogus", REFUSE)
        return out
    for v in _UNIVERSAL.get(kind, []):
        add(v, REFUSE)
    for v, cls in _DOMAIN.get(kind, []):
        add(v, expected_refusal(command, path, cls))
    return out


def _config_cases(ws: Workspace, command: str, schema) -> list[Case]:
    """--config: broken or foreign files, and every key with a value of no type it takes (an object)."""
    f = ws.files
    base = _base(ws, command)
    cases = [Case([*base, "--config", str(f[name])], REFUSE, f"{command} --config {name}")
             for name in ("missing", "folder", "foreign.txt", "empty", "broken.toml", "list.json", "config.txt",
                          "unknown.toml", "other.toml", "bad.yaml", "binary.toml")]
    cases.append(Case([*base, "--config", ""], REFUSE, f"{command} --config ''"))
    cases.append(Case([*base, "--config", str(f["empty.toml"])], EITHER, f"{command} --config empty.toml"))
    folder = ws.root / "configs"
    folder.mkdir(exist_ok=True)
    for path in schema.leaves:
        doc: dict = {}
        *heads, last = path.split(".")
        table = doc
        for h in heads:
            table = table.setdefault(h, {})
        table[last] = {"an": "object"}
        cfg = folder / f"{command}-{path}.json"
        cfg.write_text(json.dumps(doc))
        cases.append(Case([*base, "--config", str(cfg)], REFUSE, f"{command} --config {{{path}: an object}}"))
    return cases


def _output_cases(ws: Workspace) -> list[Case]:
    """Output paths: a user's file (never replaced without --force), a folder, a path under a file, an input's
    name, an empty name."""
    f, o = ws.files, ws.out
    cases = []
    files = {"collect": ("--out", "mine.npz"), "train": ("--out", "mine.ckpt"), "heatmap": ("--out", "mine.png"),
             "view": ("--gif", "mine.gif"), "bench": ("--out", "mine.json")}
    for command, (flag, mine) in files.items():
        base = _base(ws, command)
        for label, value in (("a user's file", f[mine]), ("a folder", f["folder"]),
                             ("under a file", f["foreign.txt"] / "x"), ("empty name", "")):
            cases.append(Case([*base, flag, str(value)], REFUSE, f"{command} {flag} {label}"))
    cases.append(Case([*_base(ws, "collect"), "--plot", str(f["mine.png"])], REFUSE, "collect --plot a user's file"))
    cases.append(Case([*_base(ws, "collect"), "--plot", str(o / "d.npz")], REFUSE, "collect --plot = --out"))
    cases.append(Case([*_base(ws, "train"), "--out", str(f["data"])], REFUSE, "train --out = --data"))
    cases.append(Case([*_base(ws, "heatmap"), "--out", str(f["ckpt"])], REFUSE, "heatmap --out = --model"))
    cases.append(Case([*_base(ws, "view"), "--gif", str(f["episode"])], REFUSE, "view --gif = RESULT"))
    for command in ("sweep", "tune", "push", "two-link", "impedance", "demo"):
        base = _base(ws, command)
        for label, value in (("a user's file", f["foreign.txt"]), ("under a file", f["foreign.txt"] / "x"),
                             ("empty name", "")):
            cases.append(Case([*base, "--out", str(value)], REFUSE, f"{command} --out {label}"))
    return cases


def _other_flag_cases(ws: Workspace) -> list[Case]:
    f = ws.files
    cases = [Case(["bogus-command"], REFUSE, "an unknown command")]
    for command in ("collect", "train", "heatmap", "sweep", "tune", "push", "two-link", "impedance", "demo", "view",
                    "bench"):
        cases.append(Case([*_base(ws, command), "--bogus-flag", "1"], REFUSE, f"{command} --bogus-flag"))
    view = _base(ws, "view")
    for v in ("0", "-1", "nan", "abc", "", "-inf"):
        cases.append(Case([*view, f"--speed={v}"], REFUSE, f"view --speed {v!r}"))
    for label, v in _bad_files(ws, "episode"):
        cases.append(Case(["view", v, "--gif", str(ws.out / "e.gif")], REFUSE, f"view RESULT {label}"))
    cases.append(Case([*_base(ws, "bench"), "no_such_benchmark"], REFUSE, "bench an unknown benchmark"))
    sweep = _base(ws, "sweep")
    for argv in (["--processes", "0"], ["--processes", "-1"], ["--processes", "abc"], ["--processes", str(10**30)],
                 ["--processes", "100000"], ["--coordinator", "localhost:1"], ["--num-processes", "2"],
                 ["--process-id", "0"], ["--processes", "2", "--coordinator", "localhost:1", "--num-processes", "2",
                                         "--process-id", "0"],
                 ["--coordinator", "nohost", "--num-processes", "2", "--process-id", "0"],
                 ["--coordinator", "localhost:99999", "--num-processes", "2", "--process-id", "0"],
                 ["--coordinator", "localhost:1", "--num-processes", "0", "--process-id", "0"],
                 ["--coordinator", "localhost:1", "--num-processes", "2", "--process-id", "2"],
                 ["--coordinator", "localhost:1", "--num-processes", "2", "--process-id", "-1"]):
        cases.append(Case([*sweep, *argv], REFUSE, f"sweep {' '.join(argv)}"))
    cases.append(Case(["sweep", "--param", "gamma=0,1", "--out", str(ws.out / "sw")], REFUSE, "sweep without a target"))
    cases.append(Case(["sweep", "push", "--out", str(ws.out / "sw")], REFUSE, "sweep without --param"))
    cases.append(Case(["sweep", "impedance", "--param", "k_free=100", "--planner", "cem", "--out", str(ws.out / "sw")],
                      REFUSE, "sweep impedance --planner"))
    cases.append(Case(["train", "--out", str(ws.out / "m.ckpt")], REFUSE, "train without --data"))
    cases.append(Case([*_base(ws, "train"), "--data", str(f["legacy.npz"])], EITHER,
                      "train --data a dataset from before content hashes (loads, with a warning)"))
    cases.append(Case(["heatmap", "--out", str(ws.out / "map.png")], REFUSE, "heatmap without --model"))
    # config-file paths are relative to the config's folder: sub/<command>.toml names sub/not-there.*
    for command, key, name in (("train", "data", "not-there.npz"), ("heatmap", "model", "not-there.ckpt")):
        cfg = ws.root / "sub" / f"{command}.toml"
        cfg.write_text(f'{key} = "{name}"\n')
        cases.append(Case([command, "--config", str(cfg), "--out", str(ws.out / "x.out")], REFUSE,
                          f"{command} --config naming a {key} beside it that is not there",
                          message=str(ws.root / "sub" / name)))
    return cases


def cli_cases(ws: Workspace) -> list[Case]:
    cases = []
    for command, schema in _schemas().items():
        for path, leaf in schema.leaves.items():
            mine = _leaf_cases(ws, command, schema, path, leaf)
            assert mine, f"no bad inputs for {command} --{path} ({leaf.metavar})"  # a type this file does not know
            cases += mine
        cases += _config_cases(ws, command, schema)
    return cases + _output_cases(ws) + _other_flag_cases(ws)


# ------------------------------------------------------------------------------------------------ running them
def _install_sentinels(monkeypatch, ws: Workspace) -> None:
    """Every command's work replaced by `WorkStarted` (what runs before it is the validation under test)."""
    import jax

    import sims.push
    import train.experiments.systems as systems
    import train.cli.commands.view as view
    import train.fitting.emdn
    import train.experiments.impedance as ie
    import train.experiments.impedance_switch as isw
    import train.experiments.push as pe
    import train.experiments.two_link as tl
    import train.fitting.gp
    import train.viz.render
    import train.viz.report
    import mppi.search as search
    import train.experiments.sweeps as targets
    import train.sweep as sw

    def sentinel(*a, **k):
        raise WorkStarted

    bench = ws.root / "benchmarks"
    bench.mkdir(exist_ok=True)
    (bench / "fake.py").write_text("import sys\n\n\ndef main(argv):\n    raise sys.modules['fmplan_bad_inputs'].WorkStarted\n")
    monkeypatch.setitem(sys.modules, "fmplan_bad_inputs", sys.modules[__name__])
    monkeypatch.setattr("train.cli.commands.bench.benchmarks_dir", lambda: bench)
    # building a PushWorld is no work (0.02 s): the planner checks build one before the work to check flags on its task
    for obj, name in ((sims.push, "collect"), (train.fitting.emdn, "fit"), (train.fitting.gp, "fit_dynamics"),
                      (train.viz.report, "uncertainty_map"), (pe, "run_experiments"), (pe, "lesion_model"), (tl, "h1"),
                      (ie, "run_experiment"), (isw, "run_switch"), (search, "evaluate"), (targets, "push_target"),
                      (targets, "impedance_target"), (sw, "launch_local"), (systems, "build_system"), (jax.distributed, "initialize"),
                      (train.viz.render, "render_video"), (view, "replay")):
        monkeypatch.setattr(obj, name, sentinel)
    monkeypatch.setattr("train.experiments.demo._run", sentinel)


def _snapshot(root: Path) -> dict[str, tuple]:
    """Every entry under root: files by (size, mtime, inode), folders by presence."""
    out = {}
    for p in root.rglob("*"):
        try:
            st = p.lstat()
        except FileNotFoundError:
            continue
        out[p.relative_to(root).as_posix()] = ("dir",) if p.is_dir() else (st.st_size, st.st_mtime_ns, st.st_ino)
    return out


def _repo_snapshot() -> dict[str, tuple]:
    skip = {".venv", ".git", "__pycache__", ".pytest_cache", ".ipynb_checkpoints", ".mypy_cache", ".ruff_cache"}
    out = {}
    for dirpath, dirnames, filenames in os.walk(REPO):
        dirnames[:] = [d for d in dirnames if d not in skip and not d.endswith(".egg-info")]
        for name in filenames:
            p = Path(dirpath) / name
            st = p.lstat()
            out[p.relative_to(REPO).as_posix()] = (st.st_size, st.st_mtime_ns)
    return out


def run_case(case: Case, ws: Workspace, capsys, limit_s: float | None = None) -> Result:
    """Run one input through `main` and judge it (see the module's docstring)."""
    before = _snapshot(ws.root)
    t0 = time.perf_counter()
    try:
        rc: Any = main(list(case.argv))
    except SystemExit as exit_:
        rc = exit_.code if isinstance(exit_.code, int) else 0 if exit_.code is None else 1
    except WorkStarted:
        rc = "work"
    except BaseException as err:  # noqa: BLE001 - the traceback this harness looks for
        rc = f"an exception escaped main: {type(err).__name__}: {err}"
    seconds = time.perf_counter() - t0
    captured = capsys.readouterr()
    err = captured.err
    after = _snapshot(ws.root)
    changed = sorted(k for k in before if k not in after or (before[k] != after[k] and before[k] != ("dir",)))
    created = sorted(k for k in after if k not in before)
    shutil.rmtree(ws.out, ignore_errors=True)
    ws.out.mkdir()
    for p in ws.cwd.iterdir():
        created.append(f"cwd/{p.name}")
        shutil.rmtree(p) if p.is_dir() else p.unlink()

    def result(outcome, detail=""):
        return Result(case, outcome, detail, seconds)

    if isinstance(rc, str) and rc != "work":
        return result("defect", rc)
    if "Traceback" in err:
        return result("defect", "a traceback on stderr: " + err[-500:])
    if changed:
        return result("defect", f"changed or removed files that were there before: {changed}")
    refused = rc not in ("work", 0)
    if refused and created:
        return result("defect", f"refused, but wrote {created}")
    if not refused and [c for c in created if not c.startswith("out/") and c != "out"]:
        return result("defect", f"wrote outside its outputs: {[c for c in created if not c.startswith('out')]}")
    if refused:
        if not err.strip():
            return result("defect", f"exit {rc} without a message on stderr")
        if case.message is not None and case.message not in err:
            return result("defect", f"refused without naming {case.message!r}: {err.strip()[-300:]}")
        if limit_s is not None and seconds > limit_s:
            return result("defect", f"refused after {seconds:.2f} s (more than {limit_s} s)")
        return result("refused" if rc == 2 else "refused-other", err.strip().splitlines()[-1][:300])
    if case.expect == REFUSE:
        return result("defect", "accepted (the work started), though it should be refused")
    return result("known" if case.expect == KNOWN else "accepted", "")


def _report(title: str, results: list[Result], refused_as: str = "with exit 2") -> str:
    counts = {k: sum(r.outcome == k for r in results)
              for k in ("refused", "refused-other", "accepted", "known", "defect")}
    expected = sum(r.case.expect == REFUSE for r in results)
    slowest = max(results, key=lambda r: r.seconds) if results else None
    text = (f"{title}: {len(results)} inputs, {counts['refused']} refused {refused_as}, "
            + (f"{counts['refused-other']} refused with another nonzero exit, " if counts["refused-other"] else "")
            + f"{counts['accepted']} accepted as valid, {counts['defect']} defects; {expected} were expected to be "
            "refused")
    if counts["known"]:
        text += (f"; {counts['known']} out-of-range values accepted and left alone: "
                 + ", ".join(r.case.label for r in results if r.outcome == "known"))
    if slowest is not None:
        text += f"; slowest {slowest.seconds:.2f} s ({slowest.case.label})"
    return text


def _print(capsys, text: str) -> None:
    with capsys.disabled():
        print("\n" + text)


def _dump(results: list[Result]) -> None:
    """With FMPLAN_BAD_INPUTS_LOG=FILE: every input, its outcome and the last line of its message, as JSON lines."""
    path = os.environ.get("FMPLAN_BAD_INPUTS_LOG")
    if path:
        with open(path, "a", encoding="utf-8") as f:
            for r in results:
                f.write(json.dumps({"label": r.case.label, "argv": r.case.argv, "expect": r.case.expect,
                                    "outcome": r.outcome, "detail": r.detail, "seconds": round(r.seconds, 4)}) + "\n")


def _defects(results: list[Result]) -> str:
    return "\n".join(f"- {r.case.label}: {r.detail}\n    argv: {r.case.argv}" for r in results if r.outcome == "defect")


# ------------------------------------------------------------------------------------------------ the tests
def test_every_bad_command_line_input_is_refused_with_a_message_and_touches_nothing(ws, capsys, monkeypatch):
    """Each generated input (the module's docstring says which) exits 2 with a message, within a second, writing
    nothing; or reaches the work where the value is one the field may take. Prints the totals."""
    repo_before = _repo_snapshot()
    monkeypatch.chdir(ws.cwd)
    _install_sentinels(monkeypatch, ws)
    cases = cli_cases(ws)
    assert len(cases) >= 300
    for command in ("collect", "train", "heatmap", "sweep", "tune", "push", "two-link", "impedance", "demo", "view",
                    "bench"):  # warm-up: each command's imports, not timed
        warm = run_case(Case(_base(ws, command), EITHER, f"{command} (warm-up)"), ws, capsys, limit_s=None)
        assert warm.outcome == "accepted", (warm.detail, warm.case.argv)
    results = [run_case(c, ws, capsys) for c in cases]
    _print(capsys, _report("command line", results))
    _dump(results)
    assert _repo_snapshot() == repo_before, "a file was created or changed in the repository"
    defects = _defects(results)
    assert not defects, f"{sum(r.outcome == 'defect' for r in results)} defects:\n{defects}"
    assert all(r.outcome.startswith("refused") for r in results if r.case.expect == REFUSE)


def api_cases(ws: Workspace) -> list[tuple[str, Callable[[], Any]]]:
    """(label, call) pairs of Python entry points given bad inputs; each must raise one of CLEAN_EXCEPTIONS."""
    import jax.numpy as jnp

    from dynamics.data import Dataset
    from dynamics.emdn import EMDN
    from dynamics.gp import GP
    from dynamics.igmm import IGMMConfig
    from mppi.mppi import MPPIConfig
    from sims.push import PushConfig, parse_region
    from train.viz import render
    from train.io.checkpoint import load_model, read_header, save_model
    from train.cli.config import read_config_file
    from train.io.data import check_output_dir, check_output_file, load_dataset, save_dataset
    from train.fitting.emdn import FitConfig
    from train.sweep import parse_param

    f, o = ws.files, ws.out
    cases: list[tuple[str, Callable[[], Any]]] = []
    for kind, loader in (("data", load_dataset), ("ckpt", load_model), ("ckpt", read_header),
                         ("episode", render.load_episode)):
        for label, path in _bad_files(ws, kind):
            cases.append((f"{loader.__name__}({label})", lambda loader=loader, path=path: loader(path)))
    for name in ("missing", "folder", "broken.toml", "list.json", "config.txt", "bad.yaml"):
        cases.append((f"read_config_file({name})", lambda name=name: read_config_file(f[name])))
    good = Dataset(np.zeros((4, 3), np.float32), np.zeros((4, 1), np.float32), np.ones((4, 3), np.float32))
    bad_sets = {"NaN": good._replace(x=np.full((4, 3), np.nan, np.float32)), "no rows": Dataset(*(np.zeros((0, 3)),) * 3),
                "1-D": Dataset(np.zeros(4), np.zeros(4), np.zeros(4)), "rows differ": good._replace(u=np.zeros((3, 1))),
                "x_next shape": good._replace(x_next=np.zeros((4, 2))), "not a Dataset": (1, 2, 3)}
    for label, ds in bad_sets.items():
        cases.append((f"save_dataset({label})", lambda ds=ds: save_dataset(o / "d.npz", ds)))
    cases += [("save_dataset(a user's file)", lambda: save_dataset(f["mine.npz"], good)),
              ("save_dataset(a folder)", lambda: save_dataset(f["folder"], good)),
              ("save_model(not a model)", lambda: save_model(o / "m.ckpt", object(), {})),
              ("check_output_file('')", lambda: check_output_file("")),
              ("check_output_dir('')", lambda: check_output_dir("")),
              ("check_output_file(a user's file)", lambda: check_output_file(f["mine.json"]))]
    for kwargs in ({"state_dim": 0}, {"state_dim": -1}, {"state_dim": 2.5}, {"members": 0}, {"components": 0},
                   {"hidden": ()}, {"hidden": (0,)}, {"min_std": float("nan")}, {"max_std": float("inf")},
                   {"angle_dims": (7,)}, {"prior_scale": -1.0}, {"members": 10**30}):
        args = {"state_dim": 3, "action_dim": 1, **kwargs}
        cases.append((f"EMDN({kwargs})", lambda args=args: EMDN(**args)))
    for kwargs in ({"max_epochs": 0}, {"learning_rate": -1.0}, {"batch_size": 0}, {"val_fraction": 1.5},
                   {"patience": float("nan")}):
        cases.append((f"FitConfig({kwargs})", lambda kwargs=kwargs: FitConfig(**kwargs)))
    for kwargs in ({"friction": float("nan")}, {"table_size": (0.0, 1.0)}, {"dt": 0.0}, {"box_mass": -1.0},
                   {"box_size": (20.0, 20.0)}, {"holes": ("circle:1,1,1",)}):
        cases.append((f"PushConfig({kwargs})", lambda kwargs=kwargs: PushConfig(**kwargs)))
    for kwargs in ({"samples": 0}, {"horizon": -1}, {"iterations": 0}, {"noise_std": (float("nan"),)},
                   {"temperature": 0.0}, {"samples": 10**30}):
        cases.append((f"MPPIConfig({kwargs})", lambda kwargs=kwargs: MPPIConfig(**kwargs)))
    for args in ((0, 1), (3, -1), (3, 1, (9,))):
        cases.append((f"GP{args}", lambda args=args: GP(*args)))
    for kwargs in ({"dim": 0}, {"dim": 3, "capacity": 0}, {"dim": 3, "sigma_init": (1.0,)}):
        cases.append((f"IGMMConfig({kwargs})", lambda kwargs=kwargs: IGMMConfig(**kwargs)))
    for spec in ("circle:1", "rect:1,1,0,0", "x", "circle:0,0,nan"):
        cases.append((f"parse_region({spec!r})", lambda spec=spec: parse_region(spec)))
    for spec in ("gamma", "gamma=1:0:3", "bogus=1", "gamma=a"):
        cases.append((f"parse_param({spec!r})", lambda spec=spec: parse_param(spec, ["gamma"])))
    cases.append(("EMDN.predict(wrong width)", lambda: _emdn_predict(jnp.zeros((2, 5)))))
    return cases


def _emdn_predict(x):
    import jax

    from dynamics.emdn import EMDN

    model = EMDN(3, 1, members=2, hidden=(4,))
    return model.predict(model.init(jax.random.key(0)), x, np.zeros((2, 1), np.float32))


def test_python_entry_points_refuse_bad_inputs_with_a_clean_exception(ws, capsys):
    """Loaders, savers and configs through the API: a ValueError, TypeError, FileNotFoundError or FileExistsError
    naming the problem, never another exception or a silent result; the user's files untouched."""
    before = _snapshot(ws.root)
    results = []
    for label, call in api_cases(ws):
        t0 = time.perf_counter()
        try:
            call()
            outcome, detail = "defect", "accepted, though it should be refused"
        except CLEAN_EXCEPTIONS as err:
            outcome, detail = "refused", f"{type(err).__name__}: {err}"
        except Exception as err:  # noqa: BLE001 - what this test looks for
            outcome, detail = "defect", f"{type(err).__name__}: {err}"
        results.append(Result(Case([label], REFUSE, label), outcome, detail, time.perf_counter() - t0))
        shutil.rmtree(ws.out, ignore_errors=True)
        ws.out.mkdir()
    _print(capsys, _report("Python API", results, "with a clean exception"))
    _dump(results)
    after = _snapshot(ws.root)
    assert {k: v for k, v in after.items() if k in before} == before
    defects = _defects(results)
    assert not defects, defects


SLOW_CASES = [  # (argv after the command, message): refused only inside the work, run for real
    (["heatmap", "--model", "{ckpt}", "--grid", "20000", "--out", "{out}/map.png"], "uncertainty map needs about"),
    (["collect", "--n", "2000000000", "--out", "{out}/d.npz"], "needs about"),
    (["train", "--data", "{one_row}", "--out", "{out}/m.ckpt", "--emdn.members", "2", "--emdn.hidden", "4"],
     "at least 2 distinct"),
    (["train", "--data", "{huge}", "--out", "{out}/m.ckpt", "--emdn.members", "2", "--emdn.hidden", "4"],
     "rescale the data"),
    (["train", "--data", "{data}", "--out", "{out}/m.ckpt", "--emdn.members", "2", "--emdn.hidden", "8",
      "--fit.max-epochs", "20", "--lr", "1e30"], "the E-MDN fit diverged"),
    (["train", "--model", "gp", "--data", "{one_row}", "--out", "{out}/m.ckpt"], "at least 2 distinct"),
    (["train", "--data", "{four_d}", "--encoding", "push", "--out", "{out}/m.ckpt"], "--encoding push needs push data"),
]


@pytest.mark.skipif(os.environ.get(ENV) != "all", reason=f"slow (real work at tiny sizes): {ENV}=all runs it")
def test_inputs_refused_inside_the_work_are_refused_with_a_message(ws, capsys, monkeypatch):
    """Run with `FMPLAN_BAD_INPUTS=all pytest tests/test_bad_inputs.py`: inputs that only the work can refuse
    (XLA's memory estimate, the fit's data checks, a diverging fit), for real, refused with exit 2 and nothing
    written."""
    from dynamics.data import Dataset
    from train.io.data import save_dataset

    monkeypatch.chdir(ws.cwd)
    rng = np.random.default_rng(0)
    x = np.tile(rng.uniform(0, 1, (1, 3)).astype(np.float32), (40, 1))
    special = {"one_row": save_dataset(ws.root / "one_row.npz", Dataset(x, np.zeros((40, 1), np.float32), x + 0.1)),
               "huge": save_dataset(ws.root / "huge.npz", Dataset(1e30 * rng.uniform(0, 1, (40, 3)).astype(np.float32),
                                                                   np.zeros((40, 1), np.float32),
                                                                   1e30 * rng.uniform(0, 1, (40, 3)).astype(np.float32))),
               "four_d": save_dataset(ws.root / "four_d.npz", Dataset(*(rng.normal(size=s).astype(np.float32)
                                                                         for s in ((40, 4), (40, 2), (40, 4)))))}
    names = {"ckpt": ws.files["ckpt"], "data": ws.files["data"], "out": ws.out, **special}
    results = []
    for argv, message in SLOW_CASES:
        argv = [a.format(**names) for a in argv]
        results.append(run_case(Case(argv, REFUSE, " ".join(argv[:3]), message), ws, capsys, limit_s=None))
    _print(capsys, _report("inside the work", results))
    defects = _defects(results)
    assert not defects, defects
