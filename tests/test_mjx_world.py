"""MJXWorld against native MuJoCo on the same MJCF, its forward model, random transitions, and the two-link arm.

Compiled functions are shared through module-scoped fixtures; batches are 8 items, so each world compiles
its `vmap(step)` once.
"""

import mujoco
import numpy as np
import pytest
import jax
import jax.numpy as jnp

from dynamics.protocol import Prediction
from sims.mjx_world import MJXWorld, collect, load_mj_model, native_step
from sims.push import Circle
from sims import two_link
from sims.two_link import HAZARD, end_effector, in_hazard, inverse_kinematics, sample_states, two_link_world

# A damped pendulum swinging about y under gravity, with an unlimited torque motor.
PENDULUM_XML = """
<mujoco model="pendulum">
  <option timestep="0.005"/>
  <worldbody>
    <body name="pole" pos="0 0 1">
      <joint name="hinge" type="hinge" axis="0 1 0" damping="0.05"/>
      <geom type="capsule" fromto="0 0 0 0 0 -0.6" size="0.02" mass="0.3"/>
    </body>
  </worldbody>
  <actuator><motor joint="hinge" gear="1"/></actuator>
</mujoco>
"""
N = 8  # batch size of every vmapped call (one compile per world)


@pytest.fixture(scope="module")
def arm():
    return two_link_world(substeps=10)


@pytest.fixture(scope="module")
def pendulum():
    return MJXWorld(PENDULUM_XML, substeps=7)


