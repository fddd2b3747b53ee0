"""The variable-impedance controller: stiffness law, damping rules, hybrid force-motion, trials, gradients."""

from __future__ import annotations


import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dynamics import igmm
from sims import ee as ee_mod
from sims import impedance as imp
from sims.tasks.common import build_plant


# ----------------------------------------------------------------------------------------------
# Stiffness law (eq. 4.2)
# ----------------------------------------------------------------------------------------------
def _params(**kw):
    return imp.ImpedanceConfig(**kw).params()


def test_stiffness_law_is_k_free_at_zero_error_and_k_max_for_large_error():
    p = _params(k_free=150.0, k_max=900.0)
    k = imp.stiffness_from_error(jnp.array([0.0, 1e3, 1e6]), p)
    np.testing.assert_allclose(np.asarray(k), [150.0, 900.0, 900.0], rtol=1e-6)


def test_stiffness_law_matches_the_rescaled_logistic():
    p = _params(k_free=100.0, k_max=1000.0, slope=1.5, centre=2.0)
    e = np.array([0.5, 2.0, 3.7])
    sig = lambda z: 1.0 / (1.0 + np.exp(-z))
    s0 = sig(-1.5 * 2.0)
    want = 100.0 + (sig(1.5 * (e - 2.0)) - s0) / (1.0 - s0) * 900.0
    np.testing.assert_allclose(np.asarray(imp.stiffness_from_error(jnp.asarray(e), p)), want, rtol=1e-5)


def test_stiffness_law_is_monotone_in_the_error():
    p = _params()
    e = jnp.linspace(0.0, 20.0, 401)
    k = np.asarray(imp.stiffness_from_error(e, p))
    assert np.all(np.diff(k) >= 0) and k[-1] > k[0]


def test_stiffness_is_clipped_to_the_hard_bounds():
    p = _params()._replace(k_free=jnp.float32(20.0), k_max=jnp.float32(5000.0))
    k = np.asarray(imp.stiffness_from_error(jnp.array([0.0, 100.0]), p, k_bounds=(100.0, 1000.0)))
    np.testing.assert_allclose(k, [100.0, 1000.0])


def test_reversed_stiffness_bounds_are_rejected():
    with pytest.raises(ValueError, match="k_free must be <= k_max"):
        imp.ImpedanceConfig(k_free=800.0, k_max=200.0)
    with pytest.raises(ValueError, match="k_bounds"):
        imp.ImpedanceConfig(k_bounds=(1000.0, 100.0))
    p = _params()._replace(k_free=jnp.float32(900.0), k_max=jnp.float32(300.0))
    with pytest.raises(ValueError, match="reversed"):
        imp.stiffness_from_error(jnp.zeros(3), p)


def test_nan_error_and_bad_settings_are_rejected():
    with pytest.raises(ValueError, match="error must be finite"):
        imp.stiffness_from_error(jnp.array([0.0, jnp.nan, 1.0]), _params())
    with pytest.raises(ValueError, match="stiffness must be one of"):
        imp.ImpedanceConfig(stiffness="medium")
    with pytest.raises(ValueError, match="damping must be one of"):
        imp.ImpedanceConfig(damping="over")


def test_model_of_the_wrong_feature_size_is_rejected():
    with pytest.raises(ValueError, match="dim 12"):
        imp.ImpedanceConfig(efferent=True, igmm=imp.default_igmm_config(efferent=False))
    with pytest.raises(ValueError, match="dim 9"):
        imp.ImpedanceConfig(efferent=False, igmm=igmm.IGMMConfig(dim=6))


def test_damping_rules():
    k = jnp.array([100.0, 400.0, 1000.0])
    np.testing.assert_allclose(imp.damping_from_stiffness(k, "critical", 2.0), 2.0 * np.sqrt(np.asarray(k) * 2.0), rtol=1e-6)
    np.testing.assert_allclose(imp.damping_from_stiffness(k, "thesis"), np.sqrt(np.asarray(k) / 4.0), rtol=1e-6)


# ----------------------------------------------------------------------------------------------
# One controller step: hybrid force-motion selection and the model's feed-forward
# ----------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def trained_model():
    """An IGMM that has seen a constant force (3, −2, 7) N at rest: it predicts that force."""
    cfg = imp.default_igmm_config(capacity=4)
    state = igmm.init(cfg)
    rng = np.random.default_rng(0)
    f = np.array([3.0, -2.0, 7.0])
    xs = [np.concatenate([0.01 * rng.standard_normal(3), f + 0.1 * rng.standard_normal(3), f + 0.1 * rng.standard_normal(3)]) for _ in range(50)]
    return cfg, igmm.fit(state, jnp.asarray(np.stack(xs), jnp.float32), cfg)


def _step(config, model_state, f_raw):
    cs = imp.init_controller(config, 0.002, model_state, f0=f_raw)
    z = jnp.zeros(3)
    return imp.controller_step(cs, z, z, jnp.ones(3), jnp.asarray(f_raw, jnp.float32), z, z, config.params(), config, 0.002)


