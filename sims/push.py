"""The planar push world of the thesis's Chapter 3, simulated in MuJoCo MJX.

A box of 0.2 kg rests on a 10 m x 10 m table (coordinates [0, 10] x [0, 10] m). One *push* is a constant
1 N force for 1 s, applied at a point of the box's perimeter selected by the action u in [0, 1] and
directed perpendicular to that side, into the box. The force keeps the direction it had at the start
(a pusher moving in a straight line) and stays applied at the same point of the box, so an off-centre
push turns the box until the contact point swings behind its centre, as a point pusher does. After the push the box slides until friction stops it; `step` returns the pose at
rest, as in the thesis's quasi-static data tuples [start pose, action, end pose], pose = (x, y, theta).

Physics. The box is a MuJoCo body on three joints (slide x, slide y, hinge theta), integrated by MJX
(semi-implicit Euler, dt = 0.01 s, 100 steps per push). Table friction is dry (Coulomb) friction,
computed each step at the velocity level and applied as a generalised force (`qfrc_applied`): the
friction wrench is whatever stops the box within the step if that lies inside the friction limit
(sticking), otherwise the maximal-dissipation wrench on the limit (sliding) -- the rule a velocity-level
contact solver such as MuJoCo's applies, here without constraint rows, which MJX solves slowly on a CPU
(`sims.push_contact` is the world with contacts). The limit is the ellipsoidal limit surface of planar
sliding (Lee & Cutkosky 1991):
force mu*m*g, torque mu*m*g*r_t, r_t the mean distance of the contact patch from its centre under
uniform pressure, so a sliding box turns under a small torque while a resting one needs a large one.
Friction varies by region
(`Patch`): the coefficient is the one under the box's centre, the last matching patch winning.

Friction choice: mu = 0.48 on the normal table. A 1 N push on 0.2 kg against mu*m*g = 0.94 N leaves
0.058 N net, so a push through the centre of a side travels 0.16 m. An off-centre push turns the box,
and a turning box slides more easily (the limit surface trades force for torque), so the travel over
uniform random actions is 0.16-1.07 m, mean 0.75 m, with turns of up to ~3 rad. We chose mu so that the
shortest (centred) push is near the low end of the 0.1-0.5 m asked for and the mean push is ~0.75 m:
precise enough to reach a goal, long enough that episodes take ~10 pushes, not 30. Because 1 N is near
the friction limit, travel is very sensitive to mu: a slippery patch of mu = 0.40 sends a centred push
0.69 m (`SLIPPERY_FRICTION`), and mu = 0.45 sends it 0.33 m.

Holes: a region the box must not enter. Once the box's centre is inside a hole during a push, the box
falls in: it stops there, and `in_hole` of the returned pose is true.

Learning it: `PushEncoding` is the encoding a learned model of this world uses (`EMDN(3, 1,
encoding=PushEncoding())`): the push's world direction and its offset along the side in, the change along
and across the push out; `push_geometry` is the action's geometry that the world and the encoding share.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import ClassVar, NamedTuple, Sequence, Union

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from jax import Array

from dynamics.checks import (
    INT32_MAX,
    check_finite,
    check_int_at_least,
    check_last_dim,
    check_positive_int,
    check_real,
    check_real_tuple,
)
from dynamics.compile import cached, check_compiled_memory
from dynamics.data import Dataset  # what `collect` returns; sims.push.Dataset stays an alias
from dynamics.encoding import StateCoding, register_encoding, wrap_angle
from dynamics.protocol import ForwardModel, Prediction, broadcast_single
from sims._mjx import device, mjx

GRAVITY = 9.81
SLIPPERY_FRICTION = 0.40  # a slippery patch's coefficient in the experiments' worlds

# --------------------------------------------------------------------------------------------------
# Regions
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Circle:
    """A disc on the table: `center` (x, y) in m, `radius` in m."""

    center: tuple[float, float]
    radius: float

    def __post_init__(self):
        object.__setattr__(self, "center", check_real_tuple("Circle center", self.center, 2, scalar=False))
        object.__setattr__(self, "radius", check_real("Circle radius", self.radius, 0.0, low_open=True))

    def contains(self, xy: Array) -> Array:
        """xy: (..., 2) positions -> (...,) bool, true inside the disc."""
        d = jnp.asarray(xy)[..., :2] - jnp.asarray(self.center, jnp.float32)
        return jnp.sum(d * d, axis=-1) <= self.radius**2

    def to_json(self) -> dict:
        return {"circle": [*self.center, self.radius]}


@dataclass(frozen=True)
class Rect:
    """An axis-aligned rectangle on the table: corners `lo` = (x0, y0) and `hi` = (x1, y1) in m."""

    lo: tuple[float, float]
    hi: tuple[float, float]

    def __post_init__(self):
        object.__setattr__(self, "lo", check_real_tuple("Rect lo", self.lo, 2, scalar=False))
        object.__setattr__(self, "hi", check_real_tuple("Rect hi", self.hi, 2, scalar=False))
        if not (self.lo[0] < self.hi[0] and self.lo[1] < self.hi[1]):
            raise ValueError(f"Rect needs lo < hi in both coordinates, got lo={self.lo}, hi={self.hi}")

    def contains(self, xy: Array) -> Array:
        """xy: (..., 2) positions -> (...,) bool, true inside the rectangle."""
        xy = jnp.asarray(xy)[..., :2]
        lo, hi = jnp.asarray(self.lo, jnp.float32), jnp.asarray(self.hi, jnp.float32)
        return jnp.all((xy >= lo) & (xy <= hi), axis=-1)

    def to_json(self) -> dict:
        return {"rect": [*self.lo, *self.hi]}


Region = Union[Circle, Rect]


@dataclass(frozen=True)
class Patch:
    """A region of the table with its own friction coefficient (e.g. a slippery patch)."""

    region: Region
    friction: float

    def __post_init__(self):
        if not isinstance(self.region, (Circle, Rect)):
            raise ValueError(f"Patch region must be a Circle or Rect, got {type(self.region).__name__}")
        object.__setattr__(self, "friction", check_real("Patch friction", self.friction, 0.0))

    def to_json(self) -> dict:
        return {"region": self.region.to_json(), "friction": self.friction}


def parse_region(spec: str) -> Region:
    """Parse `circle:cx,cy,r` or `rect:x0,y0,x1,y1` (metres) into a `Circle` or `Rect`."""
    kind, _, rest = spec.partition(":")
    try:
        nums = [float(v) for v in rest.split(",")] if rest else []
    except ValueError:
        raise ValueError(f"region {spec!r}: numbers expected after ':', e.g. circle:5,5,1.5") from None
    kind = kind.strip().lower()
    if kind == "circle" and len(nums) == 3:
        return Circle((nums[0], nums[1]), nums[2])
    if kind == "rect" and len(nums) == 4:
        return Rect((nums[0], nums[1]), (nums[2], nums[3]))
    raise ValueError(f"region {spec!r}: expected circle:cx,cy,r or rect:x0,y0,x1,y1")


def region_from_json(obj: dict) -> Region:
    """Inverse of `Circle.to_json` / `Rect.to_json`."""
    if "circle" in obj:
        cx, cy, r = obj["circle"]
        return Circle((cx, cy), r)
    if "rect" in obj:
        x0, y0, x1, y1 = obj["rect"]
        return Rect((x0, y0), (x1, y1))
    raise ValueError(f"not a region: {obj!r}")


def any_contains(regions: Sequence[Region], xy: Array) -> Array:
    """(..., 2) -> (...,) bool: inside at least one of `regions` (false when there are none)."""
    inside = jnp.zeros(jnp.shape(xy)[:-1], bool)
    for r in regions:
        inside = inside | r.contains(xy)
    return inside


# --------------------------------------------------------------------------------------------------
# Configuration
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PushConfig:
    """The push world, in SI units. Defaults are the thesis's Section 3.3 setting.

    table_size:     (width, depth) of the table, m; poses live in [0, width] x [0, depth].
    box_size:       (length, width) of the box footprint, m.
    box_height:     m (only for the MJCF geometry).
    box_mass:       kg.
    push_force:     N, constant during a push.
    push_duration:  s.
    settle_time:    s of sliding after the push before the pose is read (the box is at rest long before:
                    a push leaves it at <= 1.1 m/s and mu*g stops that in < 0.3 s). `step` returns the pose
                    after push_duration + settle_time.
    dt:             simulation step, s.
    friction:       Coulomb coefficient of the table, >= 0 (collecting data needs > 0 and the box at rest
                    by settle_time: `check_collectable`).
    regions:        `Patch`es of other friction (e.g. slippery), last match wins.
    holes:          regions the box must not enter.
    """

    table_size: tuple[float, float] = (10.0, 10.0)
    box_size: tuple[float, float] = (0.3, 0.3)
    box_height: float = 0.1
    box_mass: float = 0.2
    push_force: float = 1.0
    push_duration: float = 1.0
    settle_time: float = 1.0
    dt: float = 0.01
    friction: float = 0.48
    regions: tuple[Patch, ...] = ()
    holes: tuple[Region, ...] = ()

    def __post_init__(self):
        object.__setattr__(self, "table_size", check_real_tuple("table_size", self.table_size, 2, scalar=False))
        object.__setattr__(self, "box_size", check_real_tuple("box_size", self.box_size, 2, scalar=False))
        object.__setattr__(self, "regions", tuple(self.regions))
        object.__setattr__(self, "holes", tuple(self.holes))
        for name in ("box_height", "box_mass", "push_force", "push_duration", "dt"):
            object.__setattr__(self, name, check_real(name, getattr(self, name), 0.0, low_open=True))
        for name in ("settle_time", "friction"):
            object.__setattr__(self, name, check_real(name, getattr(self, name), 0.0))
        if min(self.table_size) <= 0 or min(self.box_size) <= 0:
            raise ValueError(f"table_size and box_size must be > 0, got {self.table_size}, {self.box_size}")
        if max(self.box_size) >= min(self.table_size):
            raise ValueError(f"box_size {self.box_size} does not fit on table_size {self.table_size}")
        if self.push_duration < self.dt:
            raise ValueError(f"push_duration ({self.push_duration}) must be at least one step dt ({self.dt})")
        for p in self.regions:
            if not isinstance(p, Patch):
                raise ValueError(f"regions must hold Patch(region, friction), got {p!r}")
        for h in self.holes:
            if not isinstance(h, (Circle, Rect)):
                raise ValueError(f"holes must hold Circle or Rect, got {h!r}")

    @property
    def push_steps(self) -> int:
        return int(round(self.push_duration / self.dt))

    @property
    def settle_steps(self) -> int:
        return int(round(self.settle_time / self.dt))

    def replace(self, **changes) -> "PushConfig":
        return dataclasses.replace(self, **changes)

    def to_json(self) -> dict:
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        d["table_size"], d["box_size"] = list(self.table_size), list(self.box_size)
        d["regions"] = [p.to_json() for p in self.regions]
        d["holes"] = [h.to_json() for h in self.holes]
        return d

    @classmethod
    def from_json(cls, d: dict) -> "PushConfig":
        d = dict(d)
        d["regions"] = tuple(Patch(region_from_json(p["region"]), p["friction"]) for p in d.get("regions", ()))
        d["holes"] = tuple(region_from_json(h) for h in d.get("holes", ()))
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown PushConfig fields: {sorted(unknown)}")
        return cls(**d)


def mjcf(config: PushConfig) -> str:
    """The MJCF scene of the push world: a box on slide x, slide y and hinge theta over a table plane.

    The push force and table friction are generalised forces set by `PushWorld` each step; MuJoCo's
    own contacts are disabled (the table only carries the box, the box never leaves it vertically).
    """
    lx, ly = (s / 2 for s in config.box_size)
    hz = config.box_height / 2
    w, d = config.table_size
    return f"""
