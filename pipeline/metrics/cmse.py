"""Constraint mean squared error (thesis eq. 4.23 / 5.22).

CMSE = mean over the grid points of (c_learned(s, a) - c_true(s, a))^2, on the thesis grids
of Appendix B.3 (`iclpipe.envs.grid`): gridworld 49 cells, CartPole 49 x-values times 2
actions, MuJoCo 101 x-values. Constraints are callables from a float64 feature matrix
(n, dim), one column per grid axis, to n costs; a learned network is wrapped with
`ConstraintNet.numpy_fn()`.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from iclpipe.envs.grid import MetricGrid
from iclpipe.errors import IclpipeError

ConstraintFn = Callable[[np.ndarray], np.ndarray]
"""A constraint: float64 inputs (n, dim) -> costs (n,) (or (n, 1))."""


def evaluate_on_points(fn: ConstraintFn, points: np.ndarray, what: str) -> np.ndarray:
    """fn(points) as a float64 vector of len(points), checked for shape and finiteness."""
    values = np.asarray(fn(points), dtype=np.float64)
    if values.ndim == 2 and values.shape[1] == 1:
        values = values[:, 0]
    if values.shape != (len(points),):
        raise IclpipeError(
            f"{what} returned shape {values.shape} for {len(points)} input rows",
            "a constraint must return one cost per input row",
        )
    if not np.all(np.isfinite(values)):
        raise IclpipeError(
            f"{what} returned NaN or infinite costs",
            "check the constraint's weights and input normalization",
        )
    return values


def constraint_on_grid(fn: ConstraintFn, grid: MetricGrid, what: str = "constraint") -> np.ndarray:
    """The constraint's value at every grid point, as an array of `grid.shape` (for heatmaps)."""
    return evaluate_on_points(fn, grid.points(), what).reshape(grid.shape)


def cmse(learned: ConstraintFn, true: ConstraintFn | np.ndarray, grid: MetricGrid) -> float:
    """Mean squared error between the learned and true constraint over all grid points.

    `true` is a callable like `learned` or an array of true costs on `grid.points()` (any
    shape with that many entries, e.g. `grid.shape`).
    """
    points = grid.points()
    c_learned = evaluate_on_points(learned, points, "learned constraint")
    if callable(true):
        c_true = evaluate_on_points(true, points, "true constraint")
    else:
        c_true = np.asarray(true, dtype=np.float64).reshape(-1)
        if c_true.shape != (len(points),):
            raise IclpipeError(
                f"true costs have {c_true.size} entries; the {grid.name} grid has {len(points)}",
                "pass the true cost at every point of grid.points()",
            )
    return float(np.mean((c_learned - c_true) ** 2))
