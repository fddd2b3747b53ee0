"""State-dependent variable-impedance control (thesis Ch. 4): the controller and the batched trial runner.

The task-space command at control step t is (eqs. 4.1, 4.4)

    u_t = K_t^p Δx_t + K_t^d Δẋ_t + k_t + u_force,t,

* ``k_t = −f̂_{t+1}``: the feed-forward force that cancels the interaction force predicted by an online
  IGMM forward model, ``f̂_{t+1} = GMR(f | S_t)`` with ``S_t = [ẋ_t, f_t]`` (or, efferent copy,
  ``[ẋ_t, f_t, u_{t−1}]``); the model learns ``X_t = [S_{t−1}, f_t]`` one datum per step
  (`dynamics.igmm`). Forces are low-passed causally by a 3rd-order Butterworth (`sims.filters`).
* ``K_t^p = K_free + F(e)(K_max − K_free)`` (eq. 4.2), per axis, with ``e`` the (smoothed) absolute
  force-prediction error of the last step and ``F`` a logistic rescaled so that ``F(0) = 0`` and
  ``F(∞) = 1``: a perfect model gives exactly ``K_free``, a useless one ``K_max``. The result is
  clipped to the hard bounds ``k_bounds`` (the thesis's [100, 1000] N/m).
* ``K_t^d`` from ``K_t^p`` by a rule (config ``damping``): ``"critical"`` (default) ``2 √(K^p m)`` with
  ``m`` the end-effector's task-space mass (diag Λ), damping ratio 1; or ``"thesis"`` ``√(K^p / 4)``
  (eq. 4.3), which the thesis calls critical damping but which is critical only for a 1/16 kg mass —
  for the 1 kg Cartesian end-effector it is a damping ratio of 0.25 (oscillatory), and lower still for
  the arm, hence not the default.
* Hybrid force-motion control: on the axes in ``force_axes`` there is no position stiffness and no
  learned term; a PI force controller holds the interaction force at ``target_force`` (e.g. +10 N
  along z: the board pushes up with 10 N, i.e. the tool presses down with 10 N), with velocity
  damping ``force_damping``.

Sweepable / differentiable parameters travel in `StiffnessParams` (K_free, K_max, logistic slope and
centre, IGMM novelty probability): one compiled trial function serves a vmapped sweep and `jax.grad`.

`make_trial` returns the pure per-trial function: one `lax.scan` over control steps, each step =
sense (MJX position/velocity stages) → filter → IGMM update → GMR → stiffness law → task-space law →
MJX actuation/solver/Euler. One control step per physics step. Batch trials with `jax.vmap`.
Units: m, s, N, N/m, N·s/m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Mapping, NamedTuple, Protocol

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from dynamics import igmm, igmm_bank
from dynamics.checks import check_choice, check_finite, check_int, check_last_dim, is_concrete
from sims import ee as ee_mod
from sims import features, filters
from sims import sensor as sensor_mod

STIFFNESS_MODES = ("adaptive", "free", "max")
DAMPING_RULES = ("critical", "thesis")


# ----------------------------------------------------------------------------------------------
# Parameters and configuration
# ----------------------------------------------------------------------------------------------
class StiffnessParams(NamedTuple):
    """Traced parameters of the stiffness law and the online model (vmap / grad over these).

    k_free:    () or (3,) stiffness for free-space motion, N/m (the law's value at zero error)
    k_max:     () or (3,) stiffness for a useless model, N/m
    slope:     () logistic slope, 1/N
    centre:    () logistic centre, N (the error at which the stiffness is about halfway)
    novelty_p: () IGMM novelty probability in (0, 1), or None for the config's compile-time value
    """

    k_free: Array
    k_max: Array
    slope: Array
    centre: Array
    novelty_p: Array | None = None


def default_igmm_config(
    efferent: bool = False,
    vel_sigma: float = 0.05,
    force_sigma: float = 2.0,
    cmd_sigma: float = 4.0,
    capacity: int = 16,
    novelty_p: float = 0.99,
) -> igmm.IGMMConfig:
    """IGMM settings for the thesis's features X = [ẋ, f, (u,) f'] with per-dimension σ_init.

    vel_sigma: m/s; force_sigma, cmd_sigma: N (σ of a new component along velocity, force, command).
    """
    sig = [vel_sigma] * 3 + [force_sigma] * 3 + ([cmd_sigma] * 3 if efferent else []) + [force_sigma] * 3
    dim = features.FEATURE_DIM_EFFERENT if efferent else features.FEATURE_DIM
    return igmm.IGMMConfig(dim=dim, capacity=capacity, novelty_p=novelty_p, sigma_init=tuple(sig))


def _triple(name: str, value, cast=float) -> tuple:
    if isinstance(value, (int, float, bool, np.floating, np.integer, np.bool_)):
        value = (value,) * 3
    value = tuple(cast(v) for v in value)
    if len(value) != 3:
        raise ValueError(f"{name} must have 3 entries (x, y, z), got {len(value)}")
    return value


@dataclass(frozen=True)
class ImpedanceConfig:
    """Static settings of the variable-impedance controller (the stage of an experiment).

    stiffness:      "adaptive" (eq. 4.2), "free" (constant K_free) or "max" (constant K_max).
    use_model:      add the GMR feed-forward k_t = −f̂_{t+1} on the motion axes.
    learn:          update the IGMM online, one datum per step.
    efferent:       model input S = [ẋ, f, u] (the thesis's H2) instead of [ẋ, f].
    k_free, k_max:  defaults of `StiffnessParams`, N/m. k_bounds: hard clip (lo, hi), N/m.
    slope, centre:  logistic of the stiffness law, 1/N and N. error_tau: time constant, s, of the
                    exponential smoothing of the absolute prediction error fed to the law (0: none).
    damping:        "critical" (2√(K m), m = diag Λ) or "thesis" (√(K/4), eq. 4.3). See module docs.
    force_axes:     3 bools: axes under force control (hybrid force-motion); the rest are motion axes.
    target_force:   (3,) interaction force to hold on the force axes, N (environment on the tool).
    force_kp, force_ki: PI gains of the force controller (1, 1/s). force_damping: N·s/m on force axes.
    integral_limit: bound on the force integral's contribution, N (anti wind-up).
    filter_cutoff_hz, filter_order: causal Butterworth on the measured force (at the control rate).
    sensor_noise:   std of white noise added to the measured force, N.
    sensor:         a wrist F/T sensor's errors on top (`sims.sensor.FTSensorConfig`: noise, bias drift,
                    quantisation, delay), or None (the force plus `sensor_noise` only).
    igmm:           `dynamics.igmm.IGMMConfig` (dim 9, or 12 with efferent); None: `default_igmm_config`.
    bank:           a bank of IGMMs as the force model (`dynamics.igmm_bank.BankConfig`, its members of
                    `bank.igmm`, its in_idx the layout's `features.IN_IDX`): responsibilities from each
                    member's filtered force-prediction NLL, the responsible member learns, the
                    responsibility-weighted GMR gives the feed-forward and the error; None: one IGMM (`igmm`).
    context:        with a bank, the oracle: the task's context id names the member (`igmm_bank.update`'s
                    context); None: the bank's own responsibilities.
    """

    stiffness: str = "adaptive"
    use_model: bool = True
    learn: bool = True
    efferent: bool = False
    k_free: float | tuple = 100.0
    k_max: float | tuple = 1000.0
    k_bounds: tuple[float, float] = (100.0, 1000.0)
    slope: float = 1.5
    centre: float = 2.0
    error_tau: float = 0.05
    damping: str = "critical"
    force_axes: tuple[bool, bool, bool] = (False, False, False)
    target_force: tuple[float, float, float] = (0.0, 0.0, 0.0)
    force_kp: float = 0.5
    force_ki: float = 20.0
    force_damping: float = 30.0
    integral_limit: float = 30.0
    filter_cutoff_hz: float = 40.0
    filter_order: int = 3
    sensor_noise: float = 0.2
    sensor: sensor_mod.FTSensorConfig | None = None
    igmm: igmm.IGMMConfig | None = None
    bank: igmm_bank.BankConfig | None = None
    context: int | None = None

    def __post_init__(self):
        check_choice("stiffness", self.stiffness, STIFFNESS_MODES)
        check_choice("damping", self.damping, DAMPING_RULES)
        lo, hi = (float(v) for v in self.k_bounds)
        if not (0 < lo < hi and math.isfinite(hi)):
            raise ValueError(f"k_bounds must satisfy 0 < lo < hi, got {self.k_bounds}")
        object.__setattr__(self, "k_bounds", (lo, hi))
        kf = np.asarray(self.k_free, float)
        km = np.asarray(self.k_max, float)
        if kf.shape not in ((), (3,)) or km.shape not in ((), (3,)):
            raise ValueError(f"k_free and k_max must be floats or 3 floats, got shapes {kf.shape}, {km.shape}")
        if not (np.all(np.isfinite(kf)) and np.all(np.isfinite(km))):
            raise ValueError("k_free and k_max must be finite")
        if np.any(kf > km):
            raise ValueError(f"k_free must be <= k_max (stiffness bounds reversed), got k_free {kf}, k_max {km}")
        if np.any(kf < lo) or np.any(km > hi):
            raise ValueError(f"k_free and k_max must lie in k_bounds {self.k_bounds}, got {kf}, {km}")
        if not (self.slope > 0 and math.isfinite(self.slope)):
            raise ValueError(f"slope must be > 0 (1/N), got {self.slope}")
        if not (self.centre >= 0 and math.isfinite(self.centre)):
            raise ValueError(f"centre must be >= 0 (N), got {self.centre}")
        if not self.error_tau >= 0:
            raise ValueError(f"error_tau must be >= 0 s, got {self.error_tau}")
        object.__setattr__(self, "force_axes", _triple("force_axes", self.force_axes, bool))
        object.__setattr__(self, "target_force", _triple("target_force", self.target_force, float))
        for name in ("force_kp", "force_ki", "force_damping", "integral_limit", "sensor_noise"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.sensor is not None and not isinstance(self.sensor, sensor_mod.FTSensorConfig):
            raise ValueError(f"sensor must be a sims.sensor.FTSensorConfig or None, got {self.sensor!r}")
        if not self.filter_cutoff_hz > 0:
            raise ValueError(f"filter_cutoff_hz must be > 0, got {self.filter_cutoff_hz}")
        if self.igmm is None:
            object.__setattr__(self, "igmm", default_igmm_config(self.efferent))
        want = features.FEATURE_DIM_EFFERENT if self.efferent else features.FEATURE_DIM
        if not isinstance(self.igmm, igmm.IGMMConfig) or self.igmm.dim != want:
            got = getattr(self.igmm, "dim", type(self.igmm).__name__)
            raise ValueError(f"igmm must be an IGMMConfig of dim {want} (efferent={self.efferent}), got dim {got}")
        self._check_bank()

    def _check_bank(self) -> None:
        if self.bank is None:
            if self.context is not None:
                raise ValueError("context (the oracle's context id) needs a bank")
            return
        if not isinstance(self.bank, igmm_bank.BankConfig):
            raise ValueError(f"bank must be a dynamics.igmm_bank.BankConfig or None, got {type(self.bank).__name__}")
        in_idx = features.IN_IDX_EFFERENT if self.efferent else features.IN_IDX
        if self.bank.igmm.dim != self.igmm.dim or self.bank.in_idx != in_idx:
            raise ValueError(f"bank must be over the layout's features: dim {self.igmm.dim}, in_idx {in_idx} "
                             f"(efferent={self.efferent}), got dim {self.bank.igmm.dim}, in_idx {self.bank.in_idx}")
        if self.context is not None:  # the index of a bank member
            check_int("context", self.context, 0, self.bank.members - 1)

    @property
    def needs_model(self) -> bool:
        """True when the trial carries an IGMM (feed-forward, learning or the adaptive law)."""
        return self.use_model or self.learn or self.stiffness == "adaptive"

    @property
    def motion_mask(self) -> np.ndarray:
        return ~np.asarray(self.force_axes, bool)

    def params(self) -> StiffnessParams:
        """This config's `StiffnessParams` (float32 arrays): the pytree to vmap or differentiate."""
        return StiffnessParams(
            k_free=jnp.asarray(self.k_free, jnp.float32),
            k_max=jnp.asarray(self.k_max, jnp.float32),
            slope=jnp.float32(self.slope),
            centre=jnp.float32(self.centre),
            novelty_p=jnp.float32(self.igmm.novelty_p),
        )


