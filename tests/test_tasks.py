"""The impedance tasks' physics, measured through MJX: springs, friction on the board, porridge damping."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sims import ee as ee_mod
from sims import impedance as imp
from sims.tasks.polishing import PolishingConfig, PolishingTask
from sims.tasks.porridge import PorridgeConfig, PorridgeTask
from sims.tasks.springs import SpringConfig, SpringTask


def measured_force(plant, qpos, qvel=None, f_env=None):
    """Interaction force (3,) N that MJX's step reports at (qpos, qvel) with zero actuation."""

    @jax.jit
    def f(qpos, qvel, f_env):
        d = ee_mod.init_data(plant, qpos).replace(qvel=qvel)
        d, s = ee_mod.sense(plant, d)
        _, f_int = ee_mod.advance(plant, d, s, jnp.zeros(plant.nv), s.jac.T @ f_env)
        return f_int

    nv = plant.nv
    qvel = jnp.zeros(nv) if qvel is None else qvel
    f_env = jnp.zeros(3) if f_env is None else f_env
    return np.asarray(f(jnp.asarray(qpos, jnp.float32), jnp.asarray(qvel, jnp.float32), jnp.asarray(f_env, jnp.float32)))


# ----------------------------------------------------------------------------------------------
# Springs
# ----------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def linear_spring():
    return SpringTask(SpringConfig(kind="linear", stiffness=150.0))


@pytest.fixture(scope="module")
def nonlinear_spring():
    return SpringTask(SpringConfig(kind="nonlinear"))


def test_linear_spring_force_is_minus_k_times_extension_along_the_spring(linear_spring):
    x = np.array([0.08, -0.03, 0.40])  # anchor at the origin, rest length 0.25 m
    f = measured_force(linear_spring.plant, x)
    length = np.linalg.norm(x)
    want = -150.0 * (length - 0.25) * x / length
    np.testing.assert_allclose(f, want, rtol=1e-4, atol=1e-4)


def test_spring_is_relaxed_at_the_start(linear_spring, nonlinear_spring):
    for task in (linear_spring, nonlinear_spring):
        np.testing.assert_allclose(measured_force(task.plant, task.start_qpos), 0.0, atol=1e-4)


def test_a_preloaded_spring_pulls_its_preload_at_the_start_and_matches_a_stiffer_one_at_the_circle():
    """preload p: MuJoCo's tendon pulls p N towards the anchor at the start (a negative p pushes), p + k·stretch
    above it; (150 N/m, 0) and (450 N/m, −45 N) pull the same 22.5 N at the pull height (issue 29's context pair)."""
    from sims.tasks.springs import SpringConfig, SpringTask

    soft, stiff = (SpringTask(SpringConfig(stiffness=k, preload=p)) for k, p in ((150.0, 0.0), (450.0, -45.0)))
    np.testing.assert_allclose(measured_force(stiff.plant, stiff.start_qpos), [0.0, 0.0, 45.0], atol=1e-3)
    top = np.array([0.0, 0.0, soft.config.pull_height])
    for task in (soft, stiff):
        np.testing.assert_allclose(measured_force(task.plant, top), [0.0, 0.0, -22.5], rtol=1e-4, atol=1e-3)
        np.testing.assert_allclose(task.spring_force(top), measured_force(task.plant, top), rtol=1e-4, atol=1e-3)
    with pytest.raises(ValueError, match="rest length <= 0"):
        SpringConfig(stiffness=150.0, preload=40.0)  # 40 / 150 m is more than the 0.25 m start length


def test_nonlinear_spring_is_three_springs_at_angles(nonlinear_spring):
    cfg = nonlinear_spring.config
    anchors, ks, l0 = cfg.anchors(), cfg.spring_constants(), cfg.rest_lengths()
    assert len(set(ks)) == 3 and np.allclose(np.linalg.norm(anchors[:, :2], axis=1), cfg.anchor_radius)
    x = np.array([0.05, 0.02, 0.37])
    want = sum(-k * (np.linalg.norm(x - a) - l) * (x - a) / np.linalg.norm(x - a) for a, k, l in zip(anchors, ks, l0))
    np.testing.assert_allclose(measured_force(nonlinear_spring.plant, x), want, rtol=1e-4, atol=1e-4)
    # non-linear: the same displacement in opposite directions gives forces of different size
    up, side_a, side_b = (nonlinear_spring.spring_force(cfg.start() + d) for d in ([0, 0, 0.1], [0.1, 0, 0], [-0.1, 0, 0]))
    assert abs(np.linalg.norm(side_a) - np.linalg.norm(side_b)) > 0.5


