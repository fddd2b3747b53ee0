"""Board polishing (thesis Sec. 5.3): wipe a board against friction while pressing down with 10 N.

The tool is a spherical sponge on the end-effector, the board a plane (its top at z = ``board_height``),
and they touch through one explicit MuJoCo contact pair (condim 3, elliptic friction cone) whose
sliding friction is the surface's: surface 1 low (a whiteboard), surface 2 higher (wood). It is the
only contact in the scene, so MJX's constraint rows are exactly that pair's. The normal axis z is
force-controlled (hybrid force-motion: the board pushes up with ``normal_force``), the board plane
x–y is motion-controlled. References: an epicycle (to learn the model at high stiffness, as in the
thesis) and a sine wave across the board (the task). Units: m, s, N.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import jax.numpy as jnp
import numpy as np
from jax import Array

from dynamics.checks import check_choice
from sims import ee as ee_mod
from sims.tasks.common import build_plant, reference_from_path

TRAJECTORIES = ("sine", "epicycle")


@dataclass(frozen=True)
class PolishingConfig:
    """Polishing scene and reference.

    surface:          1 or 2; frictions[surface − 1] is the contact's sliding friction coefficient.
    frictions:        (μ surface 1, μ surface 2).
    normal_force:     force the board must exert on the sponge (the tool presses with it), N.
    trajectory:       "sine" (x sweeps at ``sweep_speed``, y = amplitude·sin(2πt/period)) or "epicycle".
    sponge_radius:    m. board_height: z of the board's top, m.
    sponge_impedance: MuJoCo solimp d of the contact (0 < d < 1; lower = softer). A rigid-ish contact
                      (MuJoCo's default 0.9–0.95, ~0.05 mm compression) makes a sliding sphere bounce off the
                      board in MuJoCo's elliptic cone: the friction pull inflates the normal force whenever
                      the slip changes (measured: normal force 0–15 N around 10 N). A sponge is soft:
                      d = 0.5 gives ~1 mm compression at 10 N and a steady normal force (std 0.13 N).
    amplitude, period, sweep_speed: sine wave (m, s, m/s), starting at x = −sweep_start.
    epi_radii, epi_period, epi_ratio: epicycle radii (m), period of the large circle (s), speed ratio.
    ramp:             smooth-start time constant of the reference, s.
    ee:               the end-effector (`sims.ee.EEConfig`).
    """

    surface: int = 1
    frictions: tuple[float, float] = (0.2, 0.5)
    normal_force: float = 10.0
    trajectory: str = "sine"
    sponge_radius: float = 0.03
    sponge_impedance: float = 0.5
    board_height: float = 0.0
    amplitude: float = 0.05
    period: float = 1.5
    sweep_speed: float = 0.05
    sweep_start: float = 0.15
    epi_radii: tuple[float, float] = (0.08, 0.03)
    epi_period: float = 3.0
    epi_ratio: float = 4.0
    ramp: float = 0.2
    ee: ee_mod.EEConfig = field(default_factory=ee_mod.EEConfig)

    def __post_init__(self):
        if self.surface not in (1, 2):
            raise ValueError(f"surface must be 1 or 2, got {self.surface!r}")
        if len(self.frictions) != 2 or not all(mu > 0 for mu in self.frictions):
            raise ValueError(f"frictions must be two coefficients > 0, got {self.frictions}")
        check_choice("trajectory", self.trajectory, TRAJECTORIES)
        if not 0.0 < self.sponge_impedance < 1.0:
            raise ValueError(f"sponge_impedance must be in (0, 1), got {self.sponge_impedance}")
        for name in ("normal_force", "sponge_radius", "amplitude", "period", "epi_period"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")

    @property
    def friction(self) -> float:
        return float(self.frictions[self.surface - 1])

    def start(self) -> np.ndarray:
        x0 = -self.sweep_start if self.trajectory == "sine" else self.epi_radii[0] + self.epi_radii[1]
        return np.array([x0, 0.0, self.board_height + self.sponge_radius])


class PolishingTask:
    """The board-polishing scene (`ImpedanceTask` protocol of `sims.impedance`)."""

    report_axes = (0, 1)

    def __init__(self, config: PolishingConfig = PolishingConfig()):
        self.config = config
        c = config
        spec = ee_mod.ee_spec(c.ee.kind)
        spec.option.cone = 1  # mjCONE_ELLIPTIC: friction bounded by μ·N in every sliding direction
        board = spec.worldbody.add_geom(name="board", pos=[0.0, 0.0, c.board_height], size=[0.4, 0.4, 0.01])
        board.type = 0  # mjGEOM_PLANE
        board.contype, board.conaffinity = 0, 0
        board.rgba = [0.9, 0.9, 0.85, 1.0] if c.surface == 1 else [0.6, 0.45, 0.3, 1.0]
        ee_body = spec.body(ee_mod.EE_BODY)
        sponge = ee_body.add_geom(name="sponge", size=[c.sponge_radius, 0, 0], pos=[0.0, 0.0, 0.0])
        sponge.type = 2  # mjGEOM_SPHERE
        sponge.contype, sponge.conaffinity = 0, 0
        sponge.mass = 0.05
        sponge.rgba = [0.9, 0.8, 0.2, 1.0]
        pair = spec.add_pair(geomname1="board", geomname2="sponge")
        pair.condim = 3
        pair.friction = [c.friction, c.friction, 0.0, 0.0, 0.0]
        pair.solref = [0.02, 1.0]
        pair.solimp = [c.sponge_impedance, c.sponge_impedance, 0.001, 0.5, 2.0]
        self.plant, self.start_qpos, self.offset_map = build_plant(
            spec, c.ee, c.start(), perturb_axes=(True, True, False)
        )
        start = jnp.asarray(c.start(), jnp.float32)
        if c.trajectory == "sine":

            def path(t: Array) -> Array:
                return start + jnp.stack(
                    [c.sweep_speed * t, c.amplitude * jnp.sin(2.0 * np.pi * t / c.period), jnp.zeros_like(t)]
                )

        else:
            big, small = c.epi_radii
            w = 2.0 * np.pi / c.epi_period

            def path(t: Array) -> Array:
                th = w * t
                x = big * jnp.cos(th) + small * jnp.cos(c.epi_ratio * th)
                y = big * jnp.sin(th) + small * jnp.sin(c.epi_ratio * th)
                return jnp.stack([x, y, jnp.full_like(t, start[2])])

        self._reference = reference_from_path(path, ramp=c.ramp)

    @property
    def name(self) -> str:
        return "polishing"

    @property
    def force_axes(self) -> tuple[bool, bool, bool]:
        return (False, False, True)

    @property
    def target_force(self) -> tuple[float, float, float]:
        return (0.0, 0.0, float(self.config.normal_force))

    def reference(self, t: Array) -> tuple[Array, Array]:
        """(x_ref (3,), xdot_ref (3,)) at time t, s; z holds the start height (z is force-controlled)."""
        return self._reference(t)

    def env_init(self):
        return ()

    def env_force(self, env, ee_state, t):
        """Contact and friction come from MuJoCo: no force computed here."""
        return jnp.zeros(3, jnp.float32), env
