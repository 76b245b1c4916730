"""The count density of integer-valued expert points, hand-computed."""

from __future__ import annotations

import numpy as np
import pytest

from iclpipe.constraints.density import CountDensity


def test_smoothed_frequencies_hand_computed() -> None:
    # Cells (0,0) x3, (0,1) x1 on the 1 x 2 lattice: p = (n + 1) / (4 + 2).
    d = CountDensity(np.array([[0, 0], [0, 0], [0, 0], [0, 1]]))
    assert d.nll(np.array([[0, 0], [0, 1]])) == pytest.approx(-np.log([4 / 6, 2 / 6]))
    # Outside the expert's box: a never-visited cell, alpha / (N + alpha K).
    assert d.nll(np.array([[1, 0], [0, -1]])) == pytest.approx(-np.log([1 / 6, 1 / 6]))
    assert d.losses == (pytest.approx(-(3 * np.log(4 / 6) + np.log(2 / 6)) / 4),)


def test_never_visited_cell_between_dense_ones_is_least_likely() -> None:
    # A 3 x 3 ring around an empty centre: the centre gets the highest NLL.
    ring = [(r, c) for r in range(3) for c in range(3) if (r, c) != (1, 1)]
    d = CountDensity(np.array(ring * 5, dtype=np.float64), alpha=0.5)
    grid = np.array([(r, c) for r in range(3) for c in range(3)])
    nll = d.nll(grid)
    assert int(np.argmax(nll)) == 4
    assert nll[4] == pytest.approx(-np.log(0.5 / (40 + 0.5 * 9)))
    assert np.allclose(np.delete(nll, 4), -np.log(5.5 / 44.5))


def test_refuses_non_integer_points() -> None:
    with pytest.raises(ValueError, match="integer"):
        CountDensity(np.array([[0.5, 1.0]]))
    with pytest.raises(ValueError, match="integer"):
        CountDensity(np.array([[np.nan, 1.0]]))
    with pytest.raises(ValueError, match="inputs"):
        CountDensity(np.array([[0, 1]])).nll(np.array([[0, 1, 2]]))
