"""Figures shared by the CLI, the experiments and the demo (matplotlib, headless Agg backend)."""

from __future__ import annotations

import os
from typing import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib import patheffects
from matplotlib.patches import Circle as CirclePatch
from matplotlib.patches import Rectangle

from sims.push import Circle
from train.io.data import atomic_save_figure  # noqa: E402

# Colours shared by every figure: σ maps in a perceptually uniform map (one scale per report: pass vmin, vmax),
# episode outcomes in colours that stay legible over it (drawn with a dark outline).
SIGMA_CMAP = "viridis"
OUTCOME_COLOURS = {"success": "#39ff14", "failed": "#ff3030", "timeout": "#ffa500"}
OUTCOME_LABELS = {"success": "reached goal", "failed": "fell in hole", "timeout": "out of pushes"}


def outline(lw: float, colour: str = "black"):
    """Path effects that draw a line with a dark outline (legible over any colour map)."""
    return [patheffects.withStroke(linewidth=lw + 1.6, foreground=colour)]


def legend_below(fig, handles=None, ncol: int = 4, **kw):
    """A figure legend outside the axes, below them (needs constrained layout, or leaves room below)."""
    kw = {"loc": "outside lower center", "ncol": ncol, "fontsize": 7, "frameon": False, **kw}
    return fig.legend(handles=handles, **kw) if handles is not None else fig.legend(**kw)


def draw_regions(ax, regions: Sequence, color: str, label: str | None = None, alpha: float = 0.25) -> None:
    """Shade `sims.push.Circle` / `Rect` regions on a table axis."""
    for i, r in enumerate(regions):
        kw = dict(color=color, alpha=alpha, label=label if i == 0 else None, lw=0)
        if isinstance(r, Circle):
            ax.add_patch(CirclePatch(r.center, r.radius, **kw))
        else:
            ax.add_patch(Rectangle(r.lo, r.hi[0] - r.lo[0], r.hi[1] - r.lo[1], **kw))


def draw_world(ax, config, lesions: Sequence = ()) -> None:
    """Table bounds, lesions (grey), slippery patches (blue) and holes (black) of a `PushConfig`."""
    w, d = config.table_size
    ax.set_xlim(0, w)
    ax.set_ylim(0, d)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    draw_regions(ax, lesions, "0.4", "lesion (no data)")
    draw_regions(ax, [p.region for p in config.regions], "tab:blue", "slippery patch")
    draw_regions(ax, config.holes, "black", "hole", alpha=0.6)


def plot_dataset(ds, config, lesions: Sequence = (), path: str | os.PathLike = "data.png", max_arrows: int = 2500):
    """Start -> end arrows of random pushes over the table (the thesis's Figure 3.4, left). Returns path."""
    x, xn = np.asarray(ds.x), np.asarray(ds.x_next)
    idx = np.arange(len(x))[:max_arrows]
    fig, ax = plt.subplots(figsize=(6, 6.4), layout="constrained")
    draw_world(ax, config, lesions)
    ax.quiver(x[idx, 0], x[idx, 1], xn[idx, 0] - x[idx, 0], xn[idx, 1] - x[idx, 1], angles="xy",
              scale_units="xy", scale=1, width=0.002, color="tab:red", alpha=0.7)
    ax.plot(x[idx, 0], x[idx, 1], ".", ms=1.5, color="tab:green", label="start")
    ax.set_title(f"{len(x)} random pushes")
    legend_below(fig, ncol=4)
    atomic_save_figure(fig, path, dpi=120)
    plt.close(fig)
    return path


ARM_COLOURS = {"random": "#7f7f7f", "pets": "#d62728", "averse": "#1f77b4", "explore": "#2ca02c"}


def plot_learning(result: dict, path: str | os.PathLike = "learn.png"):
    """`train.experiments.learn.run_loop`'s learning curves: each arm's test success (with its 95 % interval) against its data
    set's transitions, the offline model's success and transitions as dashed lines; and each round's hazard
    incidents while learning."""
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.2))
    off = result.get("offline")
    for arm, rows in result["arms"].items():
        c = ARM_COLOURS.get(arm)
        n = [r["transitions"] for r in rows]
        s = [r["success_rate"] for r in rows]
        lo = [r["success_ci95"][0] for r in rows]
        hi = [r["success_ci95"][1] for r in rows]
        ax.plot(n, s, "o-", color=c, label=arm, ms=3)
        ax.fill_between(n, lo, hi, color=c, alpha=0.12)
        bx.plot([r["round"] for r in rows[1:]], [r["hazard_incidents"] for r in rows[1:]], "o-", color=c, label=arm,
                ms=3)
    if off:
        ax.axhline(off["success_rate"], color="black", ls="--", lw=1,
                   label=f"offline model ({off['transitions']} transitions)")
        ax.axvline(off["transitions"] / 2, color="black", ls=":", lw=1, label="half its transitions")
    ax.set(xlabel="transitions in the data set", ylabel="test success rate", ylim=(-0.02, 1.02),
           title=f"{result['system']['name']}: test success ({next(iter(result['arms'].values()))[0]['episodes']} "
                 "episodes)")
    bx.set(xlabel="round", ylabel="hazard incidents while learning",
           title=f"of {result['config']['episodes']} learning episodes a round")
    ax.legend(fontsize=8)
    bx.legend(fontsize=8)
    fig.tight_layout()
    atomic_save_figure(fig, path, dpi=110)
    plt.close(fig)
    return path
