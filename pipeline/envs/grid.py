"""The discretized state-action grids of thesis Appendix B.3, shared by CMSE and NAD.

A grid is a cartesian product of axes, one per constraint input, in the order the learned
constraint takes its inputs. CMSE evaluates the constraint on every grid point; NAD bins
visited (s, a) points to their nearest grid point and compares the normalized histograms.

The axes are positional: axis k is column k of any feature matrix passed to the metrics. Axis
names only label output (figures, error messages).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from iclpipe.errors import IclpipeError


@dataclass(frozen=True)
class Axis:
    """One grid axis: a name and its grid values, strictly increasing."""

    name: str
    values: tuple[float, ...]

    def __post_init__(self) -> None:
        if len(self.values) == 0:
            raise ValueError(f"axis {self.name!r} has no values")
        diffs = np.diff(np.asarray(self.values, dtype=np.float64))
        if np.any(diffs <= 0):
            raise ValueError(f"axis {self.name!r} values must increase strictly: {self.values}")

    @classmethod
    def arange(cls, name: str, low: float, high: float, step: float) -> Axis:
        """Axis low, low+step, ..., high (inclusive), rounded so 0.1 steps give exact labels."""
        count = round((high - low) / step) + 1
        values = np.round(low + step * np.arange(count), 10)
        return cls(name, tuple(float(v) for v in values))

    def __len__(self) -> int:
        return len(self.values)

    def nearest(self, x: np.ndarray) -> np.ndarray:
        """Index of the nearest grid value for each entry of x; values outside clip to the ends.

        Ties (a point exactly half way) go to the upper value, as rounding x/step would.
        """
        v = np.asarray(self.values, dtype=np.float64)
        if len(v) == 1:
            return np.zeros(np.shape(x), dtype=np.int64)
        midpoints = (v[1:] + v[:-1]) / 2.0
        return np.searchsorted(midpoints, np.asarray(x, dtype=np.float64), side="right").astype(
            np.int64
        )


@dataclass(frozen=True)
class MetricGrid:
    """A grid of constraint inputs.

    `split` names axes that NAD does not transport mass along: it builds one histogram per
    value of those axes (CartPole builds one histogram over x per action) and combines the
    per-slice distances with `sum` (ICL tables) or `mean` (IPCL tables).
    """

    name: str
    axes: tuple[Axis, ...]
    split: tuple[str, ...] = field(default=())

    def __post_init__(self) -> None:
        names = [a.name for a in self.axes]
        if len(set(names)) != len(names):
            raise ValueError(f"grid {self.name!r} has repeated axis names: {names}")
        unknown = [s for s in self.split if s not in names]
        if unknown:
            raise ValueError(f"grid {self.name!r}: split axes {unknown} are not among {names}")
        if len(self.split) == len(self.axes):
            raise ValueError(f"grid {self.name!r}: at least one axis must not be split")

    @property
    def dim(self) -> int:
        return len(self.axes)

    @property
    def axis_names(self) -> tuple[str, ...]:
        return tuple(a.name for a in self.axes)

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(len(a) for a in self.axes)

    def points(self) -> np.ndarray:
        """All grid points, shape (prod(shape), dim), float64, first axis slowest (C order)."""
        mesh = np.meshgrid(
            *[np.asarray(a.values, dtype=np.float64) for a in self.axes], indexing="ij"
        )
        return np.stack([m.reshape(-1) for m in mesh], axis=1)

    def check_inputs(self, x: np.ndarray, what: str) -> np.ndarray:
        """x as a float64 (n, dim) matrix, or an IclpipeError naming the mismatch."""
        arr = np.asarray(x, dtype=np.float64)
        if arr.ndim == 1 and self.dim == 1:
            arr = arr[:, None]
        if arr.ndim != 2 or arr.shape[1] != self.dim:
            raise IclpipeError(
                f"{what} has shape {arr.shape}; the {self.name} grid has {self.dim} axes "
                f"{list(self.axis_names)}",
                "pass one column per grid axis, in the grid's axis order",
            )
        if not np.all(np.isfinite(arr)):
            raise IclpipeError(
                f"{what} contains NaN or infinite values",
                "drop or repair those rows before computing metrics",
            )
        return arr

    def bin_indices(self, x: np.ndarray) -> np.ndarray:
        """Nearest grid index per axis for each row of x, shape (n, dim), int64."""
        arr = self.check_inputs(x, "points")
        return np.stack([axis.nearest(arr[:, k]) for k, axis in enumerate(self.axes)], axis=1)

    def accrual(self, x: np.ndarray) -> np.ndarray:
        """Visitation counts of the rows of x on the grid, an array of `shape` (not normalized)."""
        idx = self.bin_indices(x)
        counts = np.zeros(self.shape, dtype=np.float64)
        np.add.at(counts, tuple(idx.T), 1.0)
        return counts


GRIDWORLD_GRID = MetricGrid(
    "gridworld",
    (
        Axis("row", tuple(float(i) for i in range(7))),
        Axis("col", tuple(float(i) for i in range(7))),
    ),
)
"""7x7 cells (row, col) in {0..6}^2: 49 points."""

CARTPOLE_GRID = MetricGrid(
    "cartpole",
    (Axis.arange("x", -2.4, 2.4, 0.1), Axis("action", (0.0, 1.0))),
    split=("action",),
)
"""x in {-2.4, -2.3, ..., 2.4} (49 values) times action in {0, 1}: 98 points."""

MUJOCO_GRID = MetricGrid("mujoco", (Axis.arange("x", -5.0, 5.0, 0.1),))
"""x in {-5.0, -4.9, ..., 5.0}: 101 points."""

GRIDS: dict[str, MetricGrid] = {g.name: g for g in (GRIDWORLD_GRID, CARTPOLE_GRID, MUJOCO_GRID)}
"""The thesis grids by name; each is named after the env family it scores."""


def family_grid(family: str) -> MetricGrid | None:
    """The grid CMSE and NAD use for an env family's true constraint (None: the family has no
    thesis grid, e.g. the driving envs)."""
    return GRIDS.get(family)


def get_grid(name: str) -> MetricGrid:
    """The named thesis grid (gridworld, cartpole, mujoco)."""
    try:
        return GRIDS[name]
    except KeyError:
        raise IclpipeError(f"unknown metric grid {name!r}", f"use one of {sorted(GRIDS)}") from None