def check_params(params: StiffnessParams, config: ImpedanceConfig | None = None) -> None:
    """Validate concrete `StiffnessParams` (finite, K_free <= K_max, slope > 0, novelty in (0, 1))."""
    if not isinstance(params, StiffnessParams):
        raise ValueError(f"params must be a StiffnessParams, got {type(params).__name__}")
    for name in params._fields:
        val = getattr(params, name)
        if val is not None:
            check_finite(f"params.{name}", val)
    if is_concrete(params.k_free) and is_concrete(params.k_max):
        if np.any(np.asarray(params.k_free) > np.asarray(params.k_max)):
            raise ValueError(
                f"params.k_free must be <= params.k_max (stiffness bounds reversed), got "
                f"{np.asarray(params.k_free)} > {np.asarray(params.k_max)}"
            )
    if is_concrete(params.slope) and np.any(np.asarray(params.slope) <= 0):
        raise ValueError(f"params.slope must be > 0, got {np.asarray(params.slope)}")
    if params.novelty_p is not None and is_concrete(params.novelty_p):
        p = np.asarray(params.novelty_p)
        if np.any((p <= 0) | (p >= 1)):
            raise ValueError(f"params.novelty_p must be in (0, 1), got {p}")


# ----------------------------------------------------------------------------------------------
# The stiffness law and the damping rule
# ----------------------------------------------------------------------------------------------
def unit_logistic(e: Array, slope: Array, centre: Array) -> Array:
    """Logistic of the error rescaled to F(0) = 0, F(∞) = 1, increasing: e (..., ) >= 0, N."""
    s0 = jax.nn.sigmoid(-slope * centre)
    return (jax.nn.sigmoid(slope * (e - centre)) - s0) / (1.0 - s0)


