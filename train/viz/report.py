"""Uncertainty maps of forward models over the push table (the thesis's Figure 3.4, right).

`uncertainty_map` scores every cell of a grid over the table by the model's predictive σ* and its
epistemic σ, each averaged over a fixed set of headings and pushes
(`dynamics.uncertainty.position_sigmas`), in one jit-compiled, batched model call.
`plot_uncertainty_map` draws it as a heat map with the data's push arrows and the lesions on top;
`lesion_contrast` compares the mean σ inside lesions with the mean over the rest of the table.
"""

from __future__ import annotations

import os
from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from matplotlib.patches import Circle as CirclePatch
from matplotlib.patches import Rectangle

from dynamics.compile import check_compiled_memory
from dynamics.uncertainty import POSITION_DIMS, SIGMA_LABEL, position_sigmas
from train.io.data import atomic_save_figure
from train.viz.plots import SIGMA_CMAP, draw_regions, legend_below, plt


class UncertaintyMap(NamedTuple):
    """Cell-centre coordinates xs (nx,), ys (ny,) in m and the scores total, epistemic (ny, nx)."""

    xs: np.ndarray
    ys: np.ndarray
    total: np.ndarray
    epistemic: np.ndarray


def uncertainty_map(
    model_fn,
    grid: tuple[int, int] = (50, 50),
    table_size: tuple[float, float] = (10.0, 10.0),
    actions=None,
    headings=None,
    dims: tuple[int, ...] | None = POSITION_DIMS,
) -> UncertaintyMap:
    """Mean predictive σ* and epistemic σ of `model_fn` at the centres of a grid over the table.

    model_fn: ForwardModel over poses (x, y, θ) and actions, broadcasting over leading axes.
    grid: (nx, ny) cells.  table_size: (width, depth) in m.  actions (A, du), headings (H,): the
    pushes averaged over (defaults of `dynamics.uncertainty`).  dims: state entries in the score (default
    `dynamics.uncertainty.POSITION_DIMS`: the σ of the position (x, y), m; None: all). One compiled call evaluates all nx·ny·H·A predictions; a grid whose call would need more
    memory than the machine's limit is refused first (`dynamics.compile.check_compiled_memory`).
    """
    nx, ny = (int(g) for g in grid)
    if nx < 1 or ny < 1:
        raise ValueError(f"grid must be two positive cell counts, got {grid}")
    w, d = (float(s) for s in table_size)
    if not (w > 0 and d > 0):
        raise ValueError(f"table_size must be positive, got {table_size}")
    fn = jax.jit(lambda p: position_sigmas(model_fn, p, actions, headings, dims))
    check_compiled_memory(f"a {nx} x {ny} uncertainty map", fn, jax.ShapeDtypeStruct((ny, nx, 2), jnp.float32),
                          hint="use a smaller grid")
    xs = (np.arange(nx) + 0.5) / nx * w
    ys = (np.arange(ny) + 0.5) / ny * d
    xy = jnp.stack(jnp.meshgrid(jnp.asarray(xs, jnp.float32), jnp.asarray(ys, jnp.float32)), -1)  # (ny, nx, 2)
    total, epistemic = fn(xy)
    return UncertaintyMap(xs, ys, np.asarray(total), np.asarray(epistemic))


def _inside(umap: UncertaintyMap, regions: Sequence) -> np.ndarray:
    xy = np.stack(np.meshgrid(umap.xs, umap.ys), -1)
    inside = np.zeros(xy.shape[:-1], bool)
    for r in regions:
        inside |= np.asarray(r.contains(jnp.asarray(xy, jnp.float32)))
    return inside


def lesion_contrast(umap: UncertaintyMap, lesions: Sequence, kind: str = "epistemic") -> dict:
    """Mean score inside the lesions, over the rest of the table, and their ratio (inside / outside).

    lesions: regions with `.contains(xy (..., 2)) -> bool` (`sims.push.Circle`, `Rect`).
    """
    if kind not in ("total", "epistemic"):
        raise ValueError(f"kind must be 'total' or 'epistemic', got {kind!r}")
    inside = _inside(umap, lesions)
    if not inside.any() or inside.all():
        raise ValueError("lesions must cover some but not all grid cells")
    score = umap.total if kind == "total" else umap.epistemic
    a, b = float(score[inside].mean()), float(score[~inside].mean())
    return {"inside": a, "outside": b, "ratio": a / b}