def mj_step_loop(world: MJXWorld, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The oracle: a fresh MjData per item, qpos/qvel set, ctrl held for `substeps` calls of mujoco.mj_step."""
    m = world.mj_model
    out = []
    for xi, ui in zip(np.asarray(x, np.float64), np.asarray(u, np.float64)):
        d = mujoco.MjData(m)
        d.qpos[:], d.qvel[:], d.ctrl[:] = xi[: m.nq], xi[m.nq :], ui
        for _ in range(world.substeps):
            mujoco.mj_step(m, d)
        out.append(np.concatenate([d.qpos, d.qvel]))
    return np.array(out)


def arm_batch(seed=0):
    key = jax.random.PRNGKey(seed)
    x = sample_states(key, N)
    u = jax.random.uniform(jax.random.fold_in(key, 1), (N, 2), jnp.float32, -5.0, 5.0)  # beyond ±3: clamped
    return x, u


def pendulum_batch(seed=0):
    rng = np.random.default_rng(seed)
    x = rng.uniform([-np.pi, -3.0], [np.pi, 3.0], (N, 2)).astype(np.float32)
    u = rng.uniform(-1.0, 1.0, (N, 1)).astype(np.float32)
    return jnp.asarray(x), jnp.asarray(u)


# -- the world against native MuJoCo --------------------------------------------------------------


@pytest.mark.parametrize("name", ["arm", "pendulum"])
def test_step_equals_native_mj_step_loop(name, request):
    world = request.getfixturevalue(name)
    x, u = arm_batch() if name == "arm" else pendulum_batch()
    expected = mj_step_loop(world, x, u)
    got = np.asarray(world.batched_step()(x, u))
    assert got.shape == (N, world.state_dim) and got.dtype == np.float32
    np.testing.assert_allclose(got, expected, rtol=1e-4, atol=1e-5)
    assert np.max(np.abs(got - np.asarray(x))) > 1e-2  # it moved
    np.testing.assert_allclose(native_step(world, x, u), expected, rtol=1e-6, atol=1e-6)


def test_vmapped_step_equals_per_item_step_and_trajectory_ends_there(pendulum):
    x, u = pendulum_batch(1)
    batched = np.asarray(pendulum.batched_step()(x, u))
    step = jax.jit(pendulum.step)
    per_item = np.stack([np.asarray(step(xi, ui)) for xi, ui in zip(x[:3], u[:3])])
    np.testing.assert_allclose(per_item, batched[:3], rtol=1e-6, atol=1e-6)
    traj = np.asarray(jax.jit(pendulum.trajectory)(x[0], u[0]))
    assert traj.shape == (pendulum.substeps, 2)
    np.testing.assert_allclose(traj[-1], batched[0], rtol=1e-6, atol=1e-6)


def test_forward_model_is_the_step_with_zero_variance_over_leading_axes(pendulum):
    x, u = pendulum_batch(2)
    pred = pendulum.forward_model()(x.reshape(2, 4, 2), u[:4])  # u broadcast over the leading 2
    assert isinstance(pred, Prediction) and pred.mean.shape == (2, 4, 2)
    np.testing.assert_allclose(pred.mean[1], mj_step_loop(pendulum, x[4:], u[:4]), rtol=1e-4, atol=1e-5)
    assert np.all(np.asarray(pred.var) == 0) and np.all(np.asarray(pred.epistemic) == 0)


def test_dims_and_bounds_come_from_the_model(arm, pendulum):
    assert (arm.state_dim, arm.action_dim, arm.nq, arm.nv) == (4, 2, 2, 2)
    np.testing.assert_array_equal(arm.u_min, [-3, -3])
    np.testing.assert_array_equal(arm.u_max, [3, 3])
    assert arm.ctrl_limited and arm.dt == pytest.approx(0.1) and arm.constraint_rows == 0
    assert (pendulum.state_dim, pendulum.action_dim) == (2, 1)
    assert np.isneginf(pendulum.u_min[0]) and np.isposinf(pendulum.u_max[0]) and not pendulum.ctrl_limited


def test_loads_xml_path_spec_and_model_alike(pendulum, tmp_path):
    path = tmp_path / "p.xml"
    path.write_text(PENDULUM_XML)
    for src in (path, str(path), mujoco.MjSpec.from_string(PENDULUM_XML), mujoco.MjModel.from_xml_string(PENDULUM_XML)):
        m = load_mj_model(src)
        assert (m.nq, m.nv, m.nu) == (1, 1, 1) and m.opt.timestep == pytest.approx(0.005)


# -- random transitions ---------------------------------------------------------------------------


def test_collect_gives_finite_data_in_bounds_outside_lesions(arm):
    lesion = Circle((0.6, 0.0), 0.3)
    data = collect(arm, jax.random.PRNGKey(3), 64, sampler=sample_states, lesions=(lesion,), lesion_features=end_effector)
    assert data.x.shape == (64, 4) and data.u.shape == (64, 2) and data.x_next.shape == (64, 4)
    assert all(a.dtype == jnp.float32 and np.all(np.isfinite(a)) for a in data)
    assert not np.any(np.asarray(lesion.contains(end_effector(data.x))))
    assert np.all(np.abs(data.u) <= 3.0) and np.std(data.u) > 1.0
    np.testing.assert_allclose(data.x_next, mj_step_loop(arm, data.x, data.u), rtol=1e-4, atol=1e-5)
    again = collect(arm, jax.random.PRNGKey(3), 64, sampler=sample_states, lesions=(lesion,), lesion_features=end_effector)
    np.testing.assert_array_equal(again.x, data.x)


def test_collect_mjx_backend_agrees_with_native(arm):
    kw = dict(sampler=sample_states, lesions=lambda x: in_hazard(x))
    native = collect(arm, jax.random.PRNGKey(4), N, backend="native", **kw)
    via_mjx = collect(arm, jax.random.PRNGKey(4), N, backend="mjx", **kw)
    np.testing.assert_array_equal(native.x, via_mjx.x)
    np.testing.assert_allclose(via_mjx.x_next, native.x_next, rtol=1e-4, atol=1e-5)
    assert not np.any(np.asarray(in_hazard(native.x)))


def test_collect_box_bounds_callable_lesion_and_u_bounds(pendulum):
    data = collect(pendulum, jax.random.PRNGKey(5), 40, bounds=([-1.0, -2.0], [1.0, 2.0]), u_bounds=(-0.5, 0.5),
                   lesions=lambda x: x[:, 0] > 0.0)
    x = np.asarray(data.x)
    assert np.all((x[:, 0] >= -1) & (x[:, 0] <= 0)) and np.all(np.abs(x[:, 1]) <= 2)
    assert np.all(np.abs(data.u) <= 0.5)
    with pytest.raises(ValueError, match="u_bounds"):
        collect(pendulum, jax.random.PRNGKey(5), 4, bounds=(-1.0, 1.0))  # the motor has no ctrlrange


# -- bad input ------------------------------------------------------------------------------------


def test_bad_input_is_refused_with_a_message(arm, pendulum):
    with pytest.raises(ValueError, match=r"x must be one state qpos ‖ qvel of shape \(4,\)"):
        arm.step(jnp.zeros(3), jnp.zeros(2))
    with pytest.raises(ValueError, match=r"u must be one control of shape \(2,\)"):
        arm.step(jnp.zeros(4), jnp.zeros((1, 2)))
    with pytest.raises(ValueError, match="x must be finite"):
        arm.step(jnp.array([0.0, jnp.nan, 0.0, 0.0]), jnp.zeros(2))
    with pytest.raises(ValueError, match="u must be finite"):
        arm.batched_step()(jnp.zeros((N, 4)), jnp.full((N, 2), jnp.inf))
    with pytest.raises(ValueError, match=r"x must have shape \(\.\.\., 4\)"):
        arm.forward_model()(jnp.zeros((2, 5)), jnp.zeros((2, 2)))
    with pytest.raises(ValueError, match="MJCF does not compile: .*"):
        MJXWorld("<mujoco><worldbody><body><joint type='hinge'/></body></worldbody></mujoco")
    with pytest.raises(ValueError, match="neither XML .* nor an existing file"):
        MJXWorld("no/such/model.xml")
    with pytest.raises(ValueError, match="substeps must be an int > 0, got 0"):
        MJXWorld(PENDULUM_XML, substeps=0)
    with pytest.raises(ValueError, match="activation states"):
        MJXWorld(PENDULUM_XML.replace('<motor joint="hinge" gear="1"/>', '<position joint="hinge" kp="1" timeconst="0.1"/>'))
    with pytest.raises(ValueError, match="exactly one of sampler"):
        collect(arm, jax.random.PRNGKey(0), 4)
    with pytest.raises(ValueError, match="n must be an int > 0"):
        collect(arm, jax.random.PRNGKey(0), 0, sampler=sample_states)
    with pytest.raises(ValueError, match="lesions exclude every sampled state"):
        collect(arm, jax.random.PRNGKey(0), 4, sampler=sample_states, lesions=lambda x: np.ones(len(x), bool))


# -- the two-link arm -----------------------------------------------------------------------------


def test_end_effector_matches_mujoco_site_after_mj_forward(arm):
    m = arm.mj_model
    d = mujoco.MjData(m)
    site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "ee_site")
    qs = np.random.default_rng(6).uniform(-4, 4, (16, 2))
    expected = []
    for q in qs:
        d.qpos[:] = q
        mujoco.mj_forward(m, d)
        expected.append(d.site_xpos[site, :2].copy())
    np.testing.assert_allclose(end_effector(jnp.asarray(qs.reshape(4, 4, 2))).reshape(16, 2), expected, atol=1e-6)
    for elbow in (1.0, -1.0):  # inverse kinematics puts the end-effector back where it was
        np.testing.assert_allclose(end_effector(inverse_kinematics(jnp.asarray(expected), elbow)), expected, atol=1e-5)


def test_hazard_is_the_mjcf_hazard_site_and_lies_across_the_straight_path(arm):
    m = arm.mj_model
    site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "hazard")
    assert tuple(m.site_pos[site, :2]) == pytest.approx(HAZARD.center) and m.site_size[site, 0] == pytest.approx(HAZARD.radius)
    midpoint = (np.asarray(two_link.START_XY) + np.asarray(two_link.GOAL_XY)) / 2
    assert bool(HAZARD.contains(jnp.asarray(midpoint)))
    assert not bool(HAZARD.contains(jnp.asarray(two_link.START_XY))) and not bool(HAZARD.contains(jnp.asarray(two_link.GOAL_XY)))


def test_one_decision_moves_the_end_effector_5_to_15_cm_at_bounded_speed(arm):
    """Full torque held from rest: once up to speed, each 0.1 s decision moves the tip 5-15 cm, |q̇| < 1.2 rad/s."""
    signs = np.array([[1, 0], [0, 1], [1, 1], [1, -1]], np.float32)
    x = np.zeros((4, 4), np.float32)
    travel = []
    for _ in range(6):
        x_next = native_step(arm, x, 3.0 * signs)
        travel.append(np.linalg.norm(np.asarray(end_effector(x_next) - end_effector(x)), axis=-1))
        x = x_next
    travel = np.array(travel)
    assert np.all(travel[-1] >= 0.045) and np.all(travel.max(0) <= 0.15)
    assert np.max(np.abs(x[:, 2:])) < 1.2
