"""Transition data sets: the `Dataset(x, u, x_next)` that collectors return and learned models fit.

A plain container with no MuJoCo or file I/O behind it, so that reading a data file (`train.io.data`) or
fitting a model needs no simulator.
"""

from __future__ import annotations

from typing import NamedTuple

from jax import Array


class Dataset(NamedTuple):
    """n transitions of a system: float32 arrays x (n, dx) states, u (n, du) actions, x_next (n, dx).

    The push world's data: x (n, 3) poses (x, y in m, θ in rad), u (n, 1) push directions in [0, 1].
    """

    x: Array
    u: Array
    x_next: Array
