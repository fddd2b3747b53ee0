"""Pieces shared by the impedance tasks: smooth references and building a task's plant and start posture.

A reference is a path ``p(τ)`` in time; `reference_from_path` gives position and velocity with a
smooth start: ``τ(t) = t − T_r (1 − e^{−t/T_r})`` so the reference starts at rest (velocity 0 at t = 0,
continuous) and runs at the path's own speed after a few ``T_r``. Velocities come from `jax.jvp`, so
they are exact derivatives of the positions.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from jax import Array

from sims import ee as ee_mod


def smooth_time(t: Array, ramp: float) -> Array:
    """τ(t) = t − ramp·(1 − exp(−t/ramp)): τ(0) = 0, τ'(0) = 0, τ' → 1. ramp in s (0: τ = t)."""
    if ramp <= 0:
        return t
    return t - ramp * (1.0 - jnp.exp(-t / ramp))


def min_jerk(s: Array) -> Array:
    """Minimum-jerk blend 10s³ − 15s⁴ + 6s⁵ of s clipped to [0, 1] (0 → 0, 1 → 1, zero end slopes)."""
    s = jnp.clip(s, 0.0, 1.0)
    return s**3 * (10.0 - 15.0 * s + 6.0 * s**2)


def reference_from_path(path: Callable[[Array], Array], ramp: float = 0.0) -> Callable[[Array], tuple[Array, Array]]:
    """Turn ``path(τ) -> (3,)`` into ``reference(t) -> (x_ref (3,), xdot_ref (3,))`` with a smooth start."""

    def reference(t: Array) -> tuple[Array, Array]:
        t = jnp.asarray(t, jnp.float32)
        return jax.jvp(lambda tt: path(smooth_time(tt, ramp)), (t,), (jnp.ones_like(t),))

    return reference


def build_plant(
    spec: mujoco.MjSpec, ee_config: ee_mod.EEConfig, start_x: np.ndarray, perturb_axes=(True, True, True)
) -> tuple[ee_mod.Plant, np.ndarray, np.ndarray]:
    """Compile a task scene and find its start posture.

    spec: `sims.ee.ee_spec(kind)` with the task's elements added; start_x: (3,) m, where the site starts.
    Returns (plant, start_qpos (nq,), offset_map (nq, 3)). For the Cartesian end-effector the slide
    positions are the site position; for the arm, the start posture comes from host-side inverse
    kinematics and becomes the null-space home posture, and offset_map is the Jacobian's
    pseudo-inverse there (a first-order map of a start offset to joint offsets). Axes with
    ``perturb_axes`` False get zero columns (their start is not perturbed).
    """
    start_x = np.asarray(start_x, np.float64)
    mask = np.diag(np.asarray(perturb_axes, np.float64))
    if ee_config.kind == "cartesian":
        plant = ee_mod.make_plant(spec, ee_config)
        start_qpos = start_x.copy()
        offset_map = mask.copy()
    else:
        probe = ee_mod.make_plant(spec.copy(), ee_config)
        start_qpos = ee_mod.inverse_kinematics(probe, start_x)
        plant = ee_mod.make_plant(spec, ee_config, home_qpos=start_qpos)
        offset_map = ee_mod.site_jacobian_pinv(plant, start_qpos) @ mask
    return plant, start_qpos, offset_map
