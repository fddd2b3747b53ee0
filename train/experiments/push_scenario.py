"""The push experiments' scenario: sizes, worlds, start/goal pairs, models and planners (Chapter 3).

`PushSetup` holds the sizes and the scenario of H1–H3 (`train.experiments.push`): the lesion, the hole at
its centre, the pairs round it, the data and fits. The pieces here build each experiment's parts from it:
the worlds, the pairs, the lesioned E-MDN (`lesion_model`), the GP, the push task and planner
(`train.experiments.tasks`), and one setting's batch of episodes (`run_batch`, `episode_batch_fn`).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field, replace
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from dynamics.checks import INT32_MAX, check_choice, check_int_at_least, check_positive_int, check_real, check_seed
from dynamics.emdn import EMDN, LEGACY
from dynamics.gp import GP, as_forward_model
from dynamics.uncertainty import position_uncertainty
from mppi.mppi import MPPI
from mppi.path import PathConfig, gridded
from mppi.runner import make_episode_batch, run_episodes
from sims.push import (
    Circle,
    PushConfig,
    PushEncoding,
    PushWorld,
    batched_step,
    check_collectable,
    collect,
    parse_region,
)
from sims.push_contact import CONTACT_FRICTION, PushContactWorld
from train.experiments.tasks import PUSH_PRESETS, planner_config, push_task
from train.fitting.emdn import LEGACY_FIT, FitConfig, fit
from train.fitting.gp import MIN_POINTS, fit_dynamics
from train.io.checkpoint import load_model
from train.io.data import load_dataset
from train.logs import stage

REALITIES = ("simplified", "contact")  # H2's reality: sims.push.PushWorld or sims.push_contact.PushContactWorld


@dataclass(frozen=True)
class PushSetup:
    """Sizes and scenario of the push experiments (SI units: m, rad).

    episodes: start/goal pairs per setting; max_pushes: pushes per episode at most; pos_tol (m): success radius, heading not
    tested. lesion: the disc left out of the training data, circle:cx,cy,r in m as every lesion (a
    `sims.push.Circle`; a tuple (cx, cy, r) is taken too). hole_radius (m): the hole at its centre (H1/H3).
    pair_radius (m): H1/H3 starts and goals lie on this circle round the lesion, opposite each other. n_data:
    training pushes; fit_epochs: E-MDN epoch cap; gp_points: the GP's training subsample; gp_steps: the GP's
    optimiser steps.
    h2_friction: reality's table friction in H2 (the physics model keeps `PushConfig().friction`);
    h2_min_distance (m): H2 start–goal distance at least this; h2_episodes: H2's pairs (fewer: the physics
    model simulates ~130 MJX steps per prediction); h3_latency_episodes: H3 episodes also timed one at a time
    (0: skip). reality: H2's reality, "simplified" (`sims.push.PushWorld` with `h2_friction`) or "contact"
    (`sims.push_contact.PushContactWorld`: a pusher body and MuJoCo contacts, table friction
    `sims.push_contact.CONTACT_FRICTION`; its physics models are then the simplified world with the default
    friction and with its friction fitted to reality's mean travel); "contact" also moves H3 there
    (`train.experiments.push.h3_contact`: H2's models and pairs). preset: the planner preset; gamma: the planner's γ
    (None: the preset's). waypoints: Algorithm 2's path points; waypoint_tol (m): the distance at which the
    follower moves on to the next waypoint. path_margin (m): the σ map that Algorithm 2 optimises over is
    blurred by a Gaussian of this std, the follower's tracking error (a push moves the box 0.16-1 m), so the
    path keeps off the lesion's edge. seed: everything random derives from it. progress: progress bars. world:
    the push world's config
    (its table holds every position; H1's holes and H2's friction are set on copies of it).
    """

    episodes: int = 64
    max_pushes: int = 40
    pos_tol: float = 0.3
    lesion: Circle = field(default=Circle((5.0, 5.0), 1.5), metadata={"metavar": "circle:cx,cy,r"})
    hole_radius: float = 1.0
    pair_radius: float = 3.2
    n_data: int = 2500
    fit_epochs: int = 400
    gp_points: int = 500
    gp_steps: int = 200
    h2_friction: float = 0.45
    h2_min_distance: float = 3.0
    h2_episodes: int = 16
    h3_latency_episodes: int = 4
    reality: str = "simplified"
    preset: str = "tuned"
    gamma: float | None = None
    waypoints: int = 24
    waypoint_tol: float = 0.4
    path_margin: float = 0.5
    seed: int = 0
    progress: bool = True
    world: PushConfig = PushConfig()

    def __post_init__(self):
        check_int_at_least("h3_latency_episodes", self.h3_latency_episodes, 0, numpy=False)
        for name in ("episodes", "max_pushes", "n_data", "fit_epochs", "gp_points", "gp_steps", "waypoints", "h2_episodes"):
            check_positive_int(name, getattr(self, name), INT32_MAX, numpy=False)
        if self.gp_points < MIN_POINTS:
            raise ValueError(f"gp_points must be >= {MIN_POINTS} (a GP's hyperparameters need 2 points), got "
                             f"{self.gp_points}")
        object.__setattr__(self, "seed", check_seed("seed", self.seed))
        object.__setattr__(self, "path_margin", check_real("path_margin", self.path_margin, 0.0))
        for name in ("pos_tol", "hole_radius", "pair_radius", "h2_friction", "h2_min_distance", "waypoint_tol"):
            object.__setattr__(self, name, check_real(name, getattr(self, name), 0.0, low_open=True))
        lesion = self.lesion
        if isinstance(lesion, str):
            lesion = parse_region(lesion)
        elif isinstance(lesion, (tuple, list)) and len(lesion) == 3:
            lesion = Circle((float(lesion[0]), float(lesion[1])), float(lesion[2]))
        if not isinstance(lesion, Circle):
            raise ValueError(f"lesion must be a disc, circle:cx,cy,r (H1's pairs sit on a circle round it), got "
                             f"{self.lesion!r}")
        object.__setattr__(self, "lesion", lesion)
        (cx, cy), r = lesion.center, lesion.radius
        if not self.hole_radius < r:
            raise ValueError(f"hole_radius ({self.hole_radius}) must be smaller than the lesion's radius ({r})")
        w, d = self.world.table_size
        if not (r < self.pair_radius and 0.3 <= cx - self.pair_radius and cx + self.pair_radius <= w - 0.3
                and 0.3 <= cy - self.pair_radius and cy + self.pair_radius <= d - 0.3):
            raise ValueError(f"pair_radius {self.pair_radius} must exceed the lesion radius and keep pairs on the table")
        check_choice("reality", self.reality, REALITIES)
        check_choice("preset", self.preset, PUSH_PRESETS)
        if self.gamma is not None:
            object.__setattr__(self, "gamma", check_real("gamma", self.gamma, 0.0))
        check_collectable(self.world)  # the data's world, and H2's simplified reality at h2_friction
        if self.reality == "simplified":
            check_collectable(replace(self.world, friction=self.h2_friction))

    @classmethod
    def quick(cls, **kw) -> "PushSetup":
        """Few episodes (8; H2 4) on the full-size model and data: a first look in ~2-3 minutes on 2 idle
        cores (a smaller data set or a shorter fit leaves the E-MDN too poor to reach goals: 1000 pushes /
        80 epochs gave 0 of 8 successes where 2500 / 400 gave 7 of 8)."""
        return cls(**{**dict(episodes=8, gp_points=300, gp_steps=100, h2_episodes=4, h3_latency_episodes=1,
                             progress=False), **kw})

    def replace(self, **kw) -> "PushSetup":
        return replace(self, **kw)

    def planner(self, **overrides):
        """The preset's `MPPIConfig` with field overrides."""
        return planner_config(self.preset, **overrides)

    def task(self, world, **cost):
        """The push task on `world` with the preset's costs, this setup's γ (if set) and success radius."""
        if self.gamma is not None:
            cost.setdefault("gamma", float(self.gamma))
        return push_task(world, self.preset, reach_tol=self.pos_tol, **cost)


# ----------------------------------------------------------------------------------------------- parts
def lesion_region(setup: PushSetup):
    """The disc left out of the training data."""
    return setup.lesion


def h1_world(setup: PushSetup):
    """Reality of H1/H3: the setup's push world with a hole at the lesion's centre."""
    cx, cy = setup.lesion.center
    return PushWorld(replace(setup.world, holes=(Circle((cx, cy), setup.hole_radius),)))


def crossing_pairs(setup: PushSetup, key) -> tuple[np.ndarray, np.ndarray]:
    """H1/H3 pairs: start at angle φ ~ U(0, 2π) on the circle of `pair_radius` round the lesion, goal at
    φ + π (so the straight line passes through the hole's centre); start heading uniform, goal heading 0.
    -> starts, goals (E, 3) float32."""
    rng = np.random.default_rng(np.asarray(_key_data(key)).astype(np.uint32))
    E = setup.episodes
    cx, cy = setup.lesion.center
    phi = rng.uniform(0.0, 2 * np.pi, E)
    r = setup.pair_radius
    starts = np.stack([cx + r * np.cos(phi), cy + r * np.sin(phi), rng.uniform(-np.pi, np.pi, E)], -1)
    goals = np.stack([cx - r * np.cos(phi), cy - r * np.sin(phi), np.zeros(E)], -1)
    return starts.astype(np.float32), goals.astype(np.float32)


def random_pairs(setup: PushSetup, key, margin: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """H2 pairs (`h2_episodes` of them): starts and goals uniform on the table less `margin`, at least
    `h2_min_distance` apart; start heading uniform, goal heading 0. -> starts, goals (E, 3) float32."""
    rng = np.random.default_rng(np.asarray(_key_data(key)).astype(np.uint32))
    lo, hi = np.full(2, margin), np.asarray(setup.world.table_size) - margin
    starts, goals = [], []
    while len(starts) < setup.h2_episodes:
        s, g = rng.uniform(lo, hi), rng.uniform(lo, hi)
        if np.linalg.norm(s - g) >= setup.h2_min_distance:
            starts.append([*s, rng.uniform(-np.pi, np.pi)])
            goals.append([*g, 0.0])
    return np.asarray(starts, np.float32), np.asarray(goals, np.float32)


def _key_data(key):

    try:
        return jax.random.key_data(key)
    except TypeError:
        return key


def collect_data(world, setup: PushSetup, key, lesions=()):

    return collect(world, key, setup.n_data, lesions=lesions)


def h2_reality(setup: PushSetup):
    """H2's reality: the simplified world with `h2_friction`, or the contact world (`setup.reality`)."""
    if setup.reality == "contact":

        return PushContactWorld(replace(setup.world, friction=CONTACT_FRICTION))
    return PushWorld(replace(setup.world, friction=setup.h2_friction))


def mean_travel(world, x, u) -> float:
    """Mean distance (m) the box's centre moves in `world`'s pushes from x (n, 3) with u (n, 1)."""
    xn = np.asarray(batched_step(world)(x, u))
    return float(np.linalg.norm(xn[:, :2] - np.asarray(x)[:, :2], axis=-1).mean())


def fit_friction(config: PushConfig, x, u, travel: float, bounds=(0.2, 0.8), iters: int = 8) -> tuple[float, float]:
    """The simplified world's table friction whose mean travel over the pushes (x (n, 3), u (n, 1)) is
    `travel` (m), by bisection in `bounds` (travel falls as friction rises); returns (friction, its travel).
    Each probe compiles a world (friction is a compile-time constant of `PushWorld`)."""
    lo, hi = bounds
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        if mean_travel(PushWorld(replace(config, friction=mid)), x, u) > travel:
            lo = mid
        else:
            hi = mid
    mu = 0.5 * (lo + hi)
    return mu, mean_travel(PushWorld(replace(config, friction=mu)), x, u)


@dataclass
class RealityModels:
    """H2's learned models of a reality (reused by the contact H3): `reality`, its `data` (the training
    pushes), the E-MDN (`emdn`, `emdn_params`, `emdn_epochs`), the GP forward model `gp`, and `fit_s`
    {"emdn": s, "gp": s}, the wall time of each fit."""

    reality: Any
    data: Any
    emdn: Any
    emdn_params: Any
    emdn_epochs: int
    gp: Callable
    fit_s: dict

    def forward(self):
        """The E-MDN as a forward model."""
        return self.emdn.bind(self.emdn_params)


def reality_models(setup: PushSetup, key, log: str = "train.experiments") -> RealityModels:
    """Collect `n_data` lesion-free pushes of `h2_reality(setup)` and fit the E-MDN and the GP to them
    (keys: `key` folded with 11, 12, 13 for the data, the E-MDN and the GP)."""
    reality = h2_reality(setup)
    k_data, k_emdn, k_gp = (jax.random.fold_in(key, i) for i in (11, 12, 13))
    label = "contact world" if setup.reality == "contact" else f"friction {setup.h2_friction:g}"
    with stage(f"collect {setup.n_data} pushes of reality ({label})", log):
        ds = collect_data(reality, setup, k_data)
    t0 = time.perf_counter()
    with stage(f"fit the E-MDN ({setup.fit_epochs} epochs at most)", log) as info:
        emdn, params, hist = train_emdn(ds, setup, k_emdn)
        info["epochs"] = hist.get("epochs")
    emdn_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    with stage(f"fit the GP ({setup.gp_points} points, {setup.gp_steps} steps)", log):
        gp, _ = train_gp(ds, setup, k_gp)
    gp_s = time.perf_counter() - t0
    return RealityModels(reality, ds, emdn, params, int(hist.get("epochs", -1)), gp, {"emdn": emdn_s, "gp": gp_s})


def push_emdn(world: PushConfig | None = None) -> "EMDN":
    """The push experiments' E-MDN: 5 × (64, 64) tanh, spline prior over the position, the push encoding
    (`sims.push.PushEncoding`: the push's world direction and offset in, the change along/across it out), and
    `dynamics.emdn.LEGACY`'s settings, with which H1–H3 were measured."""
    return EMDN(3, 1, angle_dims=(2,), encoding=PushEncoding.for_world(world), **LEGACY)


def train_emdn(ds, setup: PushSetup, key):
    """`push_emdn` for the setup's world, fitted to `ds` (`fit_epochs` at most, `train.fitting.emdn.LEGACY_FIT`'s settings);
    returns (model, params, history)."""
    model = push_emdn(setup.world)
    params, history = fit(model, ds, key, FitConfig(max_epochs=setup.fit_epochs, progress=setup.progress,
                                                    **LEGACY_FIT))
    return model, params, history


def train_gp(ds, setup: PushSetup, key):
    """A GP forward model fitted to a subsample of `ds`; returns (forward model, history)."""
    model = GP(3, 1, angle_dims=(2,))
    state, history = fit_dynamics(model, ds, key, steps=setup.gp_steps, max_points=setup.gp_points,
                                  progress=setup.progress)
    return as_forward_model(state), history


def position_sigma_fn(model_fn) -> Callable:
    """Positions (..., 2) -> σ (...): the model's epistemic σ of (x, y) averaged over 8 actions × 4 headings
    (`dynamics.uncertainty.position_uncertainty`) — Algorithm 2's uncertainty and the heat map's."""
    return lambda xy: position_uncertainty(model_fn, xy, kind="epistemic", dims=(0, 1))


def path_sigma_fn(model_fn, table: tuple[float, float], nodes: int = 101, smooth: float = 0.0) -> tuple[Callable, float]:
    """Algorithm 2's uncertainty: `position_sigma_fn` tabulated once on a (nodes × nodes) grid of the table
    [0, table] (m) and interpolated bilinearly (`mppi.path.gridded`; 0.1 m spacing by default). The E-MDN costs ~5 µs per
    prediction on 2 cores and a position's σ averages 32 of them, so evaluating it for every waypoint of
    every sample of every iteration (~50 000 predictions per iteration) would make the path optimiser the
    slowest part of an episode. smooth (m): Gaussian blur of the map (see `mppi.path.gridded`). Returns
    (fn, seconds to build the map)."""
    t0 = time.perf_counter()
    fn = gridded(jax.jit(position_sigma_fn(model_fn)), (0.0, 0.0), table, nodes=(nodes, nodes), smooth=smooth)
    return fn, time.perf_counter() - t0


def make_planner(model_fn, task, config):
    """`MPPI(model_fn, task, config)`."""
    return MPPI(model_fn, task, config)


def path_config(setup: PushSetup):

    return PathConfig(waypoints=setup.waypoints)


def episode_batch_fn(world, planner, setup: PushSetup, uncertainty_fn: Callable | None = None) -> Callable:
    """The pure batch function `batch(starts, goals, keys, params, cost)` of `mppi.runner` for this setup
    (with an `uncertainty_fn`: Algorithm 2). For sweeps: vmap it over a params or cost axis."""
    kw = {}
    if uncertainty_fn is not None:
        kw.update(uncertainty_fn=uncertainty_fn, path_config=path_config(setup), waypoint_tol=setup.waypoint_tol)
    return make_episode_batch(world.step, planner, setup.max_pushes, **kw)


def run_batch(world, planner, setup: PushSetup, starts, goals, key, cost=None, uncertainty_fn=None,
              measure_planning: bool = False):
    """All episodes of one setting in one compiled call (`mppi.runner.run_episodes`); cost: the task's
    cost parameters (default the planner task's)."""
    kw = dict(measure_planning=measure_planning, cost=cost, log=logging.getLogger("train.experiments").info)
    if uncertainty_fn is not None:
        kw.update(uncertainty_fn=uncertainty_fn, path_config=path_config(setup), waypoint_tol=setup.waypoint_tol)
    return run_episodes(world.step, planner, jnp.asarray(starts), jnp.asarray(goals), key, setup.max_pushes, **kw)


@dataclass
class LesionModel:
    """The H1/H3 model: an E-MDN trained on pushes with the lesion left out (reused across experiments)."""

    model: Any
    params: Any
    fit_s: float
    epochs: int
    dataset: Any = None

    def forward(self):
        return self.model.bind(self.params)


def given_model(setup: PushSetup, model_path=None, data_path=None, key=None) -> LesionModel:
    """The H1 model from files instead of `lesion_model`'s collection and fit (`fmplan sweep` / `tune --model
    --data`): the checkpoint `model_path` (`fmplan train`: an E-MDN or GP of the push pose, 3 states and 1
    action), or, without one, `push_emdn` fitted here to the data set `data_path` (`fmplan collect`) as
    `lesion_model` fits it. The data, when given, are the model's `dataset` (fit_s 0 and epochs -1 for a
    loaded checkpoint). Files are read and checked before any work; ValueError names what is wrong."""
    if model_path is None and data_path is None:
        raise ValueError("give a model checkpoint, a data set or both")
    ds = None
    if data_path is not None:
        ds, _ = load_dataset(data_path)
        if (ds.x.shape[1], ds.u.shape[1]) != (3, 1):
            raise ValueError(f"{data_path}: push data have 3 states (x, y, θ) and 1 action; this data set has "
                             f"{ds.x.shape[1]} and {ds.u.shape[1]}")
    if model_path is not None:

        model, params = load_model(model_path)
        if (model.state_dim, model.action_dim) != (3, 1):
            raise ValueError(f"{model_path}: a push model has 3 states (x, y, θ) and 1 action; this checkpoint's "
                             f"has {model.state_dim} and {model.action_dim}")
        return LesionModel(model, params, 0.0, -1, ds)
    key = jax.random.key(setup.seed) if key is None else key
    t0 = time.perf_counter()
    with stage(f"fit the E-MDN to {data_path} ({ds.x.shape[0]} pushes, {setup.fit_epochs} epochs at most)",
               "train.experiments") as info:
        model, params, hist = train_emdn(ds, setup, jax.random.fold_in(key, 1))
        info["epochs"] = hist.get("epochs")
    return LesionModel(model, params, time.perf_counter() - t0, int(hist.get("epochs", -1)), ds)


def lesion_model(setup: PushSetup, key=None) -> LesionModel:
    """Collect `n_data` pushes on the default table outside the lesion and fit the E-MDN."""
    key = jax.random.key(setup.seed) if key is None else key

    k_data, k_fit = jax.random.split(jax.random.fold_in(key, 1))
    with stage(f"collect {setup.n_data} random pushes outside the lesion", "train.experiments"):
        ds = collect_data(PushWorld(setup.world), setup, k_data, lesions=(lesion_region(setup),))
    t0 = time.perf_counter()
    with stage(f"fit the lesion E-MDN ({setup.fit_epochs} epochs at most)", "train.experiments") as info:
        model, params, hist = train_emdn(ds, setup, k_fit)
        info["epochs"] = hist.get("epochs")
    return LesionModel(model, params, time.perf_counter() - t0, int(hist.get("epochs", -1)), ds)