def stiffness_from_error(
    error: Array, params: StiffnessParams, k_bounds: tuple[float, float] = (100.0, 1000.0)
) -> Array:
    """Eq. 4.2: K = K_free + F(e)(K_max − K_free), clipped to ``k_bounds``.

    error: (..., 3) absolute force-prediction error per axis, N (>= 0). Returns (..., 3) N/m, smooth
    and increasing in the error between K_free (e = 0) and K_max (e → ∞). Raises `ValueError` for
    reversed bounds (k_free > k_max, or k_bounds lo >= hi) and NaN errors (when concrete).
    """
    lo, hi = k_bounds
    if not lo < hi:
        raise ValueError(f"k_bounds must satisfy lo < hi, got {k_bounds}")
    check_params(params)
    check_finite("error", error)
    error = jnp.asarray(error, jnp.float32)
    frac = unit_logistic(jnp.maximum(error, 0.0), params.slope, params.centre)
    k = params.k_free + frac * (params.k_max - params.k_free)
    return jnp.clip(k, lo, hi)


def damping_from_stiffness(k: Array, rule: str = "critical", mass: Array | float = 1.0) -> Array:
    """K^d from K^p (N/m) per axis: "critical" 2√(K m) (mass m, kg, per axis) or "thesis" √(K/4) (eq. 4.3)."""
    if rule == "critical":
        return 2.0 * jnp.sqrt(k * mass)
    if rule == "thesis":
        return jnp.sqrt(k / 4.0)
    raise ValueError(f"damping rule must be one of {DAMPING_RULES}, got {rule!r}")


