"""Figure: expert vs nominal empirical CDFs of the top-ranked features."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

# Enough steps to draw an ECDF faithfully at figure resolution; larger samples are thinned to
# this many evenly spaced order statistics.
MAX_POINTS = 2000


def ecdf_points(values: NDArray[Any]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(x, F(x)) of the right-continuous ECDF, starting at (min, 0), at most MAX_POINTS steps.

    Few distinct values: one step per value (exact). Many: evenly spaced order statistics.
    """
    x = np.sort(np.asarray(values, dtype=np.float64))
    n = x.size
    if n == 0:
        return np.zeros(0), np.zeros(0)
    uniq, counts = np.unique(x, return_counts=True)
    if uniq.size <= MAX_POINTS:
        xs, fs = uniq, np.cumsum(counts) / n
    else:
        idx = np.unique(np.linspace(0, n - 1, MAX_POINTS).round().astype(np.int64))
        xs, fs = x[idx], (idx + 1) / n
    return np.concatenate(([xs[0]], xs)), np.concatenate(([0.0], fs))


def plot_ecdfs(
    path: Path,
    expert: Mapping[str, Any],
    nominal: Mapping[str, Any],
    features: Sequence[str],
    *,
    title: str = "expert vs nominal",
) -> None:
    """One panel per feature: the expert and nominal ECDFs (null rows left out); PNG at `path`.

    `expert`/`nominal` map feature names to columns with `.values` and `.present()` (see
    `iclpipe.features.conditional.Column`). String features are drawn over their sorted
    distinct values.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = max(len(features), 1)
    cols = min(3, n)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.2 * rows), squeeze=False)
    for ax in axes.ravel()[len(features) :]:
        ax.set_visible(False)
    for ax, name in zip(axes.ravel(), features, strict=False):
        e = expert[name].values[expert[name].present()]
        m = nominal[name].values[nominal[name].present()]
        if e.dtype.kind not in "fiub" or m.dtype.kind not in "fiub":
            # Strings: plot over the rank of each value among all distinct values.
            levels = np.unique(np.concatenate((e.astype(str), m.astype(str))))
            e = np.searchsorted(levels, e.astype(str))
            m = np.searchsorted(levels, m.astype(str))
        for vals, label, color in ((e, "expert", "tab:blue"), (m, "nominal", "tab:orange")):
            x, f = ecdf_points(vals)
            if x.size:
                ax.step(x, f, where="post", label=f"{label} (n={vals.size})", color=color, lw=1.2)
        ax.set_title(name, fontsize=10)
        ax.set_ylim(0.0, 1.02)
        ax.set_ylabel("ECDF")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="lower right")
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
