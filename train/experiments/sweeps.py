"""What `fmplan sweep` evaluates: the push problem (H1's pairs, any planner of the family) and an impedance task.

A target is a pure `fn(values {name: ()}, key) -> {metric: ()}` for one configuration, all its episodes or trials
batched inside, that `mppi.search.evaluate` maps over a table of configurations in one compiled call. This
module knows each target's names (`push_params`, `IMPEDANCE_PARAMS`), their limits (`push_limits`,
`IMPEDANCE_LIMITS`; `check_table` refuses a table before any work), its shape parameters and its metrics.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Callable, Mapping

import jax
import jax.numpy as jnp
import numpy as np

from mppi import search
from mppi.search import Limit
from mppi.task import CostParams, QuadraticTask
from mppi.tune import make_planner, planner_classes
from sims import impedance as imp
from sims.impedance import ImpedanceConfig
from sims.tasks import make_task
from train.experiments import impedance as ie
from train.experiments import push as pe
from train.experiments import push_scenario as pe
from train.experiments.impedance import ExperimentConfig

PUSH_SHAPES = ("samples", "horizon")
IMPEDANCE_PARAMS = {"k_free": "k_free", "k_max": "k_max", "slope": "slope", "centre": "centre", "novelty": "novelty_p"}
IMPEDANCE_SHAPES = ("capacity",)
PUSH_METRICS = ("success_rate", "failure_rate", "timeout_rate", "steps_mean", "steps_success_mean", "fallback_rate",
                "invalid", "score")
"""The metrics of `push_target`'s rows (`mppi.search.episodes_fn`)."""
IMPEDANCE_METRICS = ("rms_x", "rms_y", "rms_z", "rms_mean", "mean_stiffness", "force_prediction_rms")
"""The metrics `impedance_target`'s rows may have (rms_<axis> for the task's reported axes only)."""


# sims.impedance.check_params and ImpedanceConfig: K within its k_bounds clip, K_free <= K_max, slope > 0
IMPEDANCE_LIMITS = {
    "k_free": Limit(0.0, what="the free-space stiffness K_free (N/m)"),
    "k_max": Limit(0.0, what="the stiffness of a useless model K_max (N/m)"),
    "slope": Limit(0.0, what="the stiffness law's logistic slope (1/N)"),
    "centre": Limit(0.0, low_open=False, what="the stiffness law's logistic centre (N)"),
    "novelty": Limit(0.0, 1.0, what="the IGMM's novelty probability"),
}


def push_params(planner: str = "mppi") -> dict[str, search.Knob]:
    """The push sweep's names for planner `planner` (`mppi.tune.planner_classes`: mppi, kmppi, cem, icem, ps,
    smppi): {name: `mppi.search.Knob`} — every field of the planner's traced params (e.g. cem: noise_std,
    smoothing, elite_fraction) and the aliases lambda, delta, noise; the task's γ, Q and R, set or scaled
    (`gamma`, `q_scale`, ...)."""
    return search.knobs(_planner_class(planner).Params._fields, CostParams._fields)


def push_limits(planner: str = "mppi") -> dict[str, Limit]:
    """{name: `mppi.search.Limit`} of `push_params(planner)`: the planner class's `LIMITS` (what its `check_params`
    refuses) and the push task's `COST_LIMITS`."""
    cls = _planner_class(planner)
    return search.limits(push_params(planner), cls.LIMITS, QuadraticTask.COST_LIMITS, cls.__name__)


def _planner_class(planner: str):
    classes = planner_classes()
    if planner not in classes:
        raise ValueError(f"planner must be one of {tuple(classes)}, got {planner!r}")
    return classes[planner]


def check_param(name: str, values, target: str, planner: str = "mppi") -> None:
    """Refuse values of sweep parameter `name` of `target` ("push" or "impedance"; push: of `planner`) outside
    its `Limit`, non-finite, or beyond float32 range (`mppi.search.check_values`)."""
    limits = push_limits(planner) if target == "push" else IMPEDANCE_LIMITS
    if name not in limits:
        raise ValueError(f"unknown {target} sweep parameter {name!r}; known: {', '.join(limits)}")
    search.check_values(name, values, limits[name])


