"""Parameter sweeps as one compiled call: parameters are vmapped array arguments, not Python loops.

A sweep evaluates `fn(params, key) -> {metric: ()}` — one configuration, all its episodes or trials
batched inside — for P configurations at once: the swept numbers become arrays with a leading P axis,
`jax.vmap` maps `fn` over them and `jax.jit` compiles that once. Every configuration gets the same
key, so configurations are compared on the same episodes (common random numbers), and a row of the
sweep equals the same configuration run alone.

Only numeric parameters that keep array shapes can be vmapped (MPPI's λ, δ, noise; any planner's traced
params, e.g. CEM's elite fraction and α, iCEM's β, SMPPI's smoothness weight (`push_params`); the task's γ,
Q/R scales; the stiffness law's K_free, K_max, slope, centre; IGMM novelty). Shape-changing parameters (MPPI's
samples K and horizon T, IGMM capacity) are swept by an outer Python loop over `shapes`, which
compiles once per shape.

Scale-out: with several devices, the P axis is sharded over all of them (`jax.sharding.Mesh` +
`NamedSharding`; P padded to a multiple of the device count); the numbers equal the one-device run.
Across processes (several hosts, or several processes of one host), every process runs the same
program after `join_cluster` (`jax.distributed.initialize`; on CPUs with gloo collectives): each
evaluates its block of the rows on its own devices (`jax.local_devices()`), and every process gets all the
rows back (`process_allgather`). `fmplan sweep --processes N` starts N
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
import dataclasses
import io
import itertools
import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np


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


def _check_sweep_memory(compiled, configs: int) -> None:
    """Refuse, after its compile and before it runs, a sweep whose one call XLA plans to need more memory than the
    machine's limit (`dynamics.compile.check_memory`; issue 31: `--param gamma=0:1:100000` ran out of memory)."""
    from dynamics.compile import check_memory

    a = compiled.memory_analysis()
    if a is not None:
        check_memory(f"a sweep of {configs} configurations in one call",
                     int(a.argument_size_in_bytes + a.output_size_in_bytes + a.temp_size_in_bytes),
                     hint="sweep fewer values, or fewer episodes (--episodes) or trials per configuration")


