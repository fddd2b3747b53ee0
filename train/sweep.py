"""Parameter sweeps as one compiled call: parameters are vmapped array arguments, not Python loops.

A sweep evaluates `fn(params, key) -> {metric: ()}` — one configuration, all its episodes or trials
batched inside — for P configurations at once: the swept numbers become arrays with a leading P axis,
`jax.vmap` maps `fn` over them and `jax.jit` compiles that once. Every configuration gets the same
key, so configurations are compared on the same episodes (common random numbers), and a row of the
sweep equals the same configuration run alone.

Only numeric parameters that keep array shapes can be vmapped (MPPI's γ, λ, δ, noise, Q/R scales;
the stiffness law's K_free, K_max, slope, centre; IGMM novelty). Shape-changing parameters (MPPI's
samples K and horizon T, IGMM capacity) are swept by an outer Python loop over `shapes`, which
compiles once per shape.

Scale-out: with several devices, the P axis is sharded over all of them (`jax.sharding.Mesh` +
`NamedSharding`; P padded to a multiple of the device count); the numbers equal the one-device run.
Beyond one host, start every process with `jax.distributed.initialize()` (coordinator address,
process count and id from your cluster's environment); `jax.devices()` then lists every host's
devices, and the same mesh code shards the P axis over all of them.

Specs (CLI `--param`):
    name=lo:hi:n   n values evenly spaced from lo to hi (lo < hi, n >= 1; lo:hi:1 is lo)
    name=v1,v2,... explicit values
    name=v         one value
Random search (`--random N`): each `name=lo:hi` (or `lo:hi:n`, n ignored) is drawn uniformly, N draws.
"""

from __future__ import annotations

import csv
import io
import itertools
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np


@dataclass(frozen=True)
class ParamSpec:
    """One swept parameter: its name, its values (grid) and its range (random search)."""

    name: str
    values: tuple[float, ...]
    low: float
    high: float


def parse_param(spec: str, known: Sequence[str]) -> ParamSpec:
    """Parse `name=lo:hi:n`, `name=v1,v2,...` or `name=v`; `known` lists the parameter names allowed."""
    name, sep, rest = spec.partition("=")
    name = name.strip()
    if not sep or not name or not rest.strip():
        raise ValueError(f"sweep spec {spec!r}: expected name=lo:hi:n or name=v1,v2,...")
    if name not in known:
        raise ValueError(f"sweep spec {spec!r}: unknown parameter {name!r}; known: {', '.join(sorted(known))}")
    try:
        if ":" in rest:
            parts = rest.split(":")
            if len(parts) not in (2, 3):
                raise ValueError
            lo, hi = float(parts[0]), float(parts[1])
            n = int(parts[2]) if len(parts) == 3 else 2
            if len(parts) == 3 and str(n) != parts[2].strip():
                raise ValueError
        else:
            values = tuple(float(v) for v in rest.split(","))
            lo, hi, n = min(values), max(values), len(values)
    except ValueError:
        raise ValueError(f"sweep spec {spec!r}: numbers expected, as name=lo:hi:n (n an integer) or name=v1,v2") from None
    if ":" in rest:
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise ValueError(f"sweep spec {spec!r}: bounds must be finite")
        if n < 1:
            raise ValueError(f"sweep spec {spec!r}: n must be >= 1, got {n}")
        if n > 1 and not lo < hi:
            raise ValueError(f"sweep spec {spec!r}: need lo < hi, got {lo} and {hi}")
        values = tuple(float(v) for v in np.linspace(lo, hi, n)) if n > 1 else (lo,)
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"sweep spec {spec!r}: values must be finite")
    return ParamSpec(name, values, lo, hi)


def grid_table(specs: Sequence[ParamSpec]) -> dict[str, np.ndarray]:
    """The Cartesian product of the specs' values: {name: (P,) float32}, P = prod of the sizes."""
    _check_unique(specs)
    rows = list(itertools.product(*(s.values for s in specs)))
    return {s.name: np.asarray([r[i] for r in rows], np.float32) for i, s in enumerate(specs)}


def random_table(specs: Sequence[ParamSpec], n: int, seed: int = 0) -> dict[str, np.ndarray]:
    """n uniform draws of every parameter within its [low, high]: {name: (n,) float32}."""
    _check_unique(specs)
    if n < 1:
        raise ValueError(f"random sweep size must be >= 1, got {n}")
    rng = np.random.default_rng(seed)
    return {s.name: rng.uniform(s.low, s.high, n).astype(np.float32) for s in specs}


def _check_unique(specs: Sequence[ParamSpec]) -> None:
    names = [s.name for s in specs]
    if not names:
        raise ValueError("a sweep needs at least one --param")
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise ValueError(f"parameter(s) given twice: {sorted(dup)}")