# ----------------------------------------------------------------------------------------------
# Controller
# ----------------------------------------------------------------------------------------------
class ControllerState(NamedTuple):
    """Carry of the controller between steps (one trial).

    model:   IGMMState, BankState (`ImpedanceConfig.bank`) or None (no model in this stage)
    filt:    IIRState of the force low-pass, channels (3,)
    f_prev:  (3,) filtered force at t−1, N      xdot_prev: (3,) velocity at t−1, m/s
    u_prev:  (3,) command at t−1, N             u_prev2:   (3,) command at t−2, N (efferent datum)
    f_pred:  (3,) prediction of this step's force made at t−1, N
    err:     (3,) smoothed |f − f̂| per axis, N  f_int: (3,) ∫(f* − f) dt on force axes, N·s
    step:    () int32
    """

    model: Any
    filt: filters.IIRState
    f_prev: Array
    xdot_prev: Array
    u_prev: Array
    u_prev2: Array
    f_pred: Array
    err: Array
    f_int: Array
    step: Array


class StepInfo(NamedTuple):
    """Per-step controller outputs: stiffness (3,) N/m, damping (3,) N·s/m, filtered force (3,) N,
    prediction of this step's force (3,) N, feed-forward (3,) N, command (3,) N."""

    stiffness: Array
    damping: Array
    force: Array
    force_pred: Array
    feedforward: Array
    command: Array


def _filter_coeffs(config: ImpedanceConfig, dt: float):
    fs = 1.0 / dt
    cutoff = min(config.filter_cutoff_hz, 0.45 * fs)
    return filters.butter_lowpass(cutoff, fs, order=config.filter_order)


def init_controller(config: ImpedanceConfig, dt: float, model_state=None, f0: Array | None = None) -> ControllerState:
    """A controller at rest. model_state: an IGMMState (a BankState with `config.bank`) to start from (e.g. learned in a pretraining
    run); None: an empty mixture when the config needs a model. f0: (3,) force the filter starts at."""
    b, a = _filter_coeffs(config, dt)
    z3 = jnp.zeros(3, jnp.float32)
    f0 = z3 if f0 is None else jnp.asarray(f0, jnp.float32)
    filt = filters.iir_init(b, a, (3,), x0=f0)
    if config.needs_model and model_state is None:
        model_state = igmm.init(config.igmm) if config.bank is None else igmm_bank.init(config.bank)
    if not config.needs_model:
        model_state = None
    return ControllerState(model_state, filt, f0, z3, z3, z3, z3, z3, z3, jnp.zeros((), jnp.int32))


def _igmm_params(config: ImpedanceConfig, params: StiffnessParams):
    if params.novelty_p is None:
        return None
    base = igmm.default_params(config.igmm if config.bank is None else config.bank.igmm)
    return base._replace(novelty_p=jnp.asarray(params.novelty_p, jnp.float32))


