"""Push-planning experiments of the thesis's Chapter 3 (hypotheses H1–H3), as batched closed-loop episodes.

- **H1** — penalising the model's uncertainty avoids high-risk regions. A hole (the box must not enter it)
  lies inside the lesion (a disc of the table with no training data); start/goal pairs sit on a circle
  round the lesion, opposite each other, so every straight line crosses the hole. Algorithm 1 with γ > 0
  and with γ = 0 runs on the same pairs: success rate (goal reached within `pos_tol`) and hole rate.
- **H2** — a model learned from data of *reality* plans better than a mis-specified physics model.
  Reality is a push world whose table friction differs from the physics model's configuration; the
  physics model, a GP and an E-MDN (both trained on pushes of reality) plan with the same MPPI (γ = 0:
  there is no lesion; H2 is about the accuracy of the prediction); pushes to goal, success rate and each
  model's one-push position error on held-out pushes of reality.
- **H3** — Algorithm 2 (a low-uncertainty path first, then MPPI with γ = 0 following its waypoints)
  against Algorithm 1 (γ > 0) on the H1 problem: planning time per push, MPPI iterations per push (both
  with the early stop on), pushes to goal, success and hole rates.

Each experiment returns a JSON-able dict and, given a folder, writes `<name>.json` and PNGs: the E-MDN's
epistemic-uncertainty heat map with the executed trajectories over it (success green, hole red, out of
pushes orange; Algorithm 2's waypoints dotted). All episodes of one setting run in one compiled call
(`mppi.runner.run_episodes`); `episode_batch_fn` gives the pure batch function for sweeps (vmap it over
an `MPPIParams` axis).

Planner settings: `planner_config("tuned")` (our defaults, tuned on H1 — see `TUNED`) or `"thesis"`
(the thesis's Fig. 3.8/3.9 parameters: γ = 115, R = 0.17·I, ρ = 1, Δt = 0.05, K = 20, N = 3 look-ahead
pushes, h = 2.0 read as the temperature λ).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

RESULT_FORMAT = "fmplan.push-experiment"
RESULT_VERSION = 1
EXPERIMENTS = ("h1", "h2", "h3")

# Our defaults, tuned on H1 (64 episodes each, the E-MDN of the thesis setting: 2500 lesioned pushes):
#  - trajectory sampling: 32 control sequences × 8 rollouts drawn from the model's predictive Gaussian,
#    with common random numbers (see mppi.mppi). The E-MDN's position error per push is ~0.3-0.4 m (total
#    σ), and a plan whose *mean* passes 0.5 m from the lesion still ends in the hole often; sampled
#    outcomes that land in the lesion are charged. Measured success at γ = 150 (same 256 model calls per
#    step): 4 rollouts × 64 sequences 91 %, 8 × 32 95 % (94 % on other pairs), 16 × 16 98 %; 8 × 64 100 %.
#  - γ = 200: with 8 × 32, γ = 100 / 150 / 200 / 300 gave 92 / 95 / 100 / 97 % (γ = 0: 12 %); more γ
#    trades falls for time-outs (detours that do not reach the goal in 40 pushes).
#    (These runs used one E-MDN and one set of 64 pairs unless noted; ±5 % is the noise of a 64-episode rate.)
#  - σ = epistemic part of the position (x, y) only: the heading's variance (a push turns the box by up
#    to 3 rad; σ_θ ≈ 2 rad everywhere) drowns the lesion's signal in the total variance, and the lesion
#    is a place; the epistemic σ_xy is ~5× higher inside the lesion than outside.
#  - σ at the predicted state (`sigma_at="predicted"`), so the step into the lesion is charged.
#  - horizon 4 pushes (~3 m at 0.75 m mean travel: the lesion is seen before the box is at its edge; 6
#    was worse, 86 % against 91 % with 4 × 64 before common random numbers), noise std 0.25 in action units (u ∈ [0, 1) walks the perimeter; 0.25 is one
#    side), λ = 1 with δ = 0.1, 5 iterations, R = 0 (u is a place on the box, not an effort), Q =
#    diag(1, 1, 0): success is tested on position; the box is square, so its heading matters only
#    through the model.
#  - periodic actions: u ∈ [0, 1) walks the box's perimeter and u = 1 is u = 0, so samples wrap round.
#    With clipping, every sample pushed past 1 lands on exactly u = 1, the corner where the push jumps
#    from one side to the next; the E-MDN (trained on u ∈ [0, 1)) predicts that push confidently and
#    wrongly, and 8 of the 11 falls into the hole in a 64-episode run came from u = 1.0 or 0.0 pushes.
#    (Both presets use it: it is how the action is represented, not a tuning knob.)
TUNED = dict(samples=32, rollouts=8, horizon=4, iterations=5, temperature=1.0, adapt=0.1, noise_std=0.25,
             q=(1.0, 1.0, 0.0), r=(0.0,), gamma=200.0, uncertainty="epistemic", uncertainty_dims=(0, 1),
             u_min=(0.0,), u_max=(1.0,), u_init=(0.5,), periodic=True)
# The thesis's parameters (Fig. 3.8/3.9). Q is not given there; we use diag(1, 1, 0) as above. P (the
# iteration cap) is not given either: 10 with the early stop after 3 unchanged iterations.
THESIS = dict(samples=20, rollouts=1, horizon=3, iterations=10, patience=3, temperature=2.0, adapt=0.1,
              noise_std=None, noise_rho=1.0, noise_dt=0.05, q=(1.0, 1.0, 0.0), r=(0.17,), gamma=115.0,
              uncertainty="total", uncertainty_dims=None, sigma_at="input", u_min=(0.0,), u_max=(1.0,),
              u_init=(0.5,), periodic=True)
PRESETS = {"tuned": TUNED, "thesis": THESIS}


def planner_config(preset: str = "tuned", **overrides):
    """The `MPPIConfig` of a preset ("tuned" or "thesis"), with field overrides."""
    from mppi.mppi import MPPIConfig

    if preset not in PRESETS:
        raise ValueError(f"preset must be one of {sorted(PRESETS)}, got {preset!r}")
    return MPPIConfig(**{**PRESETS[preset], **overrides})


@dataclass(frozen=True)
class PushSetup:
    """Sizes and scenario of the push experiments (SI units: m, rad).

    episodes: start/goal pairs per setting; max_pushes per episode; pos_tol: success radius (heading not
    tested). lesion (cx, cy, r): the disc left out of the training data; hole_radius: the hole at its
    centre (H1/H3). pair_radius: H1/H3 starts and goals lie on this circle round the lesion, opposite
    each other. n_data: training pushes; fit_epochs: E-MDN epoch cap; gp_points/gp_steps: the GP's
    subsample and optimiser steps. h2_friction: reality's table friction in H2 (the physics model keeps
    `PushConfig().friction`); h2_min_distance: H2 start–goal distance at least this; h2_episodes: H2's
    pairs (fewer: the physics model simulates ~130 MJX steps per prediction); h3_latency_episodes: H3
    episodes also timed one at a time (0: skip). preset/gamma:
    planner preset and its γ (None: the preset's). waypoints/waypoint_tol: Algorithm 2's path;
    path_margin (m): the σ map that Algorithm 2 optimises over is blurred by a Gaussian of this std, the
    follower's tracking error (a push moves the box 0.16-1 m), so the path keeps off the lesion's edge.
    seed: everything random derives from it. progress: progress bars.
    """

    episodes: int = 64
    max_pushes: int = 40
    pos_tol: float = 0.3
    lesion: tuple[float, float, float] = (5.0, 5.0, 1.5)
    hole_radius: float = 1.0
    pair_radius: float = 3.2
    n_data: int = 2500
    fit_epochs: int = 400
    gp_points: int = 500
    gp_steps: int = 200
    h2_friction: float = 0.45
    h2_min_distance: float = 3.0
    h2_episodes: int = 16
    h3_latency_episodes: int = 4
    preset: str = "tuned"
    gamma: float | None = None
    waypoints: int = 24
    waypoint_tol: float = 0.4
    path_margin: float = 0.5
    seed: int = 0
    progress: bool = True

    def __post_init__(self):
        if isinstance(self.h3_latency_episodes, bool) or not isinstance(self.h3_latency_episodes, int) \
                or self.h3_latency_episodes < 0:
            raise ValueError(f"h3_latency_episodes must be an int >= 0, got {self.h3_latency_episodes!r}")
        for name in ("episodes", "max_pushes", "n_data", "fit_epochs", "gp_points", "gp_steps", "waypoints", "h2_episodes"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
                raise ValueError(f"{name} must be an int > 0, got {v!r}")
        if not (isinstance(self.path_margin, (int, float)) and math.isfinite(self.path_margin) and self.path_margin >= 0):
            raise ValueError(f"path_margin must be a finite number >= 0, got {self.path_margin!r}")
        for name in ("pos_tol", "hole_radius", "pair_radius", "h2_friction", "h2_min_distance", "waypoint_tol"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
        cx, cy, r = (float(v) for v in self.lesion)
        object.__setattr__(self, "lesion", (cx, cy, r))
        if not self.hole_radius < r:
            raise ValueError(f"hole_radius ({self.hole_radius}) must be smaller than the lesion's radius ({r})")
        if not (r < self.pair_radius and 0.3 <= cx - self.pair_radius and cx + self.pair_radius <= 9.7
                and 0.3 <= cy - self.pair_radius and cy + self.pair_radius <= 9.7):
            raise ValueError(f"pair_radius {self.pair_radius} must exceed the lesion radius and keep pairs on the table")
        if self.preset not in PRESETS:
            raise ValueError(f"preset must be one of {sorted(PRESETS)}, got {self.preset!r}")
        if self.gamma is not None and not (self.gamma >= 0 and math.isfinite(self.gamma)):
            raise ValueError(f"gamma must be >= 0, got {self.gamma}")

    @classmethod
    def quick(cls, **kw) -> "PushSetup":
        """Few episodes (8; H2 4) on the full-size model and data: a first look in ~2-3 minutes on 2 idle
        cores (a smaller data set or a shorter fit leaves the E-MDN too poor to reach goals: 1000 pushes /
        80 epochs gave 0 of 8 successes where 2500 / 400 gave 7 of 8)."""
        return cls(**{**dict(episodes=8, gp_points=300, gp_steps=100, h2_episodes=4, h3_latency_episodes=1,
                             progress=False), **kw})

    def replace(self, **kw) -> "PushSetup":
        return replace(self, **kw)

    def planner(self, **overrides):
        cfg = planner_config(self.preset, **overrides)
        if self.gamma is not None:
            cfg = replace(cfg, gamma=float(self.gamma))
        return cfg


# ----------------------------------------------------------------------------------------------- parts
def lesion_region(setup: PushSetup):
    from sims.push import Circle

    cx, cy, r = setup.lesion
    return Circle((cx, cy), r)


def h1_world(setup: PushSetup):
    """Reality of H1/H3: the default push world with a hole at the lesion's centre."""
    from sims.push import Circle, PushConfig, PushWorld

    cx, cy, _ = setup.lesion
    return PushWorld(PushConfig(holes=(Circle((cx, cy), setup.hole_radius),)))


def crossing_pairs(setup: PushSetup, key) -> tuple[np.ndarray, np.ndarray]:
    """H1/H3 pairs: start at angle φ ~ U(0, 2π) on the circle of `pair_radius` round the lesion, goal at
    φ + π (so the straight line passes through the hole's centre); start heading uniform, goal heading 0.
    -> starts, goals (E, 3) float32."""
    rng = np.random.default_rng(np.asarray(_key_data(key)).astype(np.uint32))
    E = setup.episodes
    cx, cy, _ = setup.lesion
    phi = rng.uniform(0.0, 2 * np.pi, E)
    r = setup.pair_radius
    starts = np.stack([cx + r * np.cos(phi), cy + r * np.sin(phi), rng.uniform(-np.pi, np.pi, E)], -1)
    goals = np.stack([cx - r * np.cos(phi), cy - r * np.sin(phi), np.zeros(E)], -1)
    return starts.astype(np.float32), goals.astype(np.float32)


def random_pairs(setup: PushSetup, key, margin: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """H2 pairs (`h2_episodes` of them): starts and goals uniform in [margin, 10 − margin]², at least
    `h2_min_distance` apart; start heading uniform, goal heading 0. -> starts, goals (E, 3) float32."""
    rng = np.random.default_rng(np.asarray(_key_data(key)).astype(np.uint32))
    starts, goals = [], []
    while len(starts) < setup.h2_episodes:
        s, g = rng.uniform(margin, 10 - margin, 2), rng.uniform(margin, 10 - margin, 2)
        if np.linalg.norm(s - g) >= setup.h2_min_distance:
            starts.append([*s, rng.uniform(-np.pi, np.pi)])
            goals.append([*g, 0.0])
    return np.asarray(starts, np.float32), np.asarray(goals, np.float32)


def _key_data(key):
    import jax

    try:
        return jax.random.key_data(key)
    except TypeError:
        return key


def collect_data(world, setup: PushSetup, key, lesions=()):
    from sims.push import collect

    return collect(world, key, setup.n_data, lesions=lesions)


def train_emdn(ds, setup: PushSetup, key):
    """An E-MDN (5 × (64, 64), spline prior) fitted to `ds`; returns (model, params, history)."""
    from dynamics.emdn import EMDN
    from train.emdn import FitConfig, fit

    model = EMDN(3, 1, angle_dims=(2,))
    params, history = fit(model, ds, key, FitConfig(max_epochs=setup.fit_epochs, progress=setup.progress))
    return model, params, history


def train_gp(ds, setup: PushSetup, key):
    """A GP forward model fitted to a subsample of `ds`; returns (forward model, history)."""
    from dynamics.gp import GP, as_forward_model
    from train.gp import fit_dynamics

    model = GP(3, 1, angle_dims=(2,))
    state, history = fit_dynamics(model, ds, key, steps=setup.gp_steps, max_points=setup.gp_points)
    return as_forward_model(state), history


def position_sigma_fn(model_fn) -> Callable:
    """Positions (..., 2) -> σ (...): the model's epistemic σ of (x, y) averaged over 8 actions × 4 headings
    (`dynamics.uncertainty.position_uncertainty`) — Algorithm 2's uncertainty and the heat map's."""
    from dynamics.uncertainty import position_uncertainty

    return lambda xy: position_uncertainty(model_fn, xy, kind="epistemic", dims=(0, 1))


def path_sigma_fn(model_fn, nodes: int = 101, smooth: float = 0.0) -> tuple[Callable, float]:
    """Algorithm 2's uncertainty: `position_sigma_fn` tabulated once on a (nodes × nodes) grid of the table
    and interpolated bilinearly (`mppi.path.gridded`; 0.1 m spacing by default). The E-MDN costs ~5 µs per
    prediction on 2 cores and a position's σ averages 32 of them, so evaluating it for every waypoint of
    every sample of every iteration (~50 000 predictions per iteration) would make the path optimiser the
    slowest part of an episode. smooth (m): Gaussian blur of the map (see `mppi.path.gridded`). Returns
    (fn, seconds to build the map)."""
    import jax

    from mppi.path import gridded

    t0 = time.perf_counter()
    fn = gridded(jax.jit(position_sigma_fn(model_fn)), nodes=(nodes, nodes), smooth=smooth)
    return fn, time.perf_counter() - t0


def make_planner(model_fn, config):
    from mppi.costs import push_cost
    from mppi.mppi import MPPI

    return MPPI(model_fn, *push_cost(), config=config)


def path_config(setup: PushSetup):
    from mppi.path import PathConfig

    return PathConfig(waypoints=setup.waypoints)


def episode_batch_fn(world, planner, setup: PushSetup, uncertainty_fn: Callable | None = None) -> Callable:
    """The pure batch function `batch(starts, goals, keys, params)` of `mppi.runner` for this setup (with
    an `uncertainty_fn`: Algorithm 2). For sweeps: `jax.jit(jax.vmap(batch, in_axes=(None, None, None, 0)))`."""
    from mppi.runner import make_episode_batch

    kw = dict(hole_fn=world.in_hole, pos_tol=setup.pos_tol)
    if uncertainty_fn is not None:
        kw.update(uncertainty_fn=uncertainty_fn, path_config=path_config(setup), waypoint_tol=setup.waypoint_tol)
    return make_episode_batch(world.step, planner, setup.max_pushes, **kw)


def run_batch(world, planner, setup: PushSetup, starts, goals, key, params=None, uncertainty_fn=None,
              measure_planning: bool = False):
    """All episodes of one setting in one compiled call (`mppi.runner.run_episodes`)."""
    import jax.numpy as jnp

    from mppi.runner import run_episodes

    kw = dict(hole_fn=world.in_hole, pos_tol=setup.pos_tol, table=((0.0, 0.0), world.config.table_size),
              measure_planning=measure_planning)
    if uncertainty_fn is not None:
        kw.update(uncertainty_fn=uncertainty_fn, path_config=path_config(setup), waypoint_tol=setup.waypoint_tol)
    return run_episodes(world.step, planner, jnp.asarray(starts), jnp.asarray(goals), key, setup.max_pushes,
                        params=params, **kw)


def summary(result) -> dict:
    """Rates, pushes and timings of an `EpisodeResult` as plain floats (see `mppi.runner.summarize`)."""
    from mppi.runner import summarize

    out = summarize(result)
    out.update(timeout_rate=float(1.0 - out["success_rate"] - out["hole_rate"]),
               compile_time_s=float(result.compile_time_s), wall_time_s=float(result.wall_time_s),
               planning_time_s=float(result.planning_time_s),
               planning_time_per_push_s=float(result.planning_time_per_push_s))
    if result.path_sigma_sum is not None:
        out["path_sigma_sum_mean"] = float(np.mean(result.path_sigma_sum))
        out["straight_line_sigma_sum_mean"] = float(np.mean(result.path_initial_sigma_sum))
        out["path_iterations_mean"] = float(np.mean(result.path_iterations))
    return out


def wilson_interval(successes: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """95 % Wilson score interval of a rate (z: the standard normal's 97.5 % quantile)."""
    if n == 0:
        return (float("nan"), float("nan"))
    p = successes / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (max(0.0, c - h), min(1.0, c + h))


def _with_ci(s: dict) -> dict:
    n = s["episodes"]
    s["success_ci95"] = wilson_interval(int(round(s["success_rate"] * n)), n)
    s["hole_ci95"] = wilson_interval(int(round(s["hole_rate"] * n)), n)
    return s


# ----------------------------------------------------------------------------------------------- plots
def heat_grid(model_fn, n: int = 40):
    """(xs (n,), ys (n,), σ (n, n)) of `position_sigma_fn(model_fn)` at cell centres of the table."""
    import jax
    import jax.numpy as jnp

    xs = (np.arange(n) + 0.5) / n * 10.0
    xy = jnp.stack(jnp.meshgrid(jnp.asarray(xs, jnp.float32), jnp.asarray(xs, jnp.float32)), -1)
    return xs, xs, np.asarray(jax.jit(position_sigma_fn(model_fn))(xy))


def plot_episodes(path, grid, results: list[tuple[str, Any]], setup: PushSetup, world, lesion=None, max_drawn: int = 24):
    """One panel per (title, EpisodeResult): the heat map with trajectories over it (at most `max_drawn`
    episodes each, the same ones in every panel; falls into the hole and time-outs drawn on top of
    successes). The titles give the rates over all episodes. Written atomically; returns the path."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Circle as CirclePatch

    from train.data import atomic_save_figure
    from train.plots import plt

    xs, ys, sig = grid
    n = len(results)
    fig, axes = plt.subplots(1, n, figsize=(4.6 * n + 0.8, 4.6), squeeze=False, constrained_layout=True)
    for ax, (title, res) in zip(axes[0], results):
        im = ax.imshow(sig, origin="lower", extent=(0, 10, 0, 10), cmap="jet", interpolation="bilinear")
        for h in world.config.holes:
            ax.add_patch(CirclePatch(h.center, h.radius, color="black", alpha=0.7, lw=0))
        if lesion is not None:
            ax.add_patch(CirclePatch(lesion.center, lesion.radius, fill=False, ls="--", ec="white", lw=1.2))
        states, pushes = np.asarray(res.states), np.asarray(res.pushes)
        success, failed = np.asarray(res.success), np.asarray(res.failed)
        drawn = np.arange(states.shape[0])[:max_drawn]
        order = sorted(drawn, key=lambda e: (not success[e], failed[e]))  # successes first, falls last (on top)
        for e in order:
            color = "lime" if success[e] else ("red" if failed[e] else "orange")
            tr = states[e, : pushes[e] + 1]
            ax.plot(tr[:, 0], tr[:, 1], "-", color=color, lw=0.9, alpha=0.9)
            ax.plot(tr[0, 0], tr[0, 1], "o", color="white", ms=2.5)
            ax.plot(tr[-1, 0], tr[-1, 1], "x", color=color, ms=4)
            if res.waypoints is not None:
                wp = np.asarray(res.waypoints[e])
                ax.plot(wp[:, 0], wp[:, 1], ":", color="white", lw=0.8, alpha=0.8)
        s = summary(res)
        ax.set_title(f"{title}\nsuccess {s['success_rate']:.0%}, hole {s['hole_rate']:.0%} of {s['episodes']}; "
                     f"pushes {s['mean_pushes_success']:.1f}", fontsize=9)
        ax.set_xlim(0, 10)
        ax.set_ylim(0, 10)
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
    handles = [Line2D([], [], color=c, label=lab) for c, lab in (("lime", "reached goal"), ("red", "fell in hole"),
                                                                 ("orange", "out of pushes"))]
    axes[0][0].legend(handles=handles, loc="upper left", fontsize=7, framealpha=0.6)
    fig.colorbar(im, ax=axes[0].tolist(), label="epistemic σ of (x, y) [m], mean over pushes", shrink=0.85)
    atomic_save_figure(fig, path, dpi=110)
    plt.close(fig)
    return path


def _finite_or_none(o):
    """NaN/inf -> None, recursively, so that the JSON is strict (RFC 8259) JSON."""
    if isinstance(o, dict):
        return {k: _finite_or_none(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_finite_or_none(v) for v in o]
    if isinstance(o, (float, np.floating)) and not math.isfinite(float(o)):
        return None
    return o


def write_result(folder: Path | None, name: str, result: dict) -> dict:
    """Write `<name>.json` (strict JSON: NaN as null) into folder (if given); returns result unchanged."""
    if folder is not None:
        from train.data import atomic_write_text

        folder.mkdir(parents=True, exist_ok=True)
        text = json.dumps(_finite_or_none(result), indent=2, sort_keys=True, default=_json_default, allow_nan=False)
        atomic_write_text(folder / f"{name}.json", text)
    return result


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON-able: {type(o).__name__}")


def _episode_arrays(res) -> dict:
    """Per-episode numbers for the JSON (trajectories are in the PNGs, not the JSON)."""
    return {"success": np.asarray(res.success).tolist(), "failed": np.asarray(res.failed).tolist(),
            "pushes": np.asarray(res.pushes).tolist()}


def _header(name: str, setup: PushSetup, planner_cfg) -> dict:
    return {"format": RESULT_FORMAT, "version": RESULT_VERSION, "experiment": name, "setup": asdict(setup),
            "planner": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(planner_cfg).items()}}


# --------------------------------------------------------------------------------------------- context
@dataclass
class LesionModel:
    """The H1/H3 model: an E-MDN trained on pushes with the lesion left out (reused across experiments)."""

    model: Any
    params: Any
    fit_s: float
    epochs: int
    dataset: Any = None

    def forward(self):
        return self.model.bind(self.params)


def lesion_model(setup: PushSetup, key=None) -> LesionModel:
    """Collect `n_data` pushes on the default table outside the lesion and fit the E-MDN."""
    import jax

    key = jax.random.key(setup.seed) if key is None else key
    k_data, k_fit = jax.random.split(jax.random.fold_in(key, 1))
    from sims.push import PushConfig, PushWorld

    ds = collect_data(PushWorld(PushConfig()), setup, k_data, lesions=(lesion_region(setup),))
    t0 = time.perf_counter()
    model, params, hist = train_emdn(ds, setup, k_fit)
    return LesionModel(model, params, time.perf_counter() - t0, int(hist.get("epochs", -1)), ds)


# ------------------------------------------------------------------------------------------------- H1
def h1(setup: PushSetup = PushSetup(), out: str | Path | None = None, key=None, model: LesionModel | None = None) -> dict:
    """H1: Algorithm 1 with γ > 0 vs γ = 0 on pairs whose straight line crosses the hole."""
    import jax
    import jax.numpy as jnp

    key = jax.random.key(setup.seed) if key is None else key
    folder = Path(out) if out is not None else None
    model = lesion_model(setup, key) if model is None else model
    f = model.forward()
    world = h1_world(setup)
    cfg = setup.planner()
    planner = make_planner(f, cfg)
    starts, goals = crossing_pairs(setup, jax.random.fold_in(key, 2))
    k_ep = jax.random.fold_in(key, 3)
    averse = run_batch(world, planner, setup, starts, goals, k_ep)
    blind = run_batch(world, planner, setup, starts, goals, k_ep,
                      params=planner.default_params()._replace(gamma=jnp.float32(0.0)))
    result = _header("h1", setup, cfg)
    result.update(
        model={"kind": "emdn", "fit_s": model.fit_s, "epochs": model.epochs, "n_data": setup.n_data},
        gamma=cfg.gamma,
        averse=_with_ci(summary(averse)) | {"episodes_detail": _episode_arrays(averse)},
        no_uncertainty_cost=_with_ci(summary(blind)) | {"episodes_detail": _episode_arrays(blind)},
    )
    result["success_gain"] = result["averse"]["success_rate"] - result["no_uncertainty_cost"]["success_rate"]
    if folder is not None:
        plot_episodes(folder / "h1.png", heat_grid(f), [(f"Algorithm 1, γ = {cfg.gamma:g}", averse),
                                                       ("Algorithm 1, γ = 0", blind)], setup, world, lesion_region(setup))
        result["figures"] = ["h1.png"]
    return write_result(folder, "h1", result)


# ------------------------------------------------------------------------------------------------- H3
def h3(setup: PushSetup = PushSetup(), out: str | Path | None = None, key=None, model: LesionModel | None = None) -> dict:
    """H3: Algorithm 1 (γ > 0) vs Algorithm 2 + waypoint-following MPPI (γ = 0) on the H1 problem.

    Both planners stop a decision early once the best cost has changed by < 1 % + 0.1 for 2 iterations (cap 10),
    so iterations and time per push show how hard each decision is. Timing (wall clock, after compiling):
    planning is measured by replaying the recorded decisions without the world (`mppi.runner`), Algorithm
    2's path optimisation included. `batch_*` figures are amortised over a vmapped batch of all episodes
    (where a decision waits for the slowest episode's early stop); `latency_*` run `h3_latency_episodes`
    episodes one at a time, the thesis's measure (seconds per push of one box).
    """
    import jax

    key = jax.random.key(setup.seed) if key is None else key
    folder = Path(out) if out is not None else None
    model = lesion_model(setup, key) if model is None else model
    f = model.forward()
    world = h1_world(setup)
    cfg = setup.planner(patience=2, tol=0.01, atol=0.1, iterations=10)
    planner = make_planner(f, cfg)
    starts, goals = crossing_pairs(setup, jax.random.fold_in(key, 2))
    k_ep = jax.random.fold_in(key, 4)
    sigma_map, map_s = path_sigma_fn(f, smooth=setup.path_margin)
    arms = {"algorithm_1": None, "algorithm_2": sigma_map}
    result = _header("h3", setup, cfg)
    runs = {}
    for name, unc in arms.items():
        res = run_batch(world, planner, setup, starts, goals, k_ep, uncertainty_fn=unc, measure_planning=True)
        runs[name] = res
        s = _with_ci(summary(res)) | {"episodes_detail": _episode_arrays(res)}
        lat = []
        for e in range(min(setup.h3_latency_episodes, setup.episodes)):
            one = run_batch(world, planner, setup, starts[e:e + 1], goals[e:e + 1], jax.random.fold_in(k_ep, 100 + e),
                            uncertainty_fn=unc, measure_planning=True)
            lat.append(one.planning_time_s / setup.max_pushes)
        s["latency_per_push_s"] = float(np.mean(lat)) if lat else float("nan")
        s["latency_episodes"] = len(lat)
        result[name] = s
    result.update(
        uncertainty_map_s=map_s,
        timing_note=("planning_time_s: wall time of a compiled replay of all decisions on the recorded poses "
                     "(no world), after compilation; planning_time_per_push_s = planning_time_s / (episodes × "
                     "max_pushes) over the vmapped batch; latency_per_push_s: the same for single episodes run "
                     "one at a time (mean over latency_episodes), per decision slot (decisions after the end of "
                     "an episode are computed too). Algorithm 2's path optimisation is inside both; the σ map it "
                     "interpolates is built once per model (uncertainty_map_s) and not included."),
    )
    a, b = result["algorithm_1"]["latency_per_push_s"], result["algorithm_2"]["latency_per_push_s"]
    result["latency_ratio_alg1_over_alg2"] = a / b if b > 0 else float("nan")
    a, b = result["algorithm_1"]["planning_time_per_push_s"], result["algorithm_2"]["planning_time_per_push_s"]
    result["batch_time_ratio_alg1_over_alg2"] = a / b if b > 0 else float("nan")
    if folder is not None:
        plot_episodes(folder / "h3.png", heat_grid(f), [(f"Algorithm 1, γ = {cfg.gamma:g}", runs["algorithm_1"]),
                                                       ("Algorithm 2 + MPPI (γ = 0)", runs["algorithm_2"])],
                      setup, world, lesion_region(setup))
        result["figures"] = ["h3.png"]
    return write_result(folder, "h3", result)


# ------------------------------------------------------------------------------------------------- H2
def h2(setup: PushSetup = PushSetup(), out: str | Path | None = None, key=None) -> dict:
    """H2: physics model with the default table friction vs GP and E-MDN trained on reality's pushes."""
    import jax

    from sims.push import PushConfig, PushWorld

    key = jax.random.key(setup.seed) if key is None else key
    folder = Path(out) if out is not None else None
    reality = PushWorld(PushConfig(friction=setup.h2_friction))
    # the physics model: the default configuration (other friction); settle 0.4 s instead of 1 s (the box
    # is at rest after < 0.3 s, see sims.push), which cuts its cost per prediction by 30 % and changes nothing
    physics = PushWorld(PushConfig(settle_time=0.4)).forward_model()
    k_data, k_emdn, k_gp, k_pairs, k_ep = (jax.random.fold_in(key, i) for i in (11, 12, 13, 14, 15))
    ds = collect_data(reality, setup, k_data)
    t0 = time.perf_counter()
    emdn, params, hist = train_emdn(ds, setup, k_emdn)
    emdn_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    gp, gp_hist = train_gp(ds, setup, k_gp)
    gp_s = time.perf_counter() - t0
    # γ = 0: no lesion here; H2 is about how well each model predicts reality. The same planner for all
    # three; for the physics model (zero variance) its R sampled rollouts would all be the same rollout,
    # so it runs with R = 1, which gives identical costs at 1/R of the cost (~130 MJX steps a prediction).
    cfg = setup.planner(gamma=0.0, sigma_at="input")
    starts, goals = random_pairs(setup, k_pairs)
    models = {"physics (mis-specified friction)": physics, "GP (reality data)": gp, "E-MDN (reality data)": emdn.bind(params)}
    results, rows = {}, []
    for name, fn in models.items():
        planner = make_planner(fn, replace(cfg, rollouts=1) if fn is physics else cfg)
        res = run_batch(reality, planner, setup, starts, goals, k_ep)
        results[name] = res
        rows.append((name, _with_ci(summary(res)) | {"episodes_detail": _episode_arrays(res)}))
    from sims.push import collect

    test = collect(reality, jax.random.fold_in(key, 16), 256)
    errors = one_step_errors(models, test)
    result = _header("h2", setup, cfg)
    result.update(
        reality_friction=setup.h2_friction, physics_model_friction=PushConfig().friction,
        one_step_error_m=errors, fit_s={"emdn": emdn_s, "gp": gp_s}, gp_points=setup.gp_points,
        models={name: s for name, s in rows},
    )
    if folder is not None:
        from sims.push import PushConfig as _PC

        grid = heat_grid(emdn.bind(params))
        plot_episodes(folder / "h2.png", grid, list(results.items()), setup, PushWorld(_PC()))
        result["figures"] = ["h2.png"]
    return write_result(folder, "h2", result)


def one_step_errors(models: dict, test) -> dict:
    """Mean one-push position error (m) of each model's mean prediction on held-out pushes of reality
    (x (n, 3), u (n, 1), x_next (n, 3)), and the mean travel of those pushes."""
    import jax.numpy as jnp

    x, u, xn = (jnp.asarray(a) for a in (test.x, test.u, test.x_next))
    out = {"reality_mean_travel_m": float(np.linalg.norm(np.asarray(xn[:, :2] - x[:, :2]), axis=-1).mean()),
           "test_pushes": int(x.shape[0])}
    for name, fn in models.items():
        pred = np.asarray(fn(x, u).mean)
        out[name] = float(np.linalg.norm(pred[:, :2] - np.asarray(xn[:, :2]), axis=-1).mean())
    return out


# ------------------------------------------------------------------------------------------------- run
def run_experiments(names, setup: PushSetup = PushSetup(), out: str | Path | None = None, key=None) -> dict:
    """Run the named experiments (subset of "h1", "h2", "h3"), sharing the lesion E-MDN of H1 and H3."""
    import jax

    names = list(names)
    bad = [n for n in names if n not in EXPERIMENTS]
    if bad or not names:
        raise ValueError(f"experiments must be among {EXPERIMENTS}, got {names}")
    key = jax.random.key(setup.seed) if key is None else key
    results = {}
    model = lesion_model(setup, key) if {"h1", "h3"} & set(names) else None
    for name in names:
        fn = {"h1": h1, "h2": h2, "h3": h3}[name]
        kw = {"model": model} if name != "h2" else {}
        results[name] = fn(setup, out, key, **kw)
    return results
