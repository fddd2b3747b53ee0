"""`fmplan sweep`'s side of the sweep engine: parameter specs, the processes of one sweep, and its outputs.

The engine is `mppi.search` (`fmplan tune` runs it too): `mppi.search.evaluate(fn, table, key)` evaluates
`fn(params, key) -> {metric: ()}` — one configuration, all its episodes or trials batched inside — for P
configurations at once: the swept numbers become arrays with a leading P axis, `jax.vmap` maps `fn` over them
and `jax.jit` compiles that once. Every configuration gets the same key, so configurations are compared on the
same episodes (common random numbers), and a row of the sweep equals the same configuration run alone. What
the CLI sweeps is in `train.experiments.sweeps` (the push and impedance targets, their names and limits).

Only numeric parameters that keep array shapes can be vmapped (MPPI's λ, δ, noise; any planner's traced
params, e.g. CEM's elite fraction and α, iCEM's β, SMPPI's smoothness weight; the task's γ, Q/R scales; the
stiffness law's K_free, K_max, slope, centre; IGMM novelty). Shape-changing parameters (MPPI's samples K and
horizon T, IGMM capacity) are swept by an outer Python loop over shapes, which compiles once per shape.

Scale-out: with several devices, the P axis is sharded over all of them; across processes (several hosts, or
several processes of one host), every process runs the same program after `join_cluster`
(`jax.distributed.initialize`; on CPUs with gloo collectives), evaluates its block of the rows on its own
devices, and every process gets all the rows back (`mppi.search.evaluate`). `fmplan sweep --processes N` starts N
processes on this host (`launch_local`); on several hosts run, on host i of N,

    fmplan sweep push ... --coordinator HOST0:PORT --num-processes N --process-id i

with HOST0 the address of process 0's host (which writes the outputs; the others write nothing).

Specs (CLI `--param`):
    name=lo:hi:n   n values evenly spaced from lo to hi (lo < hi, n >= 1; lo:hi:1 is lo)
    name=v1,v2,... explicit values
    name=v         one value
Random search (`--random N`): each `name=lo:hi` (or `lo:hi:n`, n ignored) is drawn uniformly, N draws.
"""

from __future__ import annotations

import csv
import hashlib
import io
import logging
import math
import socket
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import jax
import matplotlib.pyplot as plt
import numpy as np

from dynamics.checks import INT32_MAX, check_int, check_int_at_least, check_positive_int
from mppi import search
from train.io.data import atomic_save_figure, atomic_write_text, write_json
from train.io.provenance import provenance

_log = logging.getLogger(__name__)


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
    """The Cartesian product of the specs' values (`mppi.search.grid_table`): {name: (P,) float32}."""
    _check_unique(specs)
    return search.grid_table({s.name: s.values for s in specs})


def random_table(specs: Sequence[ParamSpec], n: int, seed: int = 0) -> dict[str, np.ndarray]:
    """n uniform draws of every parameter within its [low, high] (`mppi.search.random_table`): {name: (n,)}."""
    _check_unique(specs)
    return search.random_table({s.name: (s.low, s.high) for s in specs}, n, seed)


def _check_unique(specs: Sequence[ParamSpec]) -> None:
    names = [s.name for s in specs]
    if not names:
        raise ValueError("a sweep needs at least one --param")
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise ValueError(f"parameter(s) given twice: {sorted(dup)}")


def join_cluster(coordinator: str, num_processes: int, process_id: int, timeout_s: int = 120) -> None:
    """Make this process `process_id` of `num_processes` of one JAX program (`jax.distributed.initialize`).

    coordinator: "host:port" of process 0 (which listens there). Call it before JAX's first computation;
    on CPUs the processes exchange data over gloo. Afterwards `mppi.search.evaluate` splits its rows over the
    processes and gathers them. Each process computes on its own devices (`jax.local_devices()`; the worlds of
    `sims` put their MJX models there, `sims._mjx.device`). Raises ValueError on a bad address or id.
    """
    host, sep, port = coordinator.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"coordinator must be host:port, got {coordinator!r}")
    check_positive_int("num_processes", num_processes, INT32_MAX, numpy=False)
    check_int("process_id", process_id, 0, num_processes - 1)

    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator, num_processes, process_id, initialization_timeout=timeout_s)
    _log.info("sweep: process %d of %d (coordinator %s), %d of %d device(s) here", process_id, num_processes,
              coordinator, jax.local_device_count(), jax.device_count())


def free_port() -> int:
    """A TCP port on this host that was free a moment ago (for a local coordinator)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def launch_local(argv: Sequence[str], processes: int, port: int | None = None) -> tuple[str, list]:
    """Start processes 1 .. processes-1 of a `processes`-process `fmplan` run on this host.

    argv: the fmplan arguments (`["sweep", "push", ...]`, without the cluster flags); each child runs
    `python -m train.cli ARGV --coordinator 127.0.0.1:PORT --num-processes N --process-id i`. Returns the
    coordinator address (for this process, id 0, to `join_cluster` with) and the child `Popen`s (the
    caller waits for them).
    """
    check_int_at_least("processes", processes, 2, numpy=False)
    coordinator = f"127.0.0.1:{port or free_port()}"
    children = [subprocess.Popen([sys.executable, "-m", "train.cli", *argv, "--coordinator", coordinator,
                                  "--num-processes", str(processes), "--process-id", str(i)])
                for i in range(1, processes)]
    return coordinator, children


def write_outputs(folder: str | Path, rows_: list[dict], meta: dict, param_names: Sequence[str], metric: str) -> dict:
    """Write sweep.csv, sweep.json (pandas-free: {"meta", "rows"}, and the CSV's SHA-256, by which
    `train.io.data.written_by_fmplan` knows the CSV for fmplan's) and sweep.png (metric vs 1 or 2 params)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(rows_[0]))
    writer.writeheader()
    writer.writerows([{k: "" if isinstance(v, float) and math.isnan(v) else v for k, v in r.items()} for r in rows_])
    atomic_write_text(folder / "sweep.csv", buf.getvalue())

    sha = {"sweep.csv": hashlib.sha256(buf.getvalue().encode("utf-8")).hexdigest()}
    write_json(folder / "sweep.json", {"meta": meta, "provenance": provenance(meta.get("seed")), "rows": rows_,
                                       "sha256": sha})
    plot_sweep(rows_, param_names, metric, folder / "sweep.png")
    return {"csv": str(folder / "sweep.csv"), "json": str(folder / "sweep.json"), "png": str(folder / "sweep.png")}


def plot_sweep(rows_: list[dict], param_names: Sequence[str], metric: str, path: str | Path) -> None:
    """A metric against one parameter (line; other parameters' rows averaged) or two (heat map)."""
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
