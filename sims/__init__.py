"""MuJoCo MJX worlds and the controllers that run inside them: push world, any-MJCF world (`MJXWorld`),
the two-link arm, end-effectors, impedance tasks, filters.

    from sims import PushWorld, PushConfig, MJXWorld, two_link_world
"""

import contextlib as _contextlib
import io as _io

with _contextlib.redirect_stdout(_io.StringIO()):  # MJX's optional Warp backend prints its failed probe on
    from mujoco import mjx as _mjx  # noqa: F401  stdout when warp is not installed; the CPU path needs no Warp

from dynamics._version import __version__
from sims.mjx_world import MJXWorld
from sims.push import Circle, Patch, PushConfig, PushEncoding, PushWorld, Rect
from sims.two_link import two_link_world

__all__ = ["__version__", "Circle", "MJXWorld", "Patch", "PushConfig", "PushEncoding", "PushWorld", "Rect", "two_link_world"]