def test_spring_forces_stay_under_50_N_along_the_reference(linear_spring, nonlinear_spring):
    t = jnp.linspace(0.0, 6.0, 601)
    for task in (linear_spring, nonlinear_spring):
        xs = np.asarray(jax.vmap(lambda tt: task.reference(tt)[0])(t))
        peak = max(np.linalg.norm(task.spring_force(x)) for x in xs)
        assert 10.0 < peak < 50.0, (task.name, peak)


def test_references_start_at_rest_at_the_start_point_and_velocity_is_the_derivative(linear_spring):
    task = linear_spring
    x0, v0 = task.reference(0.0)
    np.testing.assert_allclose(np.asarray(x0), task.config.start(), atol=1e-6)
    np.testing.assert_allclose(np.asarray(v0), 0.0, atol=1e-6)
    for t in (0.4, 1.7, 3.3):
        h = 1e-3
        fd = (np.asarray(task.reference(t + h)[0], np.float64) - np.asarray(task.reference(t - h)[0], np.float64)) / (2 * h)
        np.testing.assert_allclose(np.asarray(task.reference(t)[1]), fd, atol=2e-3)


# ----------------------------------------------------------------------------------------------
# Polishing: one contact pair, friction μ·N against the motion
# ----------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def boards():
    return PolishingTask(PolishingConfig(surface=1)), PolishingTask(PolishingConfig(surface=2))


def test_scene_has_only_the_sponge_board_contact(boards):
    for task in boards:
        m = task.plant.mj_model
        assert m.npair == 1 and task.plant.has_constraints
        assert np.all(m.geom_contype == 0) and np.all(m.geom_conaffinity == 0)


@pytest.fixture(scope="module")
def slide_on_board():
    """Press the sponge down with 10 N and drag it along +x at ~5 cm/s; return (f_int, vx) at the end.

    One compiled scan serves both surfaces: the MJX model (which holds the pair's friction) is an argument.
    """

    def run(plant, model):
        p = dataclasses.replace(plant, model=model)

        def step(d, _):
            d, s = ee_mod.sense(p, d)
            fx = 200.0 * (0.05 - s.xdot[0]) + 3.0 * (s.x[0] < 1.0)  # velocity servo along +x
            u = jnp.array([fx, -40.0 * s.xdot[1], -10.0])
            d, f_int = ee_mod.advance(p, d, s, ee_mod.task_torque(p, d, s, u), jnp.zeros(p.nv))
            return d, (f_int, s.xdot[0])

        d0 = ee_mod.init_data(p, jnp.asarray(plant.mj_model.qpos0) + jnp.array([0.0, 0.0, 0.03]))
        _, (f, v) = jax.lax.scan(step, d0, None, length=300)
        return f[-50:].mean(0), v[-50:].mean()

    return jax.jit(run, static_argnums=0)


def test_friction_opposes_motion_with_mu_times_normal_force(boards, slide_on_board):
    # both scenes have the same structure: compile once with the first plant, pass each model in
    plant = boards[0].plant
    for task in boards:
        f, vx = slide_on_board(plant, task.plant.model)
        mu = task.config.friction
        assert float(vx) > 0.03
        np.testing.assert_allclose(float(f[2]), 10.0, rtol=0.02)  # the board carries the 10 N push
        np.testing.assert_allclose(float(f[0]), -mu * float(f[2]), rtol=0.05)  # friction against +x
        assert abs(float(f[1])) < 0.05 * mu * 10.0


@pytest.fixture(scope="module")
def polishing_trial(boards):
    task = boards[0]
    cfg = imp.ImpedanceConfig(stiffness="free", use_model=False, learn=False, force_axes=task.force_axes,
                              target_force=task.target_force, sensor_noise=0.5)
    fn = imp.batch_trials(imp.make_trial(task, cfg, 600, record_every=2))
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    offs = jnp.array([[0.004, -0.003, 0.0], [-0.002, 0.005, 0.0]])
    return cfg, fn(cfg.params()._replace(k_free=jnp.float32(1000.0)), keys, offs)


