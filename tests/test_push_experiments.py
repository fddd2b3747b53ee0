"""Push experiments H1–H3: scenario geometry, presets, statistics, and an end-to-end H1 at tiny sizes."""

from __future__ import annotations

import math

import jax
import numpy as np
import pytest
import scipy.stats

from train.experiments import push as X
from train.stats import wilson_interval, with_intervals
from train.experiments.tasks import planner_config, push_preset, push_task


def test_crossing_pairs_cross_the_hole_centre():
    setup = X.PushSetup(episodes=32)
    starts, goals = X.crossing_pairs(setup, jax.random.key(0))
    assert starts.shape == goals.shape == (32, 3) and starts.dtype == np.float32
    c = np.array(setup.lesion.center)
    for s, g in zip(starts[:, :2], goals[:, :2]):
        # distance of the centre from the line s -> g
        d = abs(np.cross(g - s, c - s)) / np.linalg.norm(g - s)
        assert d < 1e-4
        assert np.linalg.norm(s - c) == pytest.approx(setup.pair_radius, abs=1e-4)
        assert np.linalg.norm(g - c) == pytest.approx(setup.pair_radius, abs=1e-4)
    assert np.all((starts[:, :2] > 0) & (starts[:, :2] < 10) & (goals[:, :2] > 0) & (goals[:, :2] < 10))
    again, _ = X.crossing_pairs(setup, jax.random.key(0))
    np.testing.assert_array_equal(starts, again)


def test_random_pairs_are_far_enough_apart():
    setup = X.PushSetup(h2_episodes=40, h2_min_distance=3.0)
    starts, goals = X.random_pairs(setup, jax.random.key(1))
    assert starts.shape == (40, 3)
    assert np.all(np.linalg.norm(starts[:, :2] - goals[:, :2], axis=-1) >= 3.0)
    assert np.all((starts[:, :2] >= 1.0) & (starts[:, :2] <= 9.0))


def test_wilson_interval_matches_scipy():
    for k, n in ((58, 64), (0, 10), (10, 10), (3, 7)):
        ci = scipy.stats.binomtest(k, n).proportion_ci(method="wilson")
        np.testing.assert_allclose(wilson_interval(k, n), (ci.low, ci.high), atol=1e-9)
    assert all(math.isnan(v) for v in wilson_interval(0, 0))
    s = with_intervals({"episodes": 10, "success_rate": 0.7, "failure_rate": 0.2, "timeout_rate": 0.1})
    np.testing.assert_allclose(s["success_ci95"], wilson_interval(7, 10), atol=1e-12)
    np.testing.assert_allclose(s["failure_ci95"], wilson_interval(2, 10), atol=1e-12)
    np.testing.assert_allclose(s["timeout_ci95"], wilson_interval(1, 10), atol=1e-12)


def test_presets():
    from sims.push import PushWorld

    thesis = push_preset("thesis")
    assert (thesis.config.samples, thesis.config.horizon, thesis.cost.gamma, thesis.cost.r) == (20, 3, 115.0, (0.17,))
    assert thesis.config.std(1)[0] == pytest.approx(1 / math.sqrt(1.0 * 0.05))  # eq. 3.9 with ρ = 1, Δt = 0.05
    assert planner_config("thesis") == thesis.config
    world = PushWorld()
    tuned = push_task(world, "tuned")
    assert tuned.periodic_actions and tuned.uncertainty == "epistemic" and tuned.gamma > 0
    assert (tuned.u_min, tuned.u_max, tuned.angle_dims, tuned.position_dims) == ((0.0,), (1.0,), (2,), (0, 1))
    assert tuned.position_bounds == ((0.0, 0.0), tuple(map(float, world.config.table_size)))  # the world's table
    assert tuned.hazard is None  # the default table has no holes
    assert push_task(world, "thesis").uncertainty == "total"
    assert X.PushSetup(gamma=7.0).task(world).gamma == 7.0
    assert X.PushSetup(pos_tol=0.4).task(world).reach_tol == 0.4
    h1_task = X.PushSetup().task(X.h1_world(X.PushSetup()))
    assert h1_task.hazard is not None and bool(h1_task.failed(np.float32([5.0, 5.0, 0.0])))  # the hole at the lesion
    with pytest.raises(ValueError, match="preset"):
        planner_config("fast")
    with pytest.raises(ValueError, match="world must be a sims.PushWorld"):
        push_task(object())