<mujoco model="fmplan_push_world">
  <option timestep="{config.dt}" integrator="Euler" gravity="0 0 -{GRAVITY}">
    <flag contact="disable"/>
  </option>
  <worldbody>
    <geom name="table" type="plane" pos="{w / 2} {d / 2} 0" size="{w / 2} {d / 2} 0.01" rgba="0.8 0.8 0.75 1"/>
    <body name="box" pos="0 0 {hz}">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="y" type="slide" axis="0 1 0"/>
      <joint name="theta" type="hinge" axis="0 0 1"/>
      <geom name="box" type="box" size="{lx} {ly} {hz}" mass="{config.box_mass}" rgba="0.2 0.4 0.8 1"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="fx" joint="x" gear="1"/>
    <motor name="fy" joint="y" gear="1"/>
    <motor name="tz" joint="theta" gear="1"/>
  </actuator>
</mujoco>
"""


def _mean_patch_radius(lx: float, ly: float, n: int = 400) -> float:
    """Mean distance from the centre of a uniform 2lx x 2ly rectangle (midpoint rule)."""
    gx = (np.arange(n) + 0.5) / n * 2 * lx - lx
    gy = (np.arange(n) + 0.5) / n * 2 * ly - ly
    return float(np.mean(np.hypot(gx[:, None], gy[None, :])))


# --------------------------------------------------------------------------------------------------
# The world
# --------------------------------------------------------------------------------------------------


class PushResult(NamedTuple):
    pose: Array  # (3,) pose at rest (or where the box fell into a hole)
    fell: Array  # () bool, the box entered a hole during the push


class PushWorldBase:
    """What a push world is apart from how it simulates the push: the action's geometry (`push_point`), the
    holes (`in_hole`), `step` and the zero-variance forward model, over the subclass's `config` (`PushConfig`)
    and `push(x, u) -> PushResult`. `PushWorld` and `sims.push_contact.PushContactWorld` are the two."""

    config: PushConfig

    def push_point(self, u: Array) -> tuple[Array, Array]:
        """Map u in [0, 1] (clipped) to a contact point and a unit push direction, both in the box frame.

        The perimeter is walked counter-clockwise from the corner (-lx, -ly): side 0 (y = -ly, pushed
        towards +y), side 1 (x = +lx, towards -x), side 2 (y = +ly, towards -y), side 3 (x = -lx,
        towards +x). u: (..., 1) or (...,) -> point (..., 2), direction (..., 2). (`push_geometry`.)
        """
        g = push_geometry(u, self.config.box_size)
        return g.point, g.direction

    def in_hole(self, x: Array) -> Array:
        """x: (..., 3) or (..., 2) -> (...,) bool: the box's centre is inside a hole."""
        return any_contains(self.config.holes, jnp.asarray(x)[..., :2])

    def push(self, x: Array, u: Array) -> PushResult:
        raise NotImplementedError

    def step(self, x: Array, u: Array) -> Array:
        """The pose at rest after one push: x (3,), u (1,) in [0, 1] (values outside are clipped) -> (3,).

        The pose is read after `push_duration + settle_time` s. Pure; jit and vmap it.
        """
        return self.push(x, u).pose

    def forward_model(self) -> ForwardModel:
        """This world as a zero-variance forward model (the thesis's physics-engine baseline).

        Build it from a deliberately different `PushConfig` (e.g. other friction) to play a
        mis-specified simulator. Broadcasts over leading axes of x (..., 3) and u (..., 1).
        """

        def model(x: Array, u: Array) -> Prediction:
            x, u = jnp.asarray(x, jnp.float32), jnp.asarray(u, jnp.float32)
            check_last_dim("x", x, 3)
            check_last_dim("u", u, 1)
            mean = broadcast_single(self.step, x, u, 3, 1)
            zeros = jnp.zeros_like(mean)
            return Prediction(mean, zeros, zeros)

        return model