def test_feed_forward_cancels_the_predicted_force_on_motion_axes_only(trained_model):
    cfg_m, model = trained_model
    f = [3.0, -2.0, 7.0]
    hybrid = imp.ImpedanceConfig(stiffness="free", force_axes=(False, False, True), target_force=(0, 0, 7.0), igmm=cfg_m)
    u, _, info = _step(hybrid, model, f)
    # the model predicts f; k = −f̂ on x, y; z is force-controlled at its target: u_z = −f* exactly
    np.testing.assert_allclose(np.asarray(info.feedforward), [-3.0, 2.0, 0.0], atol=0.3)
    np.testing.assert_allclose(float(u[2]), -7.0, atol=1e-4)
    np.testing.assert_allclose(np.asarray(u[:2]), np.asarray(info.feedforward[:2]), atol=1e-5)


def test_force_controller_pushes_harder_when_the_contact_force_is_low():
    cfg = imp.ImpedanceConfig(stiffness="free", use_model=False, learn=False, force_axes=(False, False, True),
                              target_force=(0, 0, 10.0), force_kp=0.5, force_ki=0.0)
    u_low, _, _ = _step(cfg, None, [0.0, 0.0, 4.0])
    u_on, _, _ = _step(cfg, None, [0.0, 0.0, 10.0])
    # u_z = −f* − kp (f* − f): 6 N short of target -> 3 N more push down
    np.testing.assert_allclose(float(u_on[2]), -10.0, atol=1e-4)
    np.testing.assert_allclose(float(u_low[2]), -13.0, atol=1e-3)


def test_controller_rejects_nan_force_and_wrong_shapes():
    cfg = imp.ImpedanceConfig(stiffness="free", use_model=False, learn=False)
    cs = imp.init_controller(cfg, 0.002)
    z = jnp.zeros(3)
    with pytest.raises(ValueError, match="f_raw must be finite"):
        imp.controller_step(cs, z, z, jnp.ones(3), jnp.array([0.0, jnp.nan, 0.0]), z, z, cfg.params(), cfg, 0.002)
    with pytest.raises(ValueError, match="x must have shape"):
        imp.controller_step(cs, jnp.zeros(2), z, jnp.ones(3), z, z, z, cfg.params(), cfg, 0.002)


# ----------------------------------------------------------------------------------------------
# Trials in MJX: step response of the damping rules, gradients
# ----------------------------------------------------------------------------------------------
class FreeTarget:
    """Free space (no environment): the Cartesian end-effector must reach a fixed target."""

    force_axes = (False, False, False)
    target_force = (0.0, 0.0, 0.0)

    def __init__(self, target=(0.0, 0.0, 0.3)):
        self.plant, self.start_qpos, self.offset_map = build_plant(
            ee_mod.ee_spec("cartesian"), ee_mod.EEConfig(), np.asarray(target)
        )
        self.target = jnp.asarray(target, jnp.float32)

    def reference(self, t):
        return self.target, jnp.zeros(3)

    def env_init(self):
        return ()

    def env_force(self, env, ee_state, t):
        return jnp.zeros(3), env


@pytest.fixture(scope="module")
def free_task():
    return FreeTarget()


@pytest.mark.parametrize("rule, zeta", [("critical", 1.0), ("thesis", 0.25)])
def test_damping_rule_gives_the_predicted_overshoot(free_task, rule, zeta):
    """Step of 2 cm, K = 100 N/m on the 1 kg mass: overshoot exp(−πζ/√(1−ζ²)) (44 % for ζ = 0.25, none at 1)."""
    cfg = imp.ImpedanceConfig(stiffness="free", use_model=False, learn=False, damping=rule, sensor_noise=0.0)
    trial = jax.jit(imp.make_trial(free_task, cfg, 400, record_every=1))
    _, log, _ = trial(cfg.params(), jax.random.PRNGKey(0), jnp.array([0.02, 0.0, 0.0]))
    x = np.asarray(log.x[:, 0])  # starts at +2 cm, target 0
    overshoot = max(0.0, -x.min()) / 0.02
    want = np.exp(-np.pi * zeta / np.sqrt(1 - zeta**2)) if zeta < 1 else 0.0
    assert abs(overshoot - want) < 0.04, (overshoot, want)


@pytest.fixture(scope="module")
def spring_task():
    from sims.tasks.springs import SpringConfig, SpringTask

    return SpringTask(SpringConfig(kind="linear"))


# The trial's gradient w.r.t. the stiffness law (finite, non-zero, equal to central differences) is checked
# in tests/test_gradients.py (`impedance_check`: make_trial + tracking_loss through sims.impedance.stiffness_objective).


