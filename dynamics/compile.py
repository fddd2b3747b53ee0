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
"""

from __future__ import annotations

import weakref
from typing import Any, Callable, Hashable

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