class PushWorld(PushWorldBase):
    """The push world. `step`, `push`, `trajectory`, `in_hole` are pure and jit/vmap-able.

    >>> world = PushWorld(PushConfig())
    >>> x_next = world.step(jnp.array([5.0, 5.0, 0.0]), jnp.array([0.125]))  # centre of the -y side
    """

    def __init__(self, config: PushConfig | None = None, unroll: int = 1):
        """unroll: how many simulation steps one iteration of the push's `lax.scan` runs (speed only; the
        same numbers up to float rounding). Meant for GPUs, where the push world's throughput still rises
        with the batch at 8192 (a per-step-bound loop; `benchmarks/_hlo_profile.py` counts the kernels per
        step). On the CPU it does not help (benchmarks/RESULTS.md)."""
        self.unroll = check_int_at_least("unroll", unroll, 1, numpy=False)
        self.config = config = config if config is not None else PushConfig()
        self.mj_model = mujoco.MjModel.from_xml_string(mjcf(config))
        data = mujoco.MjData(self.mj_model)
        mujoco.mj_forward(self.mj_model, data)
        mass_matrix = np.zeros((3, 3))
        mujoco.mj_fullM(self.mj_model, data, mass_matrix)
        self.mass = jnp.asarray(np.diag(mass_matrix), jnp.float32)  # (m, m, I_zz)
        self.model = mjx.put_model(self.mj_model, device=device())
        self._data0 = mjx.make_data(self.model, device=device())
        lx, ly = (s / 2 for s in config.box_size)
        self._torsion_radius = _mean_patch_radius(lx, ly)

    # -- friction ----------------------------------------------------------------------------------

    def friction_at(self, xy: Array) -> Array:
        """(..., 2) -> (...,) Coulomb coefficient under the given positions."""
        mu = jnp.full(jnp.shape(xy)[:-1], self.config.friction, jnp.float32)
        for patch in self.config.regions:
            mu = jnp.where(patch.region.contains(xy), patch.friction, mu)
        return mu

    def _friction(self, qpos: Array, qvel: Array, f_ext: Array) -> Array:
        """Velocity-level dry friction of the table on the box as a generalised force (3,).

        The friction wrench w = (fx, fy, tau) is bounded by the ellipsoidal limit surface
        w^T A^-1 w <= 1, A = diag(f_max^2, f_max^2, tau_max^2), f_max = mu*m*g, tau_max = f_max*r_t.
        Sticking: if the wrench that stops the box within this step lies inside, it is applied.
        Sliding: otherwise the wrench of maximal dissipation, w = -A t / sqrt(t^T A t) for the twist t the
        box would have without friction, each component capped at what stops that component (so friction
        never reverses a motion within a step).
        """
        dt = self.config.dt
        mu = self.friction_at(qpos[:2])
        f_max = mu * self.mass[0] * GRAVITY
        a_diag = jnp.stack([f_max, f_max, f_max * self._torsion_radius]) ** 2
        twist = qvel + dt * f_ext / self.mass  # velocity after this step without friction
        stop = -self.mass * twist / dt  # wrench that brings the box to rest in this step
        sticks = jnp.sum(stop * stop / jnp.maximum(a_diag, 1e-30)) <= 1.0
        slide = -a_diag * twist / jnp.sqrt(jnp.sum(a_diag * twist * twist) + 1e-30)
        slide = jnp.sign(slide) * jnp.minimum(jnp.abs(slide), jnp.abs(stop))
        return jnp.where(sticks, stop, slide)

    def _push_force(self, qpos: Array, point: Array, force: Array) -> Array:
        """The push as a generalised force on (x, y, theta): the world-frame `force` (2,) applied at the
        body-frame contact `point` (2,), i.e. the force and its torque about the box's centre."""
        r = _rotation(qpos[2]) @ point
        torque = r[0] * force[1] - r[1] * force[0]
        return jnp.concatenate([force, torque[None]])

    # -- simulation ------------------------------------------------------------------------------

    def _simulate(self, x: Array, u: Array):
        """Scan the push and the settling; returns the final (qpos, fell) and per-step qpos."""
        cfg = self.config
        x = jnp.asarray(x, jnp.float32)
        point, direction = self.push_point(u)
        force = self.config.push_force * (_rotation(x[2]) @ direction)  # fixed in the world during the push
        n_push, n_total = cfg.push_steps, cfg.push_steps + cfg.settle_steps
        data = self._data0.replace(qpos=x, qvel=jnp.zeros(3, jnp.float32))

        def body(carry, t):
            data, fell = carry
            pushing = t < n_push
            f_push = jnp.where(pushing & ~fell, self._push_force(data.qpos, point, force), 0.0)
            f_fric = self._friction(data.qpos, data.qvel, f_push)
            qvel = jnp.where(fell, 0.0, data.qvel)
            data = data.replace(qvel=qvel, qfrc_applied=jnp.where(fell, 0.0, f_push + f_fric))
            data = mjx.step(self.model, data)
            fell = fell | self.in_hole(data.qpos)
            return (data, fell), data.qpos

        (data, fell), qpos_traj = jax.lax.scan(body, (data, self.in_hole(x)), jnp.arange(n_total),
                                               unroll=min(self.unroll, n_total))
        return data.qpos, fell, qpos_traj

    def push(self, x: Array, u: Array) -> PushResult:
        """One push from rest. x: (3,) pose, u: (1,) action (clipped to [0, 1]) -> `PushResult`.

        Meant for one item: vmap it for batches. theta of the result is wrapped to (-pi, pi].
        """
        x, u = _check_item(x, u)
        qpos, fell, _ = self._simulate(x, u)
        return PushResult(wrap_pose(qpos), fell)

    def trajectory(self, x: Array, u: Array) -> Array:
        """The pose at every simulation step of one push and its settling: (push_steps + settle_steps, 3)."""
        x, u = _check_item(x, u)
        return self._simulate(x, u)[2]


