"""A planar two-link arm that reaches targets around a hazard disc: a planning system beyond the thesis.

The arm (`sims/assets/two_link.xml`) has two hinge joints about z at the origin, links of `LINK_LENGTHS`
= (0.5, 0.5) m and one torque motor per joint (±3 N·m, damping 3 N·m·s/rad). Its state is
x = (q1, q2, q̇1, q̇2) (rad, rad/s), its action u = (τ1, τ2) (N·m), held for `substeps` steps of 0.01 s.
The end-effector is at

    p(x) = l1 (cos q1, sin q1) + l2 (cos(q1 + q2), sin(q1 + q2)).

`HAZARD` is a disc the end-effector must not enter (centre (0.6, 0) m, radius 0.15 m). It is a geometric
region tested on p(x), not a collision geom: a planner sees it only through its cost or failure test.
A target pair that makes the straight path cross it: `START_XY` = (0.6, −0.45) → `GOAL_XY` = (0.6, 0.45),
both 0.75 m from the base; the arm can go round inside (nearer the base) or outside (reach 1 m).

Substeps. The default 10 substeps (0.1 s per decision) move the end-effector 5-14 cm per decision under a
held full torque once the joints are up to speed (1 rad/s after ~0.2 s), and 4 cm on average over random
states and controls: short against the hazard's 30 cm diameter, so a decision cannot jump across it.
The hinges are unlimited, so q1 and q2 are angles that are not wrapped (state entries `PERIODIC`).
"""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
from jax import Array

from sims.mjx_world import MJXWorld
from sims.push import Circle

TWO_LINK_XML = Path(__file__).resolve().parent / "assets" / "two_link.xml"
LINK_LENGTHS = (0.5, 0.5)  # m; body "link2" at x = 0.5 on link 1, site "ee_site" at x = 0.5 on link 2
HAZARD = Circle((0.6, 0.0), 0.15)  # the MJCF's "hazard" site shows it
START_XY = (0.6, -0.45)
GOAL_XY = (0.6, 0.45)
PERIODIC = (0, 1)  # q1, q2: angles (unwrapped)
QVEL_MAX = 1.2  # rad/s: a held ±3 N·m torque against 3 N·m·s/rad damping keeps |q̇| below ~1.1


def two_link_world(substeps: int = 10) -> MJXWorld:
    """The two-link arm as an `MJXWorld`: x (4,) = (q1, q2, q̇1, q̇2), u (2,) torques in [−3, 3] N·m."""
    return MJXWorld(TWO_LINK_XML, substeps=substeps)


def end_effector(x: Array) -> Array:
    """End-effector position on the plane, m: x (..., 4) or joint angles (..., 2) -> (..., 2)."""
    x = jnp.asarray(x)
    l1, l2 = LINK_LENGTHS
    q1, q12 = x[..., 0], x[..., 0] + x[..., 1]
    return jnp.stack([l1 * jnp.cos(q1) + l2 * jnp.cos(q12), l1 * jnp.sin(q1) + l2 * jnp.sin(q12)], -1)


def in_hazard(x: Array) -> Array:
    """x (..., 4) -> (...,) bool: the end-effector is inside `HAZARD`."""
    return HAZARD.contains(end_effector(x))


def inverse_kinematics(xy: Array, elbow: float = 1.0) -> Array:
    """Joint angles (..., 2) that put the end-effector at xy (..., 2), m; elbow = +1 or −1 picks the branch.

    Points out of reach are projected onto the reachable annulus |l1 − l2| ≤ |p| ≤ l1 + l2.
    """
    xy = jnp.asarray(xy, jnp.float32)
    l1, l2 = LINK_LENGTHS
    r2 = jnp.sum(xy * xy, -1)
    c2 = jnp.clip((r2 - l1**2 - l2**2) / (2 * l1 * l2), -1.0, 1.0)
    q2 = elbow * jnp.arccos(c2)
    q1 = jnp.arctan2(xy[..., 1], xy[..., 0]) - jnp.arctan2(l2 * jnp.sin(q2), l1 + l2 * jnp.cos(q2))
    return jnp.stack([q1, q2], -1)


def sample_states(key: Array, m: int, qvel_max: float = QVEL_MAX) -> Array:
    """m states for data collection: angles uniform in [−π, π), velocities uniform in ±qvel_max -> (m, 4)."""
    kq, kv = jax.random.split(key)
    q = jax.random.uniform(kq, (m, 2), jnp.float32, -jnp.pi, jnp.pi)
    qd = jax.random.uniform(kv, (m, 2), jnp.float32, -qvel_max, qvel_max)
    return jnp.concatenate([q, qd], -1)
