"""The tasks of fmplan's own systems and their planner presets: the push task of Chapter 3 and the two-link arm.

A task (`mppi.Task`) says what a problem is; the push world (`sims.PushWorld`) says what happens. They
meet here, in the layer above both, so that neither `mppi` nor `sims` knows the other.

The push task: pose x = (x m, y m, θ rad), one action u ∈ [0, 1) that walks the box's perimeter (periodic:
u = 1 is u = 0), the thesis's cost γ·σ + eᵀQe + uᵀRu (eq. 3.11, 3.12) with σ reduced as the preset says,
success when the position is within `reach_tol` of the goal's (the heading is not tested), failure when
the box is in one of the world's holes, positions on the world's table.

Presets (`push_preset`): "tuned", our defaults tuned on H1, and "thesis", the thesis's Fig. 3.8/3.9
parameters. Each is a planner config and the task's cost settings; benchmarks/RESULTS.md and the comments
below say where the numbers come from.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from dynamics.checks import check_choice
from mppi.mppi import MPPIConfig
from mppi.task import QuadraticTask, ReachTask
from sims import two_link
from sims.push import PushWorld

PUSH_PRESETS = ("tuned", "thesis")


@dataclasses.dataclass(frozen=True)
class PushCost:
    """A preset's cost settings: the `QuadraticTask` fields of the push task (γ ≥ 0 per unit σ; Q, R diagonal
    weights; σ's variance kind and the state entries it sums)."""

    gamma: float
    q: tuple[float, float, float]
    r: tuple[float]
    uncertainty: str
    uncertainty_dims: tuple[int, ...] | None


@dataclasses.dataclass(frozen=True)
class PushPreset:
    """A push-planning preset: how to search (`config`) and how to cost (`cost`)."""

    config: MPPIConfig
    cost: PushCost


def tuned_preset() -> PushPreset:
    """Our defaults, tuned on H1 (64 episodes, the E-MDN fitted to 2500 lesioned pushes)."""
    config = MPPIConfig(
        # 32 control sequences × 8 sampled rollouts (trajectory sampling from the predictive Gaussian, common
        # random numbers): a plan whose *mean* passes 0.5 m from the lesion still ends in the hole often.
        # Same 256 model calls a step: 4 × 64 gave 91 % success at γ = 150, 8 × 32 95 %, 16 × 16 98 %.
        samples=32, rollouts=8,
        # 4 pushes (~3 m at 0.75 m mean travel) see the lesion before the box is at its edge; 6 was worse.
        horizon=4, iterations=5, temperature=1.0, adapt=0.1,
        noise_std=0.25,  # action units: u ∈ [0, 1) walks the perimeter, 0.25 is one side
        sigma_at="predicted",  # the step into the lesion is charged in that step
    )
    # γ = 100 / 150 / 200 / 300 gave 92 / 95 / 100 / 97 % (γ = 0: 12 %); more γ trades falls for time-outs.
    # σ: the epistemic part of the position only; the heading's variance (σ_θ ≈ 2 rad everywhere) drowns
    # the lesion's signal. R = 0: u is a place on the box, not an effort. Q = diag(1, 1, 0): success is
    # tested on position, and the square box's heading matters only through the model.
    cost = PushCost(gamma=200.0, q=(1.0, 1.0, 0.0), r=(0.0,), uncertainty="epistemic", uncertainty_dims=(0, 1))
    return PushPreset(config, cost)


def thesis_preset() -> PushPreset:
    """The thesis's parameters (Fig. 3.8/3.9): γ = 115, R = 0.17·I, ρ = 1, Δt = 0.05, K = 20, N = 3
    look-ahead pushes, h = 2.0 read as the temperature λ. Q is not given there (diag(1, 1, 0) as in the
    tuned preset), nor the iteration cap (10, with the early stop after 3 unchanged iterations)."""
    config = MPPIConfig(samples=20, rollouts=1, horizon=3, iterations=10, patience=3, temperature=2.0, adapt=0.1,
                        noise_std=None, noise_rho=1.0, noise_dt=0.05, sigma_at="input")
    cost = PushCost(gamma=115.0, q=(1.0, 1.0, 0.0), r=(0.17,), uncertainty="total", uncertainty_dims=None)
    return PushPreset(config, cost)


def push_preset(name: str = "tuned") -> PushPreset:
    """The preset called `name` ("tuned" or "thesis")."""
    presets = {"tuned": tuned_preset, "thesis": thesis_preset}
    check_choice("preset", name, PUSH_PRESETS)
    return presets[name]()


def planner_config(preset: str = "tuned", **overrides) -> MPPIConfig:
    """The `MPPIConfig` of a push preset, with field overrides."""
    return dataclasses.replace(push_preset(preset).config, **overrides)


def push_task(world: Any, preset: str = "tuned", *, reach_tol: float = 0.3, **cost) -> QuadraticTask:
    """The push task on `world` (a `sims.PushWorld`): its table, its holes as the hazard, and the preset's
    cost settings (overridden by `cost`: gamma, q, r, uncertainty, uncertainty_dims). reach_tol: success
    radius (m)."""
    if not isinstance(world, PushWorld):
        raise ValueError(f"world must be a sims.PushWorld, got {type(world).__name__}")
    fields = {**dataclasses.asdict(push_preset(preset).cost), **cost}
    hazard = world.in_hole if world.config.holes else None
    return QuadraticTask(
        state_dim=3, action_dim=1, u_min=(0.0,), u_max=(1.0,), u_init=(0.5,), periodic_actions=True,
        angle_dims=(2,), position_dims=(0, 1), position_bounds=((0.0, 0.0), world.config.table_size),
        reach_tol=reach_tol, hazard=hazard, **fields)


# ----------------------------------------------------------------------------------------------------
# Reaching with an end-effector: the two-link arm (`mppi.task.ReachTask`)
# ----------------------------------------------------------------------------------------------------
def two_link_task(gamma: float = 20.0, reach_tol: float = 0.05, **fields) -> ReachTask:
    """The two-link arm's reaching task (`sims.two_link`): the end-effector to the goal's, round the hazard.

    State (q1, q2, q̇1, q̇2) rad, rad/s; torques u ∈ [−3, 3]² N·m; σ of the joint angles' epistemic variance.
    fields: other `ReachTask` fields (w_tip, w_vel, r, ...)."""
    defaults = dict(w_tip=20.0, w_vel=0.1, r=(0.001, 0.001), w_terminal=2.0, uncertainty="epistemic",
                    uncertainty_dims=(0, 1))
    return ReachTask(state_dim=4, action_dim=2, u_min=(-3.0, -3.0), u_max=(3.0, 3.0), u_init=(0.0, 0.0),
                     tip=two_link.end_effector, velocity_dims=(2, 3), gamma=gamma, reach_tol=reach_tol,
                     hazard=two_link.in_hazard, **{**defaults, **fields})
