"""The one engine behind `fmplan sweep` and `fmplan tune`: a pure objective over a table of parameter values.

A *table* is {name: (P,) float32}, one row per configuration. `evaluate(fn, table, key)` runs
`fn(values {name: ()}, key) -> {metric: ()}` for every row in one compiled call (`jax.vmap` over the rows,
`jax.jit` once per function and table shape): every row gets the same key, so configurations are compared on the
same episodes (common random numbers) and a row equals the same configuration run alone. With several devices the
rows are sharded over them; in a multi-process JAX program (`jax.distributed`) every process evaluates its block
of rows on its own devices and all rows are gathered onto every process.

What a name means for a planner is a `Knob` (`knobs`): a field of the planner's traced params or of its task's
cost parameters, set to the value or scaled by it (`<field>_scale`), plus the aliases lambda, delta and noise.
What values it may take is a `Limit` (`limits`): the planner class's `LIMITS`, the task's `COST_LIMITS`.
`check_values` refuses values outside them before any work; a traced value outside them that gets through
makes the planner fall back (`mppi.core.FALLBACK_PARAMS`), and `episodes_fn` marks that row invalid.

Tables: `grid_table` (the Cartesian product of each name's values) and `random_table` (uniform draws in each
name's range). `episodes_fn` is the objective of a batch of closed-loop episodes; `mppi.tune` searches with it,
`train.sweep` writes its rows.
"""

from __future__ import annotations

import itertools
import logging
import math
import time
from dataclasses import dataclass
from typing import Any, Callable, Mapping, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from dynamics.checks import check_positive_int
from dynamics.compile import cached, check_memory
from mppi.core import FALLBACK_PARAMS, in_limits, limit_text

_log = logging.getLogger(__name__)

ALIASES = {"lambda": "temperature", "delta": "adapt", "noise": "noise_std"}  # name -> planner params field


# ------------------------------------------------------------------------------------------------
# Tables
# ------------------------------------------------------------------------------------------------
def grid_table(values: Mapping[str, Sequence[float]]) -> dict[str, np.ndarray]:
    """{name: values} -> the Cartesian product, {name: (P,) float32} with P = the product of the sizes (the last
    name varies fastest)."""
    names = _names(values)
    grid = list(itertools.product(*(values[n] for n in names)))
    return {n: np.asarray([r[i] for r in grid], np.float32) for i, n in enumerate(names)}


def random_table(ranges: Mapping[str, tuple[float, float]], n: int, seed: int = 0) -> dict[str, np.ndarray]:
    """{name: (low, high)} -> n uniform draws of each, {name: (n,) float32} (NumPy generator `seed`)."""
    names = _names(ranges)
    check_positive_int("random sweep size", n, numpy=False)
    rng = np.random.default_rng(seed)
    return {name: rng.uniform(ranges[name][0], ranges[name][1], n).astype(np.float32) for name in names}


def _names(table: Mapping) -> list[str]:
    if not table:
        raise ValueError("a sweep or search needs at least one parameter")
    return list(table)


def table_size(table: Mapping[str, np.ndarray]) -> int:
    """P, the rows of `table` (every column must have as many)."""
    sizes = {len(v) for v in table.values()}
    if len(sizes) != 1:
        raise ValueError(f"all swept parameters need the same number of rows, got {sizes}")
    return sizes.pop()


def rows(table: Mapping[str, np.ndarray], metrics: Mapping[str, np.ndarray]) -> list[dict[str, float]]:
    """Tidy rows: one dict per configuration with its parameters and metrics (plain floats)."""
    P = table_size(table)
    return [{**{k: float(v[i]) for k, v in table.items()}, **{k: float(v[i]) for k, v in metrics.items()}}
            for i in range(P)]


# ------------------------------------------------------------------------------------------------
# Names and limits
# ------------------------------------------------------------------------------------------------
class Knob(NamedTuple):
    """Where a value named in a table lands: tree "planner" (its traced params) or "cost" (the task's cost
    parameters), the field there, and how: "set" (broadcast to the field's shape) or "scale" (multiplies it)."""

    tree: str
    field: str
    how: str = "set"


