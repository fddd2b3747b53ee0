"""A 6-axis wrist force/torque sensor's reading of a force, per control step: noise, drift, quantisation, delay.

The impedance experiments' plant gives the exact interaction force. A wrist F/T sensor read at the
control rate (the thesis's Sawyer: 500 Hz) returns, per axis,

    r_t = Q(f_{t−d} + b_t + n_t),   n_t ~ N(0, σ²),   b_{t+1} = b_t + β √Δt ξ_t,  ξ_t ~ N(0, 1),

Q(v) = q · round(v / q) the quantisation to the sensor's resolution q (none for q = 0), d the delay in
samples (the reading of step t is the force of step t − d; the first d readings are the force the
sensor starts at), b a bias that drifts as a random walk of β N/√s from b_0 ~ N(0, σ_b²) (zero: a
sensor tared at the start of the trial).

Figures (`FTSensorConfig()`): ATI Industrial Automation's Mini45 with the SI-145-5 calibration, a common
wrist sensor: ranges Fx, Fy ±145 N, Fz ±290 N, resolution 1/16 N on the force axes (ATI, "Mini45 F/T
sensor", ati-ia.com/products/ft/ft_models.aspx?id=Mini45, "Ranges and Resolutions"; these figures were
checked against several independent public quotations of that page, which this project could not open
itself). ATI defines that resolution as what is left after dropping four counts of noise, so it is not a
noise standard deviation; we take σ = q = 1/16 N, the same scale as the 0.1 N (1 s standard deviation)
signal noise that Robotiq's FT 300 manual lists for its wrist sensor. Neither datasheet gives a drift
rate; β = 0.02 N/√s (0.14 N over a 50 s trial, ≈ 0.1 % of the range) is our assumption for a
strain-gauge sensor warming in use, not a datasheet figure. Delay: one sample (the reading arrives with
the next control cycle).

Pure JAX: `sensor_init` / `sensor_step` take and return a `SensorState`; one step is one control step,
for one trial (vmap for more); the same key gives the same reading.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from dynamics.checks import check_int_at_least, check_real

MINI45_RESOLUTION = 1.0 / 16.0  # N, ATI Mini45 SI-145-5, Fx/Fy/Fz (see the module docstring)


@dataclass(frozen=True)
class FTSensorConfig:
    """A force sensor's error model (SI units; see the module docstring for the defaults' sources).

    noise_std:  σ, N, white noise per sample and axis.
    resolution: q, N, quantisation step (0: no quantisation).
    bias_walk:  β, N/√s, random-walk rate of the bias.
    bias_std:   σ_b, N, spread of the bias at the start (0: tared).
    delay:      d, samples between the force and its reading (int >= 0).
    """

    noise_std: float = MINI45_RESOLUTION
    resolution: float = MINI45_RESOLUTION
    bias_walk: float = 0.02
    bias_std: float = 0.0
    delay: int = 1

    def __post_init__(self):
        for name in ("noise_std", "resolution", "bias_walk", "bias_std"):
            object.__setattr__(self, name, check_real(name, getattr(self, name), 0.0))
        check_int_at_least("delay (samples)", self.delay, 0, numpy=False)


class SensorState(NamedTuple):
    """bias: (3,) N, the current bias b_t.  past: (d, 3) N, the last d true forces, oldest first."""

    bias: Array
    past: Array


def sensor_init(config: FTSensorConfig, key: Array, f0: Array | None = None) -> SensorState:
    """The sensor at the start of a trial: bias b_0 ~ N(0, σ_b²) (from `key`), the delay line filled with
    f0 (3,) N (default zeros)."""
    f0 = jnp.zeros(3, jnp.float32) if f0 is None else jnp.asarray(f0, jnp.float32)
    bias = config.bias_std * jax.random.normal(key, (3,), jnp.float32)
    return SensorState(bias, jnp.broadcast_to(f0, (config.delay, 3)).astype(jnp.float32))


def quantise(v: Array, step: float) -> Array:
    """Q(v) = step · round(v / step) (identity for step = 0)."""
    return v if step == 0 else step * jnp.round(v / step)


def sensor_step(config: FTSensorConfig, state: SensorState, force: Array, key: Array, dt: float) -> tuple[Array, SensorState]:
    """One reading. force: (3,) N, the true force of this step; key: this step's key; dt: s per step.

    Returns r_t = Q(f_{t−d} + b_t + n_t) (3,) N and the state with b_{t+1} = b_t + β √dt ξ_t.
    """
    force = jnp.asarray(force, jnp.float32)
    k_noise, k_walk = jax.random.split(key)
    if config.delay:
        seen, past = state.past[0], jnp.concatenate([state.past[1:], force[None]], 0)
    else:
        seen, past = force, state.past
    noise = config.noise_std * jax.random.normal(k_noise, (3,), jnp.float32)
    reading = quantise(seen + state.bias + noise, config.resolution)
    bias = state.bias + config.bias_walk * math.sqrt(dt) * jax.random.normal(k_walk, (3,), jnp.float32)
    return reading, SensorState(bias, past)


__all__ = ["FTSensorConfig", "MINI45_RESOLUTION", "SensorState", "quantise", "sensor_init", "sensor_step"]
