"""The ECDF figure of the top-ranked features."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from iclpipe.features.conditional import Column
from iclpipe.report.ecdf import MAX_POINTS, ecdf_points, plot_ecdfs


def test_ecdf_points_exact_steps_and_thinning() -> None:
    x, f = ecdf_points(np.array([2.0, 1.0, 2.0, 3.0]))
    assert x.tolist() == [1.0, 1.0, 2.0, 3.0]
    assert f.tolist() == [0.0, 0.25, 0.75, 1.0]
    big = np.random.default_rng(0).normal(size=50_000)
    x, f = ecdf_points(big)
    assert x.size <= MAX_POINTS + 1 and f[-1] == 1.0 and np.all(np.diff(f) >= 0)
    assert ecdf_points(np.zeros(0))[0].size == 0


def test_plot_writes_a_png_with_nulls_and_strings(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    null = np.zeros(200, dtype=bool)
    null[:20] = True
    expert = {
        "x": Column(rng.normal(size=200), null),
        "s": Column(np.array(["a", "b"] * 100, dtype=object)),
    }
    nominal = {
        "x": Column(rng.normal(1, 1, 150)),
        "s": Column(np.array(["b", "c", "c"] * 50, dtype=object)),
    }
    out = tmp_path / "ecdf.png"
    plot_ecdfs(out, expert, nominal, ["x", "s"], title="t")
    assert out.read_bytes()[:4] == b"\x89PNG"
