"""The F/T sensor model (sims.sensor) against its statistics: noise std, drift rate, quantisation, delay."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sims.sensor import MINI45_RESOLUTION, FTSensorConfig, quantise, sensor_init, sensor_step

DT = 0.002  # s, 500 Hz as the thesis's robot


def readings(config, forces, key, trials=1):
    """Readings (trials, T, 3) of the force sequence forces (T, 3), each trial with its own key."""

    def one(k):
        k0, ks = jax.random.split(k)
        state = sensor_init(config, k0, forces[0])

        def body(s, xs):
            f, kt = xs
            r, s = sensor_step(config, s, f, kt, DT)
            return s, (r, s.bias)

        return jax.lax.scan(body, state, (forces, jax.random.split(ks, forces.shape[0])))[1]

    return jax.jit(jax.vmap(one))(jax.random.split(key, trials))


def test_white_noise_has_the_configured_std_and_zero_mean():
    cfg = FTSensorConfig(noise_std=0.3, resolution=0.0, bias_walk=0.0, delay=0)
    f = jnp.tile(jnp.array([1.0, -2.0, 5.0]), (20000, 1))
    r, _ = readings(cfg, f, jax.random.key(0))
    err = np.asarray(r[0] - f)
    np.testing.assert_allclose(err.std(0), 0.3, rtol=0.03)
    np.testing.assert_allclose(err.mean(0), 0.0, atol=4 * 0.3 / np.sqrt(20000))


def test_bias_drifts_as_a_random_walk_of_the_configured_rate():
    beta, steps = 0.05, 500
    cfg = FTSensorConfig(noise_std=0.0, resolution=0.0, bias_walk=beta, delay=0)
    f = jnp.zeros((steps, 3))
    r, bias = readings(cfg, f, jax.random.key(1), trials=2000)
    end = np.asarray(bias[:, -1])  # b after `steps` steps: N(0, β² steps dt)
    np.testing.assert_allclose(end.std(0), beta * np.sqrt(steps * DT), rtol=0.06)
    # the reading carries the bias of its step: r_t = b_t
    np.testing.assert_allclose(np.asarray(r[:, 1:]), np.asarray(bias[:, :-1]), atol=1e-6)


def test_readings_are_quantised_to_the_resolution():
    q = MINI45_RESOLUTION
    assert float(quantise(jnp.float32(0.1), q)) == pytest.approx(0.125)
    cfg = FTSensorConfig(noise_std=0.2, resolution=q, bias_walk=0.0, delay=0)
    f = jnp.tile(jnp.array([0.33, -1.01, 7.77]), (4000, 1))
    r, _ = readings(cfg, f, jax.random.key(2))
    steps = np.asarray(r[0]) / q
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-4)
    # dithered by the noise, the quantised mean still tracks the force (error << q)
    np.testing.assert_allclose(np.asarray(r[0]).mean(0), np.asarray(f[0]), atol=0.02)


@pytest.mark.parametrize("delay", [1, 3])
def test_reading_is_the_force_delay_samples_before(delay):
    cfg = FTSensorConfig(noise_std=0.0, resolution=0.0, bias_walk=0.0, delay=delay)
    t = jnp.arange(50, dtype=jnp.float32)
    f = jnp.stack([jnp.sin(t), t, -t], -1)
    r, _ = readings(cfg, f, jax.random.key(3))
    r = np.asarray(r[0])
    np.testing.assert_array_equal(r[delay:], np.asarray(f[:-delay]))
    np.testing.assert_array_equal(r[:delay], np.broadcast_to(np.asarray(f[0]), (delay, 3)))  # starts at f0


def test_same_key_same_readings_and_defaults_are_noisy():
    f = jnp.ones((100, 3))
    a, _ = readings(FTSensorConfig(), f, jax.random.key(4))
    b, _ = readings(FTSensorConfig(), f, jax.random.key(4))
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert np.asarray(a).std() > 0.5 * MINI45_RESOLUTION


def test_bad_settings_are_refused():
    for kw in ({"noise_std": -1.0}, {"resolution": float("nan")}, {"bias_walk": float("inf")}):
        with pytest.raises(ValueError, match="finite number >= 0"):
            FTSensorConfig(**kw)
    with pytest.raises(ValueError, match="delay"):
        FTSensorConfig(delay=-1)
    with pytest.raises(ValueError, match="delay"):
        FTSensorConfig(delay=1.5)