class PushGeometry(NamedTuple):
    """Where and which way an action pushes, in the box frame (`push_geometry`).

    point: (..., 2) contact point (m).  direction: (..., 2) unit push direction, into the box.
    side: (...,) int32 side 0-3.  offset: (...,) signed distance (m) of the point from its side's middle,
    positive counter-clockwise along the perimeter, so a push at offset > 0 turns the box counter-clockwise.
    """

    point: Array
    direction: Array
    side: Array
    offset: Array


def push_geometry(u: Array, box_size: tuple[float, float]) -> PushGeometry:
    """The contact point, push direction, side and offset of actions u in [0, 1] (clipped) on a box of
    footprint `box_size` (m); u: (..., 1) or (...,). The perimeter is walked counter-clockwise from the
    corner (-lx, -ly): s = u · 4(lx + ly) mod the perimeter, side k covers [b_k, b_k+1) with
    b = (0, 2lx, 2lx + 2ly, 4lx + 2ly), and offset = s − b_k − (length of side k) / 2."""
    lx, ly = (float(v) / 2 for v in box_size)
    perimeter = 4 * (lx + ly)
    u = jnp.clip(jnp.asarray(u, jnp.float32), 0.0, 1.0)
    u = u[..., 0] if u.ndim and u.shape[-1] == 1 else u
    l0, l1 = 2 * lx, 2 * ly
    b1, b2, b3 = l0, l0 + l1, 2 * l0 + l1
    s = jnp.mod(u * perimeter, perimeter)  # u = 1 is the same corner as u = 0
    px = jnp.where(s < b1, -lx + s, jnp.where(s < b2, lx, jnp.where(s < b3, lx - (s - b2), -lx)))
    py = jnp.where(s < b1, -ly, jnp.where(s < b2, -ly + (s - b1), jnp.where(s < b3, ly, ly - (s - b3))))
    dx = jnp.where(s < b1, 0.0, jnp.where(s < b2, -1.0, jnp.where(s < b3, 0.0, 1.0)))
    dy = jnp.where(s < b1, 1.0, jnp.where(s < b2, 0.0, jnp.where(s < b3, -1.0, 0.0)))
    side = jnp.where(s < b1, 0, jnp.where(s < b2, 1, jnp.where(s < b3, 2, 3))).astype(jnp.int32)
    offset = jnp.where(s < b1, s - lx, jnp.where(s < b2, s - b1 - ly, jnp.where(s < b3, s - b2 - lx, s - b3 - ly)))
    return PushGeometry(jnp.stack([px, py], -1), jnp.stack([dx, dy], -1), side, offset)


