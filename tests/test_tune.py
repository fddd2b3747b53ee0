"""mppi.tune: random, grid and CMA-ES search against known optima; the episode objective against separate runs;
held-out scoring; bad spaces refused."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mppi import CEMConfig, MPPIConfig, QuadraticTask, run_episodes, summarize
from mppi.tune import check_space, episodes_objective, make_planner, tune

OPT = {"a": 0.3, "b": -0.2}


def bowl(values, key=None):
    """score = −(a − 0.3)² − 4(b + 0.2)²: best at a = 0.3, b = −0.2."""
    s = -(values["a"] - OPT["a"]) ** 2 - 4.0 * (values["b"] - OPT["b"]) ** 2
    return {"score": s, "a_seen": values["a"]}


SPACE = {"a": (-1.0, 1.0), "b": (-1.0, 1.0)}


def test_grid_search_finds_the_best_grid_point():
    r = tune(bowl, SPACE, jax.random.key(0), method="grid", grid=11)
    assert r.evaluations == 121
    assert r.best == pytest.approx({"a": 0.4, "b": -0.2}, abs=1e-6)  # 0.3 lies between grid points 0.2 and 0.4
    assert r.best_score == pytest.approx(max(h["score"] for h in r.history))


def test_random_search_returns_its_best_draw_and_is_seeded():
    r1 = tune(bowl, SPACE, jax.random.key(0), method="random", budget=64, seed=3)
    r2 = tune(bowl, SPACE, jax.random.key(0), method="random", budget=64, seed=3)
    assert r1.best == r2.best and r1.evaluations == 64
    scores = [h["score"] for h in r1.history]
    assert r1.best_score == max(scores)
    assert all(SPACE[n][0] <= h[n] <= SPACE[n][1] for h in r1.history for n in SPACE)


def test_cmaes_converges_near_the_optimum():
    r = tune(bowl, SPACE, jax.random.key(1), method="cmaes", generations=15, population=8)
    assert r.evaluations == 120
    assert abs(r.best["a"] - OPT["a"]) < 0.05 and abs(r.best["b"] - OPT["b"]) < 0.05
    first = max(h["score"] for h in r.history if h["generation"] == 0)
    assert r.best_score > first


def test_the_final_score_is_the_held_out_objectives():
    shifted = lambda v, k=None: {"score": -(v["a"] - 0.8) ** 2 + 0.0 * v["b"]}  # noqa: E731
    r = tune(bowl, SPACE, jax.random.key(0), method="grid", grid=5, held_out=shifted, defaults={"a": 0.0, "b": 0.0})
    assert r.held_out["score"] == pytest.approx(-(r.best["a"] - 0.8) ** 2, abs=1e-6)
    assert r.default_held_out["score"] == pytest.approx(-0.64, abs=1e-6)


# ----------------------------------------------------------------------------- the episode objective
def integrator(x, u):
    return x + u


TASK = QuadraticTask(state_dim=2, action_dim=2, u_min=(-0.5, -0.5), u_max=(0.5, 0.5), q=(1.0, 1.0), r=(0.0, 0.0),
                     reach_tol=0.1, position_dims=(0, 1), position_bounds=((-5.0, -5.0), (5.0, 5.0)))
STARTS = jnp.asarray([[0.0, 0.0], [1.0, -1.0], [-1.0, 0.5]])
GOALS = jnp.asarray([[2.0, 1.0], [-1.0, 1.0], [1.0, 2.0]])


@pytest.fixture(scope="module")
def cem():
    return make_planner("cem", integrator, TASK, MPPIConfig(samples=16, horizon=4, iterations=2, noise_std=0.3))


def test_make_planner_keeps_the_presets_shapes(cem):
    assert isinstance(cem.config, CEMConfig)
    assert (cem.config.samples, cem.config.horizon, cem.config.iterations, cem.config.rollouts) == (16, 4, 2, 1)
    np.testing.assert_allclose(np.asarray(cem.default_params().noise_std), [0.3, 0.3])


def test_make_planner_gives_kmppi_the_presets_mppi_knobs_on_four_cubic_knots():
    from mppi import KMPPIConfig
    from mppi.tune import planner_classes
    from train.cli.commands import PLANNERS

    assert PLANNERS == tuple(planner_classes())  # one spelling for fmplan tune, fmplan sweep and make_planner
    k = make_planner("kmppi", integrator, TASK, MPPIConfig(samples=16, horizon=6, iterations=2, noise_std=0.3,
                                                         temperature=2.0, adapt=0.3))
    assert isinstance(k.config, KMPPIConfig) and (k.config.knots, k.config.interpolation) == (4, "cubic")
    p = k.default_params()
    assert (float(p.temperature), float(p.adapt)) == pytest.approx((2.0, 0.3))
    assert make_planner("kmppi", integrator, TASK, MPPIConfig(samples=16, horizon=3)).config.knots == 3


def test_episode_objective_equals_separate_runs(cem):
    key = jax.random.key(5)
    fn = episodes_objective(integrator, cem, STARTS, GOALS, key, 10, ["smoothing", "gamma"])
    table = {"smoothing": jnp.asarray([0.0, 0.6]), "gamma": jnp.asarray([0.0, 1.0])}
    rows = jax.jit(jax.vmap(fn, in_axes=(0, None)))(table, None)
    for i, alpha in enumerate((0.0, 0.6)):
        p = cem.default_params()._replace(smoothing=jnp.float32(alpha))
        res = run_episodes(integrator, cem, STARTS, GOALS, key, 10, params=p, measure_planning=False)
        s = summarize(res)
        assert float(rows["success_rate"][i]) == pytest.approx(s["success_rate"])
        assert float(rows["steps_mean"][i]) == pytest.approx(s["steps_mean"])
        expect = s["success_rate"] - s["failure_rate"] - 0.1 * s["steps_mean"] / 10
        assert float(rows["score"][i]) == pytest.approx(expect, abs=1e-6)
    assert float(np.max(rows["success_rate"])) > 0  # the episodes can succeed: the score is not degenerate


@pytest.mark.parametrize("space, match", [
    ({"smoothing": (0.0, 1.5)}, "smoothing"),
    ({"noise_std": (0.0, 1.0)}, "noise_std"),
    ({"lr": (0.0, 1.0)}, "unknown parameter"),
    ({"goal": (0.0, 1.0)}, "unknown parameter"),
    ({"gamma": (-1.0, 1.0)}, "the uncertainty weight γ\) must be >= 0"),
    ({"smoothing": (0.5, 0.1)}, "low < high"),
])
def test_bad_search_spaces_are_refused(cem, space, match):
    with pytest.raises(ValueError, match=match):
        check_space(cem, space)


def test_bad_methods_and_sizes_are_refused():
    with pytest.raises(ValueError, match="method"):
        tune(bowl, SPACE, jax.random.key(0), method="bayes")
    with pytest.raises(ValueError, match="population"):
        tune(bowl, SPACE, jax.random.key(0), method="cmaes", population=2)
    with pytest.raises(ValueError, match="planner must be one of"):
        make_planner("ilqr", integrator, TASK, MPPIConfig())


@pytest.mark.parametrize("argv, message", [
    (["--param", "noise_std=1"], "expected name=lo:hi"),
    (["--episodes", "0"], "--episodes must be an int >= 1"),
    (["--population", "2"], "--population must be >= 4"),
    (["--out", "FILE"], "is an existing file"),
])
def test_fmplan_tune_refuses_bad_settings_before_the_work(tmp_path, capsys, monkeypatch, argv, message):
    import train.experiments.systems as cmd
    from train.cli import main

    def boom(*a, **k):
        raise AssertionError("the work started")

    monkeypatch.setattr(cmd, "build_system", boom)
    (tmp_path / "FILE").write_text("x")
    argv = [str(tmp_path / "FILE") if a == "FILE" else a for a in argv]
    assert main(["tune", *argv] + ([] if "--out" in argv else ["--out", str(tmp_path / "o")])) == 2
    assert message in capsys.readouterr().err
