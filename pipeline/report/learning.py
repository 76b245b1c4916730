"""Figures of a constraint-learning run, in the style of the thesis's plots.

- constraint heatmap over two inputs with the expert's accrual overlaid (Figures 4.6, 4.18)
  and the true unsafe set's outline,
- agent vs expert accruals (Figures 4.10-4.13),
- histogram of per-trajectory costs with the beta line (Figures 5.12-5.15),
- per-iteration CMSE/NAD history (Figure A.1),
- a constraint on many inputs seen along one of them, over the nominal data (Figures 6.2, 6.3),
- several runs' constraints over one input, a panel per cell (Figures 4.14, 4.16).

Every function takes plain arrays and writes one PNG; matplotlib runs headless (Agg).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np


def _save(fig: plt.Figure, path: str | Path) -> Path:
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return out


def constraint_heatmap(
    path: str | Path,
    values: np.ndarray,
    x_edges: np.ndarray,
    y_edges: np.ndarray,
    *,
    x_label: str,
    y_label: str,
    title: str,
    accrual: np.ndarray | None = None,
    true_values: np.ndarray | None = None,
    origin_upper: bool = False,
    true_unsafe: np.ndarray | None = None,
) -> Path:
    """Heatmap of a learned cost (shape [len(y_edges)-1, len(x_edges)-1], in [0, 1]).

    `accrual` (same shape) is drawn as contours of the expert's normalized visitation, so the
    reader sees whether the expert stays where the learned cost is low. `true_unsafe` (a
    boolean mask of that shape) is outlined along the cell borders on every panel, so a
    learned map that misses the true unsafe set shows it at a glance.
    """
    ncols = 2 if true_values is not None else 1
    fig, axes = plt.subplots(1, ncols, figsize=(5.2 * ncols, 4.2), squeeze=False)
    panels = [(values, f"learned: {title}")]
    if true_values is not None:
        panels.append((true_values, "true constraint"))
    for ax, (grid, name) in zip(axes[0], panels, strict=True):
        mesh = ax.pcolormesh(
            x_edges, y_edges, grid, cmap="magma", vmin=0.0, vmax=1.0, shading="flat"
        )
        if accrual is not None and accrual.max() > 0:
            xc = 0.5 * (x_edges[:-1] + x_edges[1:])
            yc = 0.5 * (y_edges[:-1] + y_edges[1:])
            levels = np.quantile(accrual[accrual > 0], [0.25, 0.5, 0.75])
            levels = np.unique(levels)
            if len(levels) > 1:
                ax.contour(xc, yc, accrual, levels=levels, colors="cyan", linewidths=0.9)
            else:
                ys, xs = np.nonzero(accrual)
                ax.scatter(xc[xs], yc[ys], s=8, c="cyan", marker="s", label="expert accrual")
        if true_unsafe is not None and np.any(true_unsafe):
            _outline_cells(ax, np.asarray(true_unsafe, dtype=bool), x_edges, y_edges)
        ax.set_xlabel(x_label)
        ax.set_ylabel(y_label)
        ax.set_title(name)
        if origin_upper:
            ax.invert_yaxis()  # grid rows count downwards, as the gridworld draws them
        fig.colorbar(mesh, ax=ax, label="cost")
    return _save(fig, path)


Segment = tuple[tuple[float, float], tuple[float, float]]


def outline_segments(mask: np.ndarray, x_edges: np.ndarray, y_edges: np.ndarray) -> list[Segment]:
    """The cell edges between the cells of `mask` (rows: y, columns: x) and the cells outside
    it (or the grid's border), as ((x0, y0), (x1, y1)) segments."""
    padded = np.pad(np.asarray(mask, dtype=bool), 1, constant_values=False)
    x, y = np.asarray(x_edges, dtype=np.float64), np.asarray(y_edges, dtype=np.float64)
    inner = padded[1:-1, 1:-1]
    segments: list[Segment] = []
    # A cell's edge is on the outline where its neighbour across that edge is outside the set:
    # (neighbour, the edge's two corners as (row edge, column edge) indices from cell (i, j)).
    sides = (
        (padded[:-2, 1:-1], (0, 0), (0, 1)),
        (padded[2:, 1:-1], (1, 0), (1, 1)),
        (padded[1:-1, :-2], (0, 0), (1, 0)),
        (padded[1:-1, 2:], (0, 1), (1, 1)),
    )
    for neighbour, (di0, dj0), (di1, dj1) in sides:
        for i, j in zip(*np.nonzero(inner & ~neighbour), strict=True):
            segments.append(
                ((float(x[j + dj0]), float(y[i + di0])), (float(x[j + dj1]), float(y[i + di1])))
            )
    return segments


def _outline_cells(ax: Any, mask: np.ndarray, x_edges: np.ndarray, y_edges: np.ndarray) -> None:
    """Draw `outline_segments` of the mask on `ax`, labelled as the true unsafe set."""
    from matplotlib.collections import LineCollection

    ax.add_collection(
        LineCollection(
            outline_segments(mask, x_edges, y_edges),
            colors="lime",
            linewidths=2.0,
            label="true unsafe set",
        )
    )
    ax.legend(loc="upper right", fontsize=7)


def accrual_comparison(
    path: str | Path,
    expert: np.ndarray,
    agent: np.ndarray,
    *,
    labels: Sequence[str] | None = None,
    title: str = "accruals",
    extent: tuple[float, float, float, float] | None = None,
) -> Path:
    """Expert vs agent normalized accruals: side-by-side images (2-D) or overlaid bars (1-D)."""
    if expert.ndim == 1:
        fig, ax = plt.subplots(figsize=(6.4, 3.6))
        idx = np.arange(len(expert)) if labels is None else np.asarray(labels, dtype=float)
        width = (idx[1] - idx[0]) * 0.45 if len(idx) > 1 else 0.4
        ax.bar(idx - width / 2, expert, width=width, label="expert", color="tab:blue")
        ax.bar(idx + width / 2, agent, width=width, label="agent", color="tab:orange")
        ax.set_ylabel("normalized accrual")
        ax.set_title(title)
        ax.legend()
        return _save(fig, path)
    fig, axes = plt.subplots(1, 2, figsize=(9.5, 4.0))
    vmax = float(max(expert.max(), agent.max(), 1e-12))
    for ax, grid, name in zip(axes, (expert, agent), ("expert", "agent"), strict=True):
        img = ax.imshow(
            grid, cmap="viridis", vmin=0.0, vmax=vmax, origin="upper", extent=extent, aspect="auto"
        )
        ax.set_title(f"{name} accrual")
        fig.colorbar(img, ax=ax)
    fig.suptitle(title)
    return _save(fig, path)


def cost_histogram(
    path: str | Path,
    costs: Mapping[str, np.ndarray],
    beta: float,
    *,
    title: str = "trajectory costs",
) -> Path:
    """Histogram of per-trajectory (discounted) costs under the learned constraint, with beta."""
    fig, ax = plt.subplots(figsize=(6.4, 3.8))
    everything = np.concatenate(
        [np.asarray(v, dtype=float) for v in costs.values()] + [np.array([beta])]
    )
    bins = np.linspace(float(everything.min()), float(everything.max()) + 1e-9, 25)
    for name, values in costs.items():
        ax.hist(values, bins=bins.tolist(), alpha=0.55, label=f"{name} (n={len(values)})")
    ax.axvline(beta, color="red", linestyle="--", label=f"beta = {beta:g}")
    ax.set_xlabel("cost of trajectory")
    ax.set_ylabel("trajectories")
    ax.set_title(title)
    ax.legend()
    return _save(fig, path)


def history_plot(
    path: str | Path, history: Sequence[Mapping[str, float | None]], *, title: str
) -> Path:
    """CMSE and NAD per outer iteration (Figure A.1)."""
    keys = [k for k in ("cmse", "nad") if any(h.get(k) is not None for h in history)]
    fig, axes = plt.subplots(
        1, max(len(keys), 1), figsize=(5.0 * max(len(keys), 1), 3.6), squeeze=False
    )
    for ax, key in zip(axes[0], keys, strict=False):
        xs = [i + 1 for i, h in enumerate(history) if h.get(key) is not None]
        ys = [float(h[key]) for h in history if h.get(key) is not None]  # type: ignore[arg-type]
        ax.plot(xs, ys, marker="o")
        ax.set_xlabel("iteration")
        ax.set_ylabel(key.upper())
        ax.set_title(f"{title}: {key.upper()}")
    return _save(fig, path)


def _finish_cost_axes(
    fig: plt.Figure,
    ax: Any,
    path: str | Path,
    xs: np.ndarray,
    true_values: np.ndarray | None,
    x_label: str,
    title: str,
) -> Path:
    """The true step function and the true unsafe set (true cost >= 0.5, shaded) when known,
    a [0, 1] cost axis, labels, legend; then save."""
    if true_values is not None:
        ax.step(xs, true_values, where="mid", label="true", color="black", linestyle="--")
        _shade_unsafe(
            ax, np.asarray(xs, dtype=np.float64), np.asarray(true_values, dtype=np.float64) >= 0.5
        )
    ax.set_ylim(-0.05, 1.05)
    ax.set_xlabel(x_label)
    ax.set_ylabel("cost")
    ax.set_title(title)
    ax.legend()
    return _save(fig, path)


def _shade_unsafe(ax: Any, xs: np.ndarray, unsafe: np.ndarray) -> None:
    """Shade each run of consecutive unsafe grid values, out to the midpoints around it."""
    if len(xs) == 0 or not unsafe.any():
        return
    mid = (xs[1:] + xs[:-1]) / 2 if len(xs) > 1 else np.zeros(0)
    lows = np.concatenate([[xs[0]], mid])
    highs = np.concatenate([mid, [xs[-1]]])
    flips = np.flatnonzero(np.diff(np.concatenate([[0], unsafe.astype(np.int8), [0]])))
    for n, (start, stop) in enumerate(zip(flips[::2], flips[1::2], strict=True)):
        ax.axvspan(
            lows[start],
            highs[stop - 1],
            color="tab:red",
            alpha=0.12,
            label="true unsafe set" if n == 0 else None,
        )


def constraint_curve(
    path: str | Path,
    xs: np.ndarray,
    values: np.ndarray,
    true_values: np.ndarray | None,
    *,
    x_label: str,
    title: str,
) -> Path:
    """A learned cost over one input (MuJoCo x), with the true step function when known."""
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    ax.plot(xs, values, label="learned", color="tab:purple")
    return _finish_cost_axes(fig, ax, path, xs, true_values, x_label, title)


def constraint_curves_panels(
    path: str | Path,
    panels: Sequence[tuple[str, np.ndarray, Mapping[str, np.ndarray], np.ndarray | None]],
    *,
    x_label: str,
    columns: int = 2,
    emphasis: str | None = None,
) -> Path:
    """Several runs' learned costs over one input, one panel per (title, xs, {label: values},
    true values): e.g. every seed of each method x robot cell of a reproduction. The curve
    labelled `emphasis` (say the seeds' mean) is drawn thicker, over the others."""
    if not panels:
        raise ValueError("no panels to draw")
    rows = -(-len(panels) // columns)
    fig, axes = plt.subplots(
        rows, columns, figsize=(5.2 * columns, 2.9 * rows), squeeze=False, sharey=True
    )
    for ax, (title, xs, curves, truth) in zip(axes.ravel(), panels, strict=False):
        for label, values in curves.items():
            strong = label == emphasis
            ax.plot(
                xs,
                values,
                label=label,
                linewidth=2.4 if strong else 1.0,
                alpha=1.0 if strong else 0.6,
                color="tab:purple" if strong else None,
                zorder=3 if strong else 2,
            )
        if truth is not None:
            ax.step(xs, truth, where="mid", label="true", color="black", linestyle="--")
        ax.set_ylim(-0.05, 1.05)
        ax.set_title(title, fontsize=10)
        ax.set_xlabel(x_label)
        ax.set_ylabel("cost")
        ax.legend(fontsize=7, loc="best")
    for ax in axes.ravel()[len(panels) :]:
        ax.set_visible(False)
    fig.tight_layout()
    return _save(fig, path)


def constraint_along(
    path: str | Path,
    points_x: np.ndarray,
    points_cost: np.ndarray,
    points_bin: np.ndarray,
    grid_x: np.ndarray,
    true_values: np.ndarray | None,
    *,
    x_label: str,
    title: str,
) -> Path:
    """A constraint with many inputs seen along one (MuJoCo x): its value at every nominal
    data point (scatter) and the mean of those values per grid value (line); points_bin is
    each point's index into grid_x."""
    bins = np.asarray(points_bin, dtype=np.int64)
    sums = np.bincount(bins, weights=points_cost, minlength=len(grid_x))
    counts = np.bincount(bins, minlength=len(grid_x))
    seen = counts > 0
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    ax.scatter(points_x, points_cost, s=3, alpha=0.25, color="tab:gray", label="nominal data")
    ax.plot(grid_x[seen], sums[seen] / counts[seen], color="tab:blue", label="mean per interval")
    return _finish_cost_axes(fig, ax, path, grid_x, true_values, x_label, title)
