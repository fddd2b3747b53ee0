"""Episode pictures (`train.viz.render`) and `fmplan view`: the top-down fallback always, MuJoCo's renderer where
OpenGL can be had, saved episodes, and the viewer's message where there is no display. Small frames, no JAX
compilation: a few seconds in all."""

from types import SimpleNamespace

import numpy as np
import pytest
from PIL import Image

from sims.push import Circle, PushConfig
from train.viz import render
from train.cli import main


def _push_result(pushes=5, success=True, failed=False):
    """An EpisodeResult-like batch of one push episode round a hole, with waypoints."""
    a = np.linspace(np.pi, 0.0, pushes + 1)
    states = np.stack([5 + 3 * np.cos(a), 5 + 3 * np.sin(a), np.linspace(3.0, -3.0, pushes + 1)], -1)[None]
    return SimpleNamespace(states=states, steps=np.array([pushes]), success=np.array([success]),
                           failed=np.array([failed]), waypoints=states[:, :, :2])


def _push_episode(**kw):
    world = SimpleNamespace(config=PushConfig(holes=(Circle((5.0, 5.0), 1.0),)))
    xs = (np.arange(20) + 0.5) / 2
    sigma = np.exp(-((xs[None] - 5) ** 2 + (xs[:, None] - 5) ** 2) / 4)
    res = _push_result(**kw)
    return render.push_episode(res, 0, world, goal=res.states[0, -1], label="γ = 20", sigma_grid=(xs, xs, sigma),
                               lesion=Circle((5.0, 5.0), 1.5), goal_tol=0.3)


def _spring_episode():
    t = np.linspace(0, 2, 12)
    x = np.stack([0.08 * np.cos(t), 0.08 * np.sin(t), 0.25 + 0.1 * t / 2], -1)
    return render.Episode("impedance", x, {"task": "spring", "ee": "cartesian", "label": "stage 4",
                                           "seconds_per_state": 0.05}, {"reference": x, "anchors": np.zeros((1, 3))})


def _gif_frames(path):
    with Image.open(path) as im:
        return im.n_frames, im.size


def test_topdown_push_video_is_a_gif_with_frames(tmp_path):
    ep = _push_episode()
    assert ep.meta["outcome"] == "success" and ep.states.shape == (6, 3)
    path, renderer, frames = render.render_video(tmp_path / "push.gif", [ep, _push_episode(success=False, failed=True)],
                                                 backend="matplotlib", size=(120, 120), frames_per_step=2, hold=2)
    assert renderer == "matplotlib" and frames == 5 * 2 + 1 + 2
    n, (w, h) = _gif_frames(path)
    assert 1 < n <= frames and w > 2 * 120 and h == 120  # two panels side by side (Pillow merges repeated frames)
    assert [p.name for p in tmp_path.iterdir()] == ["push.gif"]  # written atomically: no temp file left
    f, _ = render.render_frames(ep, backend="matplotlib", size=(120, 120))
    assert f.shape == (6, 120, 120, 3) and f.dtype == np.uint8 and not np.array_equal(f[0], f[-1])  # the box moves


def test_topdown_arm_and_spring():
    arm = render.arm_episode(np.stack([np.linspace(-1, 1, 4), np.full(4, 0.5), np.zeros(4), np.zeros(4)], -1),
                             goal_xy=(0.6, 0.45), label="γ = 20", outcome="success")
    f, b = render.render_frames(arm, backend="matplotlib", size=(96, 96))
    assert b == "matplotlib" and f.shape == (4, 96, 96, 3) and not np.array_equal(f[0], f[-1])
    f, _ = render.render_frames(_spring_episode(), backend="matplotlib", size=(96, 96))
    assert f.shape == (12, 96, 192, 3)  # from above and from the side


def test_push_timeline_eases_and_turns_the_short_way():
    ep = render.Episode("push", [[1.0, 1.0, 3.0], [2.0, 1.0, -3.0]], {"config": PushConfig().to_json()})
    s, step = render.timeline(ep, frames_per_step=4, hold=2)
    assert s.shape == (7, 3) and list(step) == [0, 0.25, 0.5, 0.75, 1, 1, 1]
    assert np.all(np.diff(s[:5, 0]) > 0) and np.all(s[1:4, 2] > 3.0)  # through π, not back through 0


