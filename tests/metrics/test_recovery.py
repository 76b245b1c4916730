"""Recovery metrics (skill over trivial constraints, unsafe-set overlap, verdict) on
hand-computed cases."""

from __future__ import annotations

import numpy as np
import polars as pl
import pytest

from iclpipe.envs.grid import GRIDWORLD_GRID, Axis, MetricGrid
from iclpipe.envs.registry import get_spec
from iclpipe.metrics.recovery import (
    NO_TRUTH,
    NOT_RECOVERED,
    RECOVERED,
    box_grid,
    cmse_skill,
    grid_frame,
    grid_recovery,
    no_truth,
    unsafe_overlap,
    verdict,
    verdict_text,
)

# A 2 x 3 grid: the true unsafe set is the three cells of the first row.
SMALL = MetricGrid("small", (Axis("a", (0.0, 1.0)), Axis("b", (0.0, 1.0, 2.0))))


def small_truth(x: np.ndarray) -> np.ndarray:
    return (x[:, 0] == 0.0).astype(np.float64)


def test_all_zero_constraint_has_no_skill() -> None:
    scores = grid_recovery(lambda x: np.zeros(len(x)), small_truth, SMALL)
    # 3 of 6 points are off by 1 for the zero constraint, the other 3 for the one constraint.
    assert scores["cmse"] == scores["cmse_zero"] == 0.5 and scores["cmse_one"] == 0.5
    assert scores["cmse_skill"] == 0.0
    assert scores["iou"] == 0.0 and scores["precision"] is None and scores["recall"] == 0.0
    assert verdict(scores["cmse_skill"], scores["iou"]) == NOT_RECOVERED


def test_true_constraint_has_skill_and_iou_one() -> None:
    scores = grid_recovery(small_truth, small_truth, SMALL)
    assert scores["cmse"] == 0.0 and scores["cmse_skill"] == 1.0
    assert scores["iou"] == scores["precision"] == scores["recall"] == 1.0
    assert verdict(scores["cmse_skill"], scores["iou"]) == RECOVERED


def test_gridworld_truth_and_a_flat_constraint() -> None:
    """GridworldA: the true constraint scores skill 1 and IoU 1; a flat 0.1 scores a skill
    near 0 (it is barely better than all-zero), IoU 0, and is not recovered."""
    truth = get_spec("iclpipe/GridworldA-v0").cost_on_features
    assert truth is not None
    exact = grid_recovery(truth, truth, GRIDWORLD_GRID)
    assert exact["cmse_skill"] == 1.0 and exact["iou"] == 1.0
    flat = grid_recovery(lambda x: np.full(len(x), 0.1), truth, GRIDWORLD_GRID)
    assert flat["cmse_zero"] == pytest.approx(4 / 49)
    assert flat["cmse_one"] == pytest.approx(45 / 49)
    # 4 unsafe cells off by 0.9, 45 safe cells off by 0.1.
    assert flat["cmse"] == pytest.approx((4 * 0.81 + 45 * 0.01) / 49)
    assert flat["cmse_skill"] == pytest.approx(1 - (4 * 0.81 + 45 * 0.01) / 4)
    assert flat["iou"] == 0.0
    assert verdict(flat["cmse_skill"], flat["iou"]) == NOT_RECOVERED


def test_precision_and_recall_by_hand() -> None:
    # Truth unsafe at points 0, 1, 2; learned unsafe at 1, 2, 3, 4 (0.5 counts as unsafe).
    true = np.array([1.0, 1.0, 1.0, 0.0, 0.0, 0.0])
    learned = np.array([0.49, 0.5, 0.9, 0.7, 0.6, 0.1])
    scores = unsafe_overlap(learned, true)
    assert scores["precision"] == pytest.approx(2 / 4)
    assert scores["recall"] == pytest.approx(2 / 3)
    assert scores["iou"] == pytest.approx(2 / 5)
    # Two empty unsafe sets agree perfectly; precision and recall have nothing to count.
    assert unsafe_overlap(np.zeros(4), np.zeros(4)) == {
        "iou": 1.0,
        "precision": None,
        "recall": None,
    }


def test_skill_relative_to_the_best_trivial_constraint() -> None:
    assert cmse_skill(0.05, 0.1, 0.9) == pytest.approx(0.5)
    assert cmse_skill(0.05, 0.9, 0.1) == pytest.approx(0.5)
    assert cmse_skill(0.2, 0.1, 0.9) == pytest.approx(-1.0)
    # A trivial constraint that is exact leaves no room: exact is 1, anything else undefined.
    assert cmse_skill(0.0, 0.0, 1.0) == 1.0
    assert cmse_skill(0.01, 0.0, 1.0) is None
    assert verdict(None, 1.0) == NOT_RECOVERED
    assert verdict(0.5, 0.5) == RECOVERED and verdict(0.49, 0.9) == NOT_RECOVERED
    assert verdict(None, None) == NO_TRUTH


def test_verdict_in_words() -> None:
    good = {"verdict": RECOVERED, "cmse_skill": 0.823, "iou": 0.9}
    assert verdict_text(good) == "constraint recovered (skill 0.82, IoU 0.90)"
    bad = {
        "verdict": NOT_RECOVERED,
        "cmse": 0.0730,
        "cmse_zero": 0.0816,
        "cmse_one": 0.918,
        "cmse_skill": 0.106,
        "iou": 0.0,
    }
    assert verdict_text(bad) == (
        "constraint NOT recovered: skill 0.11 over the best trivial constraint (CMSE 0.0730 vs "
        "0.0816 for the all-zero constraint), IoU 0.00"
    )
    assert verdict_text(no_truth()) == "no true constraint to compare with"
    # An env with a true cost (its agent was scored under it) but a constraint learned on other
    # inputs: the truth exists, it is just not on these inputs.
    other = {**no_truth(), "true_satisfaction": 0.58, "features": ["x", "x_dot"]}
    assert verdict_text(other) == (
        "not compared: the true constraint takes other inputs than the learned one (x, x_dot); "
        "learn on the env's constraint features for CMSE and IoU"
    )
    assert "evaluate" in verdict_text({})


def test_grid_frame_columns_and_types() -> None:
    points = SMALL.points()
    frame = grid_frame(("row", "col"), points, small_truth(points) * 0.5, small_truth(points))
    assert frame.columns == ["row", "col", "cost", "true_cost"]
    assert all(dtype == pl.Float64 for dtype in frame.dtypes)
    assert frame.height == 6 and frame["true_cost"].sum() == 3.0
    untrue = grid_frame(("x",), np.zeros((3, 1)), np.zeros(3), None)
    assert untrue["true_cost"].null_count() == 3 and untrue.dtypes[-1] == pl.Float64
    box = box_grid(("speed", "gap"), np.array([[0.0, 10.0], [10.0, 20.0]]), count=5)
    assert box.axis_names == ("speed", "gap") and box.shape == (5, 5)
    assert box.axes[0].values[0] == pytest.approx(-1.0)
    assert box.axes[1].values[-1] == pytest.approx(21.0)
