"""MuJoCo MJX worlds and the controllers that run inside them: push world, any-MJCF world (`MJXWorld`),
the two-link arm, end-effectors, impedance tasks, filters.

    from sims import PushWorld, PushConfig, MJXWorld, two_link_world
"""

from dynamics._version import __version__
from sims.mjx_world import MJXWorld
from sims.push import Circle, Patch, PushConfig, PushEncoding, PushWorld, Rect
from sims.two_link import two_link_world

__all__ = ["__version__", "Circle", "MJXWorld", "Patch", "PushConfig", "PushEncoding", "PushWorld", "Rect", "two_link_world"]
