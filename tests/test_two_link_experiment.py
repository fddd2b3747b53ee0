"""The two-link H1 experiment (train.experiments.two_link) at a tiny size: geometry, data, result, physics."""

from __future__ import annotations

import json

import jax
import numpy as np
import pytest

from mppi import MPPIConfig
from sims import two_link
from train.experiments import two_link as tl

TINY = tl.TwoLinkSetup(episodes=4, max_steps=25, n_data=300, fit_epochs=3,
                       planner=MPPIConfig(samples=32, horizon=5, iterations=2, noise_std=1.5))


def _segment_distance(a, b, c):
    """Distance from point c to the segments a-b: a, b (E, 2), c (2,) -> (E,)."""
    ab = b - a
    t = np.clip(np.sum((c - a) * ab, -1) / np.sum(ab * ab, -1), 0.0, 1.0)
    return np.linalg.norm(a + t[:, None] * ab - c, axis=-1)


def test_crossing_pairs_straight_lines_cross_the_hazard():
    setup = tl.TwoLinkSetup(episodes=32)
    starts, goals = tl.crossing_pairs(setup, jax.random.key(3))
    assert starts.shape == goals.shape == (32, 4) and np.all(starts[:, 2:] == 0) and np.all(goals[:, 2:] == 0)
    a, b = np.asarray(two_link.end_effector(starts)), np.asarray(two_link.end_effector(goals))
    c = np.asarray(two_link.HAZARD.center)
    # IK is exact (all points in reach), ends on the pair circle, outside the lesion, on either side
    np.testing.assert_allclose(np.linalg.norm(a - c, axis=-1), setup.pair_radius, atol=1e-4)
    np.testing.assert_allclose(np.linalg.norm(b - c, axis=-1), setup.pair_radius, atol=1e-4)
    assert np.all(np.linalg.norm(a - c, axis=-1) > setup.lesion_radius)
    assert not np.any(np.asarray(two_link.in_hazard(starts))) and not np.any(np.asarray(two_link.in_hazard(goals)))
    assert np.all(_segment_distance(a, b, c) < 1e-4)  # through the centre ...
    assert np.all(_segment_distance(a, b, c) < two_link.HAZARD.radius)  # ... so across the hazard
    assert np.any(a[:, 1] > c[1]) and np.any(a[:, 1] < c[1])


def test_setup_validation():
    with pytest.raises(ValueError, match="lesion_radius"):
        tl.TwoLinkSetup(lesion_radius=0.1)
    with pytest.raises(ValueError, match="lesion_radius"):
        tl.TwoLinkSetup(lesion_radius=0.4)
    with pytest.raises(ValueError, match="out of reach"):
        tl.TwoLinkSetup(pair_radius=0.5, lesion_radius=0.3)
    with pytest.raises(ValueError, match="episodes"):
        tl.TwoLinkSetup(episodes=0)
    assert tl.TwoLinkSetup.quick().episodes == 16 and tl.TwoLinkSetup.quick(episodes=3).episodes == 3
    for kw, message in (({"gamma": -1.0}, "gamma must be >= 0"), ({"gamma": float("nan")}, "gamma must be"),
                        ({"sigma_cost": 0.0}, "sigma_cost must be > 0"), ({"encoding": "push"}, "encoding must be")):
        with pytest.raises(ValueError, match=message):
            tl.TwoLinkSetup(**kw)
    from train.fitting.emdn import LEGACY_FIT, FitConfig

    old = tl.TwoLinkSetup(encoding="none", fit_epochs=300, gamma=800.0)  # the model and γ before issue 18
    assert old.fit_config() == FitConfig(max_epochs=300, progress=False, **LEGACY_FIT)
    new = tl.TwoLinkSetup().fit_config()
    assert (new.max_epochs, new.patience, new.schedule, new.beta_nll) == (1000, 1000, "cosine", 0.5)


def test_gamma_is_sigma_cost_over_the_models_sigma_inside_the_lesion():
    """γ = sigma_cost / σ̄ inside the lesion unless gamma is given; a model without spread there is refused."""
    import jax.numpy as jnp

    from dynamics.protocol import Prediction

    def flat(scale):  # epistemic variance scale² on q1 and q2 everywhere: σ = √2 scale
        def f(x, u):
            x = jnp.asarray(x)
            var = jnp.zeros_like(x).at[..., :2].set(scale**2)
            return Prediction(x, var, var)
        return f

    setup, key = tl.TwoLinkSetup(), jax.random.key(0)
    gamma, c = tl.resolve_gamma(setup, flat(0.01), key)
    assert c["inside"] == pytest.approx(np.sqrt(2) * 0.01, rel=1e-5)
    assert gamma == pytest.approx(setup.sigma_cost / c["inside"], rel=1e-6)
    assert tl.resolve_gamma(setup.replace(gamma=123.0), flat(0.01), key)[0] == 123.0
    with pytest.raises(ValueError, match="give gamma"):
        tl.resolve_gamma(setup, flat(0.0), key)


