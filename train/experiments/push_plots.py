"""Figures of the push experiments: the model's σ over the table with the executed trajectories over it."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from matplotlib.lines import Line2D
from matplotlib.patches import Circle as CirclePatch
from matplotlib.patches import Patch

from mppi.runner import summarize
from train.experiments.push_scenario import position_sigma_fn
from train.io.data import atomic_save_figure
from train.viz.plots import OUTCOME_COLOURS, OUTCOME_LABELS, SIGMA_CMAP, legend_below, outline, plt


def heat_grid(model_fn, table: tuple[float, float], n: int = 40):
    """(xs (n,), ys (n,), σ (n, n)) of `position_sigma_fn(model_fn)` at cell centres of the table [0, table] m."""
    xs = (np.arange(n) + 0.5) / n * table[0]
    ys = (np.arange(n) + 0.5) / n * table[1]
    xy = jnp.stack(jnp.meshgrid(jnp.asarray(xs, jnp.float32), jnp.asarray(ys, jnp.float32)), -1)
    return xs, ys, np.asarray(jax.jit(position_sigma_fn(model_fn))(xy))


def contrast_episode(good, bad) -> int:
    """The episode index that best shows one arm beating another on the same start/goal pair (two
    `EpisodeResult`s): `good` reached the goal where `bad` failed (fell in); else where `bad` did not reach
    it; else one where `bad` failed; else one where `good` succeeded; else 0."""
    gs, bs, bf = (np.asarray(a, bool) for a in (good.success, bad.success, bad.failed))
    for pick in (gs & bf, gs & ~bs, bf, gs):
        if pick.any():
            return int(np.argmax(pick))
    return 0


def outcome(res, e: int) -> str:
    """"success", "failed" or "timeout" of episode e of an `EpisodeResult`."""
    return "success" if bool(np.asarray(res.success)[e]) else ("failed" if bool(np.asarray(res.failed)[e]) else "timeout")


def plot_episodes(path, grid, results: list[tuple[str, Any]], world, lesion=None, max_drawn: int = 24,
                  highlight: int | None = None, sigma_range: tuple[float, float] | None = None):
    """One panel per (title, EpisodeResult): the σ heat map (viridis; `sigma_range` = (vmin, vmax), a report's
    one scale, default the grid's range) with trajectories over it: at most `max_drawn` episodes each, the
    same ones in every panel, drawn faint and coloured by outcome, and episode `highlight` (default 0) drawn
    bold on top, its path (Algorithm 2's waypoints) dotted. The titles give the rates over all episodes as
    percentages; the legend sits below the panels. Written atomically; returns the path."""
    xs, ys, sig = grid
    vmin, vmax = sigma_range if sigma_range is not None else (float(np.min(sig)), float(np.max(sig)))
    w, d = world.config.table_size
    n = len(results)
    hi = 0 if highlight is None else int(highlight)
    fig, axes = plt.subplots(1, n, figsize=(4.4 * n + 0.9, 5.0), squeeze=False, layout="constrained")
    for ax, (title, res) in zip(axes[0], results):
        im = ax.imshow(sig, origin="lower", extent=(0, w, 0, d), cmap=SIGMA_CMAP, vmin=vmin, vmax=vmax,
                       interpolation="bilinear")
        for h in world.config.holes:
            ax.add_patch(CirclePatch(h.center, h.radius, color="black", alpha=0.8, lw=0))
        if lesion is not None:
            ax.add_patch(CirclePatch(lesion.center, lesion.radius, fill=False, ls="--", ec="white", lw=1.0))
        states, pushes = np.asarray(res.states), np.asarray(res.steps)
        drawn = [e for e in range(states.shape[0])[:max_drawn] if e != hi]
        for e in drawn:
            tr = states[e, : pushes[e] + 1]
            ax.plot(tr[:, 0], tr[:, 1], "-", color=OUTCOME_COLOURS[outcome(res, e)], lw=0.7, alpha=0.45)
        if hi < states.shape[0]:
            tr, colour = states[hi, : pushes[hi] + 1], OUTCOME_COLOURS[outcome(res, hi)]
            if res.waypoints is not None:
                wp = np.asarray(res.waypoints[hi])
                ax.plot(wp[:, 0], wp[:, 1], ":o", color="white", lw=1.0, ms=2.2, alpha=0.95, zorder=4)
            ax.plot(tr[:, 0], tr[:, 1], "-", color=colour, lw=2.0, path_effects=outline(2.0), zorder=5)
            ax.plot(tr[0, 0], tr[0, 1], "o", color="white", mec="black", ms=5, zorder=6)
            ax.plot(tr[-1, 0], tr[-1, 1], "X", color=colour, mec="black", ms=7, zorder=6)
        s = summarize(res)
        pushes = f"{s['steps_success_mean']:.1f} pushes to goal" if s["success_rate"] > 0 else "no success"
        ax.set_title(f"{title}\nsuccess {s['success_rate']:.0%}, hole {s['failure_rate']:.0%} of {s['episodes']} "
                     f"episodes; {pushes}", fontsize=9)
        ax.set_xlim(0, w)
        ax.set_ylim(0, d)
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
    handles = [Line2D([], [], color=OUTCOME_COLOURS[k], lw=1.2, label=OUTCOME_LABELS[k]) for k in OUTCOME_COLOURS]
    handles += [Line2D([], [], color="0.3", lw=2.2, label=f"episode {hi} (bold)"),
                Line2D([], [], color="white", mec="black", marker="o", ls="none", label="start"),
                Line2D([], [], color="0.3", mec="black", marker="X", ls="none", label="end")]
    if any(r.waypoints is not None for _, r in results):
        handles.append(Line2D([], [], color="0.5", ls=":", marker="o", ms=2.5, label="its path (waypoints)"))
    if world.config.holes:
        handles.append(Patch(color="black", label="hole"))
    if lesion is not None:
        handles.append(Line2D([], [], color="0.3", ls="--", label="lesion (no data)"))
    legend_below(fig, handles, ncol=min(len(handles), 5))
    fig.colorbar(im, ax=axes[0].tolist(), label="epistemic σ of (x, y) [m], mean over pushes", shrink=0.85)
    atomic_save_figure(fig, path, dpi=110)
    plt.close(fig)
    return path