def controller_step(
    state: ControllerState,
    x: Array,
    xdot: Array,
    mass: Array,
    f_raw: Array,
    x_ref: Array,
    xdot_ref: Array,
    params: StiffnessParams,
    config: ImpedanceConfig,
    dt: float,
) -> tuple[Array, ControllerState, StepInfo]:
    """One control step of eq. 4.4 for one trial.

    x, xdot: (3,) end-effector position (m) and velocity (m/s); mass: (3,) task-space mass per axis
    (kg, diag Λ); f_raw: (3,) measured interaction force (N, environment on the tool);
    x_ref, xdot_ref: (3,) reference. Returns the task-space force command (3,) N (without gravity
    compensation, which the task-space law adds), the next state and `StepInfo`.
    """
    for name, v in (("x", x), ("xdot", xdot), ("mass", mass), ("f_raw", f_raw), ("x_ref", x_ref), ("xdot_ref", xdot_ref)):
        if jnp.shape(v) != (3,):
            raise ValueError(f"{name} must have shape (3,) (one trial; vmap for more), got {jnp.shape(v)}")
        check_finite(name, v)
    b, a = _filter_coeffs(config, dt)
    motion = jnp.asarray(config.motion_mask, jnp.float32)
    force_ax = 1.0 - motion
    f, filt = filters.iir_step(b, a, state.filt, f_raw)
    first = state.step == 0

    model = state.model
    if config.needs_model:
        # prediction error of this step's force (prediction made at t−1), motion axes only
        abs_err = jnp.abs(f - state.f_pred) * motion
        alpha = 1.0 if config.error_tau == 0 else 1.0 - math.exp(-dt / config.error_tau)
        err = jnp.where(first, abs_err, state.err + alpha * (abs_err - state.err))
        s_in = features.state_vector(xdot, f, state.u_prev if config.efferent else None)
        in_idx = features.IN_IDX_EFFERENT if config.efferent else features.IN_IDX
        datum = features.feature_vector(state.xdot_prev, state.f_prev, f, state.u_prev2 if config.efferent else None)
        if config.bank is None:
            if config.learn:
                new_model = igmm.update(model, datum, config.igmm, _igmm_params(config, params))
                model = jax.tree_util.tree_map(lambda n, o: jnp.where(first, o, n), new_model, model)
            f_next = igmm.predict(model, s_in, in_idx).mean
        elif config.learn:  # datum's S_{t-1} is the last step's s_in: the bank scores it with its cached predictive
            model, pred = igmm_bank.step(model, datum, s_in, config.bank, _igmm_params(config, params), config.context,
                                         learn=~first)
            f_next = pred.mean
        else:
            f_next = igmm_bank.predict(model, s_in, config.bank, config.context).mean
    else:
        err = state.err
        f_next = jnp.zeros(3, jnp.float32)

    if config.stiffness == "adaptive":
        k = stiffness_from_error(err, params, config.k_bounds)
    elif config.stiffness == "free":
        k = jnp.broadcast_to(jnp.clip(params.k_free, *config.k_bounds), (3,))
    else:
        k = jnp.broadcast_to(jnp.clip(params.k_max, *config.k_bounds), (3,))
    kd = damping_from_stiffness(k, config.damping, mass)
    kd = motion * kd + force_ax * config.force_damping
    kp = motion * k

    ff = -f_next * motion if config.use_model else jnp.zeros(3, jnp.float32)

    target = jnp.asarray(config.target_force, jnp.float32)
    f_err = (target - f) * force_ax
    f_int = state.f_int + dt * f_err
    lim = config.integral_limit / max(config.force_ki, 1e-9)
    f_int = jnp.clip(f_int, -lim, lim)
    u_force = force_ax * (-target - config.force_kp * f_err - config.force_ki * f_int)

    u = kp * (x_ref - x) + kd * (xdot_ref - xdot) + ff + u_force
    new_state = ControllerState(
        model=model,
        filt=filt,
        f_prev=f,
        xdot_prev=xdot,
        u_prev=u,
        u_prev2=state.u_prev,
        f_pred=f_next,
        err=err,
        f_int=f_int,
        step=state.step + 1,
    )
    return u, new_state, StepInfo(k, kd, f, state.f_pred, ff, u)


# ----------------------------------------------------------------------------------------------
# Tasks and trials
# ----------------------------------------------------------------------------------------------
class ImpedanceTask(Protocol):
    """What `make_trial` needs from a task (see sims/tasks/): a scene, a reference and its environment.

    plant:        `sims.ee.Plant` of the scene
    start_qpos:   (nq,) joint positions at which a trial starts
    offset_map:   (nq, 3) maps a Cartesian start offset (m) to joint offsets (zero rows/cols for axes
                  that must not be perturbed, e.g. the board normal)
    force_axes, target_force: suggested hybrid force-motion selection (see `ImpedanceConfig`)
    reference(t) -> (x_ref (3,), xdot_ref (3,)) at time t, s (pure, traced)
    env_init() -> pytree, env_force(env, ee_state, t) -> (force (3,) N on the tool at the site, env):
                  task forces computed in JAX (e.g. porridge resistance); zeros when MuJoCo makes them
    """

    plant: ee_mod.Plant
    start_qpos: np.ndarray
    offset_map: np.ndarray

    def reference(self, t: Array) -> tuple[Array, Array]: ...

    def env_init(self) -> Any: ...

    def env_force(self, env: Any, ee_state: ee_mod.EEState, t: Array) -> tuple[Array, Any]: ...