@dataclass(frozen=True)
class Limit:
    """The values a parameter may take: low (<, or <= where low_open is False) v (<, <=) high, in float32."""

    low: float
    high: float = math.inf
    low_open: bool = True
    high_open: bool = True
    what: str = ""

    def ok(self, v: float) -> bool:
        return bool(in_limits(v, self.low, self.high, self.low_open, self.high_open))

    def text(self) -> str:
        return limit_text(self.low, self.high, self.low_open, self.high_open)


def knobs(params_fields: Sequence[str], cost_fields: Sequence[str]) -> dict[str, Knob]:
    """{name: Knob} a table may use for a planner whose traced params have `params_fields` on a task whose cost
    parameters have `cost_fields`: every params field and its alias (`ALIASES`), every cost field but the goal,
    set or scaled (`<field>_scale`)."""
    out = {f: Knob("planner", f) for f in params_fields}
    out.update({a: Knob("planner", f) for a, f in ALIASES.items() if f in params_fields})
    for f in cost_fields:
        if f != "goal":
            out[f] = Knob("cost", f)
            out[f"{f}_scale"] = Knob("cost", f, "scale")
    return out


def limits(names: Mapping[str, Knob], planner_limits: Mapping[str, tuple], cost_limits: Mapping[str, tuple],
           planner: str = "the planner") -> dict[str, Limit]:
    """{name: Limit} of `names` (`knobs`): a params field's from the planner class's `LIMITS` {field: (low, high,
    low_open, high_open, what)}, a cost field's from the task's `COST_LIMITS` (same form; a field it does not name:
    >= 0), a scale's >= 0."""
    out = {}
    for name, (tree, field, how) in names.items():
        if tree == "planner":
            lo, hi, lo_open, hi_open, what = planner_limits.get(field, (-math.inf, math.inf, True, True, field))
            out[name] = Limit(lo, hi, lo_open, hi_open, f"{what} of {planner}")
        else:
            lo, hi, lo_open, hi_open, what = cost_limits.get(field, (0.0, math.inf, False, True, f"the cost's {field}"))
            out[name] = Limit(0.0, low_open=False, what=f"the scale of {what}") if how == "scale" else \
                Limit(lo, hi, lo_open, hi_open, what)
    return out


def planner_knobs(planner) -> dict[str, Knob]:
    """`knobs` of a planner instance (its params' fields, its task's cost fields)."""
    return knobs(planner.default_params()._fields, getattr(planner.default_cost(), "_fields", ()))


def planner_limits(planner) -> dict[str, Limit]:
    """`limits` of a planner instance: its class's `LIMITS`, its task's `COST_LIMITS`."""
    return limits(planner_knobs(planner), type(planner).LIMITS, getattr(planner.task, "COST_LIMITS", {}),
                  type(planner).__name__)


def check_values(name: str, values, limit: Limit) -> None:
    """Refuse values of parameter `name` that are non-finite, beyond float32 range, or outside `limit` as float32
    values (1e-50 is 0 there). Raises ValueError naming the parameter."""
    v64 = np.atleast_1d(np.asarray(values, np.float64))
    if not np.all(np.isfinite(v64)):
        raise ValueError(f"parameter {name}: values must be finite, got {v64[~np.isfinite(v64)][:3].tolist()}")
    with np.errstate(over="ignore"):
        v32 = v64.astype(np.float32)
    if not np.all(np.isfinite(v32)):
        raise ValueError(f"parameter {name}: {v64[~np.isfinite(v32)][0]:g} is beyond float32 range "
                         f"(|v| <= {float(np.finfo(np.float32).max):.3g})")
    bad = [float(v) for v, w in zip(v64, v32) if not limit.ok(float(w))]
    if bad:
        note = " (in float32)" if all(limit.ok(v) for v in bad) else ""
        raise ValueError(f"parameter {name} ({limit.what}) must be {limit.text()}{note}, got {bad[0]:g}")


