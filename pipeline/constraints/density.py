"""Densities of the expert's constraint inputs, scored by NLL (thesis 4.1.3, eq. 4.12-4.14).

ICL scores every (s, a) point by its negative log-likelihood under a density of the expert's
points. On continuous inputs that density is a RealNVP flow (`flow.fit_flow`). On inputs that
are all integer-valued (gridworld cells, discrete actions) the maximum-likelihood density of a
finite lattice is the table of cell frequencies, known in closed form: `CountDensity` is that
table with add-alpha smoothing, so a cell the expert never visited gets a finite, high NLL.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np


class Density(Protocol):
    """What the policy mixture needs of a density: NLLs of points, and its training curve."""

    losses: tuple[float, ...]

    def nll(self, x: np.ndarray) -> np.ndarray: ...


class CountDensity:
    """Add-alpha smoothed frequencies of the integer points over their bounding lattice.

    p(x) = (n_x + alpha) / (N + alpha K), K the number of lattice cells between the smallest
    and largest value of each dimension; a point outside that box counts as a never-visited
    cell.
    """

    def __init__(self, points: np.ndarray, alpha: float = 1.0) -> None:
        arr = _integer_points(points)
        if arr.shape[0] < 1:
            raise ValueError("need at least one point")
        if not alpha > 0:
            raise ValueError(f"alpha must be > 0, got {alpha}")
        self.low = arr.min(axis=0)
        self.shape = tuple(int(s) for s in arr.max(axis=0) - self.low + 1)
        cells = int(np.prod(self.shape))
        counts = np.bincount(self._index(arr), minlength=cells).astype(np.float64)
        total = float(arr.shape[0]) + alpha * cells
        self.table = -np.log((counts + alpha) / total)
        self.unseen = float(-np.log(alpha / total))
        self.losses: tuple[float, ...] = (float(self.table[self._index(arr)].mean()),)

    def _index(self, arr: np.ndarray) -> np.ndarray:
        return np.ravel_multi_index(tuple((arr - self.low).T), self.shape)

    def nll(self, x: np.ndarray) -> np.ndarray:
        """-log p(x) per row of x (n, dim), float64."""
        arr = _integer_points(x)
        if arr.shape[1] != len(self.shape):
            raise ValueError(f"density takes {len(self.shape)} inputs, got shape {arr.shape}")
        rel = arr - self.low
        inside = np.all((rel >= 0) & (rel < np.asarray(self.shape)), axis=1)
        out = np.full(arr.shape[0], self.unseen)
        if inside.any():
            out[inside] = self.table[np.ravel_multi_index(tuple(rel[inside].T), self.shape)]
        return out


def _integer_points(points: np.ndarray) -> np.ndarray:
    arr = np.asarray(points, dtype=np.float64)
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2:
        raise ValueError(f"points must be (n, dim), got shape {arr.shape}")
    rounded = np.rint(arr)
    if not np.all(np.isfinite(arr)) or np.any(np.abs(arr - rounded) > 1e-6):
        raise ValueError("a count density needs finite integer-valued points")
    return rounded.astype(np.int64)