class TrialMetrics(NamedTuple):
    """Summary of one trial (each (3,) per axis x, y, z unless noted).

    rms_error:       RMS tracking error, m
    mean_stiffness:  mean K^p, N/m (0 on force axes)
    rms_force_error: RMS of (filtered force − its prediction from the step before), N
    mean_force:      mean filtered interaction force, N
    max_force:       () largest |interaction force| seen, N
    n_components:    () IGMM components at the end (a bank's: all its active members'; 0 without a model)
    """

    rms_error: Array
    mean_stiffness: Array
    rms_force_error: Array
    mean_force: Array
    max_force: Array
    n_components: Array


class TrialLog(NamedTuple):
    """Recorded every `record_every` steps: t (T',) s; x, x_ref (T', 3) m; force (causally filtered),
    force_raw (noisy measurement), force_pred (its prediction from the step before) (T', 3) N;
    stiffness (T', 3) N/m (0 on force axes); command (T', 3) N; responsibilities (T', B) of a bank's members
    (`ImpedanceConfig.bank`; the oracle's one-hot context), else None."""

    t: Array
    x: Array
    x_ref: Array
    force: Array
    force_raw: Array
    force_pred: Array
    stiffness: Array
    command: Array
    responsibilities: Array | None = None


class _Acc(NamedTuple):
    sq_err: Array
    k_sum: Array
    sq_ferr: Array
    f_sum: Array
    f_max: Array


def _responsibilities(model, config: ImpedanceConfig) -> Array | None:
    """The bank's responsibilities (B,) (the oracle's: its context one-hot), or None without a bank."""
    if config.bank is None or model is None:
        return None
    if config.context is not None:
        return jax.nn.one_hot(config.context, config.bank.members)
    return igmm_bank.responsibilities(model, config.bank)