def check_names(names, known, what: str = "") -> None:
    """Refuse a parameter name that is not in `known`: ValueError "unknown parameter 'x'{what}; known: ...". """
    for name in names:
        if name not in known:
            raise ValueError(f"unknown parameter {name!r}{what}; known: {', '.join(sorted(known))}")


def check_ranges(ranges: Mapping[str, tuple[float, float]],
                 known: Mapping[str, Limit] | None = None) -> dict[str, tuple[float, float]]:
    """Refuse a search space {name: (low, high)}: finite, low < high, and with `known`, each name known and both
    ends within its `Limit`. Returns it as floats."""
    if not ranges:
        raise ValueError("the search space needs at least one parameter")
    if known is not None:
        check_names(ranges, known)
    out = {}
    for name, bounds in ranges.items():
        try:
            lo, hi = (float(b) for b in bounds)
        except (TypeError, ValueError):
            raise ValueError(f"space[{name!r}] must be (low, high), got {bounds!r}") from None
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise ValueError(f"space[{name!r}] must be finite with low < high, got ({lo}, {hi})")
        if known is not None:
            try:
                check_values(name, (lo, hi), known[name])
            except ValueError as err:
                raise ValueError(f"space[{name!r}] = ({lo:g}, {hi:g}): {err}") from None
        out[name] = (lo, hi)
    return out


# ------------------------------------------------------------------------------------------------
# The objective of a batch of episodes
# ------------------------------------------------------------------------------------------------
def episodes_fn(batch: Callable, params: Any, cost: Any, starts, goals, keys, names: Mapping[str, Knob],
                max_steps: int) -> Callable:
    """`fn(values {name: ()}, key_unused) -> {metric: ()}` over one batch of closed-loop episodes; pure, vmappable.

    batch: `mppi.runner.make_episode_batch`'s function; params, cost: the planner's traced parameters and the
    task's cost parameters (the defaults of what is not swept); starts, goals (E, dx), keys (E,): the episodes
    (the same for every configuration); names: {name: `Knob`}; max_steps: M, the episodes' step cap.

    Metrics (rates over the E episodes):
      success_rate, failure_rate, timeout_rate;
      steps_mean: steps applied, over all episodes; steps_success_mean: over the successes (NaN where none
        succeeded: an empty cell in sweep.csv, null in sweep.json);
      fallback_rate: the fraction of applied decisions that fell back (`mppi.runner.EpisodeBatch.fallback`);
      invalid: 1 where a decision fell back for the row's traced parameters (`mppi.core.FALLBACK_PARAMS`: the
        planner refuses them, and the other metrics are those of its fallback actions), else 0;
      score = success − failure − 0.1 · steps_mean / M (among equal rates the faster wins); NaN where invalid.
    """
    defaults = {"planner": params, "cost": cost}

    def fn(values: Mapping[str, Any], key_unused=None) -> dict:
        trees = dict(defaults)
        for name, v in values.items():
            tree, field, how = names[name]
            old = jnp.asarray(getattr(trees[tree], field), jnp.float32)
            new = old * v if how == "scale" else jnp.broadcast_to(jnp.asarray(v, jnp.float32), jnp.shape(old))
            trees[tree] = trees[tree]._replace(**{field: new.astype(jnp.float32)})
        res = batch(starts, goals, keys, trees["planner"], trees["cost"])
        succ, fail = res.success.astype(jnp.float32), res.failed.astype(jnp.float32)
        steps = res.steps.astype(jnp.float32)
        invalid = jnp.any(res.fallback == FALLBACK_PARAMS)
        score = jnp.mean(succ) - jnp.mean(fail) - 0.1 * jnp.mean(steps) / max_steps
        return {"success_rate": jnp.mean(succ), "failure_rate": jnp.mean(fail),
                "timeout_rate": 1.0 - jnp.mean(succ) - jnp.mean(fail),
                "steps_mean": jnp.mean(steps),
                "steps_success_mean": jnp.where(jnp.sum(succ) > 0, jnp.sum(steps * succ) /
                                                jnp.maximum(jnp.sum(succ), 1.0), jnp.nan),
                "fallback_rate": jnp.sum(res.fallback_steps) / jnp.maximum(jnp.sum(res.steps), 1),
                "invalid": invalid.astype(jnp.float32),
                "score": jnp.where(invalid, jnp.nan, score)}

    return fn