def test_batched_trials_equal_single_trials_in_chunks_or_one_by_one(free_task):
    cfg = imp.ImpedanceConfig(stiffness="free", use_model=False, learn=False, sensor_noise=0.3)
    trial = imp.make_trial(free_task, cfg, 50)
    keys = jax.random.split(jax.random.PRNGKey(3), 3)
    offs = jnp.array([[0.01, 0.0, 0.0], [0.0, -0.02, 0.0], [0.0, 0.0, 0.005]])
    seq = imp.batch_trials(trial, chunk=1)(cfg.params(), keys, offs)[0]
    for chunk in (2, None):  # chunks of vmapped trials, or one vmap over all
        vec = imp.batch_trials(trial, chunk=chunk)(cfg.params(), keys, offs)[0]
        np.testing.assert_allclose(np.asarray(seq.rms_error), np.asarray(vec.rms_error), rtol=1e-5, atol=1e-9)
    # a larger start offset gives a larger tracking error, axis by axis
    rms = np.asarray(seq.rms_error)
    assert rms[0, 0] > rms[1, 0] and rms[1, 1] > rms[0, 1] and rms[2, 2] > rms[0, 2]
    with pytest.raises(ValueError, match="start_offset"):
        jax.jit(trial)(cfg.params(), keys[0], jnp.zeros(2))
    with pytest.raises(ValueError, match="start_offsets must be finite"):
        imp.batch_trials(trial)(cfg.params(), keys, offs.at[0, 0].set(jnp.nan))


def test_wrist_sensor_reads_the_force_one_step_late_and_quantised(spring_task):
    """With `sensor` set, the controller reads r_t = Q(f_{t-1}) (noise and drift off): the force of the
    trial without the sensor, one step late, on the 1/16 N grid (constant stiffness: the same motion)."""
    from sims.sensor import MINI45_RESOLUTION as q, FTSensorConfig

    base = dict(stiffness="free", use_model=False, learn=False, sensor_noise=0.0)
    logs = []
    for sensor in (None, FTSensorConfig(noise_std=0.0, bias_walk=0.0, delay=1, resolution=q)):
        cfg = imp.ImpedanceConfig(**base, sensor=sensor)
        trial = jax.jit(imp.make_trial(spring_task, cfg, 200, record_every=1))
        logs.append(trial(cfg.params(), jax.random.PRNGKey(0), jnp.array([0.01, -0.01, 0.0]))[1])
    exact, sensed = (np.asarray(log.force_raw) for log in logs)
    assert np.abs(exact).max() > 1.0  # the spring pulls
    np.testing.assert_allclose(np.asarray(logs[1].x), np.asarray(logs[0].x), atol=1e-6)
    np.testing.assert_allclose(sensed[1:], q * np.round(exact[:-1] / q), atol=1e-5)
    with pytest.raises(ValueError, match="FTSensorConfig"):
        imp.ImpedanceConfig(sensor=0.5)


def test_experiment_summary_and_files_round_trip(tmp_path):
    """Tables and orderings from synthetic per-trial metrics; the JSON is refused when foreign."""
    from train.experiments import impedance as ex

    def metrics(err, k):
        n = 4
        return imp.TrialMetrics(
            rms_error=np.tile(np.asarray(err, np.float32), (n, 1)) * (1 + 0.1 * np.arange(n))[:, None],
            mean_stiffness=np.full((n, 3), k, np.float32),
            rms_force_error=np.full((n, 3), 0.2, np.float32),
            mean_force=np.zeros((n, 3), np.float32),
            max_force=np.full((n,), 20.0, np.float32),
            n_components=np.full((n,), 2, np.int32),
        )

    stages = {
        "high": metrics([0.01, 0.01, 0.02], 1000.0),
        "low": metrics([0.03, 0.03, 0.09], 100.0),
        "model": metrics([0.012, 0.012, 0.01], 100.0),
        "adaptive": metrics([0.011, 0.011, 0.008], 180.0),
    }
    result = {"config": ex.ExperimentConfig(task="spring", trials=4), "task": None, "report_axes": (0, 1, 2),
              "dt": 0.002, "stages": {k: {"metrics": v, "log": None} for k, v in stages.items()}, "timing": {}}
    summary = ex.summarise(result)
    row = {r["stage"]: r for r in summary["rows"]}["adaptive"]
    np.testing.assert_allclose(row["rms_error_mean"], np.array([0.011, 0.011, 0.008]) * 1.15, rtol=1e-5)
    o = summary["orderings"]
    assert o["stage4_beats_stage2"] and o["stage4_beats_stage3"] and o["stage4_lower_stiffness_than_stage1"]
    assert "adaptive" in ex.format_table(summary)
    paths = ex.save_experiment(result, tmp_path, plots=False)
    doc = ex.load_experiment_json(paths["json"])
    assert doc["orderings"]["stage4_beats_stage2"] is True
    bad = tmp_path / "other.json"
    bad.write_text('{"format": "something-else", "version": 1}')
    with pytest.raises(ValueError, match="not an fmplan impedance result"):
        ex.load_experiment_json(bad)
    with pytest.raises(ValueError, match="record_every"):
        ex.ExperimentConfig(steps=3001, record_every=5)
