"""Metric grids (thesis Appendix B.3) and CMSE against hand-computed cases."""

from __future__ import annotations

import numpy as np
import pytest

from iclpipe.envs.grid import (
    CARTPOLE_GRID,
    GRIDWORLD_GRID,
    MUJOCO_GRID,
    Axis,
    family_grid,
    get_grid,
)
from iclpipe.envs.registry import get_spec
from iclpipe.errors import IclpipeError
from iclpipe.metrics.cmse import cmse, constraint_on_grid


def test_grid_sizes_match_the_thesis() -> None:
    assert GRIDWORLD_GRID.points().shape == (49, 2)
    assert CARTPOLE_GRID.points().shape == (98, 2)
    assert MUJOCO_GRID.points().shape == (101, 1)
    x = np.asarray(CARTPOLE_GRID.axes[0].values)
    assert x[0] == -2.4 and x[-1] == 2.4 and 0.0 in x and 0.2 in x
    assert MUJOCO_GRID.axes[0].values[50] == 0.0
    assert get_grid("cartpole") is CARTPOLE_GRID
    with pytest.raises(IclpipeError):
        get_grid("nope")


def test_each_env_family_scores_on_its_thesis_grid() -> None:
    assert family_grid(get_spec("iclpipe/GridworldB-v0").family) is GRIDWORLD_GRID
    assert family_grid(get_spec("iclpipe/CartPoleMid-v0").family) is CARTPOLE_GRID
    assert family_grid(get_spec("iclpipe/HalfCheetahConstrainedIPCL-v0").family) is MUJOCO_GRID
    # The driving envs have no true constraint, hence no thesis grid.
    assert family_grid(get_spec("iclpipe/HighwayCarFollowing-v0").family) is None


def test_nearest_bins_round_and_clip() -> None:
    axis = CARTPOLE_GRID.axes[0]
    idx = axis.nearest(np.array([-3.0, -2.4, -2.36, 0.04, 0.06, 2.44, 9.0]))
    assert idx.tolist() == [0, 0, 0, 24, 25, 48, 48]
    single = Axis("a", (1.0,))
    assert single.nearest(np.array([-5.0, 7.0])).tolist() == [0, 0]


def test_accrual_counts_visits() -> None:
    pts = np.array([[0, 0], [0, 0], [6, 6], [3.4, 2.6]])
    acc = GRIDWORLD_GRID.accrual(pts)
    assert acc.sum() == 4 and acc[0, 0] == 2 and acc[6, 6] == 1 and acc[3, 3] == 1


def gridworld_a_true(x: np.ndarray) -> np.ndarray:
    return ((x[:, 0] == 3) & (x[:, 1] <= 3)).astype(np.float64)


def test_cmse_gridworld_hand_computed() -> None:
    zero = cmse(lambda x: np.zeros(len(x)), gridworld_a_true, GRIDWORLD_GRID)
    assert zero == pytest.approx(4 / 49)
    half = cmse(lambda x: np.full(len(x), 0.5), gridworld_a_true, GRIDWORLD_GRID)
    assert half == pytest.approx(0.25)
    assert cmse(gridworld_a_true, gridworld_a_true, GRIDWORLD_GRID) == 0.0


def test_cmse_cartpole_mr_and_mid_hand_computed() -> None:
    def mr_true(x: np.ndarray) -> np.ndarray:
        return (x[:, 0] <= 0.2).astype(np.float64)

    # x in {-2.4..0.2}: 27 values, times 2 actions, out of 98 points.
    assert cmse(lambda x: np.zeros(len(x)), mr_true, CARTPOLE_GRID) == pytest.approx(54 / 98)

    def mid_true(x: np.ndarray) -> np.ndarray:
        return (((x[:, 0] > 1) & (x[:, 1] == 1)) | ((x[:, 0] < -1) & (x[:, 1] == 0))).astype(float)

    # x > 1: 1.1..2.4 = 14 values for a=1; x < -1: 14 values for a=0.
    assert cmse(lambda x: np.zeros(len(x)), mid_true, CARTPOLE_GRID) == pytest.approx(28 / 98)


def test_cmse_accepts_true_cost_array_and_checks_shapes() -> None:
    true = np.zeros(GRIDWORLD_GRID.shape)
    true[3, :4] = 1.0
    assert cmse(gridworld_a_true, true, GRIDWORLD_GRID) == 0.0
    with pytest.raises(IclpipeError, match="49"):
        cmse(gridworld_a_true, np.zeros(48), GRIDWORLD_GRID)
    with pytest.raises(IclpipeError, match="shape"):
        cmse(lambda x: np.zeros((len(x), 2)), gridworld_a_true, GRIDWORLD_GRID)
    with pytest.raises(IclpipeError, match="NaN"):
        cmse(lambda x: np.full(len(x), np.nan), gridworld_a_true, GRIDWORLD_GRID)


def test_constraint_on_grid_layout_is_row_major() -> None:
    heat = constraint_on_grid(gridworld_a_true, GRIDWORLD_GRID)
    assert heat.shape == (7, 7)
    assert heat[3, :4].tolist() == [1, 1, 1, 1] and heat.sum() == 4
    mujoco = constraint_on_grid(lambda x: (x[:, 0] <= -1).astype(float), MUJOCO_GRID)
    assert mujoco.sum() == 41  # -5.0 .. -1.0
