"""Porridge stirring (thesis Sec. 5.4): circle in the Y–Z plane against a resistance that thickens.

The thesis emulated the porridge with a haptic device whose damping grew with the stirring speed and
with time. Here the resistance is a viscous force computed in JAX and applied to the end-effector
through ``qfrc_applied`` (no contact, no constraint rows):

    F = −c(t) · v_plane,   c(t) = c₀ + (c_max − c₀) (1 − exp(−s(t)/s₀)),   ṡ = max(|v_plane| − v_th, 0),

with ``v_plane`` the tool velocity in the stirring (Y–Z) plane. ``s`` is the stirring done above the
speed threshold ``v_th`` (m): the damping grows only while stirring faster than ``v_th``, faster the
faster the stirring, never decreases with time, and saturates at ``c_max``. Units: m, s, N, N·s/m.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jax import Array

from sims import ee as ee_mod
from sims.tasks.common import build_plant, reference_from_path


@dataclass(frozen=True)
class PorridgeConfig:
    """Stirring circle and porridge.

    centre: (3,) circle centre, m; radius: m; period: s (speed 2πr/period ≈ 0.31 m/s by default).
    damping_init, damping_max: c₀ and c_max, N·s/m. speed_threshold: v_th, m/s.
    thickening_length: s₀, m of above-threshold stirring for the damping to rise by 63 %.
    ramp: smooth-start time constant of the reference, s. ee: the end-effector.
    """

    centre: tuple[float, float, float] = (0.0, 0.0, 0.3)
    radius: float = 0.1
    period: float = 2.0
    damping_init: float = 2.0
    damping_max: float = 60.0
    speed_threshold: float = 0.1
    thickening_length: float = 0.4
    ramp: float = 0.3
    ee: ee_mod.EEConfig = field(default_factory=ee_mod.EEConfig)

    def __post_init__(self):
        for name in ("radius", "period", "thickening_length", "damping_max"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not 0 <= self.damping_init <= self.damping_max:
            raise ValueError(f"need 0 <= damping_init <= damping_max, got {self.damping_init}, {self.damping_max}")
        if self.speed_threshold < 0:
            raise ValueError(f"speed_threshold must be >= 0, got {self.speed_threshold}")

    def start(self) -> np.ndarray:
        return np.asarray(self.centre, float) + np.array([0.0, self.radius, 0.0])


class PorridgeState(NamedTuple):
    """damping: () current c, N·s/m; stirred: () s, m of stirring above the threshold."""

    damping: Array
    stirred: Array


PLANE = np.array([0.0, 1.0, 1.0], np.float32)  # Y–Z stirring plane


class PorridgeTask:
    """The porridge-stirring scene (`ImpedanceTask` protocol of `sims.impedance`)."""

    force_axes = (False, False, False)
    target_force = (0.0, 0.0, 0.0)
    report_axes = (1, 2)

    def __init__(self, config: PorridgeConfig = PorridgeConfig()):
        self.config = config
        c = config
        spec = ee_mod.ee_spec(c.ee.kind)
        self.plant, self.start_qpos, self.offset_map = build_plant(spec, c.ee, c.start())
        centre = jnp.asarray(c.centre, jnp.float32)
        w = 2.0 * np.pi / c.period

        def path(t: Array) -> Array:
            th = w * t
            return centre + jnp.stack([jnp.zeros_like(t), c.radius * jnp.cos(th), c.radius * jnp.sin(th)])

        self._reference = reference_from_path(path, ramp=c.ramp)

    @property
    def name(self) -> str:
        return "porridge"

    def reference(self, t: Array) -> tuple[Array, Array]:
        """(x_ref (3,), xdot_ref (3,)) at time t, s: a circle in the Y–Z plane."""
        return self._reference(t)

    def env_init(self) -> PorridgeState:
        return PorridgeState(jnp.float32(self.config.damping_init), jnp.float32(0.0))

    def damping(self, stirred: Array) -> Array:
        """c(s) = c₀ + (c_max − c₀)(1 − exp(−s/s₀)), N·s/m, for stirring s (m) above the threshold."""
        c = self.config
        return c.damping_init + (c.damping_max - c.damping_init) * (1.0 - jnp.exp(-stirred / c.thickening_length))

    def env_force(self, env: PorridgeState, ee_state: ee_mod.EEState, t: Array) -> tuple[Array, PorridgeState]:
        """Resistance (3,), N, on the tool for this step, and the porridge after it thickened."""
        return self.resistance(env, ee_state.xdot)

    def resistance(self, env: PorridgeState, xdot: Array) -> tuple[Array, PorridgeState]:
        """F = −c v_plane for tool velocity xdot (3,) m/s; then s += dt·max(|v_plane| − v_th, 0)."""
        v = xdot * PLANE
        force = -env.damping * v
        speed = jnp.sqrt(jnp.sum(v * v) + 1e-12)
        stirred = env.stirred + self.plant.dt * jnp.maximum(speed - self.config.speed_threshold, 0.0)
        return force, PorridgeState(self.damping(stirred), stirred)