def test_mujoco_renderer_draws_the_world_model():
    gl = render.gl_backend()
    if gl is None:
        pytest.skip(f"no OpenGL backend renders here (tried {render.gl_candidates()}): {render.gl_failures()}")
    frames, backend = render.render_frames(_push_episode(), backend="mujoco", size=(64, 48), caption=False)
    assert backend == f"mujoco-{gl}" and frames.shape == (6, 48, 64, 3)
    assert frames.std() > 5 and not np.array_equal(frames[0], frames[-1])  # a picture, and the box moved
    arm = render.arm_episode(np.array([[0.0, 0.0, 0, 0], [1.0, 0.5, 0, 0]]))
    frames, _ = render.render_frames(arm, backend="mujoco", size=(48, 48))
    assert frames.shape == (2, 48 + 20, 48, 3)  # with the caption strip


def test_without_gl_auto_falls_back_and_mujoco_says_why(monkeypatch):
    monkeypatch.setenv("MUJOCO_GL", "disable")
    monkeypatch.setitem(render._GL, "ok", None)
    monkeypatch.setitem(render._GL, "failed", {})
    ep = _push_episode()
    assert render.gl_candidates() == () and render.gl_backend() is None
    assert render.render_frames(ep, size=(64, 64))[1] == "matplotlib"
    with pytest.raises(RuntimeError, match="MuJoCo cannot render here"):
        render.render_frames(ep, backend="mujoco")
    arm7 = render.Episode("impedance", np.zeros((2, 3)), {"task": "spring", "ee": "arm7"})
    with pytest.raises(ValueError, match="top-down"):
        render.qpos_of(arm7)


def test_episode_file_round_trip_rebuilds_the_model(tmp_path):
    ep = _push_episode()
    path = render.save_episode(tmp_path / "a.episode.npz", ep)
    back = render.load_episode(path)
    assert back.world == "push" and back.meta == ep.meta
    np.testing.assert_array_equal(back.states, ep.states)
    assert set(back.extras) == {"goal", "waypoints", "sigma_xs", "sigma_ys", "sigma", "lesion"}
    model = render.mj_model_of(back)
    assert model.nq == 3 and render.qpos_of(back).shape == (6, 3)
    for bad in (tmp_path / "none.npz", tmp_path / "junk.npz"):
        if bad.name == "junk.npz":
            bad.write_bytes(b"not an archive")
        with pytest.raises((ValueError, FileNotFoundError)):
            render.load_episode(bad)


def test_view_without_a_display_says_so(tmp_path, monkeypatch, capsys):
    path = render.save_episode(tmp_path / "a.episode.npz", _push_episode())
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr("sys.platform", "linux")
    assert main(["view", str(path)]) == 2
    err = capsys.readouterr().err
    assert "no display" in err and "push episode, 6 states, reached the goal" in err and "--gif" in err
    assert main(["view", str(tmp_path / "missing.npz")]) == 2
    assert "no such file" in capsys.readouterr().err


def test_gif_writer_refuses_what_it_cannot_write(tmp_path):
    with pytest.raises(ValueError, match="GIF"):
        render.write_gif(tmp_path / "a.mp4", np.zeros((2, 4, 4, 3), np.uint8))
    with pytest.raises(ValueError, match="uint8"):
        render.write_gif(tmp_path / "a.gif", np.zeros((2, 4, 4, 3)))
    both = render.side_by_side(np.zeros((3, 4, 5, 3), np.uint8), np.zeros((1, 6, 2, 3), np.uint8), gap=1)
    assert both.shape == (3, 6, 8, 3)


def test_contrast_episode_prefers_success_where_the_other_fell():
    from train.experiments.push_plots import contrast_episode

    good = SimpleNamespace(success=np.array([1, 0, 1, 1], bool))
    bad = SimpleNamespace(success=np.array([1, 0, 0, 0], bool), failed=np.array([0, 1, 0, 1], bool))
    assert contrast_episode(good, bad) == 3
    assert contrast_episode(SimpleNamespace(success=np.zeros(2, bool)),
                            SimpleNamespace(success=np.zeros(2, bool), failed=np.zeros(2, bool))) == 0