def check_table(table: Mapping[str, np.ndarray], target: str, defaults: Mapping[str, float] | None = None,
                k_bounds: tuple[float, float] | None = None, planner: str = "mppi") -> None:
    """Refuse, before a sweep starts, values that the planner or controller does not accept.

    table: {name: (P,)} of `target` "push" or "impedance" (`push_limits(planner)` / `IMPEDANCE_LIMITS`): every value
    must be finite, representable in float32 (it is swept as float32) and within its limit there. Impedance
    also needs K_free <= K_max row by row (an unswept one taken from `defaults`) and both within `k_bounds`
    (the controller's hard clip; a value outside would be clipped, so rows would silently repeat).
    Raises ValueError naming the parameter. planner: the push sweep's (`push_limits`).
    """
    for name, values in table.items():
        check_param(name, values, target, planner)
    if target == "impedance":
        if k_bounds is not None:
            lo, hi = k_bounds
            for name in ("k_free", "k_max"):
                if name in table and np.any((table[name] < lo) | (table[name] > hi)):
                    raise ValueError(f"sweep parameter {name} must lie in the controller's k_bounds [{lo:g}, {hi:g}] "
                                     f"N/m (it clips the stiffness there), got {np.asarray(table[name]).tolist()}")
        defaults = defaults or {}
        n = search.table_size(table)
        k = {}
        for name in ("k_free", "k_max"):
            v = table.get(name, defaults.get(name))
            k[name] = None if v is None else np.broadcast_to(np.asarray(v, np.float32), (n,))
        if k["k_free"] is not None and k["k_max"] is not None:
            rev = np.flatnonzero(k["k_free"] > k["k_max"])
            if rev.size:
                i = rev[0]
                raise ValueError(f"sweep parameters k_free and k_max: need k_free <= k_max in every row, got "
                                 f"k_free {k['k_free'][i]:g} > k_max {k['k_max'][i]:g} ({rev.size} of {n} rows)")


def impedance_defaults() -> tuple[dict[str, float], tuple[float, float]]:
    """The impedance sweep's unswept K_free, K_max (`train.experiments.impedance.ExperimentConfig`) and the
    controller's k_bounds (`sims.impedance.ImpedanceConfig`), read from the dataclass defaults."""
    fields = {f.name: f.default for f in dataclasses.fields(ExperimentConfig)}

    bounds = {f.name: f.default for f in dataclasses.fields(ImpedanceConfig)}["k_bounds"]
    return {"k_free": fields["k_free"], "k_max": fields["k_max"]}, tuple(bounds)


@dataclass
class Target:
    """A sweepable experiment: `fn(params: {name: ()}, key) -> {metric: ()}` and what it ran on."""

    fn: Callable
    key: Any
    meta: dict
    decisions: int  # planner decisions (push) or control steps (impedance) per configuration


def push_setup(episodes: int, quick: bool = False, seed: int = 0):
    """The push sweep's `train.experiments.push.PushSetup` (quick or full) with `episodes` episodes."""
    base = pe.PushSetup.quick(seed=seed) if quick else pe.PushSetup(seed=seed, progress=False)
    return base.replace(episodes=episodes)