def test_hybrid_controller_holds_the_normal_force_while_tracking_in_plane(polishing_trial):
    cfg, (metrics, log, _) = polishing_trial
    fz = np.asarray(log.force[:, 100:, 2])  # after 0.4 s
    np.testing.assert_allclose(fz.mean(), 10.0, atol=0.3)
    assert np.abs(fz - 10.0).max() < 3.0
    rms = np.asarray(metrics.rms_error)
    assert np.all(rms[:, :2] < 0.01) and np.all(rms[:, 2] < 1e-9)  # z is not a motion axis
    # friction opposes the sliding direction in the board plane (model-free, so measured forces only)
    v = np.diff(np.asarray(log.x[:, :, :2]), axis=1)
    f = np.asarray(log.force[:, 1:, :2])
    fast = np.linalg.norm(v, axis=-1) > 1e-4
    assert np.mean(np.sum(v * f, axis=-1)[fast] < 0) > 0.9


# ----------------------------------------------------------------------------------------------
# Porridge: velocity- and time-dependent damping through qfrc_applied
# ----------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def porridge():
    return PorridgeTask(PorridgeConfig(damping_init=2.0, damping_max=60.0, speed_threshold=0.1, thickening_length=0.4))


def _stir(task, speed, steps):
    v = jnp.array([0.0, speed, 0.0])

    def body(env, _):
        f, env = task.resistance(env, v)
        return env, (f, env.damping)

    return jax.lax.scan(body, task.env_init(), None, length=steps)[1]


def test_porridge_resistance_is_viscous_in_the_stirring_plane(porridge):
    env = porridge.env_init()
    f, _ = porridge.resistance(env, jnp.array([0.3, -0.2, 0.1]))
    np.testing.assert_allclose(np.asarray(f), [0.0, 0.4, -0.2], rtol=1e-5)  # −c v in Y–Z, c = 2


def test_porridge_damping_grows_with_speed_above_threshold_and_with_time_up_to_max(porridge):
    _, c_slow = _stir(porridge, 0.08, 500)  # below the threshold: never thickens
    np.testing.assert_allclose(np.asarray(c_slow), 2.0, atol=1e-6)
    _, c_mid = _stir(porridge, 0.2, 500)
    _, c_fast = _stir(porridge, 0.4, 500)
    c_mid, c_fast = np.asarray(c_mid), np.asarray(c_fast)
    assert np.all(np.diff(c_mid) >= 0) and c_mid[-1] > c_mid[0]  # grows with time
    assert c_fast[-1] > c_mid[-1]  # faster stirring thickens it faster
    # closed form after 1 s at 0.4 m/s: s = 0.3 m, c = 2 + 58 (1 − e^{−0.3/0.4})
    np.testing.assert_allclose(c_fast[-1], 2.0 + 58.0 * (1 - np.exp(-0.75)), rtol=1e-3)
    _, c_long = _stir(porridge, 0.5, 20000)
    assert np.all(np.asarray(c_long) <= 60.0) and abs(float(c_long[-1]) - 60.0) < 0.01


def test_porridge_force_reaches_the_robot_through_mjx(porridge):
    env = porridge.env_init()._replace(damping=jnp.float32(30.0))
    xdot = np.array([0.0, 0.2, -0.1])
    f_env, _ = porridge.resistance(env, jnp.asarray(xdot, jnp.float32))
    f = measured_force(porridge.plant, porridge.start_qpos, qvel=xdot, f_env=f_env)
    np.testing.assert_allclose(f, [0.0, -6.0, 3.0], rtol=1e-4, atol=1e-5)


def test_bad_task_settings_are_rejected():
    with pytest.raises(ValueError, match="kind must be one of"):
        SpringConfig(kind="coil")
    with pytest.raises(ValueError, match="surface must be 1 or 2"):
        PolishingConfig(surface=3)
    with pytest.raises(ValueError, match="damping_init <= damping_max"):
        PorridgeConfig(damping_init=80.0, damping_max=60.0)
