"""Shared pieces of the benchmark scripts in benchmarks/: timing with repeats, machine facts, the table and the JSON.

Every benchmark reports each figure as the median and spread (min, max) over repeats, with compile
time measured apart from the steady state, and writes a JSON document with the machine, the versions
and the date, so that results from different machines are never mixed up.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import os
import platform
import re
import statistics
import time
from importlib import metadata
from pathlib import Path
from typing import Any, Callable

import jax

from train.io.data import write_json
from train.io.provenance import provenance


def parser(description: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--quick", action="store_true", help="tiny sizes: a smoke test, not a measurement")
    p.add_argument("--out", default=None, help="JSON file to write (default benchmarks/results/NAME.json)")
    p.add_argument("--repeats", type=int, default=5)
    return p


def block(x):
    return jax.block_until_ready(x)


def timed(fn: Callable[[], Any], repeats: int = 5, warmup: bool = True) -> dict:
    """Run `fn` (which must block on its result) once to compile, then `repeats` times.

    Returns {"compile_s": first-call seconds, "median_s", "min_s", "max_s", "repeats"}.
    """
    t0 = time.perf_counter()
    fn()
    first = time.perf_counter() - t0
    times = []
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return {"compile_s": first if warmup else 0.0, "median_s": statistics.median(times), "min_s": min(times),
            "max_s": max(times), "repeats": len(times)}


def machine() -> dict:
    devices = jax.devices()
    info = {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "jax_backend": jax.default_backend(),
        "devices": [getattr(d, "device_kind", str(d)) for d in devices],
        "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "versions": {},
    }
    for pkg in ("jax", "jaxlib", "flax", "optax", "mujoco", "mujoco-mjx", "numpy", "torch", "pytorch-mppi"):
        try:
            info["versions"][pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            pass
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    info["cpu_model"] = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return info


def table(rows: list[dict], columns: list[str]) -> str:
    """A plain-text table of `rows` (dicts) in the given column order."""
    def fmt(v):
        if isinstance(v, float):
            return f"{v:.4g}"
        return str(v)

    cells = [[fmt(r.get(c, "")) for c in columns] for r in rows]
    widths = [max(len(c), *(len(row[i]) for row in cells)) if cells else len(c) for i, c in enumerate(columns)]
    lines = ["  ".join(c.ljust(w) for c, w in zip(columns, widths)), "  ".join("-" * w for w in widths)]
    lines += ["  ".join(v.ljust(w) for v, w in zip(row, widths)) for row in cells]
    return "\n".join(lines)


def write(name: str, out: str | None, payload: dict) -> Path:
    """Write the benchmark's JSON (atomically) and return its path."""
    path = Path(out) if out else Path(__file__).resolve().parents[1] / "benchmarks" / "results" / f"{name}.json"


    return write_json(path, {"benchmark": name, "machine": machine(), "provenance": provenance(payload.get("seed")),
                             **payload})


def body_kernels(hlo: str) -> int:
    """Kernels in the largest while-loop body of compiled HLO text."""
    comps, name, lines = {}, None, []
    for line in hlo.splitlines():
        m = re.match(r"^(?:ENTRY )?%?([\w.\-]+) .*\{$", line.strip())
        if m and not line.startswith(" "):
            name, lines = m.group(1), []
            continue
        if line.strip() == "}" and name is not None:
            comps[name] = lines
            name = None
            continue
        if name is not None:
            lines.append(line)
    bodies = re.findall(r"body=%?([\w.\-]+)", hlo)
    ops = ("fusion(", "custom-call(", "copy(", "dynamic-update-slice(", "dynamic-slice(", "dot(", "call(")
    counts = [sum(any(o in l for o in ops) for l in comps.get(b, [])) for b in bodies]
    return max(counts) if counts else 0
