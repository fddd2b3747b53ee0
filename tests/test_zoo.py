"""The model zoo (`sims.zoo`): each system's data have its documented shapes, avoid its lesion, and come from
the real MuJoCo model.

Sizes are small and shared (16 + 8 transitions, 24 trajectories of 3 steps), so the push world compiles its
batched step once (push_raw and push_encoded share the world and the batch shape) and the MJCF worlds step
natively on the CPU.
"""

import functools
import math

import jax
import mujoco
import numpy as np
import pytest

from sims import zoo
from sims.mjx_world import MJXWorld
from sims.push import Circle, PushEncoding, PushWorld

N_TRAIN, N_TEST, N_PROBE, HORIZON = 16, 8, 12, 3
DIMS = {  # (state_dim, action_dim)
    "pendulum": (2, 1), "acrobot": (4, 1), "two_link": (4, 2), "three_link": (6, 3),
    "push_raw": (3, 1), "push_encoded": (3, 1), "chain": (10, 5),
}
ANGLE_DIMS = {"pendulum": (0,), "acrobot": (0, 1), "two_link": (), "push_raw": (2,), "push_encoded": (2,)}


@functools.lru_cache(maxsize=None)
def draws(name):
    """(train, test, probes, rollout) of one system, drawn once for the whole file."""
    s = zoo.system(name)
    train, test = zoo.zoo_data(s, jax.random.key(0), N_TRAIN, N_TEST)
    probes = zoo.lesion_probes(s, jax.random.key(1), N_PROBE)
    rollout = zoo.rollout_data(s, jax.random.key(2), N_TRAIN + N_TEST, HORIZON)  # collect's batch: no new compile
    return train, test, probes, rollout


def test_systems_are_the_seven_of_the_benchmark():
    assert zoo.SYSTEMS == ("pendulum", "acrobot", "two_link", "three_link", "push_raw", "push_encoded", "chain")
    assert set(DIMS) == set(zoo.SYSTEMS)


@pytest.mark.parametrize("name", zoo.SYSTEMS)
def test_data_have_the_documented_shapes_and_are_finite(name):
    s = zoo.system(name)
    dx, du = DIMS[name]
    assert (s.state_dim, s.action_dim) == (dx, du) and len(s.state_lo) == len(s.state_hi) == dx
    train, test, (x_in, u_in, x_out, u_out), (xs, us) = draws(name)
    for data, n in ((train, N_TRAIN), (test, N_TEST)):
        assert (data.x.shape, data.u.shape, data.x_next.shape) == ((n, dx), (n, du), (n, dx))
    assert x_in.shape == x_out.shape == (N_PROBE, dx) and u_in.shape == u_out.shape == (N_PROBE, du)
    assert xs.shape == (N_TRAIN + N_TEST, HORIZON + 1, dx) and us.shape == (N_TRAIN + N_TEST, HORIZON, du)
    for a in (*train, *test, x_in, u_in, x_out, u_out, xs, us):
        assert a.dtype == np.float32 and np.all(np.isfinite(np.asarray(a)))
    lo, hi = s.u_bounds
    assert np.all((np.asarray(train.u) >= lo) & (np.asarray(train.u) <= hi))
    assert np.all((np.asarray(us) >= lo) & (np.asarray(us) <= hi))
    assert np.max(np.abs(np.asarray(train.x_next - train.x))) > 1e-3  # the world moved


@pytest.mark.parametrize("name", zoo.SYSTEMS)
def test_train_and_test_avoid_the_lesion_and_probes_lie_on_their_side_of_it(name):
    s = zoo.system(name)
    train, test, (x_in, _, x_out, _), (xs, _) = draws(name)
    for x in (train.x, test.x, x_out, xs[:, 0]):
        assert not np.any(np.asarray(s.in_lesion(x)))
        assert np.all((np.asarray(x) >= np.asarray(s.state_lo) - 1e-6) & (np.asarray(x) <= np.asarray(s.state_hi) + 1e-6))
    assert np.all(np.asarray(s.in_lesion(x_in)))
    assert np.all((np.asarray(x_in) >= np.asarray(s.state_lo) - 1e-6) & (np.asarray(x_in) <= np.asarray(s.state_hi) + 1e-6))


def mj_step_held(world, x, u):
    """The oracle: one state x (nq + nv,) stepped by native `mujoco.mj_step`, ctrl u held `substeps` steps."""
    m = world.mj_model
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:], d.ctrl[:] = x[: m.nq], x[m.nq :], u
    for _ in range(world.substeps):
        mujoco.mj_step(m, d)
    return np.concatenate([d.qpos, d.qvel])


def test_rollout_steps_are_native_mujoco_steps_of_the_same_model():
    world = zoo.system("acrobot").world
    xs, us = (np.asarray(a, np.float64) for a in draws("acrobot")[3])
    for i in range(4):
        for t in range(HORIZON):
            np.testing.assert_allclose(xs[i, t + 1], mj_step_held(world, xs[i, t], us[i, t]), rtol=1e-5, atol=1e-5)
    assert np.max(np.abs(xs[:, -1] - xs[:, 0])) > 0.05  # it moved


