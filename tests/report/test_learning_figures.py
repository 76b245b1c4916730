from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

from iclpipe.report.learning import (
    accrual_comparison,
    constraint_heatmap,
    cost_histogram,
    history_plot,
    outline_segments,
)


def _is_png(path: Path) -> tuple[int, int]:
    with Image.open(path) as img:
        assert img.format == "PNG"
        return img.size


def test_figures_are_written(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    values = rng.random((7, 7))
    edges = np.arange(8) - 0.5
    accrual = rng.random((7, 7))
    accrual /= accrual.sum()
    w, h = _is_png(
        constraint_heatmap(
            tmp_path / "c.png",
            values,
            edges,
            edges,
            x_label="x",
            y_label="y",
            title="t",
            accrual=accrual,
            true_values=values > 0.5,
            true_unsafe=values > 0.5,
        )
    )
    assert w > h  # two panels side by side
    _is_png(accrual_comparison(tmp_path / "a2.png", accrual, accrual[::-1]))
    _is_png(
        accrual_comparison(
            tmp_path / "a1.png", accrual[0], accrual[1], labels=list(np.linspace(-2.4, 2.4, 7))
        )
    )
    _is_png(
        cost_histogram(
            tmp_path / "h.png", {"agent": rng.random(50), "expert": rng.random(50)}, beta=0.5
        )
    )
    _is_png(
        history_plot(
            tmp_path / "hist.png",
            [{"cmse": 0.3, "nad": 1.0}, {"cmse": 0.1, "nad": None}],
            title="GridworldA",
        )
    )


def test_outline_of_the_true_unsafe_set_follows_cell_borders() -> None:
    edges = np.arange(4) - 0.5  # a 3 x 3 grid of unit cells centred on 0, 1, 2
    one = np.zeros((3, 3), dtype=bool)
    one[1, 1] = True
    segments = outline_segments(one, edges, edges)
    assert sorted(segments) == sorted(
        [
            ((0.5, 0.5), (1.5, 0.5)),
            ((0.5, 1.5), (1.5, 1.5)),
            ((0.5, 0.5), (0.5, 1.5)),
            ((1.5, 0.5), (1.5, 1.5)),
        ]
    )
    # Two neighbouring cells in the grid's corner: their shared edge is not on the outline,
    # the grid's border is.
    two = np.zeros((3, 3), dtype=bool)
    two[0, 0] = two[0, 1] = True
    segments = outline_segments(two, edges, edges)
    assert len(segments) == 6 and ((0.5, -0.5), (0.5, 0.5)) not in segments
    assert ((-0.5, -0.5), (0.5, -0.5)) in segments