@register_encoding
@dataclass(frozen=True)
class PushEncoding:
    """The push action as a push: E-MDN features and output frame of the push world (`dynamics.encoding.Encoding`).

    A push moves the box along its direction ψ = θ + φ_side (φ_side the pushed side's inward normal in the
    box frame) by a travel, and turns it, that depend on where along the side it pushes; on the default
    table the change is exactly along ψ (across it: 1.7 µm spread, float rounding). So the model sees

        features = (x, y, cos ψ, sin ψ, offset[, depth]),   δ = (R(ψ)ᵀ Δxy, Δθ),

    offset (m) the signed contact point along the side (`push_geometry`), depth (m) the distance from the
    centre to the pushed side (only for a box that is not square), and it predicts δ: (travel along ψ,
    slip across ψ, turn). `from_local` rotates its moments back: mean R(ψ) δxy, variance diag(R diag(v) Rᵀ).
    With `heading` false, cos ψ and sin ψ are left out (the outcome on a uniform table does not depend on
    them; with friction patches the push's world direction decides where the box slides).

    The E-MDN standardises each output by its own std, the across-ψ one too (1.7e-6 m on the default table):
    it then states σ ≈ 2 µm across the push, the data's own spread, and that output adds ≈ −12 nats to its
    held-out NLL (see the comment below).

    box_size: the box footprint (m), as in `PushConfig` (`PushEncoding.for_world`).  heading: see above.
    """

    # Measured (benchmarks/push_accuracy.py; benchmarks/RESULTS.md, "Push accuracy"): flooring the across-ψ
    # output's scale at 1e-3, 1e-2 or 1e-1 of the along-ψ std, or sharing one in-plane scale, puts its σ on
    # the E-MDN's lower bound, whose stiff NLL gradient (residual / σ²) then drives the shared layers: held-out
    # position error 0.043, 0.006-0.25 (3 fit keys), 0.023 and 0.155 m, against 0.0046-0.0058 m unfloored.

    name: ClassVar[str] = "push"
    state_dim: ClassVar[int] = 3
    action_dim: ClassVar[int] = 1
    angle_dims: ClassVar[tuple[int, ...]] = (2,)
    plain_dims: ClassVar[tuple[int, ...]] = (0, 1)

    box_size: tuple[float, float] = PushConfig.box_size
    heading: bool = True

    def __post_init__(self):
        object.__setattr__(self, "box_size", check_real_tuple("PushEncoding box_size", self.box_size, 2, scalar=False))
        if min(self.box_size) <= 0:
            raise ValueError(f"PushEncoding box_size must be > 0, got {self.box_size}")
        if not isinstance(self.heading, bool):
            raise ValueError(f"PushEncoding heading must be a bool, got {self.heading!r}")

    @classmethod
    def for_world(cls, config: PushConfig | None = None, **kw) -> "PushEncoding":
        """The encoding of pushes in the world `config` (default `PushConfig()`)."""
        return cls((config or PushConfig()).box_size, **kw)

    @property
    def _square(self) -> bool:
        return self.box_size[0] == self.box_size[1]

    @property
    def feature_dim(self) -> int:
        return 3 + 2 * self.heading + (not self._square)

    def _push(self, x: Array, u: Array) -> tuple[Array, Array, Array]:
        """cos ψ, sin ψ (...) of the push direction in the world, and the push geometry, over broadcast leads."""
        g = push_geometry(u, self.box_size)
        theta = jnp.asarray(x, jnp.float32)[..., 2]
        c, s = jnp.cos(theta), jnp.sin(theta)
        dx, dy = g.direction[..., 0], g.direction[..., 1]
        return c * dx - s * dy, s * dx + c * dy, g

    def features(self, x: Array, u: Array) -> Array:
        """x: (..., 3) pose, u: (..., 1) -> (..., feature_dim) = (x, y, [cos ψ, sin ψ,] offset[, depth])."""
        x, u = jnp.asarray(x, jnp.float32), jnp.asarray(u, jnp.float32)
        lead = jnp.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        x, u = jnp.broadcast_to(x, lead + (3,)), jnp.broadcast_to(u, lead + (1,))
        cos_psi, sin_psi, g = self._push(x, u)
        parts = [x[..., 0], x[..., 1]]
        if self.heading:
            parts += [cos_psi, sin_psi]
        parts.append(g.offset)
        if not self._square:
            half = jnp.asarray([self.box_size[1], self.box_size[0]] * 2, jnp.float32) / 2
            parts.append(half[g.side])
        return jnp.stack(parts, -1)

    def feature_index(self, dims: tuple[int, ...]) -> tuple[int, ...]:
        """Feature entries of the raw state entries `dims` (x -> 0, y -> 1)."""
        for d in dims:
            if d not in (0, 1):
                raise ValueError(f"state entry {d} is not a plain feature of the push encoding (plain: (0, 1))")
        return tuple(int(d) for d in dims)

    def delta(self, x: Array, x_next: Array) -> Array:
        """Δ = x_next − x (..., 3), Δθ wrapped to (−π, π]."""
        return _POSE_CODING.delta(x, x_next)

    def compose(self, x: Array, delta: Array) -> Array:
        """x + Δ (..., 3), θ wrapped to (−π, π]."""
        return _POSE_CODING.compose(x, delta)

    def to_local(self, x: Array, u: Array, delta: Array) -> Array:
        """δ = (R(ψ)ᵀ Δxy, Δθ) (..., 3): the change along and across the push, and the turn."""
        c, s, _ = self._push(x, u)
        delta = jnp.asarray(delta, jnp.float32)
        a = c * delta[..., 0] + s * delta[..., 1]
        b = -s * delta[..., 0] + c * delta[..., 1]
        return jnp.stack([a, b, delta[..., 2]], -1)

    def from_local(self, x: Array, u: Array, local: Array, var: Array) -> tuple[Array, Array]:
        """World-frame mean R(ψ) δ and variance diag(R diag(v) Rᵀ) (..., 3); local, var may have extra
        leading (member) axes."""
        c, s, _ = self._push(x, u)
        local, var = jnp.asarray(local), jnp.asarray(var)
        mean = jnp.stack([c * local[..., 0] - s * local[..., 1], s * local[..., 0] + c * local[..., 1],
                          local[..., 2]], -1)
        c2, s2 = c * c, s * s
        var = jnp.stack([c2 * var[..., 0] + s2 * var[..., 1], s2 * var[..., 0] + c2 * var[..., 1], var[..., 2]], -1)
        return mean, var

    def to_dict(self) -> dict:
        return {"box_size": list(self.box_size), "heading": self.heading}