def make_trial(
    task: ImpedanceTask,
    config: ImpedanceConfig,
    steps: int,
    record_every: int = 0,
    remat: bool = False,
) -> Callable:
    """Build the pure function of one trial of `steps` control steps on `task` under `config`.

    Returns ``trial(params, key, start_offset, model_state=None) -> (TrialMetrics, TrialLog | None,
    ControllerState)`` where params: `StiffnessParams`; key: PRNG key (sensor noise); start_offset: (3,)
    m, Cartesian offset of the start posture; model_state: IGMMState to start from (None: empty).
    The whole trial is one `lax.scan` (nested by `record_every` when recording); `jax.vmap` it over
    trials and `jax.jit` it. remat: checkpoint each step (for `jax.grad` over long trials).
    """
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    if record_every < 0 or (record_every and steps % record_every):
        raise ValueError(f"record_every must be 0 or divide steps={steps}, got {record_every}")
    plant = task.plant
    dt = plant.dt
    motion = jnp.asarray(config.motion_mask, jnp.float32)
    start_qpos = jnp.asarray(task.start_qpos, jnp.float32)
    offset_map = jnp.asarray(task.offset_map, jnp.float32)

    def trial(params: StiffnessParams, key: Array, start_offset: Array, model_state=None):
        check_params(params, config)
        check_last_dim("start_offset", start_offset, 3)
        check_finite("start_offset", start_offset)

        def step(carry, _):
            d, cs, env, f_meas, acc, sens = carry
            t = cs.step.astype(jnp.float32) * dt
            d, s = ee_mod.sense(plant, d)
            x_ref, xdot_ref = task.reference(t)
            k_step = jax.random.fold_in(key, cs.step)
            noise = config.sensor_noise * jax.random.normal(k_step, (3,))
            f_raw = f_meas + noise
            if config.sensor is not None:  # the wrist sensor's reading of it (sims.sensor)
                f_raw, sens = sensor_mod.sensor_step(config.sensor, sens, f_raw, jax.random.fold_in(k_step, 1), dt)
            u, cs2, info = controller_step(
                cs, s.x, s.xdot, jnp.diagonal(s.lam), f_raw, x_ref, xdot_ref, params, config, dt
            )
            f_env, env = task.env_force(env, s, t)
            tau = ee_mod.task_torque(plant, d, s, u)
            d, f_next = ee_mod.advance(plant, d, s, tau, s.jac.T @ f_env)
            err = (x_ref - s.x) * motion
            ferr = (info.force - info.force_pred) * motion * (cs.step > 0)
            acc = _Acc(
                acc.sq_err + err**2,
                acc.k_sum + info.stiffness * motion,
                acc.sq_ferr + ferr**2,
                acc.f_sum + info.force,
                jnp.maximum(acc.f_max, _safe_sqrt(jnp.sum(f_meas**2))),
            )
            rec = TrialLog(t, s.x, x_ref, info.force, f_raw, info.force_pred, info.stiffness * motion, info.command,
                           _responsibilities(cs2.model, config))
            return (d, cs2, env, f_next, acc, sens), rec

        body = jax.checkpoint(step) if remat else step
        qpos = start_qpos + offset_map @ jnp.asarray(start_offset, jnp.float32)
        d = ee_mod.init_data(plant, qpos)
        cs = init_controller(config, dt, model_state)
        z3 = jnp.zeros(3, jnp.float32)
        acc = _Acc(z3, z3, z3, z3, jnp.zeros((), jnp.float32))
        sens = None if config.sensor is None else sensor_mod.sensor_init(config.sensor, jax.random.fold_in(key, 1 << 30))
        carry = (d, cs, task.env_init(), z3, acc, sens)
        if record_every:
            inner = lambda c: jax.lax.scan(body, c, None, length=record_every)
            carry, log = jax.lax.scan(lambda c, _: _last(inner(c)), carry, None, length=steps // record_every)
        else:
            carry, _ = jax.lax.scan(lambda c, x: (body(c, x)[0], None), carry, None, length=steps)
            log = None
        _, cs, _, _, acc, _ = carry
        n = float(steps)
        n_f = max(n - 1.0, 1.0)
        if cs.model is None:
            n_comp = jnp.zeros((), jnp.int32)
        elif config.bank is None:
            n_comp = igmm.num_components(cs.model)
        else:  # every active member's components
            n_comp = jnp.sum(jnp.where(cs.model.active, igmm.num_components(cs.model.members), 0))
        metrics = TrialMetrics(
            rms_error=_safe_sqrt(acc.sq_err / n),
            mean_stiffness=acc.k_sum / n,
            rms_force_error=_safe_sqrt(acc.sq_ferr / n_f),
            mean_force=acc.f_sum / n,
            max_force=acc.f_max,
            n_components=n_comp,
        )
        return metrics, log, cs

    return trial


def _safe_sqrt(x: Array) -> Array:
    """sqrt with a finite gradient at 0 (axes without error, e.g. force axes, must not NaN a grad)."""
    return jnp.sqrt(jnp.maximum(x, 1e-20))


def _last(out):
    """(carry, stacked records) -> (carry, last record): decimates a recorded inner scan."""
    carry, recs = out
    return carry, jax.tree_util.tree_map(lambda r: r[-1], recs)


def batch_trials(trial: Callable, chunk: int | None = 128) -> Callable:
    """Jit a batched version of `make_trial`'s function over trials: keys (B, 2), start_offsets (B, 3),
    model_states (leading axis B, or None); params shared (a `StiffnessParams` pytree, traced).

    chunk None: one `vmap` over all B trials (best on a GPU). chunk n > 1: `lax.map` over chunks of n
    vmapped trials: on CPU a chunk of 64–128 keeps the mixtures' working set in cache and is several
    times faster per trial than one vmap over 1024. chunk 1: the trials one after the other without
    vmap: use it for the 7-DoF arm on CPU, where MJX's kinematics of the 9-body chain under vmap is
    about 100x slower per trial than unbatched (measured with mujoco-mjx 3.17 / jax 0.10.2 on the 2-core
    CPU). `default_chunk(plant)` picks. Returns f(params, keys, start_offsets, model_states=None) ->
    (TrialMetrics, TrialLog | None, ControllerState), each with leading axis B.
    """
    if chunk is not None and chunk < 1:
        raise ValueError(f"chunk must be None or >= 1, got {chunk}")

    def one(params, a):
        return trial(params, *a)

    def run(params, keys, offsets, model_states):
        args = (keys, offsets) if model_states is None else (keys, offsets, model_states)
        if chunk is None:
            return jax.vmap(lambda a: one(params, a))(args)
        return jax.lax.map(lambda a: one(params, a), args, batch_size=None if chunk == 1 else chunk)

    jitted = jax.jit(run)

    def f(params, keys, start_offsets, model_states=None):
        check_params(params)
        check_last_dim("start_offsets", start_offsets, 3)
        check_finite("start_offsets", start_offsets)
        if jnp.ndim(start_offsets) != 2 or jnp.shape(keys)[0] != jnp.shape(start_offsets)[0]:
            raise ValueError(
                f"keys (B, 2) and start_offsets (B, 3) must share B, got {jnp.shape(keys)} and {jnp.shape(start_offsets)}"
            )
        return jitted(params, keys, start_offsets, model_states)

    return f


def default_chunk(plant: ee_mod.Plant, backend: str | None = None) -> int | None:
    """`batch_trials` chunk for this end-effector and backend: on CPU 128 (Cartesian) or 1 (arm: vmapped
    MJX kinematics of a long chain is slow there); on an accelerator None (one vmap over all trials)."""
    backend = jax.default_backend() if backend is None else backend
    if backend != "cpu":
        return None
    return 1 if plant.kind == "arm7" else 128


def tracking_loss(metrics: TrialMetrics, stiffness_weight: float = 1e-5) -> Array:
    """A scalar to differentiate w.r.t. `StiffnessParams`: RMS tracking error (m, summed over axes)
    plus ``stiffness_weight`` × mean stiffness (N/m, summed over axes)."""
    return jnp.sum(metrics.rms_error) + stiffness_weight * jnp.sum(metrics.mean_stiffness)


# ---------------------------------------------------------------------------------------------------
# Tuning the stiffness law: its objective over batched trials, a sweep adapter, a projection
# (notebooks/03 descends it with `train.experiments.gradtools.descend`)
# ---------------------------------------------------------------------------------------------------
STIFFNESS_FIELDS = ("k_free", "k_max", "slope", "centre")


class StiffnessAux(NamedTuple):
    """What `stiffness_objective` returns beside the loss: metrics (`TrialMetrics`, leading axis B) and log
    (`TrialLog` of every trial, leading axis B, or None without `record_every`)."""

    metrics: Any
    log: Any


def stiffness_objective(task, config, steps: int, keys, offsets, stiffness_weight: float = 1e-5,
                        record_every: int = 0, chunk: int = 128, remat: bool = False) -> Callable:
    """The objective of the stiffness law: `objective(params) -> (loss (), StiffnessAux)`.

    loss = mean over the B trials of `tracking_loss` (RMS tracking error summed over the axes,
    m, + stiffness_weight × mean stiffness summed over the axes, N/m). task: an `ImpedanceTask`; config:
    `ImpedanceConfig`; steps: control steps per trial; keys (B, 2) and offsets (B, 3) m: the trials'
    sensor-noise keys and start offsets, fixed, so the loss is a deterministic function of params
    (`StiffnessParams`). record_every: also log every n-th step (`TrialLog`; 0: no log). Pure:
    `jax.value_and_grad(..., has_aux=True)` it, or vmap it over a params axis. remat: checkpoint each
    control step (less memory for the gradient of long trials).
    """
    if not stiffness_weight >= 0:
        raise ValueError(f"stiffness_weight must be >= 0, got {stiffness_weight}")
    trial = make_trial(task, config, steps, record_every=record_every, remat=remat)
    batched = batch_trials(trial, chunk=chunk)
    keys, offsets = jnp.asarray(keys), jnp.asarray(offsets, jnp.float32)

    def objective(params):
        metrics, log, _ = batched(params, keys, offsets)
        loss = jax.vmap(lambda m: tracking_loss(m, stiffness_weight))(metrics)
        return jnp.mean(loss), StiffnessAux(metrics, log)

    return objective


def stiffness_sweep_fn(objective: Callable, base) -> Callable:
    """Adapt `stiffness_objective` to `mppi.search.evaluate`: fn({name: ()}, key) -> {"loss",
    "rms_error_mm", "mean_stiffness"}, each () — mean over trials and axes of the RMS tracking error (mm)
    and of the mean stiffness (N/m). Fields not swept come from `base` (`StiffnessParams`)."""
    def fn(values: Mapping[str, Any], key=None):
        bad = set(values) - set(STIFFNESS_FIELDS)
        if bad:
            raise ValueError(f"unknown stiffness parameters {sorted(bad)}; sweepable: {STIFFNESS_FIELDS}")
        params = base._replace(**dict(values))
        loss, aux = objective(params)
        m = aux.metrics
        return {"loss": loss, "rms_error_mm": 1000.0 * jnp.mean(m.rms_error),
                "mean_stiffness": jnp.mean(m.mean_stiffness)}

    return fn


def project_stiffness(params, k_bounds: tuple[float, float] = (100.0, 1000.0), min_slope: float = 1e-3):
    """The nearest valid `StiffnessParams`: K_free in k_bounds, K_max in [K_free, hi], slope ≥ min_slope (1/N),
    centre ≥ 0 (N)."""
    lo, hi = (float(v) for v in k_bounds)
    k_free = jnp.clip(params.k_free, lo, hi)
    return params._replace(
        k_free=k_free,
        k_max=jnp.clip(params.k_max, k_free, hi),
        slope=jnp.maximum(params.slope, min_slope),
        centre=jnp.maximum(params.centre, 0.0),
    )