def push_target(episodes: int, quick: bool = False, seed: int = 0, samples: int | None = None,
                horizon: int | None = None, model=None, planner: str = "mppi") -> Target:
    """H1's problem (pairs across the hole inside the lesion, E-MDN planner) for `episodes` episodes.

    Metrics per configuration (`mppi.search.episodes_fn`): success_rate, failure_rate (into the hole), timeout_rate,
    steps_mean, steps_success_mean (pushes to goal, over the successful episodes), fallback_rate, invalid, score.
    samples/horizon: K and T (shape parameters; one compilation per value). model: a
    `train.experiments.push.LesionModel` to reuse (default: fitted here, which takes a while). planner: any of
    the family (`mppi.tune.make_planner`: the preset's shapes and noise; swept names `push_params(planner)`).
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    names = push_params(planner)  # refuses an unknown planner before the model is fitted
    setup = push_setup(episodes, quick, seed)
    model = pe.lesion_model(setup) if model is None else model
    world = pe.h1_world(setup)
    overrides = {k: v for k, v in (("samples", samples), ("horizon", horizon)) if v is not None}
    cfg = setup.planner(**overrides)
    plan = make_planner(planner, model.forward(), setup.task(world), cfg)
    batch = pe.episode_batch_fn(world, plan, setup)
    key = jax.random.key(seed)
    starts, goals = pe.crossing_pairs(setup, jax.random.fold_in(key, 2))
    keys = jax.random.split(jax.random.fold_in(key, 3), episodes)
    fn = search.episodes_fn(batch, plan.default_params(), plan.default_cost(), jnp.asarray(starts), jnp.asarray(goals),
                            keys, names, setup.max_pushes)
    meta = {"target": "push", "planner": planner, "episodes": episodes, "max_pushes": setup.max_pushes,
            "samples": cfg.samples, "horizon": cfg.horizon, "iterations": cfg.iterations, "preset": setup.preset,
            "quick": quick}
    return Target(fn, key, meta, episodes * setup.max_pushes)


def impedance_target(trials: int, task: str = "spring", steps: int | None = None, quick: bool = False,
                     seed: int = 0, capacity: int | None = None) -> Target:
    """Stage 4 (model + adaptive stiffness) of an impedance task for `trials` trials per configuration.

    Metrics: rms_<axis> (m, mean over trials, per reported axis), rms_mean, mean_stiffness (N/m, mean
    over reported axes and trials), force_prediction_rms (N).
    """
    if trials < 1:
        raise ValueError(f"trials must be >= 1, got {trials}")
    exp = ie.ExperimentConfig.quick(task) if quick else ie.ExperimentConfig(task=task)
    changes = {"trials": trials, "seed": seed}
    if steps is not None:
        changes["steps"] = steps
    if capacity is not None:
        changes["capacity"] = capacity
    exp = dataclasses.replace(exp, **changes, record_every=1)
    t = make_task(task, exp.ee)
    cfg = ie.controller_config(exp, t, "model")
    trial = imp.make_trial(t, cfg, exp.steps)
    key = jax.random.PRNGKey(seed)
    k_noise, k_off = jax.random.split(key)
    keys = jax.random.split(k_noise, trials)
    offsets = exp.start_noise * jax.random.normal(k_off, (trials, 3))
    defaults = cfg.params()
    if defaults.novelty_p is None:
        defaults = defaults._replace(novelty_p=jnp.float32(cfg.igmm.novelty_p))
    axes = tuple(t.report_axes)

    def fn(values: dict, key_unused) -> dict:
        p = defaults
        for name, v in values.items():
            field = IMPEDANCE_PARAMS[name]
            p = p._replace(**{field: jnp.broadcast_to(v, jnp.shape(getattr(p, field))).astype(jnp.float32)})
        m, _, _ = jax.vmap(lambda k, o: trial(p, k, o))(keys, offsets)
        rms = jnp.mean(m.rms_error, 0)  # (3,)
        out = {f"rms_{'xyz'[a]}": rms[a] for a in axes}
        out["rms_mean"] = jnp.mean(rms[jnp.asarray(axes)])
        out["mean_stiffness"] = jnp.mean(m.mean_stiffness[:, jnp.asarray(axes)])
        out["force_prediction_rms"] = jnp.mean(m.rms_force_error[:, jnp.asarray(axes)])
        return out

    meta = {"target": "impedance", "task": task, "trials": trials, "steps": exp.steps, "capacity": exp.capacity,
            "stage": "4: model + adaptive stiffness", "quick": quick}
    return Target(fn, key, meta, trials * exp.steps)
