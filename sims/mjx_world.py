"""Any MuJoCo model as a pure, vmappable world: `step(x, u) -> x'` over MJX, and random transitions.

`MJXWorld` wraps an MJCF (an XML string, a path, a `mujoco.MjSpec` or a `mujoco.MjModel`). Its state is
``x = qpos ‖ qvel`` (nq + nv entries) and its action is ``u = ctrl`` (nu entries), held for `substeps`
physics steps of the model's own timestep and integrator:

    x' = (qpos_S, qvel_S),   (qpos_{k+1}, qvel_{k+1}) = mj_step(qpos_k, qvel_k, ctrl = u),  k < S.

Each `step` starts from a fresh `mjx.Data` (time 0, no applied forces, zero solver warm start), so the
world is time-invariant and Markov in x. MuJoCo clamps ``ctrl`` to ``ctrlrange`` for actuators with
``ctrllimited``; `u_min` and `u_max` report those bounds (±inf where an actuator is unlimited).
Models with actuator activation states (``na > 0``) are refused: their state is not qpos ‖ qvel; so are models
without actuators (``nu = 0``: no action) or without degrees of freedom (``nv = 0``: no state that moves).

`collect(world, key, n, ...)` draws random transitions (states from a sampler or a box, controls uniform in
the bounds) for fitting forward models. On the CPU it steps smooth models (no constraint rows) with native
MuJoCo (`mujoco.rollout`), which gives the same numbers as MJX to float32 rounding and needs no compile;
see `collect` for the figures. Units are the model's (SI for the MJCF shipped in `sims/assets/`).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Callable, Sequence, Union

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from jax import Array
from mujoco import rollout

from dynamics.checks import check_choice, check_finite, check_last_dim, check_positive_int
from dynamics.compile import cached
from dynamics.data import Dataset
from dynamics.protocol import ForwardModel, Prediction, broadcast_single
from sims._mjx import device, mjx

MJCFSource = Union[str, os.PathLike, mujoco.MjSpec, mujoco.MjModel]

# --------------------------------------------------------------------------------------------------
# Helpers shared with the other worlds
# --------------------------------------------------------------------------------------------------


def load_mj_model(source: MJCFSource) -> mujoco.MjModel:
    """A `mujoco.MjModel` from an MJCF XML string, a path to an MJCF file, a `MjSpec` or a `MjModel`.

    A string that starts with ``<`` (after whitespace) is read as XML, any other string as a path.
    Raises `ValueError` with MuJoCo's message when the MJCF does not compile, or when a path does not exist.
    """
    if isinstance(source, mujoco.MjModel):
        return source
    try:
        if isinstance(source, mujoco.MjSpec):
            return source.compile()
        if isinstance(source, str) and source.lstrip().startswith("<"):
            return mujoco.MjModel.from_xml_string(source)
        if isinstance(source, (str, os.PathLike)):
            path = Path(source)
            if not path.is_file():
                raise ValueError(f"MJCF: {str(source)[:200]!r} is neither XML (it does not start with '<') nor an existing file")
            return mujoco.MjModel.from_xml_path(str(path))
    except ValueError as e:
        if str(e).startswith("MJCF:"):
            raise
        raise ValueError(f"MJCF does not compile: {e}") from None
    raise ValueError(f"MJCF must be an XML string, a path, a mujoco.MjSpec or a mujoco.MjModel, got {type(source).__name__}")


def constraint_rows(model: mjx.Model) -> int:
    """How many constraint rows MJX allocates for `model` (contacts, limits, friction loss, equalities).

    MJX allocates them statically, so this is known before any step; with none, `mjx.step` runs no solver.
    """
    return int(mjx.make_data(model, device=device())._impl.efc_J.shape[0])


def substep_scan(model: mjx.Model, data: mjx.Data, substeps: int) -> mjx.Data:
    """`mjx.step` applied `substeps` times (a `lax.scan`), the controls in `data` held throughout."""
    return jax.lax.scan(lambda d, _: (mjx.step(model, d), None), data, None, length=substeps)[0]


# --------------------------------------------------------------------------------------------------
# The world
# --------------------------------------------------------------------------------------------------


class MJXWorld:
    """A MuJoCo model as a pure world: `step(x, u) -> x'` with x = qpos ‖ qvel, u = ctrl held `substeps` steps.

    >>> world = MJXWorld("sims/assets/two_link.xml", substeps=10)  # or an XML string, MjSpec, MjModel
    >>> x_next = world.step(jnp.zeros(world.state_dim), jnp.zeros(world.action_dim))
    >>> x_next = jax.vmap(world.step)(xs, us)  # batches: (n, nq + nv), (n, nu)

    Attributes:
      mj_model: the compiled `mujoco.MjModel` (host side; also what `collect` steps natively).
      model: its `mjx.Model`.
      substeps: physics steps per `step`.
      nq, nv, nu: sizes of qpos, qvel, ctrl; state_dim = nq + nv, action_dim = nu.
      u_min, u_max: (nu,) float32 control bounds from ``ctrlrange`` (±inf where not ``ctrllimited``).
      dt: seconds per `step` (substeps × the model's timestep).
    """

    def __init__(self, mjcf: MJCFSource, substeps: int = 1):
        """mjcf: an MJCF XML string, a path, a `mujoco.MjSpec` or a `mujoco.MjModel`; substeps: int > 0."""
        self.substeps = check_positive_int("substeps", substeps)
        self.mj_model = load_mj_model(mjcf)
        m = self.mj_model
        if m.na > 0:
            raise ValueError(
                f"models with actuator activation states are not supported (na = {m.na}): "
                "the state x = qpos ‖ qvel would not hold them; use actuators without dynamics (dyntype none)"
            )
        if m.nu == 0:
            raise ValueError("the model has no actuators (nu = 0): a world's action u = ctrl would be empty, so no "
                             "forward model could learn what an action does; add an <actuator> to the MJCF")
        if m.nv == 0:
            raise ValueError("the model has no degrees of freedom (nv = 0): its state qpos ‖ qvel never changes; "
                             "give a body a joint")
        self.nq, self.nv, self.nu = int(m.nq), int(m.nv), int(m.nu)
        limited = np.asarray(m.actuator_ctrllimited, bool)
        rng = np.asarray(m.actuator_ctrlrange, np.float64).reshape(self.nu, 2)
        self.u_min = np.where(limited, rng[:, 0], -np.inf).astype(np.float32)
        self.u_max = np.where(limited, rng[:, 1], np.inf).astype(np.float32)
        self.model = mjx.put_model(m, device=device())
        self._data0 = mjx.make_data(self.model, device=device())
        self.constraint_rows = constraint_rows(self.model)
        # The validated public `step`/`trajectory` call these jitted cores, so an eager call compiles once
        # (an eager `lax.scan` would compile its body on every call); under an outer jit/vmap they inline.
        self._step = jax.jit(self._advance)
        self._trajectory = jax.jit(self._record)

    @property
    def state_dim(self) -> int:
        return self.nq + self.nv

    @property
    def action_dim(self) -> int:
        return self.nu

    @property
    def dt(self) -> float:
        return self.substeps * float(self.mj_model.opt.timestep)

    @property
    def ctrl_limited(self) -> bool:
        """True when every actuator has a finite ctrlrange (so `collect` needs no `u_bounds`)."""
        return bool(np.all(np.isfinite(self.u_min)) and np.all(np.isfinite(self.u_max)))

    def split(self, x: Array) -> tuple[Array, Array]:
        """x: (..., nq + nv) -> qpos (..., nq), qvel (..., nv)."""
        return x[..., : self.nq], x[..., self.nq :]

    def _check_item(self, x, u) -> tuple[Array, Array]:
        x, u = jnp.asarray(x, jnp.float32), jnp.asarray(u, jnp.float32)
        if x.shape != (self.state_dim,):
            raise ValueError(
                f"x must be one state qpos ‖ qvel of shape ({self.state_dim},) (vmap for batches), got {x.shape}"
            )
        if u.shape != (self.action_dim,):
            raise ValueError(f"u must be one control of shape ({self.action_dim},) (vmap for batches), got {u.shape}")
        check_finite("x", x)
        check_finite("u", u)
        return x, u

    def _data(self, x: Array, u: Array) -> mjx.Data:
        qpos, qvel = self.split(x)
        return self._data0.replace(qpos=qpos, qvel=qvel, ctrl=u)

    def step(self, x: Array, u: Array) -> Array:
        """The state after holding ctrl `u` (nu,) for `substeps` physics steps from x (nq + nv,) -> (nq + nv,).

        One item: vmap it for batches. Pure; jit, vmap and grad go through it.
        """
        return self._step(*self._check_item(x, u))

    def trajectory(self, x: Array, u: Array) -> Array:
        """The state after each physics step of one `step`: (substeps, nq + nv); its last row is `step(x, u)`."""
        return self._trajectory(*self._check_item(x, u))

    def _advance(self, x: Array, u: Array) -> Array:
        d = substep_scan(self.model, self._data(x, u), self.substeps)
        return jnp.concatenate([d.qpos, d.qvel])

    def _record(self, x: Array, u: Array) -> Array:
        def body(d, _):
            d = mjx.step(self.model, d)
            return d, jnp.concatenate([d.qpos, d.qvel])

        return jax.lax.scan(body, self._data(x, u), None, length=self.substeps)[1]

    def batched_step(self) -> Callable[[Array, Array], Array]:
        """A jit-compiled `vmap(step)`: x (n, nq + nv), u (n, nu) -> (n, nq + nv), kept in the compile cache
        (`dynamics.compile`) per world."""
        fn = cached(self, "batched_step", lambda: jax.jit(jax.vmap(self.step)))

        def run(x, u):
            check_last_dim("x", x, self.state_dim)
            check_last_dim("u", u, self.action_dim)
            check_finite("x", x)
            check_finite("u", u)
            return fn(jnp.asarray(x, jnp.float32), jnp.asarray(u, jnp.float32))

        return run

    def forward_model(self) -> ForwardModel:
        """This world as a zero-variance forward model: (x (..., nq + nv), u (..., nu)) -> `Prediction`.

        Broadcasts over the leading axes of x and u; var and epistemic are zeros.
        """

        def model(x: Array, u: Array) -> Prediction:
            x, u = jnp.asarray(x, jnp.float32), jnp.asarray(u, jnp.float32)
            check_last_dim("x", x, self.state_dim)
            check_last_dim("u", u, self.action_dim)
            mean = broadcast_single(self.step, x, u, self.state_dim, self.action_dim)
            zeros = jnp.zeros_like(mean)
            return Prediction(mean, zeros, zeros)

        return model


# --------------------------------------------------------------------------------------------------
# Native stepping
# --------------------------------------------------------------------------------------------------


def native_step(world: MJXWorld, x, u) -> np.ndarray:
    """`world.step` for a batch on the host with native MuJoCo (`mujoco.rollout`, one thread, float64).

    x: (n, nq + nv), u: (n, nu) -> (n, nq + nv) float32. Equals `vmap(world.step)` to float32 rounding for
    models without constraint rows; with contacts or limits the native and MJX solvers may differ.
    """
    m = world.mj_model
    x = np.asarray(x, np.float64)
    u = np.asarray(u, np.float64)
    check_last_dim("x", x, world.state_dim)
    check_last_dim("u", u, world.action_dim)
    if x.ndim != 2 or u.shape[0] != x.shape[0]:
        raise ValueError(f"x (n, {world.state_dim}) and u (n, {world.action_dim}) expected, got {x.shape}, {u.shape}")
    check_finite("x", x)
    check_finite("u", u)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    data = mujoco.MjData(m)
    nstate = mujoco.mj_stateSize(m, spec)
    state0 = np.empty(nstate)
    mujoco.mj_getState(m, data, state0, spec)
    # FULLPHYSICS is laid out time, qpos, qvel, act, ...: qpos ‖ qvel starts after the one time entry.
    t = mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_TIME)
    init = np.tile(state0, (x.shape[0], 1))
    init[:, t : t + world.state_dim] = x
    out, _ = rollout.rollout(m, data, init, u[:, None, :], nstep=world.substeps)
    return out[:, -1, t : t + world.state_dim].astype(np.float32)


# --------------------------------------------------------------------------------------------------
# Random transitions
# --------------------------------------------------------------------------------------------------

StateSampler = Callable[[Array, int], Array]
"""(key, m) -> (m, nq + nv) states."""


def _box(name: str, bounds, dim: int) -> tuple[np.ndarray, np.ndarray]:
    try:
        lo, hi = bounds
        lo = np.broadcast_to(np.asarray(lo, np.float64), (dim,)).astype(np.float32)
        hi = np.broadcast_to(np.asarray(hi, np.float64), (dim,)).astype(np.float32)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be (lo, hi), each a number or ({dim},), got {bounds!r}") from None
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise ValueError(f"{name} must be finite, got lo={lo}, hi={hi}")
    if np.any(lo > hi):
        raise ValueError(f"{name} needs lo <= hi, got lo={lo}, hi={hi}")
    return lo, hi


def _lesion_mask(lesions, lesion_features) -> Callable[[Array], np.ndarray]:
    """(m, dx) states -> (m,) bool, true where a state is excluded."""
    if callable(lesions):
        return lambda x: np.asarray(lesions(x), bool)
    regions = tuple(lesions)
    for r in regions:
        if not callable(getattr(r, "contains", None)):
            raise ValueError(f"lesions must be a callable or regions with .contains(p), got {r!r}")
    features = lesion_features if lesion_features is not None else (lambda x: x[..., :2])

    def mask(x):
        p = features(x)
        out = np.zeros(x.shape[0], bool)
        for r in regions:
            out |= np.asarray(r.contains(p), bool)
        return out

    return mask


def _sample_states(key, n: int, draw: StateSampler, excluded, dim: int) -> jnp.ndarray:
    """n states from `draw` outside `excluded` (rejection sampling in chunks)."""
    chunks, have, frac, tried = [], 0, 1.0, 0
    while have < n:
        key, sub = jax.random.split(key)
        m = int(1.2 * (n - have) / max(frac, 1e-3)) + 16
        xs = jnp.asarray(draw(sub, m), jnp.float32)
        if xs.shape != (m, dim):
            raise ValueError(f"the state sampler must return ({m}, {dim}) for m = {m}, got {xs.shape}")
        check_finite("sampled states", xs)
        keep = ~excluded(xs)
        tried += m
        frac = max(float(np.mean(keep)), 1e-3)
        chunks.append(xs[keep])
        have += int(keep.sum())
        if have == 0 and tried >= 100_000:
            raise ValueError(f"lesions exclude every sampled state ({tried} tried): no state is left to sample")
    return jnp.concatenate(chunks)[:n]


def collect(
    world: MJXWorld,
    key: Array,
    n: int,
    *,
    sampler: StateSampler | None = None,
    bounds=None,
    u_bounds=None,
    lesions: Callable[[Array], Array] | Sequence = (),
    lesion_features: Callable[[Array], Array] | None = None,
    backend: str = "auto",
) -> Dataset:
    """n random transitions of `world`: states from `sampler` or the box `bounds`, controls uniform in bounds.

    Args:
      world: the `MJXWorld`.
      key: a `jax.random` key; the same key gives the same data.
      n: number of transitions (> 0).
      sampler: (key, m) -> (m, nq + nv) states; or give `bounds` instead.
      bounds: (lo, hi) of a uniform box of states, each a number or (nq + nv,).
      u_bounds: (lo, hi) of the uniform controls, each a number or (nu,); default the model's ctrlrange
        (required when an actuator is not ctrllimited).
      lesions: states to exclude: a callable x (m, nq + nv) -> (m,) bool (true = excluded), or regions
        with ``.contains(p)`` (e.g. `sims.push.Circle`) tested on ``lesion_features(x)``.
      lesion_features: x (m, nq + nv) -> (m, k) points the regions are tested on; default ``x[..., :2]``.
      backend: "mjx" (`world.batched_step()`), "native" (`native_step`) or "auto": native on the CPU for a
        model without constraint rows, else MJX. See the note below.

    Returns:
      `Dataset(x (n, nq + nv), u (n, nu), x_next (n, nq + nv))` of float32 arrays.

    Backends, measured on a shared 2-core CPU (`benchmarks/_mjx_world_collect.py`, native on one thread):
    two-link arm, 10 substeps, n = 4096: native 0.065-0.09 s; MJX 0.047-0.063 s after a 4.5-7 s compile.
    MJX is ~1.4x faster per step once compiled, so native wins a collect call below ~10⁶ transitions,
    and the two agree to 7e-7. With constraint rows they do not agree: a box sliding and tumbling on a
    plane (contacts), 20 substeps, n = 256-1024: native 250 000 steps/s vs MJX 7 000-8 000, but the
    solvers part on some contact events (median difference 6e-6, largest 7 in a velocity), so "auto"
    keeps MJX there: the data stay those of `world.step`; pass backend="native" to trade that for speed.
    """
    n = check_positive_int("n", n)
    check_choice("backend", backend, ("auto", "mjx", "native"))
    if (sampler is None) == (bounds is None):
        raise ValueError("give exactly one of sampler (key, m) -> (m, nq + nv) states, or bounds (lo, hi)")
    dim = world.state_dim
    if sampler is None:
        lo, hi = _box("bounds", bounds, dim)
        sampler = lambda k, m: jax.random.uniform(k, (m, dim), jnp.float32, lo, hi)  # noqa: E731
    elif not callable(sampler):
        raise ValueError(f"sampler must be a callable (key, m) -> (m, {dim}), got {sampler!r}")
    if u_bounds is None:
        if not world.ctrl_limited:
            raise ValueError("some actuators have no ctrlrange (ctrllimited false): give u_bounds=(lo, hi)")
        u_lo, u_hi = world.u_min, world.u_max
    else:
        u_lo, u_hi = _box("u_bounds", u_bounds, world.action_dim)

    k_x, k_u = jax.random.split(key)
    x = _sample_states(k_x, n, sampler, _lesion_mask(lesions, lesion_features), dim)
    u = jax.random.uniform(k_u, (n, world.action_dim), jnp.float32, u_lo, u_hi)
    if backend == "auto":
        smooth = world.constraint_rows == 0
        backend = "native" if (smooth and jax.default_backend() == "cpu") else "mjx"
    if backend == "native":
        x_next = jnp.asarray(native_step(world, x, u))
    else:
        x_next = world.batched_step()(x, u)
    return Dataset(x, u, jnp.asarray(x_next, jnp.float32))


__all__ = [
    "MJXWorld",
    "MJCFSource",
    "collect",
    "constraint_rows",
    "load_mj_model",
    "native_step",
    "substep_scan",
]