def test_pendulum_step_from_rest_at_horizontal_matches_native_mj_step_and_gravity():
    s = zoo.system("pendulum")
    world = s.world
    got = np.asarray(world.step(np.array([math.pi / 2, 0.0], np.float32), np.zeros(1, np.float32)))
    np.testing.assert_allclose(got, mj_step_held(world, np.array([math.pi / 2, 0.0]), np.zeros(1)), rtol=1e-5, atol=1e-6)
    m = world.mj_model
    # gravity's torque m g l_c over the inertia about the hinge, held for dt: q̇ ≈ −m g l_c dt / I (damping, cos q: < 5 %)
    d = mujoco.MjData(m)
    d.qpos[:] = math.pi / 2
    mujoco.mj_forward(m, d)
    inertia = np.zeros((1, 1))
    mujoco.mj_fullM(m, d, inertia)
    pole = m.body("pole")
    torque = pole.mass[0] * 9.81 * abs(pole.ipos[2])
    assert got[1] == pytest.approx(-torque * world.dt / inertia[0, 0], rel=0.05)
    assert got[0] < math.pi / 2  # it falls back towards hanging


def test_pendulum_torque_cannot_hold_it_horizontal():
    m = zoo.system("pendulum").world.mj_model
    pole = m.body("pole")
    assert m.actuator_ctrlrange[0, 1] < 0.5 * pole.mass[0] * 9.81 * abs(pole.ipos[2])


def test_acrobot_has_one_actuator_on_its_second_joint():
    m = zoo.system("acrobot").world.mj_model
    assert (m.njnt, m.nu) == (2, 1)
    assert m.actuator_trntype[0] == mujoco.mjtTrn.mjTRN_JOINT and m.actuator_trnid[0, 0] == m.joint("elbow").id == 1


def test_chain_and_three_link_have_10_and_6_dimensional_states_one_motor_a_joint():
    chain, arm = zoo.system("chain").world, zoo.system("three_link").world
    assert (chain.state_dim, chain.action_dim) == (10, 5) and (arm.state_dim, arm.action_dim) == (6, 3)


def test_mjcf_systems_have_no_constraint_rows_and_steps_in_the_benchmark_range():
    for name in ("pendulum", "acrobot", "two_link", "three_link", "chain"):
        s = zoo.system(name)
        assert isinstance(s.world, MJXWorld) and s.world.constraint_rows == 0, name
        assert 0.05 - 1e-9 <= s.dt <= 0.1 + 1e-9, name


def test_three_link_tip_is_the_mujoco_end_effector_site():
    world = zoo.system("three_link").world
    q = np.array([[0.3, -1.1, 2.0], [-2.5, 0.7, -0.4]])
    m, d = world.mj_model, mujoco.MjData(world.mj_model)
    for qi in q:
        d.qpos[:] = qi
        mujoco.mj_forward(m, d)
        np.testing.assert_allclose(zoo.three_link_tip(qi.astype(np.float32)), d.site("ee_site").xpos[:2], atol=1e-6)


def test_two_link_and_push_carry_the_readme_lesions_and_push_encoded_the_encoding():
    arm = zoo.system("two_link")
    assert arm.lesion == Circle((0.6, 0.0), 0.3) and arm.state_hi == (3.14, 3.14, 1.2, 1.2) and arm.angle_dims == ()
    raw, enc = zoo.system("push_raw"), zoo.system("push_encoded")
    assert isinstance(raw.world, PushWorld) and raw.world is enc.world
    assert raw.lesion == enc.lesion == Circle((5.0, 5.0), 1.5)
    assert raw.encoding is None and isinstance(enc.encoding, PushEncoding)
    for name, dims in ANGLE_DIMS.items():
        assert zoo.system(name).angle_dims == dims
    for a, b in zip(draws("push_raw")[0], draws("push_encoded")[0]):  # the same key, the same data
        np.testing.assert_array_equal(a, b)


def test_bad_input_is_refused_with_a_message():
    with pytest.raises(ValueError, match="pendulum, acrobot, two_link, three_link, push_raw, push_encoded, chain"):
        zoo.system("cartpole")
    with pytest.raises(ValueError, match="unknown zoo system"):
        zoo.system(["pendulum"])
    s = zoo.system("pendulum")
    with pytest.raises(ValueError, match="n_train must be an int > 0"):
        zoo.zoo_data(s, jax.random.key(0), 0, 8)
    with pytest.raises(ValueError, match="n_test must be an int > 0"):
        zoo.zoo_data(s, jax.random.key(0), 8, True)
    with pytest.raises(ValueError, match="n must be an int > 0"):
        zoo.lesion_probes(s, jax.random.key(0), -1)
    with pytest.raises(ValueError, match="horizon must be an int > 0"):
        zoo.rollout_data(s, jax.random.key(0), 4, 0)
    with pytest.raises(ValueError, match="ZooSystem"):
        zoo.zoo_data("pendulum", jax.random.key(0), 8, 8)
    with pytest.raises(ValueError, match="backend"):
        zoo.zoo_data(s, jax.random.key(0), 8, 8, backend="gpu")