def test_setup_validation():
    with pytest.raises(ValueError, match="hole_radius"):
        X.PushSetup(hole_radius=2.0)
    with pytest.raises(ValueError, match="episodes must be an int > 0"):
        X.PushSetup(episodes=0)
    with pytest.raises(ValueError, match="pair_radius"):
        X.PushSetup(pair_radius=6.0)
    with pytest.raises(ValueError, match="experiments must be among"):
        X.run_experiments(["h4"], X.PushSetup.quick())


def test_bootstrap_mean_interval_matches_the_normal_interval_on_a_large_sample():
    from train.stats import bootstrap_mean_interval

    v = np.random.default_rng(1).normal(10.0, 2.0, 400)
    half = 1.959964 * v.std(ddof=1) / math.sqrt(v.size)
    np.testing.assert_allclose(bootstrap_mean_interval(v), (v.mean() - half, v.mean() + half), atol=0.05 * half)
    assert bootstrap_mean_interval(v, seed=3) == bootstrap_mean_interval(v, seed=3)
    assert bootstrap_mean_interval([7, 7, 7]) == (7.0, 7.0)
    assert all(math.isnan(b) for b in bootstrap_mean_interval([]))
    with pytest.raises(ValueError, match="finite"):
        bootstrap_mean_interval([1.0, float("nan")])


def test_contact_h3_arms_and_iterations_within_the_early_stop(monkeypatch):
    # tiny sizes: 2 of H2's pairs, 3 pushes, barely fitted models, the E-MDN's arms only (the GP's are the same
    # code with another forward model, at twice the compile time); what is checked is the bookkeeping and the
    # early stop's invariant, from MPPI.step_pure's while_loop: a decision stops when `patience` consecutive
    # iterations after the first changed the best cost by <= tol·|prev| + atol, or at the cap P, so every
    # decision (applied or not) runs between min(patience + 1, P) and P iterations
    from train.experiments.tasks import thesis_preset

    setup = X.PushSetup.quick(reality="contact", h2_episodes=2, max_pushes=3, n_data=200, fit_epochs=2, gp_points=30,
                              gp_steps=5, h3_latency_episodes=0)
    with pytest.raises(ValueError, match="models must be distinct names"):
        X.h3_contact(setup, models=("emdn", "nope"))
    with pytest.raises(ValueError, match="algorithms must be distinct numbers"):
        X.h3_contact(setup, algorithms=(1, 3))
    monkeypatch.setattr(X, "h3_contact", lambda s, out, key: ("contact", s))  # h3 hands a contact setup over
    assert X.h3(setup) == ("contact", setup)
    monkeypatch.undo()
    r = X.h3_contact(setup, models=("emdn",))
    stop = r["early_stop"]
    assert stop == X.h3_contact_early_stop() and stop["patience"] == thesis_preset().config.patience
    assert r["planner"]["patience"] == stop["patience"] and r["planner"]["iterations"] == stop["iterations"]
    assert set(r["arms"]) == {"emdn_algorithm_1", "emdn_algorithm_2"}
    assert set(r["comparison"]) == {"emdn"} and r["complete"]
    P, lo = stop["iterations"], min(stop["patience"] + 1, stop["iterations"])
    for name, a in r["arms"].items():
        assert (a["model"], a["algorithm"]) == (name.split("_")[0], int(name[-1]))
        it, steps = np.array(a["episodes_detail"]["iterations"]), np.array(a["episodes_detail"]["steps"])
        assert it.shape == (2, 3) and np.all((it >= lo) & (it <= P))
        applied = it[np.arange(3)[None, :] < steps[:, None]]
        if applied.size:
            assert sum(a["iterations_histogram"].values()) == applied.size
            assert all(a["iterations_histogram"][str(k)] == 0 for k in range(1, lo))
            assert a["iterations_mean"] == pytest.approx(applied.mean())
            assert a["capped_rate"] == pytest.approx(np.mean(applied == P))
        assert math.isnan(a["latency_per_push_s"]) and a["latency_episodes"] == 0
    assert r["arms"]["emdn_algorithm_1"]["label"].startswith("E-MDN, Algorithm 1")