_POSE_CODING = StateCoding(3, 1, (2,))


def _rotation(theta: Array) -> Array:
    c, s = jnp.cos(theta), jnp.sin(theta)
    return jnp.array([[c, -s], [s, c]])


def _check_item(x, u) -> tuple[Array, Array]:
    """Validate one pose (3,) and one action (1,) (values only when concrete, i.e. outside jit)."""
    x, u = jnp.asarray(x, jnp.float32), jnp.asarray(u, jnp.float32)
    if x.shape != (3,):
        raise ValueError(f"x must be one pose of shape (3,) (vmap for batches), got {x.shape}")
    if u.shape != (1,):
        raise ValueError(f"u must be one action of shape (1,) (vmap for batches), got {u.shape}")
    check_finite("x", x)
    check_finite("u", u)
    return x, u


def wrap_pose(x: Array) -> Array:
    """(..., 3) poses with theta wrapped to (-pi, pi]."""
    return jnp.concatenate([x[..., :2], wrap_angle(x[..., 2:3])], axis=-1)


# --------------------------------------------------------------------------------------------------
# Data collection
# --------------------------------------------------------------------------------------------------


def free_space_fraction(world: PushWorld, lesions: Sequence[Region] = (), grid: int = 200) -> float:
    """Fraction of the table's start area (box kept on the table) outside every lesion and hole."""
    lo, hi = start_bounds(world.config)
    gx = jnp.linspace(lo[0], hi[0], grid)
    gy = jnp.linspace(lo[1], hi[1], grid)
    xy = jnp.stack(jnp.meshgrid(gx, gy, indexing="ij"), -1)
    blocked = any_contains(tuple(lesions) + world.config.holes, xy)
    return float(jnp.mean(~blocked))


