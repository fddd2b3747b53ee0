"""Spring pulling (thesis Sec. 5.2): pull a spring to a height, then draw a circle, against its force.

The springs are MuJoCo spatial tendons from world anchors to the end-effector site, with stiffness and
rest length (``force = −k (L − L0)`` along the tendon, computed by MJX's passive stage — no contact,
no constraint rows). Two variants:

* ``"linear"``: one spring of constant k anchored on the table straight below the start point.
* ``"nonlinear"``: three linear springs of different constants anchored on the table at 120° around
  the vertical through the start point, all at rest at the start (thesis Fig. B.1). Their sum is a
  restoring force whose size and direction depend non-linearly on the displacement.

The reference rises from the start height to the pull height (minimum-jerk, ``pull_time``), then
circles at that height (radius ``radius``, ``period``) with a smooth start. The controller does not
know the springs: it feels them through the measured interaction force. Units: m, s, N, N/m.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import jax.numpy as jnp
import numpy as np
from jax import Array

from dynamics.checks import check_choice
from sims import ee as ee_mod
from sims.tasks.common import build_plant, min_jerk, reference_from_path

SPRING_KINDS = ("linear", "nonlinear")


@dataclass(frozen=True)
class SpringConfig:
    """Spring task geometry and constants.

    kind:          "linear" or "nonlinear".
    stiffness:     k of the linear spring, N/m.
    stiffnesses:   k of the three springs of the non-linear one, N/m.
    anchor_radius: horizontal distance of the non-linear spring's anchors from the start point, m.
    start_height, pull_height: z of the start and of the circle, m (anchors at z = 0).
    radius, period: circle radius (m) and period (s); pull_time: duration of the rise, s.
    damping:       tendon damping, N·s/m (0: ideal springs).
    preload:       each spring's pull at the start point, N, towards its anchor (0: at rest there; its rest
                   length is the start length − preload / k, so the pull at any point is preload + k · the
                   stretch since the start: two springs of different k and preload can pull equally hard at
                   the circle's height, and differ only in how the force changes with position).
    ee:            the end-effector (`sims.ee.EEConfig`).
    """

    kind: str = "linear"
    stiffness: float = 150.0
    stiffnesses: tuple[float, float, float] = (60.0, 110.0, 170.0)
    anchor_radius: float = 0.2
    start_height: float = 0.25
    pull_height: float = 0.4
    radius: float = 0.08
    period: float = 2.0
    pull_time: float = 1.0
    damping: float = 0.0
    preload: float = 0.0
    ee: ee_mod.EEConfig = field(default_factory=ee_mod.EEConfig)

    def __post_init__(self):
        check_choice("kind", self.kind, SPRING_KINDS)
        ks = (self.stiffness,) + tuple(self.stiffnesses)
        if len(self.stiffnesses) != 3 or not all(k > 0 for k in ks):
            raise ValueError(f"spring stiffnesses must be > 0 (three for the non-linear spring), got {ks}")
        for name in ("anchor_radius", "start_height", "pull_height", "radius", "period", "pull_time"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.damping < 0:
            raise ValueError(f"damping must be >= 0, got {self.damping}")
        if not np.isfinite(self.preload):
            raise ValueError(f"preload must be finite, got {self.preload}")
        if np.any(self.rest_lengths() <= 0):
            raise ValueError(f"preload {self.preload} N leaves a spring with a rest length <= 0 "
                             f"(start lengths {self.start_lengths().round(3).tolist()} m, k {self.spring_constants().tolist()} N/m)")

    def anchors(self) -> np.ndarray:
        """(n, 3) anchor points, m: one below the start (linear) or three at 120° (non-linear)."""
        if self.kind == "linear":
            return np.zeros((1, 3))
        ang = np.deg2rad([90.0, 210.0, 330.0])
        r = self.anchor_radius
        return np.stack([r * np.cos(ang), r * np.sin(ang), np.zeros(3)], axis=1)

    def spring_constants(self) -> np.ndarray:
        return np.array([self.stiffness]) if self.kind == "linear" else np.asarray(self.stiffnesses, float)

    def start(self) -> np.ndarray:
        return np.array([0.0, 0.0, self.start_height])

    def start_lengths(self) -> np.ndarray:
        """(n,) length of each spring at the start point, m."""
        return np.linalg.norm(self.start()[None, :] - self.anchors(), axis=1)

    def rest_lengths(self) -> np.ndarray:
        """(n,) rest length of each spring, m: its start length less preload / k (at rest at the start when the
        preload is 0)."""
        return self.start_lengths() - self.preload / self.spring_constants()


class SpringTask:
    """The spring-pulling scene (`ImpedanceTask` protocol of `sims.impedance`)."""

    force_axes = (False, False, False)
    target_force = (0.0, 0.0, 0.0)
    report_axes = (0, 1, 2)

    def __init__(self, config: SpringConfig = SpringConfig()):
        self.config = config
        spec = ee_mod.ee_spec(config.ee.kind)
        for i, (a, k, l0) in enumerate(zip(config.anchors(), config.spring_constants(), config.rest_lengths())):
            spec.worldbody.add_site(name=f"anchor{i}", pos=a.tolist(), size=[0.01, 0.01, 0.01])
            ten = spec.add_tendon(name=f"spring{i}")
            ten.stiffness = [float(k), 0.0, 0.0]
            ten.springlength = [float(l0), float(l0)]
            ten.damping = [float(config.damping), 0.0, 0.0]
            ten.width = 0.003
            ten.wrap_site(f"anchor{i}")
            ten.wrap_site(ee_mod.EE_SITE)
        self.plant, self.start_qpos, self.offset_map = build_plant(spec, config.ee, config.start())
        c = config
        start = jnp.asarray(c.start(), jnp.float32)
        top = jnp.asarray([c.radius, 0.0, c.pull_height], jnp.float32)
        omega = 2.0 * np.pi / c.period

        def path(t: Array) -> Array:
            rise = start + min_jerk(t / c.pull_time) * (top - start)
            # circle after the rise; its angle starts with zero speed (smooth time of the circle phase)
            tc = jnp.maximum(t - c.pull_time, 0.0)
            tau = tc - 0.3 * (1.0 - jnp.exp(-tc / 0.3))
            th = omega * tau
            circle = jnp.stack([c.radius * jnp.cos(th), c.radius * jnp.sin(th), jnp.full_like(th, c.pull_height)])
            return jnp.where(t < c.pull_time, rise, circle)

        self._reference = reference_from_path(path)

    @property
    def name(self) -> str:
        return "spring" if self.config.kind == "linear" else "nonlinear-spring"

    def reference(self, t: Array) -> tuple[Array, Array]:
        """(x_ref (3,), xdot_ref (3,)) at time t, s."""
        return self._reference(t)

    def env_init(self):
        return ()

    def env_force(self, env, ee_state, t):
        """The springs are MuJoCo tendons: no force computed here."""
        return jnp.zeros(3, jnp.float32), env

    def spring_force(self, x: np.ndarray) -> np.ndarray:
        """Analytic total spring force (3,), N, on the site at position x (3,), m: Σ −k_i (L_i − L0_i) û_i."""
        x = np.asarray(x, float)
        vec = x[None, :] - self.config.anchors()
        length = np.linalg.norm(vec, axis=1)
        mag = -self.config.spring_constants() * (length - self.config.rest_lengths())
        return np.sum(mag[:, None] * vec / length[:, None], axis=0)