def test_h1_tiny_result_structure_lesion_and_physics(tmp_path):
    key = jax.random.key(TINY.seed)
    # the lesion is excluded from the data: no end-effector within lesion_radius of the hazard's centre
    data = tl.collect_data(TINY, jax.random.fold_in(key, 7))
    tips = np.asarray(two_link.end_effector(data.x))
    assert data.x.shape == (TINY.n_data, 4)
    assert np.min(np.linalg.norm(tips - np.asarray(two_link.HAZARD.center), axis=-1)) >= TINY.lesion_radius

    r = tl.h1(TINY, tmp_path)
    saved = json.loads((tmp_path / tl.RESULT_FILE).read_text())
    assert saved["format"] == tl.RESULT_FORMAT and saved["arms"].keys() == r["arms"].keys()
    assert set(r["arms"]) == {"averse", "no_uncertainty_cost"}
    # γ = sigma_cost / σ inside the lesion (TINY.gamma is None)
    assert TINY.gamma is None and r["gamma"] == pytest.approx(TINY.sigma_cost / r["lesion_contrast"]["inside"])
    assert r["arms"]["averse"]["gamma"] == r["gamma"] and r["arms"]["no_uncertainty_cost"]["gamma"] == 0.0
    for arm in r["arms"].values():
        assert arm["episodes"] == TINY.episodes
        assert arm["success_rate"] + arm["failure_rate"] + arm["timeout_rate"] == pytest.approx(1.0)
        for rate in ("success", "failure", "timeout"):
            lo, hi = arm[f"{rate}_ci95"]
            assert 0.0 <= lo <= arm[f"{rate}_rate"] <= hi <= 1.0
        assert len(arm["episodes_detail"]["success"]) == TINY.episodes
    assert r["hazard_reduction"] == pytest.approx(r["arms"]["no_uncertainty_cost"]["failure_rate"]
                                                  - r["arms"]["averse"]["failure_rate"])
    assert r["model"]["n_data"] == TINY.n_data and r["model"]["config"]["prior_dims"] == [0, 1, 2, 3]
    assert r["model"]["config"]["prior_basis"] == "additive"  # EMDN(4, 2)'s defaults, on the arm's encoding
    assert r["model"]["config"]["encoding"]["name"] == "two-link" and r["model"]["fit"]["schedule"] == "cosine"
    c = r["lesion_contrast"]
    assert c["inside"] > 0 and c["outside"] > 0 and c["ratio"] == pytest.approx(c["inside"] / c["outside"])
    assert 0 < r["one_step"]["tip_error_m"] and 0 < r["one_step"]["tip_travel_m"]

    # the task and planner alone: MPPI on the true physics with γ = 0 reaches some goals (the hazard is in no
    # cost, so it may also cross it)
    world = two_link.two_link_world()
    starts, goals = tl.crossing_pairs(TINY, jax.random.fold_in(key, 1))
    res = tl.run_arm(TINY, world, world.forward_model(), starts, goals, jax.random.fold_in(key, 3), 0.0)
    assert np.any(np.asarray(res.success))
    reached = np.asarray(res.success)
    final = np.asarray(res.states)[np.arange(TINY.episodes), np.asarray(res.steps)]
    d = np.linalg.norm(np.asarray(two_link.end_effector(final)) - np.asarray(two_link.end_effector(goals)), axis=-1)
    assert np.all(d[reached] <= 0.05 + 1e-6)



def test_default_emdn_predicts_the_arm_below_the_gps_error_and_is_unsure_in_the_lesion():
    """The default model, fitted as `h1` fits it (4000 lesioned transitions, seed 0): `EMDN(4, 2, **LEGACY)` on the arm's
    `ArmEncoding` (ACCURATE_ENCODING's least-squares map W fitted to the data), `ACCURATE_FIT`'s 1000 cosine epochs.
    Its additive prior finds the lesion's pair (q1, q2) in the data. Measured (benchmarks/RESULTS.md): held-out
    one-step tip error 0.037 mm (seed 1: 0.039; the GP's 0.135 / 0.123 mm; the plain EMDN(4, 2) at 300 epochs 0.83),
    σ inside/outside the lesion 23 (seeds 1-2: 16, 14). Bounds: the tip error below 0.1 mm (under the GP's, issue
    18) and the ratio >= 2 (issue 13's)."""
    from dynamics.emdn import EMDN, LEGACY

    setup = tl.TwoLinkSetup()
    key = jax.random.key(setup.seed)
    k_eval = jax.random.fold_in(key, 3)
    world, data, model, params, history = tl.fit_model(setup, jax.random.fold_in(key, 0))
    assert model == EMDN(4, 2, encoding=tl.ArmEncoding.fitted(data, **tl.ACCURATE_ENCODING), **LEGACY)
    assert model.prior_basis == "additive" and history["epochs"] == 1000
    assert tuple(np.asarray(params["norm"]["pair"])) == (0, 1) and float(params["norm"]["pair_weight"]) == 1.0
    f = jax.jit(model.bind(params))
    c = tl.lesion_contrast(f, setup, k_eval)
    assert c["ratio"] >= 2.0, c
    err = tl.one_step_error(f, world, setup, jax.random.fold_in(k_eval, 1))
    assert err["tip_error_m"] < 1.0e-4, err