def run_sweep(
    fn: Callable[[dict, Any], Mapping[str, Any]],
    table: Mapping[str, np.ndarray],
    key,
    devices: Sequence | None = None,
) -> tuple[dict[str, np.ndarray], dict[str, float]]:
    """Evaluate `fn(params: {name: ()}, key) -> {metric: ()}` for every row of `table` in one compiled call.

    table: {name: (P,)}; returns ({metric: (P,)}, timing {"compile_s", "run_s", "devices", "processes",
    "configs"}). With more than one device (default: all of this process's, `jax.local_devices()`), the P axis is sharded over
    them. In a multi-process run (`join_cluster`, devices None) every process evaluates its block of the
    rows on its own devices and all the rows are gathered onto every process; each process must have as
    many devices as the others.
    """
    import jax
    import jax.numpy as jnp
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    P = table_size(table)
    processes, rank = (jax.process_count(), jax.process_index()) if devices is None else (1, 0)
    devices = list(jax.local_devices() if devices is None else devices)  # this process's own
    n_dev = len(devices)
    per = -(-P // (processes * n_dev)) * n_dev  # rows per process: a multiple of its devices
    pad = per * processes - P
    host = {k: np.concatenate([v, np.repeat(v[-1:], pad)]).astype(np.float32)[rank * per:(rank + 1) * per]
            for k, v in table.items()}
    args = {k: jnp.asarray(v) for k, v in host.items()}
    batched = jax.jit(jax.vmap(fn, in_axes=(0, None)))
    if n_dev > 1:
        args = jax.device_put(args, NamedSharding(Mesh(np.asarray(devices), ("config",)), PartitionSpec("config")))
    from train.logs import stage

    t0 = time.perf_counter()
    with stage(f"sweep: compile {per} of {P} configurations in one call", _log):
        compiled = batched.lower(args, key).compile()
    _check_sweep_memory(compiled, per)
    t1 = time.perf_counter()
    with stage(f"sweep: run {per} configurations on {n_dev} device(s) (process {rank} of {processes})", _log):
        out = {k: np.asarray(v) for k, v in jax.block_until_ready(compiled(args, key)).items()}
    t2 = time.perf_counter()
    if processes > 1:
        out = _gather_rows(out)
    metrics = {k: v[:P] for k, v in out.items()}
    return metrics, {"compile_s": t1 - t0, "run_s": t2 - t1, "devices": n_dev * processes, "processes": processes,
                     "configs": P}


def _gather_rows(out: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Concatenate every process's block of rows, in process order, onto every process (a gloo all-gather
    on CPUs). out: {metric: (per,)} -> {metric: (per * processes,)}."""
    from jax.experimental import multihost_utils

    return {k: np.asarray(v) for k, v in multihost_utils.process_allgather(out, tiled=True).items()}


def join_cluster(coordinator: str, num_processes: int, process_id: int, timeout_s: int = 120) -> None:
    """Make this process `process_id` of `num_processes` of one JAX program (`jax.distributed.initialize`).

    coordinator: "host:port" of process 0 (which listens there). Call it before JAX's first computation;
    on CPUs the processes exchange data over gloo. Afterwards `run_sweep` splits its rows over the
    processes and gathers them. Each process computes on its own devices (`jax.local_devices()`; the worlds of
    `sims` put their MJX models there, `sims._mjx.device`). Raises ValueError on a bad address or id.
    """
    from dynamics.protocol import INT32_MAX

    host, sep, port = coordinator.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"coordinator must be host:port, got {coordinator!r}")
    if isinstance(num_processes, bool) or not isinstance(num_processes, int) or not 1 <= num_processes <= INT32_MAX:
        raise ValueError(f"num_processes must be an int >= 1 (at most {INT32_MAX}), got {num_processes!r}")
    if isinstance(process_id, bool) or not isinstance(process_id, int) or not 0 <= process_id < num_processes:
        raise ValueError(f"process_id must be an int in [0, {num_processes}), got {process_id!r}")
    import jax

    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator, num_processes, process_id, initialization_timeout=timeout_s)
    _log.info("sweep: process %d of %d (coordinator %s), %d of %d device(s) here", process_id, num_processes,
              coordinator, jax.local_device_count(), jax.device_count())


def free_port() -> int:
    """A TCP port on this host that was free a moment ago (for a local coordinator)."""
    import socket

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
    import subprocess
    import sys

    if isinstance(processes, bool) or not isinstance(processes, int) or processes < 2:
        raise ValueError(f"processes must be an int >= 2 to launch, got {processes!r}")
    coordinator = f"127.0.0.1:{port or free_port()}"
    children = [subprocess.Popen([sys.executable, "-m", "train.cli", *argv, "--coordinator", coordinator,
                                  "--num-processes", str(processes), "--process-id", str(i)])
                for i in range(1, processes)]
    return coordinator, children


def rows(table: Mapping[str, np.ndarray], metrics: Mapping[str, np.ndarray]) -> list[dict[str, float]]:
    """Tidy rows: one dict per configuration with its parameters and metrics (plain floats)."""
    P = table_size(table)
    return [{**{k: float(v[i]) for k, v in table.items()}, **{k: float(v[i]) for k, v in metrics.items()}}
            for i in range(P)]


def write_outputs(folder: str | Path, rows_: list[dict], meta: dict, param_names: Sequence[str], metric: str) -> dict:
    """Write sweep.csv, sweep.json (pandas-free: {"meta", "rows"}, and the CSV's SHA-256, by which
    `train.io.data.written_by_fmplan` knows the CSV for fmplan's) and sweep.png (metric vs 1 or 2 params)."""
    import hashlib

    from train.io.data import atomic_write_text, write_json

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(rows_[0]))
    writer.writeheader()
    writer.writerows([{k: "" if isinstance(v, float) and math.isnan(v) else v for k, v in r.items()} for r in rows_])
    atomic_write_text(folder / "sweep.csv", buf.getvalue())
    from train.io.provenance import provenance

    sha = {"sweep.csv": hashlib.sha256(buf.getvalue().encode("utf-8")).hexdigest()}
    write_json(folder / "sweep.json", {"meta": meta, "provenance": provenance(meta.get("seed")), "rows": rows_,
                                       "sha256": sha})
    plot_sweep(rows_, param_names, metric, folder / "sweep.png")
    return {"csv": str(folder / "sweep.csv"), "json": str(folder / "sweep.json"), "png": str(folder / "sweep.png")}


def plot_sweep(rows_: list[dict], param_names: Sequence[str], metric: str, path: str | Path) -> None:
    """A metric against one parameter (line; other parameters' rows averaged) or two (heat map)."""
    import matplotlib.pyplot as plt

    from train.io.data import atomic_save_figure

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


# ------------------------------------------------------------------------------------------------
# Targets: what a sweep evaluates
# ------------------------------------------------------------------------------------------------
PUSH_COST_PARAMS = {"gamma": ("cost", "gamma", "set"), "q_scale": ("cost", "q", "scale"), "r_scale": ("cost", "r", "scale")}
PUSH_ALIASES = {"lambda": "temperature", "delta": "adapt", "noise": "noise_std"}  # sweep name -> params field
PUSH_SHAPES = ("samples", "horizon")
IMPEDANCE_PARAMS = {"k_free": "k_free", "k_max": "k_max", "slope": "slope", "centre": "centre", "novelty": "novelty_p"}
IMPEDANCE_SHAPES = ("capacity",)
PUSH_METRICS = ("success_rate", "failure_rate", "timeout_rate", "steps_success_mean", "fallback_rate", "invalid")
"""The metrics of `push_target`'s rows."""
IMPEDANCE_METRICS = ("rms_x", "rms_y", "rms_z", "rms_mean", "mean_stiffness", "force_prediction_rms")
"""The metrics `impedance_target`'s rows may have (rms_<axis> for the task's reported axes only)."""


@dataclass(frozen=True)
class Limit:
    """The values a swept parameter may take: low (<, or <= where low_open is False) v (<, <=) high, in float32."""

    low: float
    high: float = math.inf
    low_open: bool = True
    high_open: bool = True
    what: str = ""

    def ok(self, v: float) -> bool:
        from mppi.core import in_limits

        return bool(in_limits(v, self.low, self.high, self.low_open, self.high_open))

    def text(self) -> str:
        from mppi.core import limit_text

        return limit_text(self.low, self.high, self.low_open, self.high_open)


# what the task accepts (mppi.task.CostParams); the planner's own are its class's `LIMITS` (`push_limits`). A traced
# value outside the planner's would not be refused inside the compiled sweep: its decisions fall back
# (`mppi.core.FALLBACK_PARAMS`, finite actions) and `episodes_fn` marks the row invalid
COST_LIMITS = {
    "gamma": Limit(0.0, low_open=False, what="the uncertainty weight γ"),
    "q_scale": Limit(0.0, low_open=False, what="the scale of the state cost Q"),
    "r_scale": Limit(0.0, low_open=False, what="the scale of the action cost R"),
}
# sims.impedance.check_params and ImpedanceConfig: K within its k_bounds clip, K_free <= K_max, slope > 0
IMPEDANCE_LIMITS = {
    "k_free": Limit(0.0, what="the free-space stiffness K_free (N/m)"),
    "k_max": Limit(0.0, what="the stiffness of a useless model K_max (N/m)"),
    "slope": Limit(0.0, what="the stiffness law's logistic slope (1/N)"),
    "centre": Limit(0.0, low_open=False, what="the stiffness law's logistic centre (N)"),
    "novelty": Limit(0.0, 1.0, what="the IGMM's novelty probability"),
}


def push_params(planner: str = "mppi") -> dict:
    """The push sweep's names for planner `planner` (`mppi.tune.planner_classes`: mppi, kmppi, cem, icem, ps,
    smppi): {name: (pytree, field, "set" | "scale")} — the task's γ and Q/R scales, every field of the planner's
    traced params (e.g. cem: noise_std, smoothing, elite_fraction) and the aliases lambda, delta, noise."""
    fields = _planner_class(planner).Params._fields
    out = {**PUSH_COST_PARAMS, **{f: ("planner", f, "set") for f in fields}}
    out.update({a: ("planner", f, "set") for a, f in PUSH_ALIASES.items() if f in fields})
    return out


def push_limits(planner: str = "mppi") -> dict:
    """{name: `Limit`} of `push_params(planner)`: the task's, and the planner's own `LIMITS` (what its
    `check_params` refuses)."""
    cls = _planner_class(planner)
    out = dict(COST_LIMITS)
    for name, (_, field, _) in push_params(planner).items():
        if name not in out:
            lo, hi, lo_open, hi_open, what = cls.LIMITS[field]
            out[name] = Limit(lo, hi, lo_open, hi_open, f"{what} of {cls.__name__}")
    return out


def _planner_class(planner: str):
    from mppi.tune import planner_classes

    classes = planner_classes()
    if planner not in classes:
        raise ValueError(f"planner must be one of {tuple(classes)}, got {planner!r}")
    return classes[planner]


def check_values(name: str, values, target: str, planner: str = "mppi") -> None:
    """Refuse values of sweep parameter `name` of `target` ("push" or "impedance"; push: of `planner`) outside
    its `Limit`, non-finite, or beyond float32 range (as float32 values: 1e-50 is 0 there). Raises ValueError
    naming the parameter."""
    limits = push_limits(planner) if target == "push" else IMPEDANCE_LIMITS
    if name not in limits:
        raise ValueError(f"unknown {target} sweep parameter {name!r}; known: {', '.join(limits)}")
    lim = limits[name]
    v64 = np.atleast_1d(np.asarray(values, np.float64))
    if not np.all(np.isfinite(v64)):
        raise ValueError(f"sweep parameter {name}: values must be finite, got {v64[~np.isfinite(v64)][:3].tolist()}")
    with np.errstate(over="ignore"):
        v32 = v64.astype(np.float32)
    if not np.all(np.isfinite(v32)):
        raise ValueError(f"sweep parameter {name}: {v64[~np.isfinite(v32)][0]:g} is beyond float32 range "
                         f"(|v| <= {float(np.finfo(np.float32).max):.3g})")
    bad = [float(v) for v, w in zip(v64, v32) if not lim.ok(float(w))]
    if bad:
        note = " (in float32)" if all(lim.ok(v) for v in bad) else ""
        raise ValueError(f"sweep parameter {name} ({lim.what}) must be {lim.text()}{note}, got {bad[0]:g}")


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
        check_values(name, values, target, planner)
    if target == "impedance":
        if k_bounds is not None:
            lo, hi = k_bounds
            for name in ("k_free", "k_max"):
                if name in table and np.any((table[name] < lo) | (table[name] > hi)):
                    raise ValueError(f"sweep parameter {name} must lie in the controller's k_bounds [{lo:g}, {hi:g}] "
                                     f"N/m (it clips the stiffness there), got {np.asarray(table[name]).tolist()}")
        defaults = defaults or {}
        n = table_size(table)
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
    from train.experiments.impedance import ExperimentConfig

    fields = {f.name: f.default for f in dataclasses.fields(ExperimentConfig)}
    from sims.impedance import ImpedanceConfig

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
    from train.experiments import push as pe

    base = pe.PushSetup.quick(seed=seed) if quick else pe.PushSetup(seed=seed, progress=False)
    return base.replace(episodes=episodes)


def episodes_fn(batch: Callable, params: Any, cost: Any, starts, goals, keys, names: Mapping[str, tuple]) -> Callable:
    """`fn(values {name: ()}, key_unused) -> {metric: ()}` over one batch of closed-loop episodes.

    batch: `mppi.runner.make_episode_batch`'s function; params, cost: the planner's traced parameters and the
    task's cost parameters (the defaults of what is not swept); starts, goals (E, dx), keys (E,): the
    episodes (the same for every configuration); names: {name: (pytree "planner" | "cost", field, "set" |
    "scale")} (`push_params`): a "set" value is broadcast to the field's shape, a "scale" multiplies it.
    Metrics: success_rate, failure_rate, timeout_rate, steps_success_mean (steps over the successes; NaN where
    none succeeded, an empty cell in sweep.csv and null in sweep.json);
    fallback_rate (the fraction of applied decisions that fell back, `mppi.runner.EpisodeBatch.fallback`);
    invalid (1 where a decision fell back for the row's traced parameters, `mppi.core.FALLBACK_PARAMS`: the
    planner would refuse them, and the row's other metrics are those of its fallback actions, else 0)."""
    import jax.numpy as jnp

    from mppi.core import FALLBACK_PARAMS

    defaults = {"planner": params, "cost": cost}

    def fn(values: dict, key_unused=None) -> dict:
        trees = dict(defaults)
        for name, v in values.items():
            tree, field, how = names[name]
            old = getattr(trees[tree], field)
            new = old * v if how == "scale" else jnp.broadcast_to(v, jnp.shape(old))
            trees[tree] = trees[tree]._replace(**{field: new.astype(jnp.float32)})
        res = batch(starts, goals, keys, trees["planner"], trees["cost"])
        succ = res.success.astype(jnp.float32)
        fail = res.failed.astype(jnp.float32)
        return {"success_rate": jnp.mean(succ), "failure_rate": jnp.mean(fail),
                "timeout_rate": 1.0 - jnp.mean(succ) - jnp.mean(fail),
                "steps_success_mean": jnp.where(jnp.sum(succ) > 0, jnp.sum(res.steps * succ) /
                                                jnp.maximum(jnp.sum(succ), 1.0), jnp.nan),  # none: no mean
                "fallback_rate": jnp.sum(res.fallback_steps) / jnp.maximum(jnp.sum(res.steps), 1),
                "invalid": jnp.any(res.fallback == FALLBACK_PARAMS).astype(jnp.float32)}

    return fn


def push_target(episodes: int, quick: bool = False, seed: int = 0, samples: int | None = None,
                horizon: int | None = None, model=None, planner: str = "mppi") -> Target:
    """H1's problem (pairs across the hole inside the lesion, E-MDN planner) for `episodes` episodes.

    Metrics per configuration (`episodes_fn`): success_rate, failure_rate (into the hole), timeout_rate,
    steps_success_mean (pushes to goal, over the successful episodes), fallback_rate, invalid.
    samples/horizon: K and T (shape parameters; one compilation per value). model: a
    `train.experiments.push.LesionModel` to reuse (default: fitted here, which takes a while). planner: any of
    the family (`mppi.tune.make_planner`: the preset's shapes and noise; swept names `push_params(planner)`).
    """
    import jax
    import jax.numpy as jnp

    from mppi.tune import make_planner
    from train.experiments import push_scenario as pe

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
    fn = episodes_fn(batch, plan.default_params(), plan.default_cost(), jnp.asarray(starts), jnp.asarray(goals), keys,
                     names)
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
    import jax
    import jax.numpy as jnp

    from sims import impedance as imp
    from train.experiments import impedance as ie

    if trials < 1:
        raise ValueError(f"trials must be >= 1, got {trials}")
    exp = ie.ExperimentConfig.quick(task) if quick else ie.ExperimentConfig(task=task)
    changes = {"trials": trials, "seed": seed}
    if steps is not None:
        changes["steps"] = steps
    if capacity is not None:
        changes["capacity"] = capacity
    exp = dataclasses.replace(exp, **changes, record_every=1)
    t = ie.make_task(task, exp.ee)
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