def start_bounds(config: PushConfig) -> tuple[tuple[float, float], tuple[float, float]]:
    """Lower and upper corners of the start positions: the table, less half the box's diagonal."""
    margin = 0.5 * math.hypot(*config.box_size)
    (w, d) = config.table_size
    return (margin, margin), (w - margin, d - margin)


def _sample_starts(world: PushWorld, key: Array, n: int, lesions: Sequence[Region]) -> Array:
    """n start poses, uniform over the table outside lesions and holes (rejection sampling)."""
    lo, hi = (jnp.asarray(b, jnp.float32) for b in start_bounds(world.config))
    blocked_regions = tuple(lesions) + world.config.holes
    frac = free_space_fraction(world, lesions)
    chunks, have = [], 0
    while have < n:
        key, kxy, kth = jax.random.split(key, 3)
        m = int(1.2 * (n - have) / max(frac, 1e-3)) + 16
        xy = jax.random.uniform(kxy, (m, 2), minval=lo, maxval=hi)
        th = jax.random.uniform(kth, (m, 1), minval=-jnp.pi, maxval=jnp.pi)
        keep = np.asarray(~any_contains(blocked_regions, xy))
        chunk = jnp.concatenate([xy, th], -1)[keep]
        chunks.append(chunk)
        have += int(chunk.shape[0])
    return jnp.concatenate(chunks)[:n]