def sigma_name(kind: str) -> str:
    """The one name of a map's score on plots and printed lines: "epistemic σ of the position (x, y), m"."""
    return f"{'predictive σ*' if kind == 'total' else 'epistemic σ'} {SIGMA_LABEL}"


def plot_uncertainty_map(
    umap: UncertaintyMap,
    path: str | os.PathLike,
    kind: str = "total",
    data=None,
    lesions: Sequence = (),
    config=None,
    max_arrows: int = 400,
    title: str | None = None,
    vmin: float | None = None,
    vmax: float | None = None,
):
    """Heat map of `umap` (kind "total" or "epistemic"; viridis, colours from vmin to vmax — pass a report's
    one σ scale — default the map's range) with the data's start→end arrows (a random subset of max_arrows,
    if `data` with x, x_next is given) and the lesions outlined. `config`: a `PushConfig` whose patches and
    holes are drawn too. The legend sits below the map. Written atomically; returns the path."""
    if kind not in ("total", "epistemic"):
        raise ValueError(f"kind must be 'total' or 'epistemic', got {kind!r}")
    score = umap.total if kind == "total" else umap.epistemic
    dx = umap.xs[1] - umap.xs[0] if len(umap.xs) > 1 else 1.0
    dy = umap.ys[1] - umap.ys[0] if len(umap.ys) > 1 else 1.0
    extent = (umap.xs[0] - dx / 2, umap.xs[-1] + dx / 2, umap.ys[0] - dy / 2, umap.ys[-1] + dy / 2)
    fig, ax = plt.subplots(figsize=(6.4, 6.2), layout="constrained")
    im = ax.imshow(score, origin="lower", extent=extent, cmap=SIGMA_CMAP, vmin=vmin, vmax=vmax,
                   interpolation="nearest", aspect="equal")
    fig.colorbar(im, ax=ax, label=f"{sigma_name(kind)} (mean over pushes)")
    if config is not None:
        draw_regions(ax, [p.region for p in config.regions], "white", "slippery patch", alpha=0.3)
        draw_regions(ax, config.holes, "black", "hole", alpha=0.6)
    if data is not None:
        x, xn = np.asarray(data.x), np.asarray(data.x_next)
        rng = np.random.default_rng(0)
        idx = rng.choice(len(x), size=min(max_arrows, len(x)), replace=False)
        ax.quiver(x[idx, 0], x[idx, 1], xn[idx, 0] - x[idx, 0], xn[idx, 1] - x[idx, 1], angles="xy",
                  scale_units="xy", scale=1, width=0.0025, color="white", alpha=0.8)
        ax.plot(x[idx, 0], x[idx, 1], ".", ms=2, color="white", label="data (start → end)")
    _outline(ax, lesions)
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title or ("predictive uncertainty" if kind == "total" else "epistemic uncertainty"))
    if data is not None or lesions or (config is not None and (config.holes or config.regions)):
        legend_below(fig, ncol=4, facecolor="0.55", frameon=True)
    atomic_save_figure(fig, path, dpi=120)
    plt.close(fig)
    return path


def _outline(ax, lesions: Sequence) -> None:
    """Dashed outlines of lesion regions (anything with center/radius or lo/hi)."""
    for i, r in enumerate(lesions):
        kw = dict(fill=False, ls="--", lw=1.5, ec="white", label="lesion (no data)" if i == 0 else None)
        if hasattr(r, "radius"):
            ax.add_patch(CirclePatch(r.center, r.radius, **kw))
        else:
            ax.add_patch(Rectangle(r.lo, r.hi[0] - r.lo[0], r.hi[1] - r.lo[1], **kw))
