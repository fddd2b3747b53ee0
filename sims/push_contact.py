"""The contact-rich push world: a pusher body pushes the box through MuJoCo contacts (issue 17).

`sims.push.PushWorld` applies the push as a force at a point of the box and the table's friction as a
computed generalised force. Here both are MuJoCo contacts (`sims/assets/push_contact.xml`): a sphere
pusher (2 cm radius, 0.05 kg, on two horizontal slide joints at the box's mid-height) is driven by a
constant world-frame force of `push_force` N for `push_duration` s along the pushed side's inward normal,
starting in touch with the side at the point the action selects (`sims.push.push_geometry`); the box is a
free body on the table plane. After the push the pusher is withdrawn and the box slides to rest.
Slip of the pusher along the side, the box turning about the contact, loss of contact at a corner, the
pusher's own mass and the table's pressure on the box's corners are then part of the outcome.

Same interface as `PushWorld` (both are `sims.push.PushWorldBase`s) -- `PushConfig`, state x = (x, y, θ),
action u in [0, 1], holes, `step`/`push`/`in_hole`/`forward_model`/`push_point` -- so `sims.push.collect` and the push experiments
run on it unchanged. Friction patches (`PushConfig.regions`) are refused: MuJoCo's friction belongs to a
geom pair, not to a place.

Contacts (condim, cone: see the MJCF's header): box-table condim 3 at the four corner contacts, pusher-box
condim 3, elliptic cones, impratio 10, implicitfast integration at dt = 5 ms (`timestep`).

Backends. `backend="native"` (default): `step` is a `jax.pure_callback` into native MuJoCo,
`mujoco.rollout` over all host threads (pure, jit- and vmap-able: a vmapped call becomes one batched
rollout). `backend="mjx"`: `step` is an MJX `lax.scan`, for accelerators. `native_push` and `mjx_push` give
both for a batch; tests/test_push_contact.py checks that they agree; benchmarks/push_contact.py times them.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from jax import Array
from mujoco import rollout

from dynamics.checks import check_choice, check_int_at_least, check_real
from dynamics.compile import cached
from sims._mjx import device, mjx
from sims.push import PushConfig, PushResult, PushWorldBase, _check_item, wrap_pose

ASSET = Path(__file__).parent / "assets" / "push_contact.xml"
PUSHER_RADIUS = 0.02  # m, the sphere's radius in the MJCF
_AWAY = -100.0  # m: where the pusher is put after the push, far from any box on the table
BACKENDS = ("native", "mjx")
# The table's Coulomb coefficient of the contact world in the experiments (H2's reality). With a 1 N push on
# 0.2 kg the push is near the friction limit, as in `sims.push`: at the simplified world's mu = 0.48 a centred
# push moved the box 3 mm (pusher friction 0.3) to 7 cm (0.1) in 1 s + 1 s, so the contact world is not
# usable there; at 0.40 a centred push travels 0.50 m and 128 random pushes 0.12-0.52 m, mean 0.26 m, turns
# |dtheta| 0.79 rad on average (native, dt 5 ms; .scratch sweep of mu, pusher friction 0.1/0.3, height 2/5 cm).
CONTACT_FRICTION = 0.40


def contact_model(config: PushConfig, timestep: float = 0.005, pusher_friction: float = 0.3,
                  pusher_mass: float = 0.05, pusher_height: float | None = None) -> mujoco.MjModel:
    """The shipped MJCF with `config`'s table, box size/height/mass and table friction (MjSpec edits).

    timestep: s per physics step; pusher_friction: Coulomb coefficient pusher-box; pusher_mass: kg;
    pusher_height: m, the pusher's centre above the table (default half the box's height).
    """
    spec = mujoco.MjSpec.from_file(str(ASSET))
    spec.option.timestep = timestep
    w, d = config.table_size
    lx, ly = (s / 2 for s in config.box_size)
    hz = config.box_height / 2
    table = spec.geom("table")
    table.pos, table.size = [w / 2, d / 2, 0.0], [w / 2, d / 2, 0.01]
    box = spec.body("box")
    box.pos = [w / 2, d / 2, hz]
    g = spec.geom("box")
    g.size, g.mass = [lx, ly, hz], config.box_mass
    spec.body("pusher").pos = [0.0, 0.0, hz if pusher_height is None else pusher_height]
    spec.geom("pusher").mass = pusher_mass
    for pair in spec.pairs:
        mu = config.friction if pair.name == "box_table" else pusher_friction
        pair.friction = [mu, mu, 0.005, 0.0001, 0.0001]
    return spec.compile()


class PushContactWorld(PushWorldBase):
    """The push world with a pusher body and MuJoCo contacts. `step`, `push`, `in_hole` are pure and
    jit/vmap-able (`backend` "native": a host callback into `mujoco.rollout`; "mjx": an MJX scan).

    >>> world = PushContactWorld(PushConfig())
    >>> x_next = world.step(jnp.array([5.0, 5.0, 0.0]), jnp.array([0.125]))  # centre of the -y side

    Attributes: config (`PushConfig`), mj_model / model (MuJoCo / MJX), backend, threads (host threads of
    the native rollout), push_steps / settle_steps (physics steps), z_rest (m, the resting box's height).
    """

    def __init__(self, config: PushConfig | None = None, backend: str = "native", *, timestep: float = 0.005,
                 pusher_friction: float = 0.3, pusher_mass: float = 0.05, threads: int | None = None):
        """config: the push world's `PushConfig` (no friction `regions`); backend: "native" or "mjx";
        timestep (s), pusher_friction, pusher_mass (kg): the pusher's contact; threads: host threads of the
        native rollout (default all CPUs)."""
        self.config = config = config if config is not None else PushConfig()
        if config.regions:
            raise ValueError("PushContactWorld has no friction patches (config.regions): MuJoCo's friction "
                             "belongs to a geom pair, not a place; use sims.push.PushWorld for patches")
        self.backend = check_choice("backend", backend, BACKENDS)
        timestep = check_real("timestep", timestep, 0.0, low_open=True)
        pusher_mass = check_real("pusher_mass", pusher_mass, 0.0, low_open=True)
        pusher_friction = check_real("pusher_friction", pusher_friction, 0.0)
        threads = (os.cpu_count() or 1) if threads is None else threads
        self.threads = check_int_at_least("threads", threads, 1, numpy=False)
        self.timestep, self.pusher_friction, self.pusher_mass = timestep, pusher_friction, pusher_mass
        self.mj_model = contact_model(config, timestep, pusher_friction, pusher_mass)
        self.push_steps = int(round(config.push_duration / timestep))
        self.settle_steps = int(round(config.settle_time / timestep))
        self._spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        self._nstate = mujoco.mj_stateSize(self.mj_model, self._spec)
        self._t = mujoco.mj_stateSize(self.mj_model, mujoco.mjtState.mjSTATE_TIME)  # qpos starts after time
        self._datas = [mujoco.MjData(self.mj_model) for _ in range(threads)]
        self.z_rest = self._rest_height()
        self._model = None  # the mjx.Model, made on first use (put_model costs ~0.1 s)

    # -- friction ------------------------------------------------------------------------------------

    def friction_at(self, xy: Array) -> Array:
        """(..., 2) -> (...,) the table's Coulomb coefficient (uniform here)."""
        return jnp.full(jnp.shape(xy)[:-1], self.config.friction, jnp.float32)

    @property
    def model(self) -> mjx.Model:
        if self._model is None:
            self._model = mjx.put_model(self.mj_model, device=device())
        return self._model

    # -- initial state -------------------------------------------------------------------------------

    def _rest_height(self) -> float:
        """The box's height (m) at rest on the soft table contact: 0.5 s of settling from z = h/2."""
        m, d = self.mj_model, mujoco.MjData(self.mj_model)
        d.qpos[7:9] = _AWAY
        for _ in range(int(0.5 / m.opt.timestep)):
            mujoco.mj_step(m, d)
        return float(d.qpos[2])

    def initial_qpos(self, x, u) -> np.ndarray:
        """qpos (n, 9) at the start of pushes from poses x (n, 3) with actions u (n, 1): the box upright at
        rest height, the pusher touching the side at the action's point; and the world force (n, 2), N."""
        x, u = np.asarray(x, np.float64), np.asarray(u, np.float64)
        point, direction = (np.asarray(a, np.float64) for a in self.push_point(u))
        c, s = np.cos(x[:, 2]), np.sin(x[:, 2])
        rot = lambda v: np.stack([c * v[:, 0] - s * v[:, 1], s * v[:, 0] + c * v[:, 1]], -1)  # noqa: E731
        d_world = rot(direction)
        pusher = x[:, :2] + rot(point) - PUSHER_RADIUS * d_world
        qpos = np.zeros((x.shape[0], 9))
        qpos[:, :2], qpos[:, 2] = x[:, :2], self.z_rest
        qpos[:, 3], qpos[:, 6] = np.cos(x[:, 2] / 2), np.sin(x[:, 2] / 2)
        qpos[:, 7:9] = pusher
        return qpos, self.config.push_force * d_world

    # -- native --------------------------------------------------------------------------------------

    def _rollout(self, state: np.ndarray, ctrl: np.ndarray, nstep: int) -> np.ndarray:
        n = state.shape[0]
        control = np.broadcast_to(ctrl[:, None, :], (n, nstep, 2)).copy()
        out, _ = rollout.rollout(self.mj_model, self._datas, state, control, nstep=nstep,
                                 initial_warmstart=np.zeros((n, self.mj_model.nv)))
        return out

    def native_trajectory(self, x, u) -> np.ndarray:
        """Native MuJoCo: qpos (n, push_steps + settle_steps, 9) of pushes from x (n, 3) with u (n, 1)."""
        qpos0, force = self.initial_qpos(x, u)
        n, t = qpos0.shape[0], self._t
        state = np.zeros((n, self._nstate))
        state[:, t:t + 9] = qpos0
        pushed = self._rollout(state, force, self.push_steps)
        state = pushed[:, -1].copy()
        state[:, t + 7:t + 9] = _AWAY  # withdraw the pusher, at rest
        state[:, t + 9 + 6:t + 9 + 8] = 0.0
        settled = self._rollout(state, np.zeros_like(force), self.settle_steps)
        return np.concatenate([pushed, settled], 1)[..., t:t + 9]

    def native_push(self, x, u) -> tuple[np.ndarray, np.ndarray]:
        """Native MuJoCo pushes: x (n, 3), u (n, 1) -> poses at rest (n, 3) float32, fell (n,) bool."""
        x = np.asarray(x, np.float32).reshape(-1, 3)
        u = np.asarray(u, np.float32).reshape(-1, 1)
        if x.shape[0] == 0:
            return np.zeros((0, 3), np.float32), np.zeros(0, bool)
        q = self.native_trajectory(x, u)
        poses = np.concatenate([q[..., :2], _yaw(q[..., 3:7])[..., None]], -1)
        return self._first_fall(x, poses)

    def _first_fall(self, x: np.ndarray, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The final pose, or the pose where the centre first entered a hole (then fell true)."""
        if not self.config.holes:
            return np.asarray(wrap_pose(jnp.asarray(poses[:, -1], jnp.float32))), np.zeros(x.shape[0], bool)
        inside = np.asarray(self.in_hole(poses))  # (n, steps)
        start_in = np.asarray(self.in_hole(x))
        fell = start_in | inside.any(1)
        first = np.argmax(inside, 1)
        end = np.where(start_in[:, None], x, poses[np.arange(len(x)), np.where(inside.any(1), first, -1)])
        return np.asarray(wrap_pose(jnp.asarray(end, jnp.float32))), fell

    # -- MJX -----------------------------------------------------------------------------------------

    def _mjx_qpos(self, x: Array, u: Array) -> tuple[Array, Array]:
        """`initial_qpos` for one item in JAX: qpos (9,), force (2,)."""
        point, direction = self.push_point(u)
        c, s = jnp.cos(x[2]), jnp.sin(x[2])
        rot = jnp.array([[c, -s], [s, c]])
        d_world = rot @ direction
        pusher = x[:2] + rot @ point - PUSHER_RADIUS * d_world
        qpos = jnp.concatenate([x[:2], jnp.array([self.z_rest, 1.0, 0.0, 0.0, 0.0]), pusher])
        qpos = qpos.at[3].set(jnp.cos(x[2] / 2)).at[6].set(jnp.sin(x[2] / 2))
        return qpos, self.config.push_force * d_world

    def mjx_trajectory(self, x: Array, u: Array) -> Array:
        """MJX: qpos (push_steps + settle_steps, 9) of one push; x (3,), u (1,). Pure; vmap for batches."""
        x, u = jnp.asarray(x, jnp.float32), jnp.asarray(u, jnp.float32)
        qpos, force = self._mjx_qpos(x, u)
        model = self.model
        data = mjx.make_data(model).replace(qpos=qpos, ctrl=force)
        n_push = self.push_steps

        def body(data, t):
            away = t == n_push  # withdraw the pusher at the end of the push
            qpos = jnp.where(away, data.qpos.at[7:9].set(_AWAY), data.qpos)
            qvel = jnp.where(away, data.qvel.at[6:8].set(0.0), data.qvel)
            data = data.replace(qpos=qpos, qvel=qvel, ctrl=jnp.where(t < n_push, force, 0.0))
            data = mjx.step(model, data)
            return data, data.qpos

        return jax.lax.scan(body, data, jnp.arange(self.push_steps + self.settle_steps))[1]

    def mjx_push_one(self, x: Array, u: Array) -> PushResult:
        """MJX push of one item: `PushResult(pose (3,), fell ())`."""
        q = self.mjx_trajectory(x, u)
        poses = jnp.concatenate([q[:, :2], _yaw(q[:, 3:7])[:, None]], -1)
        if not self.config.holes:
            return PushResult(wrap_pose(poses[-1]), jnp.asarray(False))
        inside = self.in_hole(poses)
        start_in = self.in_hole(x)
        end = jnp.where(inside.any(), poses[jnp.argmax(inside)], poses[-1])
        end = jnp.where(start_in, jnp.asarray(x, jnp.float32), end)
        return PushResult(wrap_pose(end), start_in | inside.any())

    def mjx_push(self, x, u) -> tuple[np.ndarray, np.ndarray]:
        """MJX pushes of a batch (jit-compiled vmap, in the compile cache): x (n, 3), u (n, 1) -> poses, fell."""
        fn = cached(self, "mjx_push", lambda: jax.jit(jax.vmap(self.mjx_push_one)))
        r = fn(jnp.asarray(x, jnp.float32), jnp.asarray(u, jnp.float32))
        return np.asarray(r.pose), np.asarray(r.fell)

    # -- the world's interface -----------------------------------------------------------------------

    def _push(self, x: Array, u: Array) -> PushResult:
        if self.backend == "mjx":
            return self.mjx_push_one(x, u)
        shapes = (jax.ShapeDtypeStruct(x.shape[:-1] + (3,), jnp.float32), jax.ShapeDtypeStruct(x.shape[:-1], jnp.bool_))

        def host(x, u):
            lead = np.shape(x)[:-1]
            pose, fell = self.native_push(x, np.broadcast_to(u, lead + (1,)))
            return pose.reshape(lead + (3,)), fell.reshape(lead)

        pose, fell = jax.pure_callback(host, shapes, x, u, vmap_method="broadcast_all")
        return PushResult(pose, fell)

    def push(self, x: Array, u: Array) -> PushResult:
        """One push from rest. x: (3,) pose, u: (1,) action (clipped to [0, 1]) -> `PushResult`; vmap for batches."""
        x, u = _check_item(x, u)
        return self._push(x, u)

    def replace(self, **changes) -> "PushContactWorld":
        """A world of the same kind with `PushConfig` fields changed."""
        return PushContactWorld(dataclasses.replace(self.config, **changes), self.backend, timestep=self.timestep,
                                pusher_friction=self.pusher_friction, pusher_mass=self.pusher_mass, threads=self.threads)


def _yaw(quat):
    """Heading (rad) of unit quaternions (..., 4) = (w, x, y, z): atan2(2(wz + xy), 1 − 2(y² + z²))."""
    xp = jnp if isinstance(quat, jax.Array) else np
    w, a, b, c = (quat[..., i] for i in range(4))
    return xp.arctan2(2 * (w * c + a * b), 1 - 2 * (b * b + c * c))


def contact_forces(world: PushContactWorld, x, u, steps: int | None = None) -> dict:
    """Native MuJoCo: contact forces (N, in each contact's frame: normal, two tangents) at each step of one
    push (x (3,), u (1,)) over the first `steps` steps (default the whole push).

    Returns {"normal": (k,), "tangent": (k, 2)} of the pusher-box contact over the k steps it is in touch,
    "table_normal": (j,), "table_tangent": (j, 2) of every box-table contact of every step, and "mu", the
    pusher-box friction coefficient.
    """
    m = world.mj_model
    d = mujoco.MjData(m)
    qpos, force = world.initial_qpos(np.asarray(x, np.float64)[None], np.asarray(u, np.float64)[None])
    d.qpos[:] = qpos[0]
    d.ctrl[:] = force[0]
    pusher, box, table = (mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n) for n in ("pusher", "box", "table"))
    out = {k: [] for k in ("normal", "tangent", "table_normal", "table_tangent")}
    f6 = np.zeros(6)
    for _ in range(world.push_steps if steps is None else steps):
        mujoco.mj_step(m, d)
        for i in range(d.ncon):
            c = d.contact[i]
            pair = {c.geom1, c.geom2}
            if pair not in ({pusher, box}, {box, table}):
                continue
            mujoco.mj_contactForce(m, d, i, f6)
            pre = "" if pair == {pusher, box} else "table_"
            out[pre + "normal"].append(f6[0])
            out[pre + "tangent"].append(f6[1:3].copy())
    res = {k: np.asarray(v).reshape((-1, 2) if "tangent" in k else (-1,)) for k, v in out.items()}
    return res | {"mu": world.pusher_friction}


__all__ = ["ASSET", "CONTACT_FRICTION", "PushContactWorld", "contact_forces", "contact_model"]
