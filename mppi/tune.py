"""Autotuning: choose a planner's traced parameters for a task by a vmapped search over episodes.

The objective is `episodes_objective(...)`: for one set of values of named parameters (the planner's
traced params fields, e.g. MPPI's temperature or CEM's smoothing, and the task's cost fields, e.g. γ),
a batch of closed-loop episodes (`mppi.runner.make_episode_batch`) and their score

.. math:: \\text{score} = \\text{success} − \\text{failure} − 0.1 · \\overline{\\text{steps}} / M

(rates over the episodes; mean steps applied over all episodes, M the step cap: among equal rates, the
faster wins); NaN, never the best, for a parameter set that the planner refuses (its decisions fall back,
`mppi.core.FALLBACK_PARAMS`). It is pure, so a whole population of parameter sets is one vmapped, compiled call
(`mppi.search.evaluate`, the engine `fmplan sweep` runs too).

`tune(objective, space, key, method=...)` searches `space` {name: (low, high)}:
- "random": `budget` uniform draws; "grid": the product of `grid` values per parameter;
- "cmaes": CMA-ES (evosax's `CMA_ES`) on the unit cube mapped to the box, `generations` × `population`
  evaluations, each generation one vmapped call.
The best row of the search is then scored on a held-out objective (other start/goal pairs, other keys),
beside the planner's defaults there, so the tuned figure is not the tuning figure.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Callable, Mapping

import jax
import jax.numpy as jnp
import numpy as np
from evosax.algorithms import CMA_ES

from dynamics.checks import check_int_at_least
from mppi import search
from mppi.cem import CEM
from mppi.core import check_planner
from mppi.icem import ICEM
from mppi.kmppi import KMPPI
from mppi.mppi import MPPI
from mppi.predictive_sampling import PredictiveSampling
from mppi.runner import make_episode_batch
from mppi.smppi import SMPPI

METHODS = ("random", "grid", "cmaes")


def episodes_objective(world_step: Callable, planner, starts, goals, key, max_steps: int, names, **episode_kw) -> Callable:
    """`fn(values {name: ()}, key_unused) -> {score, success_rate, ...}` over E episodes (`mppi.search.episodes_fn`).

    world_step, planner, max_steps, episode_kw: as `mppi.runner.make_episode_batch`; starts, goals: (E, dx);
    key: split into the episodes' keys (the same for every parameter set: common random numbers); names:
    the tunable names (`mppi.search.planner_knobs`: a field of the planner's params or of the task's cost
    parameters, a value broadcast to the field's shape). Pure and vmappable over `values`."""
    check_planner(planner)
    known = search.planner_knobs(planner)
    search.check_names(names, known, f" (not a field of {type(planner.default_params()).__name__} nor of the "
                                     "task's cost parameters)")
    batch = make_episode_batch(world_step, planner, max_steps, **episode_kw)
    starts, goals = jnp.asarray(starts, jnp.float32), jnp.asarray(goals, jnp.float32)
    keys = jax.random.split(key, starts.shape[0])
    return search.episodes_fn(batch, planner.default_params(), planner.default_cost(), starts, goals, keys,
                              {n: known[n] for n in names}, max_steps)


def check_space(planner, space: Mapping[str, tuple[float, float]]) -> None:
    """Refuse a search space that the planner would refuse (`mppi.search.check_ranges` against
    `mppi.search.planner_limits`: its params' `LIMITS`, its task's cost weights)."""
    search.check_ranges(space, search.planner_limits(planner))


@dataclasses.dataclass
class TuneResult:
    """What `tune` found. best: {name: value}; best_score: its tuning score; held_out: metrics of best on the
    held-out objective; default_held_out: the defaults' there (None without defaults); evaluations: parameter
    sets tried; history: one row per evaluation ({names..., metrics...}); wall_s: the whole search (s)."""

    method: str
    best: dict
    best_score: float
    held_out: dict | None
    default_held_out: dict | None
    evaluations: int
    history: list
    wall_s: float

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def tune(objective: Callable, space: Mapping[str, tuple[float, float]], key, *, method: str = "random",
         budget: int = 32, grid: int = 4, generations: int = 4, population: int = 8,
         held_out: Callable | None = None, defaults: Mapping[str, float] | None = None,
         sweep: Callable | None = None, seed: int = 0) -> TuneResult:
    """Search `space` {name: (low, high)} for the values with the highest `objective` score.

    objective: fn(values {name: ()}, key) -> {"score": (), ...} (e.g. `episodes_objective`), pure and
    vmappable; key: passed to every evaluation. method: "random" (budget draws, numpy seed `seed`), "grid"
    (`grid` values per parameter, low to high) or "cmaes" (generations × population, evosax's CMA-ES;
    key also seeds it). held_out: the same kind of function on other episodes, to score the best (and the
    `defaults` {name: value}) on. sweep: fn(objective, table, key) -> (metrics, timing) (default
    `mppi.search.evaluate`). Returns a `TuneResult`.
    """
    sweep = search.evaluate if sweep is None else sweep
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    for name, v, lo in (("budget", budget, 1), ("grid", grid, 1), ("generations", generations, 1), ("population", population, 4)):
        check_int_at_least(name, v, lo, numpy=False)
    space = search.check_ranges(space)
    names = list(space)
    lo = np.asarray([space[n][0] for n in names], np.float32)
    hi = np.asarray([space[n][1] for n in names], np.float32)
    t0 = time.perf_counter()
    history: list[dict] = []
    if method in ("random", "grid"):
        if method == "random":
            table = search.random_table(space, budget, seed)
        else:
            table = search.grid_table({n: np.linspace(space[n][0], space[n][1], grid) for n in names})
        metrics, _ = sweep(objective, table, key)
        history = search.rows(table, metrics)
    else:
        es = CMA_ES(population_size=population, solution=jnp.zeros(len(names)))
        es_params = es.default_params.replace(std_init=0.3)
        k_es = jax.random.fold_in(key, 12345)
        state = es.init(k_es, jnp.full(len(names), 0.5), es_params)
        for g in range(generations):
            k_ask, k_tell = jax.random.split(jax.random.fold_in(k_es, g))
            z, state = es.ask(k_ask, state, es_params)
            unit = np.clip(np.asarray(z), 0.0, 1.0)
            table = {n: (lo[i] + unit[:, i] * (hi[i] - lo[i])).astype(np.float32) for i, n in enumerate(names)}
            metrics, _ = sweep(objective, table, key)
            score = np.nan_to_num(metrics["score"], nan=-np.inf)
            penalty = np.sum((np.asarray(z) - unit) ** 2, axis=1)  # pull samples back into the cube
            state, _ = es.tell(k_tell, z, jnp.asarray(-score + penalty, jnp.float32), state, es_params)
            history += [{**r, "generation": g} for r in search.rows(table, metrics)]
    scores = np.asarray([r["score"] for r in history])
    best_row = history[int(np.nanargmax(np.where(np.isfinite(scores), scores, -np.inf)))]
    best = {n: best_row[n] for n in names}
    held, default_held = None, None
    if held_out is not None:
        rows = [best] + ([dict(defaults)] if defaults else [])
        table = {n: np.asarray([r[n] for r in rows], np.float32) for n in names}
        m, _ = sweep(held_out, table, key)
        held = {k: float(v[0]) for k, v in m.items()}
        default_held = {k: float(v[1]) for k, v in m.items()} if defaults else None
    return TuneResult(method=method, best=best, best_score=float(best_row["score"]), held_out=held,
                      default_held_out=default_held, evaluations=len(history), history=history,
                      wall_s=time.perf_counter() - t0)


# ------------------------------------------------------------------------------------------------
# The family by name, at equal compute
# ------------------------------------------------------------------------------------------------
KMPPI_KNOTS = 4  # make_planner's "kmppi": this many knots (at most T), natural-cubic, unless overridden


DEFAULT_SPACE = {  # planner -> {name: (lo, hi)}: what `fmplan tune` searches when no --param is given
    "mppi": {"noise_std": (0.05, 1.0), "temperature": (0.1, 10.0)},
    "kmppi": {"noise_std": (0.05, 1.0), "temperature": (0.1, 10.0)},
    "cem": {"noise_std": (0.05, 1.0), "smoothing": (0.0, 0.9)},
    "icem": {"noise_std": (0.05, 1.0), "beta": (0.0, 4.0)},
    "ps": {"noise_std": (0.05, 1.0)},
    "smppi": {"noise_std": (0.05, 1.0), "temperature": (0.1, 10.0)},
}


def planner_classes() -> dict:
    """{name: planner class} of the family (the CLI's --planner): mppi, kmppi, cem, icem, ps (predictive sampling), smppi."""
    return {"mppi": MPPI, "kmppi": KMPPI, "cem": CEM, "icem": ICEM, "ps": PredictiveSampling, "smppi": SMPPI}


def make_planner(name: str, model: Callable, task, base, **overrides):
    """Planner `name` on model and task with the settings of `base` (an `mppi.MPPIConfig`) that its config also
    has, field by field: every planner's `mppi.planner.SearchConfig` — the same samples K, rollouts R, horizon T,
    iterations P, σ placement, risk and nominal sample (the same K·R·(T + 1)·P model calls per decision) and
    base's noise std (eq. 3.9's where base has None) — and the MPPI fields it shares (SMPPI's λ₀; KMPPI's λ₀
    and δ). KMPPI's plan is `KMPPI_KNOTS` cubic knots unless overridden. overrides: fields of that planner's
    config (e.g. knots, elite_fraction, beta)."""
    classes = planner_classes()
    if name not in classes:
        raise ValueError(f"planner must be one of {tuple(classes)}, got {name!r}")
    cls = classes[name]
    if name == "mppi":
        return cls(model, task, dataclasses.replace(base, **overrides))
    shared = {f.name for f in dataclasses.fields(cls.Config)} & {f.name for f in dataclasses.fields(base)}
    values = {n: getattr(base, n) for n in shared} | {"noise_std": base.std(task.action_dim)}
    if name == "kmppi":
        values.update(interpolation="cubic", knots=min(KMPPI_KNOTS, base.horizon) if base.horizon >= 2 else None)
    return cls(model, task, cls.Config(**{**values, **overrides}))


def planner_for_checks(name: str, task, base, **overrides):
    """`make_planner(name, model, task, base, **overrides)` with a model that is never called: the planner's
    configuration checked against the task (sizes, ranges, the noise's length against action_dim) before any
    model exists, so a command refuses a bad flag before it collects data and fits (`check_space` can take the
    planner returned; its parameter and cost names do not depend on the model)."""

    def never_called(x, u):
        raise RuntimeError("planner_for_checks's planner is for checks only: it has no model")

    return make_planner(name, never_called, task, base, **overrides)


def default_values(planner, names) -> dict:
    """{name: the planner's (or its task's cost) default value} of the tunable `names` (the first entry of a
    vector field): the point a search's result is compared with."""
    p, c = planner.default_params(), planner.default_cost()
    out = {}
    for n in names:
        tree = p if n in p._fields else (c if n in getattr(c, "_fields", ()) else None)
        if tree is not None:
            out[n] = float(np.ravel(np.asarray(getattr(tree, n)))[0])
    return out
