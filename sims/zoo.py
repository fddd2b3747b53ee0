"""The model zoo: seven systems, each a real MuJoCo model stepped by an fmplan world, to benchmark forward models on.

Every system has a sampling box of states, random actions uniform over its control range, and a lesion: a
disc in a 2-D feature of the state (``lesion_features(x)``, or ``x[..., :2]``) where the training data have
no state. `zoo_data` draws train and held-out transitions (both outside the lesion), `lesion_probes` states
inside and outside it, `rollout_data` true open-loop trajectories for a multi-step error.

    sys = system("acrobot")                                   # SYSTEMS lists the names
    train, test = zoo_data(sys, jax.random.key(0), 2000, 500)  # Dataset(x, u, x_next), float32
    model = EMDN(sys.state_dim, sys.action_dim, angle_dims=sys.angle_dims, encoding=sys.encoding)

| name | x (units) | u | dt | lesion | in box |
|---|---|---|---|---|---|
| pendulum | (q, q̇) 2-D | τ ∈ ±1 N·m | 0.05 s (10 × 5 ms) | (q, q̇) disc at (π/2, 0), r 1.2 | 6 % |
| acrobot | (q1, q2, q̇1, q̇2) 4-D | elbow τ ∈ ±2 N·m | 0.05 s (10 × 5 ms) | (q1, q2) disc at (π/2, 0), r 1 | 8 % |
| two_link | (q1, q2, q̇1, q̇2) 4-D | τ ∈ ±3 N·m (2) | 0.1 s (10 × 10 ms) | tip disc at (0.6, 0) m, r 0.3 m | 6 % |
| three_link | (q1..q3, q̇1..q̇3) 6-D | τ ∈ ±3, ±2, ±1 N·m | 0.1 s (10 × 10 ms) | tip disc at (0.6, 0) m, r 0.25 m | 6 % |
| push_raw | (x, y, θ) (m, m, rad) 3-D | perimeter u ∈ [0, 1] | one 2 s push | (x, y) disc at (5, 5) m, r 1.5 m | 8 % |
| push_encoded | the same world and data, with `PushEncoding` | | | | |
| chain | (q1..q5, q̇1..q̇5) 10-D | τ ∈ ±0.5 N·m (5) | 0.05 s (5 × 10 ms) | (q1, q2) disc at (0, 0), r 1 | 8 % |

Models (MJCF in `sims/assets/`; no contacts, unlimited hinges, so no constraint rows). The pendulum and the
acrobot swing in a vertical plane under gravity (q = 0 hangs down), the acrobot driven at the elbow only.
The pendulum's ±1 N·m is under half its largest gravity torque (2.45 N·m), so no torque swings it up in one
step (one step of full torque from rest changes q̇ by 0.6 rad/s). The arms and the chain lie on a table
(gravity does no work), one motor per joint. Joint damping bleeds every random state's energy: a held
torque drives an arm joint towards ~1 rad/s.

Boxes. Angles span one turn, [−π, π]. MJX does not wrap qpos, so x_next may leave the turn by a step: a
model with `angle_dims` wraps Δ and its composed next state, so compare those entries modulo 2π. The arms and
the chain name no angle_dims, as the README's two-link example does (their box is one turn and their lesion a
disc in raw angles); a user may name them. Velocity bounds are what uniform random torques reach in 400-step
runs from rest at uniform angles: about their 99th percentile of |q̇| for the pendulum (5.8 rad/s) and the
acrobot (5.4, 10.0 rad/s), about the largest |q̇| for the damped arms and chain (two_link's box is the
README's). The push box is the table's start area (`sims.push.start_bounds`) × θ ∈ [−π, π].

Δ is non-linear but learnable. On 4000 box transitions a least-squares linear fit in (x, u, 1) leaves this
fraction of each Δ entry's variance: pendulum (0.01, 0.34), acrobot (0.03, 0.03, 0.63, 0.62), two_link
0.004-0.05, three_link 0.005-0.08, chain 0.007-0.18. A 500-point GP (`train.fitting.gp.fit_dynamics`, 200 steps) on
2000 of them has a held-out RMS error of 0.001 (pendulum q̇), 0.02 (acrobot q̇), 0.004 (two_link),
0.014-0.08 (three_link) and 0.09-0.28 (chain) of each entry's std, against the linear fit's 0.06-0.8.

Lesions. A disc in raw state entries is a tube over the other entries (the E-MDN's additive prior sees it in
that pair); a tip disc is a tube in the joint angles at every velocity. Each system's `note` says why its
disc lies where it does.

Timing, `zoo_data(sys, key, 2000, 500)` on the 2-core CPU with another job's fits running (load ≈ 3), one
process, jax 0.10.2, mujoco 4.1.0; first call in a fresh process, then later calls:

| | first call | later | note |
|---|---|---|---|
| pendulum, acrobot, two_link, three_link, chain | 0.8-2.4 s | 0.04-0.07 s | native MuJoCo; the first call compiles small ops |
| the same, ``backend="mjx"`` | 4.8-15 s | 0.02-0.05 s (chain 0.9 s) | compiling the vmapped step |
| push_raw | 6.5 s | 0.65-1.0 s | MJX, 200 steps a push; push_encoded reuses the compiled world |

`rollout_data(sys, key, 100, 20)`: 0.8-2.7 s first (push 6.9 s), 0.05-0.07 s later (push 0.4 s).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from pathlib import Path
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from dynamics.checks import check_positive_int
from dynamics.compile import cached
from dynamics.data import Dataset
from sims.mjx_world import MJXWorld, collect, native_step
from sims.push import Circle, PushEncoding, PushWorld, start_bounds
from sims.push import batched_step as push_batched_step
from sims.push import collect as push_collect
from sims.two_link import TWO_LINK_XML, end_effector

ASSETS = Path(__file__).resolve().parent / "assets"
SYSTEMS = ("pendulum", "acrobot", "two_link", "three_link", "push_raw", "push_encoded", "chain")
THREE_LINK_LENGTHS = (0.4, 0.35, 0.25)  # m, as in sims/assets/three_link.xml


@dataclasses.dataclass(frozen=True)
class ZooSystem:
    """One zoo system: its world, where its states are drawn, and its lesion.

    Attributes:
      name: one of `SYSTEMS`.
      world: the `MJXWorld` (x = qpos ‖ qvel, u = ctrl) or the `PushWorld` (x = pose (3,), u (1,) in [0, 1]).
      angle_dims: state entries that are angles, for a model's (cos, sin) features and wrapped Δ.
      state_lo, state_hi: (dx,) corners of the uniform box the states are drawn from (the model's units).
      lesion: a `Circle` in lesion-feature space; no training state lies inside it.
      lesion_features: x (..., dx) -> (..., 2) points the lesion is tested on, or None for ``x[..., :2]``.
      encoding: an `Encoding` for a learned model (`EMDN(..., encoding=)`), or None.
      note: one line: what the system is and why this lesion.
    """

    name: str
    world: object
    angle_dims: tuple[int, ...]
    state_lo: tuple[float, ...]
    state_hi: tuple[float, ...]
    lesion: Circle
    lesion_features: Callable[[Array], Array] | None
    encoding: object | None = None
    note: str = ""

    @property
    def is_push(self) -> bool:
        return isinstance(self.world, PushWorld)

    @property
    def state_dim(self) -> int:
        return 3 if self.is_push else self.world.state_dim

    @property
    def action_dim(self) -> int:
        return 1 if self.is_push else self.world.action_dim

    @property
    def u_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(du,) float32 lower and upper action bounds: the ctrlrange, or [0, 1] for the push."""
        if self.is_push:
            return np.zeros(1, np.float32), np.ones(1, np.float32)
        return self.world.u_min, self.world.u_max

    @property
    def dt(self) -> float:
        """Seconds per step: substeps × timestep, or a push's push + settle time."""
        if self.is_push:
            cfg = self.world.config
            return cfg.push_duration + cfg.settle_time
        return self.world.dt

    def in_lesion(self, x: Array) -> Array:
        """x (..., dx) -> (...,) bool: the state's lesion feature lies inside `lesion`."""
        x = jnp.asarray(x, jnp.float32)
        return self.lesion.contains(x[..., :2] if self.lesion_features is None else self.lesion_features(x))

    def lesion_mask(self, x: Array) -> Array:
        """`in_lesion` compiled (kept in `dynamics.compile`'s cache per system): x (m, dx) -> (m,) bool."""
        return cached(self, "in_lesion", lambda: jax.jit(self.in_lesion))(x)


# --------------------------------------------------------------------------------------------------
# The systems
# --------------------------------------------------------------------------------------------------


def three_link_tip(x: Array) -> Array:
    """The three-link arm's end-effector on the table, m: x (..., 6) or angles (..., 3) -> (..., 2).

    p = Σᵢ lᵢ (cos φᵢ, sin φᵢ), φᵢ = q1 + … + qᵢ, l = `THREE_LINK_LENGTHS`.
    """
    phi = jnp.cumsum(jnp.asarray(x)[..., :3], axis=-1)
    lengths = jnp.asarray(THREE_LINK_LENGTHS, jnp.float32)
    return jnp.stack([jnp.sum(lengths * jnp.cos(phi), -1), jnp.sum(lengths * jnp.sin(phi), -1)], -1)


def _box(angles: int, velocities) -> tuple[tuple[float, ...], tuple[float, ...]]:
    hi = (math.pi,) * angles + tuple(float(v) for v in velocities)
    return tuple(-h for h in hi), hi


@functools.lru_cache(maxsize=None)
def _push_world() -> PushWorld:
    """The one `PushWorld` of push_raw and push_encoded, so both share its compiled step and the same key
    gives them the same data."""
    return PushWorld()


@functools.lru_cache(maxsize=None)
def _built(name: str) -> ZooSystem:
    if name == "pendulum":
        lo, hi = _box(1, (6.0,))
        return ZooSystem(
            name, MJXWorld(ASSETS / "pendulum.xml", substeps=10), (0,), lo, hi, Circle((math.pi / 2, 0.0), 1.2), None,
            note="a torque-limited pendulum under gravity; the lesion is the slow, near-horizontal pole, where "
                 "gravity's torque and so Δq̇ peak (sin q at its maximum): a fit across the hole misses the peak")
    if name == "acrobot":
        lo, hi = _box(2, (5.5, 10.0))
        return ZooSystem(
            name, MJXWorld(ASSETS / "acrobot.xml", substeps=10), (0, 1), lo, hi, Circle((math.pi / 2, 0.0), 1.0), None,
            note="an acrobot (double pendulum, elbow motor only) under gravity; the lesion is the straight arm held "
                 "near horizontal (q1 ≈ π/2, q2 ≈ 0) at every speed, where gravity's torque on both links peaks")
    if name == "two_link":
        box = (3.14, 3.14, 1.2, 1.2)
        return ZooSystem(
            name, MJXWorld(TWO_LINK_XML, substeps=10), (), tuple(-b for b in box), box, Circle((0.6, 0.0), 0.3),
            end_effector,
            note="the planar two-link arm with the README's lesion: no data with the end-effector near the hazard "
                 "disc, a tube in (q1, q2) at every velocity")
    if name == "three_link":
        lo, hi = _box(3, (1.5, 1.5, 1.5))
        return ZooSystem(
            name, MJXWorld(ASSETS / "three_link.xml", substeps=10), (), lo, hi, Circle((0.6, 0.0), 0.25),
            three_link_tip,
            note="a planar three-link arm (redundant: a tip point is a curve of (q1, q2, q3)); the lesion is a tip "
                 "disc as two_link's, a 2-D set spread over a 3-D tube of joint angles")
    if name in ("push_raw", "push_encoded"):
        world = _push_world()
        (x0, y0), (x1, y1) = start_bounds(world.config)
        encoded = name == "push_encoded"
        return ZooSystem(
            name, world, (2,), (x0, y0, -math.pi), (x1, y1, math.pi), Circle((5.0, 5.0), 1.5), None,
            PushEncoding.for_world(world.config) if encoded else None,
            note="the thesis's push world" + (" with PushEncoding" if encoded else ", raw perimeter action")
                 + "; the lesion is the README's: no push starts on a 1.5 m disc in the table's middle")
    if name == "chain":
        lo, hi = _box(5, (1.0,) * 5)
        return ZooSystem(
            name, MJXWorld(ASSETS / "chain.xml", substeps=5), (), lo, hi, Circle((0.0, 0.0), 1.0), None,
            note="a planar five-link chain, five motors (10-D state); the lesion is the first two links near "
                 "straight (|(q1, q2)| < 1 rad), a tube across the other 8 entries (Δ is free of q1: only q2 shapes it)")
    raise AssertionError(name)


def system(name: str) -> ZooSystem:
    """The zoo system `name` (one of `SYSTEMS`); the same object on every call, so compiled steps are kept.

    Raises `ValueError` for an unknown name.
    """
    if not isinstance(name, str) or name not in SYSTEMS:
        raise ValueError(f"unknown zoo system {name!r}; the systems are {', '.join(SYSTEMS)}")
    return _built(name)


# --------------------------------------------------------------------------------------------------
# Data
# --------------------------------------------------------------------------------------------------


def _check_system(sys) -> ZooSystem:
    if not isinstance(sys, ZooSystem):
        raise ValueError(f"sys must be a ZooSystem (zoo.system(name)), got {type(sys).__name__}")
    return sys


def _check_backend(backend: str) -> str:
    if backend not in ("auto", "mjx", "native"):
        raise ValueError(f"backend must be 'auto', 'mjx' or 'native', got {backend!r}")
    return backend


def _draw_states(sys: ZooSystem, key: Array, n: int, inside: bool) -> Array:
    """n states uniform in the box, all inside (`inside`) or all outside the lesion -> (n, dx) float32.

    Rejection sampling in chunks of a power-of-two size (>= 1024), drawn and tested by one compiled function
    per size and kept on the host, so a call compiles nothing new after the first of its size.
    """
    draw = cached(sys, "draw_box", lambda: jax.jit(_box_draw(sys), static_argnums=1))
    chunks, have, tried, frac = [], 0, 0, 0.5
    while have < n:
        key, sub = jax.random.split(key)
        m = max(1024, 1 << int(1.2 * (n - have) / frac).bit_length())
        xs, hit = (np.asarray(a) for a in draw(sub, m))
        keep = hit == inside
        chunks.append(xs[keep])
        have, tried = have + int(keep.sum()), tried + m
        frac = max(have / tried, 1e-3)
        if have == 0 and tried >= 1_000_000:
            side = "inside" if inside else "outside"
            raise ValueError(f"no state of {sys.name}'s box lies {side} its lesion ({tried} tried)")
    return jnp.asarray(np.concatenate(chunks)[:n])


def _box_draw(sys: ZooSystem) -> Callable[[Array, int], tuple[Array, Array]]:
    lo, hi = jnp.asarray(sys.state_lo, jnp.float32), jnp.asarray(sys.state_hi, jnp.float32)

    def draw(key, m):
        xs = jax.random.uniform(key, (m, sys.state_dim), jnp.float32, lo, hi)
        return xs, sys.in_lesion(xs)

    return draw


def _draw_actions(sys: ZooSystem, key: Array, shape: tuple[int, ...]) -> Array:
    lo, hi = sys.u_bounds
    return jax.random.uniform(key, shape + (sys.action_dim,), jnp.float32, lo, hi)


def zoo_data(sys: ZooSystem, key: Array, n_train: int, n_test: int, *, backend: str = "auto") -> tuple[Dataset, Dataset]:
    """Random transitions of `sys`: a training set and a held-out set, both outside the lesion.

    States are uniform in the box [state_lo, state_hi] outside the lesion, actions uniform over the control
    range; the n_train + n_test transitions are drawn by one `collect` call (`sims.mjx_world.collect`, or
    `sims.push.collect` for the push world) and split, so the two sets are i.i.d. from one distribution.

    Args:
      sys: a `ZooSystem` (`system(name)`).
      key: a `jax.random` key; the same key gives the same data (push_raw and push_encoded: the same data).
      n_train, n_test: sizes, ints >= 1.
      backend: `sims.mjx_world.collect`'s: "auto" (native MuJoCo on the CPU for these smooth models, the same
        numbers as MJX to float32 rounding, no compile), "mjx" or "native". The push world always runs MJX.

    Returns:
      (train, test): `Dataset(x (n, dx), u (n, du), x_next (n, dx))` of float32 arrays, n = n_train, n_test.
    """
    sys = _check_system(sys)
    n_train, n_test = check_positive_int("n_train", n_train), check_positive_int("n_test", n_test)
    backend = _check_backend(backend)
    n = n_train + n_test
    if sys.is_push:
        data = push_collect(sys.world, key, n, lesions=(sys.lesion,))
    else:
        # The sampler already keeps out of the lesion (in compiled chunks); collect's own test then passes all.
        outside = lambda k, m: _draw_states(sys, k, m, inside=False)  # noqa: E731
        data = collect(sys.world, key, n, sampler=outside, lesions=sys.lesion_mask, backend=backend)
    arrays = [np.asarray(a) for a in data]  # split on the host: a slice of a device array compiles per shape
    return (Dataset(*(jnp.asarray(a[:n_train]) for a in arrays)),
            Dataset(*(jnp.asarray(a[n_train:]) for a in arrays)))


def lesion_probes(sys: ZooSystem, key: Array, n: int) -> tuple[Array, Array, Array, Array]:
    """States inside and outside the lesion with random actions, to compare a model's uncertainty there.

    States are uniform in the box, kept by whether their lesion feature lies in `sys.lesion`; the outside
    states have the distribution of `zoo_data`'s. n: int >= 1.

    Returns:
      (x_in (n, dx), u_in (n, du), x_out (n, dx), u_out (n, du)) float32.
    """
    sys = _check_system(sys)
    n = check_positive_int("n", n)
    k_in, k_out, k_uin, k_uout = jax.random.split(key, 4)
    x_in = _draw_states(sys, k_in, n, inside=True)
    x_out = _draw_states(sys, k_out, n, inside=False)
    return x_in, _draw_actions(sys, k_uin, (n,)), x_out, _draw_actions(sys, k_uout, (n,))


def _batch_step(sys: ZooSystem, backend: str) -> Callable[[Array, Array], Array]:
    """x (n, dx), u (n, du) -> (n, dx): the step `collect` uses on this machine for `backend`."""
    if sys.is_push:
        return push_batched_step(sys.world)
    world = sys.world
    if backend == "auto":
        smooth = world.constraint_rows == 0
        backend = "native" if (smooth and jax.default_backend() == "cpu") else "mjx"
    if backend == "native":
        return lambda x, u: native_step(world, x, u)
    return world.batched_step()


def rollout_data(sys: ZooSystem, key: Array, n_traj: int, horizon: int, *, backend: str = "auto") -> tuple[Array, Array]:
    """True open-loop trajectories of `sys` from random starts outside the lesion under random actions.

    Starts are drawn as `zoo_data`'s states; each action is uniform over the control range, independent per
    step: x[:, t + 1] = step(x[:, t], u[:, t]). The trajectories may enter the lesion after the start.

    Args:
      sys: a `ZooSystem`; key: a `jax.random` key; n_traj, horizon: ints >= 1.
      backend: as for `zoo_data` (the push world always runs MJX).

    Returns:
      x (n_traj, horizon + 1, dx) with x[:, 0] the starts, u (n_traj, horizon, du); float32.
    """
    sys = _check_system(sys)
    n_traj, horizon = check_positive_int("n_traj", n_traj), check_positive_int("horizon", horizon)
    step = _batch_step(sys, _check_backend(backend))
    k_x, k_u = jax.random.split(key)
    u = _draw_actions(sys, k_u, (n_traj, horizon))
    # One batched call per time step, on host arrays: the compiled step that collect uses (no second program
    # to compile, as a scan would be) and no per-step slice of a device array (each compiles).
    x, u_host = [np.asarray(_draw_states(sys, k_x, n_traj, inside=False))], np.asarray(u)
    for t in range(horizon):
        x.append(np.asarray(step(x[-1], u_host[:, t]), np.float32))
    return jnp.asarray(np.stack(x, 1)), u


__all__ = [
    "SYSTEMS",
    "THREE_LINK_LENGTHS",
    "ZooSystem",
    "lesion_probes",
    "rollout_data",
    "system",
    "three_link_tip",
    "zoo_data",
]
