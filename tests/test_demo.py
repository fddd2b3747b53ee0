"""`fmplan demo --quick`: the whole pipeline writes a report whose figures exist and whose numbers are results.json's."""

import json
import re

import pytest

from train.cli import main


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo") / "report"
    assert main(["demo", "--quick", "--out", str(out)]) == 0
    return out


def test_report_has_index_results_and_every_figure(report):
    md = (report / "index.md").read_text()
    html = (report / "index.html").read_text()
    results = json.loads((report / "results.json").read_text())
    assert {"data", "heatmap", "h1", "h3", "impedance", "wall_s"} <= set(results)
    figures = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md)
    assert {"data.png", "heatmap.png", "h1.png", "h3.png"} <= set(figures)
    for name in figures:
        assert (report / name).read_bytes()[:4] == b"\x89PNG", name
        assert f'src="{name}"' in html


def test_report_numbers_are_the_results_json_numbers(report):
    md = (report / "index.md").read_text()
    r = json.loads((report / "results.json").read_text())
    fmt = lambda v: f"{v:.4g}"  # noqa: E731  (the report's number format)
    d = r["data"]
    assert f"| {d['pushes']} | {fmt(d['travel_mean_m'])} | {fmt(d['travel_min_m'])} | {fmt(d['travel_max_m'])} |" in md
    e = r["heatmap"]["epistemic"]
    assert f"| epistemic σ | {fmt(e['inside'])} | {fmt(e['outside'])} | {fmt(e['ratio'])} |" in md
    a = r["h1"]["averse"]
    assert f"| {fmt(float(a['success_rate']))} | {fmt(float(a['failure_rate']))} |" in md
    stage4 = r["impedance"]["stages"]["adaptive"]
    assert f"{1e3 * stage4['rms_error_mean'][0]:.2f} ± {1e3 * stage4['rms_error_std'][0]:.2f}" in md


def test_report_facts_hold(report):
    r = json.loads((report / "results.json").read_text())
    # data never starts in the lesion, and the lesion is where the model is uncertain
    assert r["heatmap"]["epistemic"]["ratio"] > 1.0
    for side in ("averse", "no_uncertainty_cost"):
        s = r["h1"][side]
        assert 0.0 <= s["success_rate"] <= 1.0 and s["success_rate"] + s["failure_rate"] <= 1.0 + 1e-9
    # stage 1 (high stiffness) tracks better than stage 2 (low stiffness, no model): physics
    st = r["impedance"]["stages"]
    assert sum(st["high"]["rms_error_mean"]) < sum(st["low"]["rms_error_mean"])


def test_existing_folder_needs_force(report, capsys):
    assert main(["demo", "--quick", "--out", str(report)]) == 2
    assert "--force" in capsys.readouterr().err
