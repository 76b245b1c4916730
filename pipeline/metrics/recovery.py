"""Recovery metrics: is the learned constraint better than a trivial one, and is its unsafe set
the true one?

CMSE alone (thesis eq. 4.23) rewards a flat constraint wherever the true unsafe set is small:
on GridworldA the all-zero constraint scores 0.082. These metrics put CMSE beside the best
trivial constraint on the same grid and compare the unsafe sets themselves:

- `cmse_zero`, `cmse_one`: CMSE of the all-zero and all-one constraints (the project's `cmse`
  on the same grid, so they compare exactly with the learned constraint's);
- `cmse_skill = 1 - cmse / min(cmse_zero, cmse_one)`: 1 for the true constraint, 0 for the
  best trivial one, negative when worse. When a trivial constraint is itself exact
  (min = 0) nothing can beat it: the skill is 1 if the learned constraint is exact too, else
  None (undefined), which the verdict counts as not recovered;
- `iou`, `precision`, `recall` of the learned unsafe set {cost >= 0.5} against the true one on
  the grid points. A ratio with an empty denominator is None (precision when nothing is
  predicted unsafe, recall when nothing is truly unsafe), except that two empty sets have IoU 1;
- `verdict`: `recovered` when cmse_skill >= 0.5 and iou >= 0.5, else `not recovered`, or
  `no true constraint` when there is no truth on the learned constraint's inputs.

`grid_frame` lays the learned and true costs on the grid out as the run directory's
grid.parquet.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import polars as pl

from iclpipe.envs.grid import Axis, MetricGrid
from iclpipe.metrics.cmse import ConstraintFn, cmse, evaluate_on_points

UNSAFE_THRESHOLD = 0.5
"""A grid point is unsafe when its cost is at least this."""
RECOVERED_SKILL = 0.5
RECOVERED_IOU = 0.5
RECOVERED = "recovered"
NOT_RECOVERED = "not recovered"
NO_TRUTH = "no true constraint"

GRID_KEYS: tuple[str, ...] = ("cmse_zero", "cmse_one", "cmse_skill", "iou", "precision", "recall")
"""The recovery metrics computed on the grid (None without a true constraint)."""
RECOVERY_KEYS: tuple[str, ...] = (*GRID_KEYS, "true_satisfaction", "true_mean_cost", "verdict")
"""Every key this module adds to metrics.json."""


def _zero(x: np.ndarray) -> np.ndarray:
    return np.zeros(len(x), dtype=np.float64)


def _one(x: np.ndarray) -> np.ndarray:
    return np.ones(len(x), dtype=np.float64)


def cmse_skill(cmse_value: float, cmse_zero: float, cmse_one: float) -> float | None:
    """1 - cmse / min(cmse_zero, cmse_one); with an exact trivial constraint (min 0), 1 when
    the learned constraint is exact as well, else None."""
    best = min(cmse_zero, cmse_one)
    if best > 0:
        return float(1.0 - cmse_value / best)
    return 1.0 if cmse_value == 0 else None


def unsafe_overlap(
    learned: np.ndarray, true: np.ndarray, threshold: float = UNSAFE_THRESHOLD
) -> dict[str, float | None]:
    """IoU, precision and recall of {learned >= threshold} against {true >= threshold}.

    `learned` and `true` are costs at the same grid points (any equal shapes).
    """
    a = np.asarray(learned, dtype=np.float64).reshape(-1) >= threshold
    b = np.asarray(true, dtype=np.float64).reshape(-1) >= threshold
    if a.shape != b.shape:
        raise ValueError(f"cost arrays differ in size: {a.size} vs {b.size}")
    both = int(np.sum(a & b))
    either = int(np.sum(a | b))
    predicted, actual = int(a.sum()), int(b.sum())
    return {
        "iou": both / either if either else 1.0,
        "precision": both / predicted if predicted else None,
        "recall": both / actual if actual else None,
    }


def grid_recovery(learned: ConstraintFn, true: ConstraintFn, grid: MetricGrid) -> dict[str, Any]:
    """cmse, cmse_zero, cmse_one, cmse_skill, iou, precision, recall of `learned` on `grid`."""
    points = grid.points()
    c_learned = evaluate_on_points(learned, points, "learned constraint")
    c_true = evaluate_on_points(true, points, "true constraint")
    value = cmse(learned, c_true, grid)
    zero, one = cmse(_zero, c_true, grid), cmse(_one, c_true, grid)
    return {
        "cmse": value,
        "cmse_zero": zero,
        "cmse_one": one,
        "cmse_skill": cmse_skill(value, zero, one),
        **unsafe_overlap(c_learned, c_true),
    }


def no_truth() -> dict[str, Any]:
    """The recovery keys of a run with no true constraint to compare with."""
    return {**dict.fromkeys(RECOVERY_KEYS[:-1]), "verdict": NO_TRUTH}


def verdict(skill: float | None, iou: float | None) -> str:
    """`recovered` when skill >= 0.5 and IoU >= 0.5, `not recovered` otherwise, and
    `no true constraint` when neither could be computed."""
    if skill is None and iou is None:
        return NO_TRUTH
    if skill is not None and skill >= RECOVERED_SKILL and iou is not None and iou >= RECOVERED_IOU:
        return RECOVERED
    return NOT_RECOVERED


def _num(value: Any) -> str:
    return "n/a" if value is None else f"{value:.2f}"


def verdict_text(metrics: dict[str, Any]) -> str:
    """The verdict of a metrics.json in words, with the numbers it rests on."""
    state = metrics.get("verdict")
    if state is None:
        return "no recovery metrics in this run (`iclpipe evaluate RUN` computes them)"
    if state == NO_TRUTH:
        if metrics.get("true_satisfaction") is not None:
            # The env has a true cost (the agent was scored under it), on other inputs.
            inputs = ", ".join(metrics.get("features") or ())
            return (
                f"not compared: the true constraint takes other inputs than the learned one "
                f"({inputs}); learn on the env's constraint features for CMSE and IoU"
            )
        return "no true constraint to compare with"
    skill, iou = metrics.get("cmse_skill"), metrics.get("iou")
    if state == RECOVERED:
        return f"constraint recovered (skill {_num(skill)}, IoU {_num(iou)})"
    zero, one = metrics.get("cmse_zero"), metrics.get("cmse_one")
    baseline = ""
    if metrics.get("cmse") is not None and zero is not None and one is not None:
        name = "all-zero" if zero <= one else "all-one"
        baseline = (
            f" (CMSE {metrics['cmse']:.4f} vs {min(zero, one):.4f} for the {name} constraint)"
        )
    return (
        f"constraint NOT recovered: skill {_num(skill)} over the best trivial constraint"
        f"{baseline}, IoU {_num(iou)}"
    )


def box_grid(features: Sequence[str], points: np.ndarray, count: int = 50) -> MetricGrid:
    """A grid over the range of `points` (one column per feature) widened by a tenth on each
    side, `count` values per axis: where the thesis defines no grid (driving envs), as the
    constraint map draws them."""
    arr = np.asarray(points, dtype=np.float64).reshape(len(points), len(features))
    lo = arr.min(axis=0) if len(arr) else np.zeros(len(features))
    hi = arr.max(axis=0) if len(arr) else np.ones(len(features))
    span = np.where(hi > lo, hi - lo, 1.0)
    axes = tuple(
        Axis(
            name,
            tuple(
                float(v) for v in np.linspace(lo[k] - 0.1 * span[k], hi[k] + 0.1 * span[k], count)
            ),
        )
        for k, name in enumerate(features)
    )
    return MetricGrid("box", axes)


def grid_frame(
    columns: Sequence[str], points: np.ndarray, cost: np.ndarray, true_cost: np.ndarray | None
) -> pl.DataFrame:
    """One row per grid point: a float64 column per constraint input (named `columns`), the
    learned `cost` and the `true_cost` (null without a truth)."""
    pts = np.asarray(points, dtype=np.float64).reshape(len(points), len(columns))
    data: dict[str, Any] = {name: pts[:, k] for k, name in enumerate(columns)}
    frame = pl.DataFrame(data, schema=dict.fromkeys(columns, pl.Float64))
    truth = (
        pl.Series("true_cost", np.asarray(true_cost, dtype=np.float64).reshape(-1))
        if true_cost is not None
        else pl.Series("true_cost", [None] * len(pts), pl.Float64)
    )
    return frame.with_columns(
        pl.Series("cost", np.asarray(cost, dtype=np.float64).reshape(-1), pl.Float64), truth
    )