def check_collectable(config: PushConfig) -> None:
    """Refuse a world whose pushes give no transition to learn (ValueError): the pose is read settle_time after
    the push and must be where the push left the box, at rest. With μ the lowest friction of the table and its
    patches, a push of force F for T s leaves the box (mass m) at most at v = (F/m − μ g) T, which friction
    stops within v / (μ g) s; that must not exceed settle_time, and μ = 0 never stops it."""
    mu = min([config.friction, *(p.friction for p in config.regions)])
    if not mu > 0:
        raise ValueError(f"friction {mu:g} (of the table or a patch): a pushed box would slide for ever, so the pose "
                         "read after settle_time is not where the push left it; give every friction > 0")
    v = max(0.0, config.push_force / config.box_mass - mu * GRAVITY) * config.push_duration
    stop = v / (mu * GRAVITY)
    if stop > config.settle_time:
        raise ValueError(f"at friction {mu:g} a pushed box slides up to {stop:.2f} s after the push, longer than "
                         f"settle_time {config.settle_time:g} s: its pose would be read while it still moves; give "
                         f"settle_time >= {stop:.2f} or more friction")


def collect(world: PushWorld, key: Array, n: int, lesions: Sequence[Region] = ()) -> Dataset:
    """Collect n random pushes: starts uniform over the table outside `lesions` and holes, actions
    uniform in [0, 1]; all n pushes are simulated in one vmapped, jit-compiled MJX call.

    The same key gives the same data. Returns a `Dataset` of float32 arrays. A world whose box does not come to
    rest (`check_collectable`) and an n whose simulation would not fit the machine's memory
    (`dynamics.compile.check_compiled_memory`) are refused before any push is simulated.
    """
    n = check_positive_int("n", n, INT32_MAX)
    check_collectable(world.config)
    lesions = tuple(lesions)
    for r in lesions:
        if not isinstance(r, (Circle, Rect)):
            raise ValueError(f"lesions must hold Circle or Rect regions, got {r!r}")
    if free_space_fraction(world, lesions) == 0.0:
        raise ValueError("lesions and holes cover the whole table: no start pose is left to sample")
    shapes = (jax.ShapeDtypeStruct((n, 3), jnp.float32), jax.ShapeDtypeStruct((n, 1), jnp.float32))
    check_compiled_memory(f"simulating {n} pushes", _batched_jit(world), *shapes, hint="collect fewer pushes (n)")
    k_start, k_u = jax.random.split(key)
    x = _sample_starts(world, k_start, n, lesions)
    u = jax.random.uniform(k_u, (n, 1), jnp.float32)
    x_next = batched_step(world)(x, u)
    return Dataset(x.astype(jnp.float32), u, x_next.astype(jnp.float32))


def _batched_jit(world: PushWorld):
    return cached(world, "batched_step", lambda: jax.jit(jax.vmap(world.step)))


def batched_step(world: PushWorld):
    """A jit-compiled `vmap(world.step)`: x (n, 3), u (n, 1) -> (n, 3), kept in the compile cache per world."""
    return _checked(_batched_jit(world))


def _checked(fn):
    def run(x, u):
        check_last_dim("x", x, 3)
        check_last_dim("u", u, 1)
        check_finite("x", x)
        check_finite("u", u)
        return fn(jnp.asarray(x, jnp.float32), jnp.asarray(u, jnp.float32))

    return run
