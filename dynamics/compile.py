"""fmplan's one compile cache: compiled functions kept per owner object and built once.

Library objects (an `EMDN`, an `MPPI` planner, a world) do not change after construction, so a function
compiled for one of them stays valid while the object lives. `cached(owner, key, build)` calls `build()`
the first time (owner, key) is asked for and returns the same object afterwards, so a second fit, run or
test of the same shapes does not compile again. Entries live in a `weakref.WeakKeyDictionary` keyed by
the owner: an owner that nothing else references is dropped with its entries, unless a cached value
closes over it (most do), in which case it stays until `clear()`. Nothing else in fmplan keeps compiled
functions between calls.

`jax.jit` keeps its own cache of executables per argument shape inside each jitted function; this cache
only keeps the jitted functions (and the AOT executables that `mppi.runner` times) from being rebuilt.

Memory: `check_compiled_memory(what, fn, *args)` compiles a jitted function at the arguments' shapes without
running it and refuses (ValueError, with the estimate and the limit) one whose arguments, results and
temporaries (`compiled_bytes`: XLA's own buffer plan) exceed `memory_limit()` — half the machine's RAM, or the
accelerator's allocator limit — so a size the machine cannot hold is refused up front instead of failing out
of memory. The call that follows reuses that compile.
"""

from __future__ import annotations

import os
import weakref
from typing import Any, Callable, Hashable

import jax

MEMORY_FRACTION = 0.5
"""The share of physical RAM one computation may plan to use on the CPU (the rest: the OS, other processes, copies)."""

_CACHE: "weakref.WeakKeyDictionary[Any, dict[Hashable, Any]]" = weakref.WeakKeyDictionary()


def cached(owner: Any, key: Hashable, build: Callable[[], Any]) -> Any:
    """`build()` for (owner, key), built on first use and kept. owner: any weak-referenceable object."""
    table = _CACHE.get(owner)
    if table is None:
        table = _CACHE[owner] = {}
    if key not in table:
        table[key] = build()
    return table[key]


def clear() -> None:
    """Forget every cached function (the next use compiles again)."""
    _CACHE.clear()


def compiled_bytes(fn: Callable, *args) -> int | None:
    """Bytes that the jitted `fn`'s executable at these arguments needs: arguments + results + temporaries (XLA's
    `memory_analysis`), by compiling without running. args: what fn will be called with (arrays, pytrees of
    them: their shapes, dtypes and weak types pick the executable that the call then reuses), or
    `jax.ShapeDtypeStruct`s for arrays not made yet (nothing is allocated). None where the backend gives no
    analysis."""
    analysis = fn.lower(*args).compile().memory_analysis()
    if analysis is None:
        return None
    return int(analysis.argument_size_in_bytes + analysis.output_size_in_bytes + analysis.temp_size_in_bytes)


def memory_limit() -> tuple[int, str] | None:
    """(bytes, what they are) one computation may use: the allocator limit of JAX's default device where that is
    an accelerator, else `MEMORY_FRACTION` of physical RAM (os.sysconf); None where neither is known."""
    device = jax.devices()[0]
    if device.platform != "cpu":
        limit = (device.memory_stats() or {}).get("bytes_limit")
        if limit:
            return int(limit), f"what JAX may allocate on the {device.device_kind}"
    try:
        ram = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, ValueError, OSError):
        return None
    return int(MEMORY_FRACTION * ram), f"{MEMORY_FRACTION:.0%} of this machine's {_size(ram)} of RAM"


def _size(n: float) -> str:
    for unit in ("bytes", "kB", "MB", "GB", "TB"):
        if n < 1000 or unit == "TB":
            return f"{n:.0f} {unit}" if unit == "bytes" else f"{n:.3g} {unit}"
        n /= 1000.0
    raise AssertionError("unreachable")


def check_memory(what: str, nbytes: int | None, hint: str = "") -> None:
    """Refuse (ValueError) a computation estimated at `nbytes` beyond `memory_limit()`, naming both: "what needs
    about 21 TB of memory, more than the 12.6 GB limit (50% of this machine's 25.3 GB of RAM); hint"."""
    limit = memory_limit()
    if nbytes is None or limit is None or nbytes <= limit[0]:
        return
    raise ValueError(f"{what} needs about {_size(nbytes)} of memory, more than the {_size(limit[0])} limit "
                     f"({limit[1]}){'; ' + hint if hint else ''}")


def check_compiled_memory(what: str, fn: Callable, *args, hint: str = "") -> None:
    """`check_memory` of the jitted `fn` at these arguments' shapes (`compiled_bytes`); the compile is kept, so
    calling fn(*args) next does not compile again."""
    check_memory(what, compiled_bytes(fn, *args), hint)