# ------------------------------------------------------------------------------------------------
# One compiled call over the rows
# ------------------------------------------------------------------------------------------------
def evaluate(fn: Callable[[dict, Any], Mapping[str, Any]], table: Mapping[str, np.ndarray], key,
             devices: Sequence | None = None) -> tuple[dict[str, np.ndarray], dict[str, float]]:
    """Evaluate `fn(values {name: ()}, key) -> {metric: ()}` for every row of `table` {name: (P,)} in one call.

    Returns ({metric: (P,)}, timing {"compile_s", "run_s", "devices", "processes", "configs"}). The call is
    compiled once per fn, table shape and device set (`dynamics.compile.cached`), so repeated searches (CMA-ES
    generations) reuse it; before it runs, XLA's memory estimate is checked against the machine's limit. With
    more than one device (default: all of this process's, `jax.local_devices()`) the rows are sharded over them;
    in a multi-process program (devices None) every process evaluates its block of the rows and all rows are
    gathered onto every process (each process must have as many devices as the others).
    """
    P = table_size(table)
    processes, rank = (jax.process_count(), jax.process_index()) if devices is None else (1, 0)
    devices = list(jax.local_devices() if devices is None else devices)
    n_dev = len(devices)
    per = -(-P // (processes * n_dev)) * n_dev  # rows per process: a multiple of its devices
    pad = per * processes - P
    args = {k: jnp.asarray(np.concatenate([v, np.repeat(v[-1:], pad)]).astype(np.float32)[rank * per:(rank + 1) * per])
            for k, v in table.items()}
    if n_dev > 1:
        args = jax.device_put(args, NamedSharding(Mesh(np.asarray(devices), ("config",)), PartitionSpec("config")))
    sig = ("evaluate", tuple(sorted((k, v.shape) for k, v in args.items())), str(jax.eval_shape(lambda: key)),
           tuple(str(d) for d in devices), processes)
    t0 = time.perf_counter()
    def build():  # only where this fn, table shape and device set have not been compiled before
        _log.info("sweep: compile %d of %d configurations in one call ...", per, P)
        return jax.jit(jax.vmap(fn, in_axes=(0, None))).lower(args, key).compile()

    compiled = cached(fn, sig, build)
    _check_memory(compiled, per)
    t1 = time.perf_counter()
    _log.info("sweep: run %d configurations on %d device(s) (process %d of %d) ...", per, n_dev, rank, processes)
    out = {k: np.asarray(v) for k, v in jax.block_until_ready(compiled(args, key)).items()}
    t2 = time.perf_counter()
    _log.info("sweep: compile %.1f s, run %.1f s", t1 - t0, t2 - t1)
    if processes > 1:
        out = {k: np.asarray(v) for k, v in multihost_utils.process_allgather(out, tiled=True).items()}
    return {k: v[:P] for k, v in out.items()}, {"compile_s": t1 - t0, "run_s": t2 - t1, "devices": n_dev * processes,
                                                "processes": processes, "configs": P}


def _check_memory(compiled, configs: int) -> None:
    """Refuse, before it runs, a compiled sweep whose one call XLA plans to need more memory than the machine's
    limit (`dynamics.compile.check_memory`; `--param gamma=0:1:100000` once ran out of memory)."""
    a = compiled.memory_analysis()
    if a is not None:
        check_memory(f"a sweep of {configs} configurations in one call",
                     int(a.argument_size_in_bytes + a.output_size_in_bytes + a.temp_size_in_bytes),
                     hint="sweep fewer values, or fewer episodes (--episodes) or trials per configuration")
