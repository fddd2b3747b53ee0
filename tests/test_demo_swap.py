"""`fmplan demo --force` builds the new report beside the old one and swaps it in when complete (issue 31: it
deleted the old report before any work, and a stopped run left an empty folder)."""

from __future__ import annotations

import pytest

import train.experiments.demo as demo
from train.io.data import MANIFEST_NAME, atomic_write_text, read_manifest


def _writer(text: str, fail: bool = False):
    def run(folder, quick, seed, write_config=None):
        atomic_write_text(folder / "index.html", text)
        atomic_write_text(folder / "results.json", "{}")
        if fail:
            raise RuntimeError("stopped half-way")
        return folder / "index.html"
    return run


def test_a_stopped_rerun_keeps_the_old_report_and_a_finished_one_replaces_it(tmp_path, monkeypatch):
    out = tmp_path / "report"
    monkeypatch.setattr(demo, "_run", _writer("first"))
    demo.run_demo(out)
    monkeypatch.setattr(demo, "_run", _writer("half", fail=True))
    with pytest.raises(RuntimeError, match="half-way"):
        demo.run_demo(out, force=True)
    assert (out / "index.html").read_text() == "first"  # untouched
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report"]  # no staging folder left
    monkeypatch.setattr(demo, "_run", _writer("second"))
    assert demo.run_demo(out, force=True) == out / "index.html"
    assert (out / "index.html").read_text() == "second"
    assert sorted(read_manifest(out)) == ["index.html", "results.json"]
    assert sorted(p.name for p in out.iterdir()) == sorted(["index.html", "results.json", MANIFEST_NAME])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report"]
    (out / "notes.txt").write_text("mine")  # a file fmplan did not write: refused before any work
    with pytest.raises(FileExistsError):
        demo.run_demo(out, force=True)
    assert (out / "notes.txt").read_text() == "mine" and (out / "index.html").read_text() == "second"
