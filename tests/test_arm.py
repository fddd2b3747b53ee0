"""The 7-DoF arm and the task-space law of Appendix A, against native MuJoCo and physical facts."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from sims import ee as ee_mod
from sims.tasks.common import build_plant

START = np.array([0.0, 0.0, 0.3])


@pytest.fixture(scope="module")
def arm():
    plant, q0, offset_map = build_plant(ee_mod.ee_spec("arm7"), ee_mod.EEConfig(kind="arm7"), START)
    return plant, q0, offset_map


def test_arm_model_is_a_7_dof_torque_controlled_chain_without_constraints(arm):
    plant, _, _ = arm
    m = plant.mj_model
    assert (m.nq, m.nv, m.nu) == (7, 7, 7)
    assert np.all(m.jnt_type == mujoco.mjtJoint.mjJNT_HINGE) and not np.any(m.jnt_limited)
    assert np.all(m.actuator_gainprm[:, 0] == 1.0) and not plant.has_constraints
    assert 15.0 < m.body_subtreemass[1] - 10.0 < 25.0  # links of a Sawyer-sized arm, pedestal aside


def test_inverse_kinematics_reaches_and_refuses(arm):
    plant, q0, _ = arm
    d = mujoco.MjData(plant.mj_model)
    d.qpos[:] = q0
    mujoco.mj_kinematics(plant.mj_model, d)
    np.testing.assert_allclose(d.site_xpos[plant.site_id], START, atol=1e-5)
    with pytest.raises(ValueError, match="out of the arm's reach"):
        ee_mod.inverse_kinematics(plant, np.array([2.5, 0.0, 0.3]))


@pytest.fixture(scope="module")
def sensed():
    """The arm with a tendon spring on its tool, sensed (and stepped) once by MJX at a moving posture."""
    from sims.tasks.springs import SpringConfig, SpringTask

    task = SpringTask(SpringConfig(kind="linear", stiffness=150.0, ee=ee_mod.EEConfig(kind="arm7")))
    plant = task.plant
    q = task.start_qpos + task.offset_map @ np.array([0.03, -0.02, 0.05])
    qvel = np.array([0.1, -0.2, 0.3, 0.1, -0.1, 0.2, 0.05])

    @jax.jit
    def f(qpos, qvel):
        d, s = ee_mod.sense(plant, ee_mod.init_data(plant, qpos).replace(qvel=qvel))
        _, f_int = ee_mod.advance(plant, d, s, jnp.zeros(plant.nv), jnp.zeros(plant.nv))
        return d, s, f_int

    d, s, f_int = f(jnp.asarray(q, jnp.float32), jnp.asarray(qvel, jnp.float32))
    return task, q, qvel, d, s, f_int


def test_operational_space_inertia_matches_native_mujoco(sensed):
    task, q0, qvel, _, s, _ = sensed
    plant = task.plant
    m = plant.mj_model
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:] = q0, qvel
    mujoco.mj_forward(m, d)
    jac = np.zeros((3, m.nv))
    mujoco.mj_jacSite(m, d, jac, None, plant.site_id)
    mass = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, mass)
    lam = np.linalg.inv(jac @ np.linalg.solve(mass, jac.T))
    np.testing.assert_allclose(np.asarray(s.jac), jac, atol=1e-5)
    np.testing.assert_allclose(np.asarray(s.lam), lam, rtol=2e-3, atol=2e-3)
    np.testing.assert_allclose(np.asarray(s.xdot), jac @ qvel, atol=1e-5)
    np.testing.assert_allclose(np.asarray(s.x), d.site_xpos[plant.site_id], atol=1e-5)


def test_null_space_torque_does_not_accelerate_the_end_effector(sensed):
    task, _, _, d, s, _ = sensed
    plant = task.plant
    # with F = 0 the law's torque is bias + N τ0; the task-space acceleration of N τ0 is J M⁻¹ N τ0 = 0
    tau = ee_mod.task_torque(plant, d, s, jnp.zeros(3)) - d.qfrc_bias
    m_full = np.asarray(jax.jit(lambda dd: mjx.full_m(plant.model, dd))(d))
    acc = np.asarray(s.jac) @ np.linalg.solve(m_full, np.asarray(tau))
    assert np.linalg.norm(np.asarray(tau)) > 0.1  # the posture term is active ...
    np.testing.assert_allclose(acc, 0.0, atol=1e-3)  # ... but invisible at the end-effector


@pytest.fixture(scope="module")
def reach(arm):
    """Task-space PD (K = 300 N/m, critical damping from Λ) to a target 12 cm away, 1.5 s of MJX."""
    plant, q0, _ = arm
    target = jnp.asarray(START + np.array([0.08, -0.06, 0.06]), jnp.float32)

    def step(d, _):
        d, s = ee_mod.sense(plant, d)
        k = 300.0
        force = k * (target - s.x) - 2.0 * jnp.sqrt(k * jnp.diagonal(s.lam)) * s.xdot
        d, _ = ee_mod.advance(plant, d, s, ee_mod.task_torque(plant, d, s, force), jnp.zeros(plant.nv))
        return d, s.x

    run = jax.jit(lambda d: jax.lax.scan(step, d, None, length=750)[1])
    xs = run(ee_mod.init_data(plant, jnp.asarray(q0, jnp.float32)))
    return np.asarray(target), np.asarray(xs)


def test_operational_space_controller_tracks_a_free_space_target(reach):
    target, xs = reach
    err = np.linalg.norm(xs - target, axis=1)
    assert err[0] > 0.1
    assert err[-1] < 2e-3  # gravity and Coriolis compensated: no steady-state error
    # critically damped in every direction: the approach never overshoots by more than 5 % of the step
    proj = (xs - xs[0]) @ (target - xs[0]) / np.linalg.norm(target - xs[0]) ** 2
    assert proj.max() < 1.05


def test_spring_force_on_the_arm_is_measured_in_task_space(sensed):
    """A tendon spring on the arm's tool: J̄ᵀ of MJX's joint forces gives back −k(L − L0)û."""
    task, _, _, _, s, f_int = sensed
    np.testing.assert_allclose(np.asarray(f_int), task.spring_force(np.asarray(s.x)), rtol=1e-3, atol=1e-3)
    assert np.linalg.norm(np.asarray(f_int)) > 5.0
