"""Figures of the push experiments: the model's σ over the table with the executed trajectories over it."""

from __future__ import annotations

from typing import Any

import numpy as np

from mppi.runner import summarize
from train.experiments.push_scenario import position_sigma_fn


def heat_grid(model_fn, table: tuple[float, float], n: int = 40):
    """(xs (n,), ys (n,), σ (n, n)) of `position_sigma_fn(model_fn)` at cell centres of the table [0, table] m."""
    import jax
    import jax.numpy as jnp

    xs = (np.arange(n) + 0.5) / n * table[0]
    ys = (np.arange(n) + 0.5) / n * table[1]
    xy = jnp.stack(jnp.meshgrid(jnp.asarray(xs, jnp.float32), jnp.asarray(ys, jnp.float32)), -1)
    return xs, ys, np.asarray(jax.jit(position_sigma_fn(model_fn))(xy))


def plot_episodes(path, grid, results: list[tuple[str, Any]], world, lesion=None, max_drawn: int = 24):
    """One panel per (title, EpisodeResult): the heat map with trajectories over it (at most `max_drawn`
    episodes each, the same ones in every panel; falls into the hole and time-outs drawn on top of
    successes). The titles give the rates over all episodes. Written atomically; returns the path."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Circle as CirclePatch

    from train.data import atomic_save_figure
    from train.plots import plt

    xs, ys, sig = grid
    w, d = world.config.table_size
    n = len(results)
    fig, axes = plt.subplots(1, n, figsize=(4.6 * n + 0.8, 4.6), squeeze=False, constrained_layout=True)
    for ax, (title, res) in zip(axes[0], results):
        im = ax.imshow(sig, origin="lower", extent=(0, w, 0, d), cmap="jet", interpolation="bilinear")
        for h in world.config.holes:
            ax.add_patch(CirclePatch(h.center, h.radius, color="black", alpha=0.7, lw=0))
        if lesion is not None:
            ax.add_patch(CirclePatch(lesion.center, lesion.radius, fill=False, ls="--", ec="white", lw=1.2))
        states, pushes = np.asarray(res.states), np.asarray(res.steps)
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
        s = summarize(res)
        ax.set_title(f"{title}\nsuccess {s['success_rate']:.0%}, hole {s['failure_rate']:.0%} of {s['episodes']}; "
                     f"pushes {s['steps_success_mean']:.1f}", fontsize=9)
        ax.set_xlim(0, w)
        ax.set_ylim(0, d)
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
