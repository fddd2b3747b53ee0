"""End-effectors for the impedance tasks, and the task-space law that drives them in MJX.

Two end-effectors, both shipped as MJCF in `sims/assets/` (nothing downloaded):

* ``"cartesian"`` (`cartesian_ee.xml`): a 1 kg mass on three world-aligned slide joints with one force
  actuator per axis. Its Jacobian is the identity and its mass matrix is ``m·I``, so the task-space law
  below reduces to ``ctrl = F + gravity compensation``. The fast default.
* ``"arm7"`` (`arm7.xml`): a redundant 7-DoF torque-controlled arm with Sawyer-like proportions, driven by
  the task-space law of the thesis's Appendix A for the 3-D position of site ``ee_site``:

      Λ = (J M⁻¹ Jᵀ)⁻¹,   J̄ᵀ = Λ J M⁻¹,   τ = Jᵀ F + h + (I − Jᵀ J̄ᵀ) τ₀,

  with ``M`` from `mjx.full_m`, ``J`` from `mjx.jac` at the site, ``h = qfrc_bias`` (Coriolis + gravity)
  and ``τ₀ = Kq (q_home − q) − Dq q̇`` a posture term in the dynamically consistent null space.
  Orientation is not controlled (the tasks' tools are spheres); the null-space term keeps the posture.

The physics step is split so that the controller sees the state it acts on: `sense` runs MJX's
position and velocity stages (kinematics, tendons, passive and bias forces, contacts), the controller
computes a task-space force, and `advance` runs actuation, acceleration, the constraint solver and the
Euler integrator — exactly `mjx.step`'s stages, without computing the position stage twice.
The interaction force returned by `advance` is what a wrist force sensor without noise reads during the
step: the environment's forces on the robot (tendon springs, contacts, applied task forces) mapped to
the task space by ``J̄ᵀ`` (exactly ``F_ext`` for forces applied at the site).

All functions that take an `mjx.Data` are pure, act on one world and are meant to be `vmap`ped.
Units: m, kg, s, N, N·m, rad.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from jax import Array

from dynamics.checks import check_choice
from sims._mjx import device, mjx
from sims.mjx_world import constraint_rows

ASSET_DIR = Path(__file__).resolve().parent / "assets"
EE_FILES = {"cartesian": "cartesian_ee.xml", "arm7": "arm7.xml"}
EE_BODY = "ee"
EE_SITE = "ee_site"

# Arm posture used as the initial guess of `inverse_kinematics`: elbow bent, tool pointing down, in front.
ARM_HOME_QPOS = np.array([0.0, 0.55, 0.0, 1.55, 0.0, 1.05, 0.0])


def ee_spec(kind: str) -> mujoco.MjSpec:
    """Load the MJCF of end-effector `kind` ("cartesian" | "arm7") as an editable `mujoco.MjSpec`."""
    check_choice("end-effector kind", kind, sorted(EE_FILES))
    return mujoco.MjSpec.from_file(str(ASSET_DIR / EE_FILES[kind]))


@dataclass(frozen=True)
class EEConfig:
    """Which end-effector and the arm's null-space posture gains.

    kind:              "cartesian" (point mass on 3 slides) or "arm7" (7-DoF arm).
    posture_stiffness: Kq of the null-space posture term, N·m/rad (arm only).
    posture_damping:   Dq of the null-space posture term, N·m·s/rad (arm only).
    timestep:          physics and control step, s (one control step per physics step).
    solver_iterations: constraint-solver iterations (only tasks with contact use the solver).
    """

    kind: str = "cartesian"
    posture_stiffness: float = 10.0
    posture_damping: float = 2.0
    timestep: float = 0.002
    solver_iterations: int = 4

    def __post_init__(self):
        check_choice("kind", self.kind, sorted(EE_FILES))
        if not self.timestep > 0:
            raise ValueError(f"timestep must be > 0, got {self.timestep}")
        if self.posture_stiffness < 0 or self.posture_damping < 0:
            raise ValueError(
                f"posture gains must be >= 0, got stiffness {self.posture_stiffness}, damping {self.posture_damping}"
            )
        if self.solver_iterations < 1:
            raise ValueError(f"solver_iterations must be >= 1, got {self.solver_iterations}")


class EEState(NamedTuple):
    """What the task-space controller reads from one world at one step.

    x:      (3,)    site position, m (world frame)
    xdot:   (3,)    site linear velocity, m/s
    jac:    (3, nv) translational site Jacobian
    lam:    (3, 3)  operational-space inertia Λ = (J M⁻¹ Jᵀ)⁻¹, kg
    jbar_t: (3, nv) dynamically consistent generalised inverse transpose J̄ᵀ = Λ J M⁻¹
    qpos:   (nq,)   joint positions
    qvel:   (nv,)   joint velocities
    """

    x: Array
    xdot: Array
    jac: Array
    lam: Array
    jbar_t: Array
    qpos: Array
    qvel: Array


@dataclass(frozen=True, eq=False)
class Plant:
    """A compiled scene with one end-effector: the MuJoCo model, its MJX copy and the ids the law needs.

    Build with `make_plant(spec, config)`. Hashable by identity, so it can be closed over by jitted code.
    """

    config: EEConfig
    mj_model: mujoco.MjModel
    model: mjx.Model
    site_id: int
    body_id: int
    has_constraints: bool
    home_qpos: np.ndarray = field(repr=False)

    @property
    def kind(self) -> str:
        return self.config.kind

    @property
    def nv(self) -> int:
        return int(self.mj_model.nv)

    @property
    def dt(self) -> float:
        return float(self.mj_model.opt.timestep)


def make_plant(spec: mujoco.MjSpec, config: EEConfig, home_qpos: np.ndarray | None = None) -> Plant:
    """Compile `spec` (an `ee_spec` with task elements added) into a `Plant`.

    home_qpos: (nq,) posture of the null-space term (arm); defaults to the model's qpos0 (cartesian)
               or `ARM_HOME_QPOS` (arm).
    """
    spec.option.timestep = config.timestep
    spec.option.iterations = config.solver_iterations
    spec.option.ls_iterations = max(4, config.solver_iterations)
    mj_model = spec.compile()
    site_id = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_SITE, EE_SITE)
    body_id = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_BODY, EE_BODY)
    if site_id < 0 or body_id < 0:
        raise ValueError(f"the scene must have body {EE_BODY!r} and site {EE_SITE!r}")
    if home_qpos is None:
        home_qpos = ARM_HOME_QPOS if config.kind == "arm7" else np.array(mj_model.qpos0)
    home_qpos = np.asarray(home_qpos, dtype=np.float64)
    if home_qpos.shape != (mj_model.nq,):
        raise ValueError(f"home_qpos must have shape ({mj_model.nq},), got {home_qpos.shape}")
    model = mjx.put_model(mj_model, device=device())
    # MJX allocates constraint rows statically (contact pairs, limits, friction loss); the solver runs only
    # when there are some, as in `mjx.forward`.
    has_constraints = constraint_rows(model) > 0
    return Plant(config, mj_model, model, site_id, body_id, has_constraints, home_qpos)


def init_data(plant: Plant, qpos: Array) -> mjx.Data:
    """A fresh `mjx.Data` at joint positions `qpos` (nq,), at rest."""
    d = mjx.make_data(plant.model)
    return d.replace(qpos=jnp.asarray(qpos, d.qpos.dtype))


def sense(plant: Plant, d: mjx.Data) -> tuple[mjx.Data, EEState]:
    """Run MJX's position and velocity stages at the current state and read the end-effector.

    Returns the updated data (kinematics, tendons, passive and bias forces, contacts) and an `EEState`.
    """
    d = mjx.fwd_position(plant.model, d)
    d = mjx.fwd_velocity(plant.model, d)
    x = d.site_xpos[plant.site_id]
    if plant.kind == "cartesian":
        nv = plant.nv
        jac = jnp.eye(3, nv, dtype=x.dtype)
        mass = plant.mj_model.body_subtreemass[plant.body_id]
        lam = jnp.eye(3, dtype=x.dtype) * mass
        jbar_t = jac  # Λ J M⁻¹ = m · I · (1/m)
    else:
        jacp, _ = mjx.jac(plant.model, d, x, jnp.asarray(plant.body_id))
        jac = jacp.T  # (3, nv)
        m_full = mjx.full_m(plant.model, d)
        chol = jax.scipy.linalg.cho_factor(m_full, lower=True)
        minv_jt = jax.scipy.linalg.cho_solve(chol, jac.T)  # (nv, 3) = M⁻¹ Jᵀ
        lam_inv = jac @ minv_jt
        lam_inv = 0.5 * (lam_inv + lam_inv.T)
        lam = jnp.linalg.inv(lam_inv)
        jbar_t = lam @ minv_jt.T  # (3, nv)
    xdot = jac @ d.qvel
    return d, EEState(x, xdot, jac, lam, jbar_t, d.qpos, d.qvel)


def task_torque(plant: Plant, d: mjx.Data, ee: EEState, force: Array, posture: Array | None = None) -> Array:
    """Joint torques (nv,) realising task-space force `force` (3,), N, at the site.

    τ = Jᵀ F + qfrc_bias + (I − Jᵀ J̄ᵀ)(Kq (q_home − q) − Dq q̇). For the Cartesian end-effector this is
    F + gravity compensation. `posture`: (nq,) overrides the plant's home posture (arm only).
    """
    tau = ee.jac.T @ force + d.qfrc_bias
    if plant.kind == "arm7":
        cfg = plant.config
        q_home = jnp.asarray(plant.home_qpos if posture is None else posture, ee.qpos.dtype)
        tau0 = cfg.posture_stiffness * (q_home - ee.qpos) - cfg.posture_damping * ee.qvel
        null = jnp.eye(plant.nv, dtype=tau.dtype) - ee.jac.T @ ee.jbar_t
        tau = tau + null @ tau0
    return tau


def advance(plant: Plant, d: mjx.Data, ee: EEState, tau: Array, qfrc_env: Array) -> tuple[mjx.Data, Array]:
    """Apply joint torques `tau` (nv,) and environment forces `qfrc_env` (nv,), integrate one step.

    Runs after `sense` on the same data. Returns the next data and the interaction force (3,), N, that
    the environment exerted on the end-effector during the step (tendon springs, contacts, `qfrc_env`),
    in the task space: J̄ᵀ (qfrc_passive + joint-damping share + qfrc_constraint + qfrc_env).
    """
    m = plant.model
    d = d.replace(ctrl=tau, qfrc_applied=qfrc_env)
    d = mjx.fwd_actuation(m, d)
    d = mjx.fwd_acceleration(m, d)
    if plant.has_constraints:
        d = mjx.solve(m, d)
    else:
        d = d.replace(qacc=d.qacc_smooth)
    # Joint damping is the robot's own, not the environment's: take it out of qfrc_passive.
    own_damping = -jnp.asarray(plant.mj_model.dof_damping, d.qvel.dtype) * d.qvel
    qfrc_env_total = d.qfrc_passive - own_damping + d.qfrc_constraint + qfrc_env
    f_int = ee.jbar_t @ qfrc_env_total
    d = mjx.euler(m, d)
    return d, f_int


def inverse_kinematics(
    plant: Plant, target: np.ndarray, q_init: np.ndarray | None = None, iters: int = 200, damping: float = 1e-3
) -> np.ndarray:
    """Joint positions (nq,) putting the site at `target` (3,), m; host-side damped least squares.

    Used once when a task is built (start posture of the arm). Raises `ValueError` if the target is out of
    reach (residual above 1 mm).
    """
    m = plant.mj_model
    d = mujoco.MjData(m)
    q = np.array(plant.home_qpos if q_init is None else q_init, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    jacp = np.zeros((3, m.nv))
    for i in range(iters):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        err = target - d.site_xpos[plant.site_id]
        if np.linalg.norm(err) < 1e-7:
            break
        mujoco.mj_jacSite(m, d, jacp, None, plant.site_id)
        # Damped least squares; for the first half also a pull towards the home posture in the null space.
        jjt = jacp @ jacp.T + damping * np.eye(3)
        dq = jacp.T @ np.linalg.solve(jjt, err)
        if i < iters // 2:
            null = np.eye(m.nv) - jacp.T @ np.linalg.solve(jacp @ jacp.T + 1e-9 * np.eye(3), jacp)
            dq += 0.1 * null @ (plant.home_qpos - q)
        q = q + dq
    d.qpos[:] = q
    mujoco.mj_kinematics(m, d)
    resid = float(np.linalg.norm(target - d.site_xpos[plant.site_id]))
    if resid > 1e-3:
        raise ValueError(f"target {target.tolist()} is out of the arm's reach (residual {resid:.4f} m)")
    return q


def site_jacobian_pinv(plant: Plant, qpos: np.ndarray) -> np.ndarray:
    """Pseudo-inverse (nv, 3) of the site Jacobian at `qpos`: maps a small site offset to joint offsets."""
    m = plant.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = qpos
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    jacp = np.zeros((3, m.nv))
    mujoco.mj_jacSite(m, d, jacp, None, plant.site_id)
    return np.linalg.pinv(jacp)