def table_size(table: Mapping[str, np.ndarray]) -> int:
    sizes = {len(v) for v in table.values()}
    if len(sizes) != 1:
        raise ValueError(f"all swept parameters need the same number of rows, got {sizes}")
    return sizes.pop()


def run_sweep(
    fn: Callable[[dict, Any], Mapping[str, Any]],
    table: Mapping[str, np.ndarray],
    key,
    devices: Sequence | None = None,
) -> tuple[dict[str, np.ndarray], dict[str, float]]:
    """Evaluate `fn(params: {name: ()}, key) -> {metric: ()}` for every row of `table` in one compiled call.

    table: {name: (P,)}; returns ({metric: (P,)}, timing {"compile_s", "run_s", "devices"}). With more
    than one device (default: all of `jax.devices()`), the P axis is sharded over them.
    """
    import jax
    import jax.numpy as jnp
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    P = table_size(table)
    devices = list(jax.devices() if devices is None else devices)
    n_dev = len(devices)
    pad = (-P) % n_dev
    args = {k: jnp.asarray(np.concatenate([v, np.repeat(v[-1:], pad)]), jnp.float32) for k, v in table.items()}
    batched = jax.jit(jax.vmap(fn, in_axes=(0, None)))
    if n_dev > 1:
        mesh = Mesh(np.asarray(devices), ("config",))
        args = jax.device_put(args, NamedSharding(mesh, PartitionSpec("config")))
    t0 = time.perf_counter()
    compiled = batched.lower(args, key).compile()
    t1 = time.perf_counter()
    out = jax.block_until_ready(compiled(args, key))
    t2 = time.perf_counter()
    metrics = {k: np.asarray(v)[:P] for k, v in out.items()}
    return metrics, {"compile_s": t1 - t0, "run_s": t2 - t1, "devices": n_dev, "configs": P}


def rows(table: Mapping[str, np.ndarray], metrics: Mapping[str, np.ndarray]) -> list[dict[str, float]]:
    """Tidy rows: one dict per configuration with its parameters and metrics (plain floats)."""
    P = table_size(table)
    return [{**{k: float(v[i]) for k, v in table.items()}, **{k: float(v[i]) for k, v in metrics.items()}}
            for i in range(P)]


def write_outputs(folder: str | Path, rows_: list[dict], meta: dict, param_names: Sequence[str], metric: str) -> dict:
    """Write sweep.csv, sweep.json (pandas-free: {"meta", "rows"}) and sweep.png (metric vs 1 or 2 params)."""
    from train.data import atomic_write_text

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(rows_[0]))
    writer.writeheader()
    writer.writerows(rows_)
    atomic_write_text(folder / "sweep.csv", buf.getvalue())
    atomic_write_text(folder / "sweep.json", json.dumps({"meta": meta, "rows": rows_}, indent=2))
    plot_sweep(rows_, param_names, metric, folder / "sweep.png")
    return {"csv": str(folder / "sweep.csv"), "json": str(folder / "sweep.json"), "png": str(folder / "sweep.png")}


def plot_sweep(rows_: list[dict], param_names: Sequence[str], metric: str, path: str | Path) -> None:
    """A metric against one parameter (line; other parameters' rows averaged) or two (heat map)."""
    import matplotlib.pyplot as plt

    from train.data import atomic_save_figure

    if metric not in rows_[0]:
        raise ValueError(f"unknown metric {metric!r}; have {sorted(rows_[0])}")
    fig, ax = plt.subplots(figsize=(6, 4.5))
    names = list(param_names)[:2]
    xs = sorted({r[names[0]] for r in rows_})
    if len(names) == 1 or len({r[names[1]] for r in rows_}) == 1:
        ys = [np.mean([r[metric] for r in rows_ if r[names[0]] == x]) for x in xs]
        ax.plot(xs, ys, "o-")
        ax.set_xlabel(names[0])
        ax.set_ylabel(metric)
    else:
        vs = sorted({r[names[1]] for r in rows_})
        img = np.full((len(vs), len(xs)), np.nan)
        for r in rows_:
            img[vs.index(r[names[1]]), xs.index(r[names[0]])] = r[metric]
        mesh = ax.pcolormesh(_edges(xs), _edges(vs), img, shading="flat")
        fig.colorbar(mesh, ax=ax, label=metric)
        ax.set_xlabel(names[0])
        ax.set_ylabel(names[1])
    ax.set_title(f"{metric} over {' x '.join(names)}")
    fig.tight_layout()
    atomic_save_figure(fig, path, dpi=110)
    plt.close(fig)


def _edges(v: Sequence[float]) -> np.ndarray:
    v = np.asarray(v, float)
    if len(v) == 1:
        return np.array([v[0] - 0.5, v[0] + 0.5])
    mid = (v[1:] + v[:-1]) / 2
    return np.concatenate([[v[0] - (mid[0] - v[0])], mid, [v[-1] + (v[-1] - mid[-1])]])
