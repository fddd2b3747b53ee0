"""`fmplan demo --quick`: the whole pipeline writes a report whose figures exist and whose numbers are results.json's."""

import json
import re

import numpy as np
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
        assert (report / name).read_bytes()[:4] == (b"GIF8" if name.endswith(".gif") else b"\x89PNG"), name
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
    pct = lambda v: f"{100 * float(v):.1f} %"  # noqa: E731  (rates as percentages)
    assert f"| {pct(a['success_rate'])} | {pct(a['failure_rate'])} | {pct(a['timeout_rate'])} |" in md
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


def test_h1_json_is_consistent_with_its_episodes(report):
    """The demo's H1 (train.experiments.push.h1 on the demo's lesion model) writes h1.json and h1.png whose
    per-arm figures are those of its own episodes."""
    from train.experiments import push as X
    from train.stats import wilson_interval
    from train.experiments.tasks import push_preset

    saved = json.loads((report / "h1.json").read_text())
    assert saved["format"] == X.RESULT_FORMAT and saved["experiment"] == "h1"
    assert (report / "h1.png").stat().st_size > 10_000
    assert set(saved["arms"]) == {"averse", "no_uncertainty_cost"}
    n, max_pushes = saved["setup"]["episodes"], saved["setup"]["max_pushes"]
    for arm in ("averse", "no_uncertainty_cost"):
        s, detail = saved["arms"][arm], saved["arms"][arm]["episodes_detail"]
        assert s["episodes"] == n == len(detail["steps"])
        assert s["success_rate"] == pytest.approx(np.mean(detail["success"]))
        assert s["failure_rate"] == pytest.approx(np.mean(detail["failed"]))
        assert s["steps_mean"] == pytest.approx(np.mean(detail["steps"]))
        assert all(0 <= p <= max_pushes for p in detail["steps"])
        assert s["success_rate"] + s["failure_rate"] + s["timeout_rate"] == pytest.approx(1.0)
        assert s["success_ci95"] == pytest.approx(list(wilson_interval(int(sum(detail["success"])), n)))
    assert saved["arms"]["averse"]["label"] == f"Algorithm 1, γ = {saved['gamma']:g}"
    assert saved["arms"]["no_uncertainty_cost"]["label"] == "Algorithm 1, γ = 0"
    assert saved["gamma"] == push_preset().cost.gamma > 0 and saved["task"]["gamma"] == saved["gamma"]
    arms = saved["arms"]
    gain = arms["averse"]["success_rate"] - arms["no_uncertainty_cost"]["success_rate"]
    assert saved["success_gain"] == pytest.approx(gain)


def test_report_shows_the_episode_videos(report):
    """The videos exist, have frames, are referenced by index.html and index.md, and show what they say."""
    from PIL import Image

    from train.viz.render import load_episode

    r = json.loads((report / "results.json").read_text())
    html, md = (report / "index.html").read_text(), (report / "index.md").read_text()
    videos = r["videos"]
    assert set(videos) == {"h1_episode", "h3_algorithm_2", "impedance_spring"}
    for name, v in videos.items():
        with Image.open(report / v["file"]) as im:
            assert im.format == "GIF" and im.n_frames > 1, name
        assert v["frames"] > 1 and (v["renderer"] == "matplotlib" or v["renderer"].startswith("mujoco-"))
        assert f'src="{v["file"]}"' in html and f"]({v['file']})" in md
        for f in v["episode_files"]:
            assert load_episode(report / f).states.shape[0] >= 1
            assert f"fmplan view {v['episode_files'][0]}" in md
    # the H1 video shows episode e of both arms with the outcomes h1.json records for it
    h1 = json.loads((report / "h1.json").read_text())
    e = videos["h1_episode"]["episode"]
    assert e == h1["shown_episode"] and set(videos["h1_episode"]["outcomes"]) == {"averse", "no_uncertainty_cost"}
    for arm, outcome in videos["h1_episode"]["outcomes"].items():
        detail = h1["arms"][arm]["episodes_detail"]
        assert outcome == ("success" if detail["success"][e] else "failed" if detail["failed"][e] else "timeout")
    alg2 = load_episode(report / "h3_algorithm_2.episode.npz")
    assert alg2.extras["waypoints"].shape[1] == 2  # Algorithm 2's path travels with its episode
    assert r["sigma_scale"]["vmin"] < r["sigma_scale"]["vmax"]


def test_existing_folder_needs_force(report, capsys):
    assert main(["demo", "--quick", "--out", str(report)]) == 2
    assert "--force" in capsys.readouterr().err


def test_the_manifest_lists_every_file_of_the_report(report):
    """Every file the demo wrote went through the atomic writer inside the folder's manifest, so that
    `--force` may replace all of it (train.io.data.check_output_dir names any file it did not write)."""
    from train.io.data import MANIFEST_NAME, check_output_dir, read_manifest

    listed = read_manifest(report)
    files = sorted(p.relative_to(report).as_posix() for p in report.rglob("*") if p.is_file())
    assert files == sorted(listed + [MANIFEST_NAME])
    check_output_dir(report, force=True, fresh=True)  # nothing foreign: --force would go ahead


def test_the_demos_emdn_is_the_thesis_setting_and_predicts_held_out_pushes(report):
    """The demo's E-MDN (model.ckpt: `lesion_model` of `PushSetup.quick()`, the push experiments' E-MDN on 2500
    pushes outside the lesion, at most 400 epochs) on 500 held-out pushes of the same world and lesion.

    Held-out end-position error: measured 0.0043-0.0058 m on such data (fit keys 1, 2, 3; benchmarks/RESULTS.md,
    "Push accuracy": 0.005 m on 2500 pushes without a lesion, where the GP makes 0.056 m and the E-MDN without
    the push encoding 0.35 m). The bound, 0.02 m, leaves a margin of 3.5x over the worst fit and stays under
    the GP's error (issue 18's regression bound)."""
    import jax
    from scipy import stats

    from dynamics.encoding import StateCoding
    from sims.push import PushWorld, collect
    from train.io.checkpoint import load_model
    from train.io.data import load_dataset
    from train.experiments.push_scenario import PushSetup, lesion_region

    model, params = load_model(report / "model.ckpt", kind="emdn")
    train, meta = load_dataset(report / "data.npz")
    setup = PushSetup.quick()
    assert train.x.shape[0] == setup.n_data
    lesion = lesion_region(setup)
    assert meta["lesions"] == [lesion.to_json()]
    test = collect(PushWorld(setup.world), jax.random.PRNGKey(2500), 500, lesions=(lesion,))
    pred = model.predict(params, test.x, test.u)
    err = float(np.mean(np.linalg.norm(np.asarray(pred.mean)[:, :2] - np.asarray(test.x_next)[:, :2], axis=-1)))
    assert err < 0.02, err
    # better than a constant Gaussian of the training changes on the held-out pushes
    c = StateCoding(3, 1, (2,))
    d_tr, d_te = np.asarray(c.delta(train.x, train.x_next)), np.asarray(c.delta(test.x, test.x_next))
    baseline = -stats.norm.logpdf(d_te, d_tr.mean(0), d_tr.std(0)).sum(-1).mean()
    nll = -float(np.mean(np.asarray(model.log_prob(params, test.x, test.u, test.x_next))))
    assert nll < baseline - 1.0, (nll, baseline)
    # and twice as uncertain inside the lesion as outside (the report's 30 x 30 map of the epistemic σ)
    r = json.loads((report / "results.json").read_text())
    assert r["heatmap"]["epistemic"]["ratio"] >= 2.0, r["heatmap"]["epistemic"]
