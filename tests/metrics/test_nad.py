"""NAD: hand-computed cases, and agreement with POT on the full grid and scipy in 1-D."""

from __future__ import annotations

import numpy as np
import ot
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import wasserstein_distance

from iclpipe.envs.grid import CARTPOLE_GRID, GRIDWORLD_GRID, MUJOCO_GRID
from iclpipe.metrics.nad import emd_cityblock, nad, nad_from_accruals


def test_2d_hand_computed_assignment() -> None:
    # Expert: half at (0,0), half at (0,2). Agent: half at (0,1), half at (1,2).
    # Plan (0,0)->(0,1) and (0,2)->(1,2) costs 0.5*1 + 0.5*1 = 1; the crossed plan costs
    # 0.5*3 + 0.5*1 = 2, so the EMD is 1.
    expert = np.array([[0, 0], [0, 2]])
    agent = np.array([[0, 1], [1, 2]])
    assert nad(expert, agent, GRIDWORLD_GRID) == pytest.approx(1.0)
    # Corners: all mass moves 6 + 6 cells.
    assert nad(np.array([[0, 0]]), np.array([[6, 6]]), GRIDWORLD_GRID) == pytest.approx(12.0)
    # Unequal sample sizes are normalized: 3 visits at (2,2) vs 1 at (2,5) -> distance 3.
    assert nad(np.array([[2, 2]] * 3), np.array([[2, 5]]), GRIDWORLD_GRID) == pytest.approx(3.0)
    # Split mass: expert 3/4 at (0,0), 1/4 at (4,0); agent all at (1,0): 0.75*1 + 0.25*3 = 1.5.
    expert = np.array([[0, 0], [0, 0], [0, 0], [4, 0]])
    assert nad(expert, np.array([[1, 0]]), GRIDWORLD_GRID) == pytest.approx(1.5)


def full_grid_pot(a: np.ndarray, b: np.ndarray) -> float:
    coords = np.stack(np.unravel_index(np.arange(a.size), a.shape), axis=1).astype(float)
    cost = ot.dist(coords, coords, metric="cityblock")
    return float(ot.emd2(a.reshape(-1) / a.sum(), b.reshape(-1) / b.sum(), cost))


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), sparsity=st.floats(0.0, 0.9))
def test_2d_matches_pot_on_the_full_grid(seed: int, sparsity: float) -> None:
    rng = np.random.default_rng(seed)
    a = rng.integers(0, 5, size=(7, 7)) * (rng.random((7, 7)) > sparsity)
    b = rng.integers(0, 5, size=(7, 7)) * (rng.random((7, 7)) > sparsity)
    a[0, 0] += 1
    b[6, 3] += 1
    got = nad_from_accruals(a.astype(float), b.astype(float), GRIDWORLD_GRID)
    assert got == pytest.approx(full_grid_pot(a.astype(float), b.astype(float)), abs=1e-9)
    assert got == pytest.approx(emd_cityblock(b.astype(float), a.astype(float)), abs=1e-9)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_1d_matches_scipy_and_pot(seed: int) -> None:
    rng = np.random.default_rng(seed)
    expert = rng.normal(-1.0, 1.5, size=(200, 1))
    agent = rng.normal(0.5, 2.0, size=(150, 1))
    got = nad(expert, agent, MUJOCO_GRID)
    ia, ib = MUJOCO_GRID.bin_indices(expert)[:, 0], MUJOCO_GRID.bin_indices(agent)[:, 0]
    assert got == pytest.approx(wasserstein_distance(ia, ib), abs=1e-9)
    ha = np.bincount(ia, minlength=101).astype(float)
    hb = np.bincount(ib, minlength=101).astype(float)
    pos = np.arange(101, dtype=float)[:, None]
    pot = ot.emd2(ha / ha.sum(), hb / hb.sum(), ot.dist(pos, pos, metric="cityblock"))
    assert got == pytest.approx(float(pot), abs=1e-9)


def test_cartpole_per_action_sum_and_mean() -> None:
    # Action 0: expert at x=0, agent at x=0.5 -> 5 cells. Action 1: expert at x=-1 (cell 14)
    # and x=1 (cell 34) half each, agent all at x=1 -> 0.5 * 20 = 10.
    expert = np.array([[0.0, 0], [-1.0, 1], [1.0, 1]])
    agent = np.array([[0.5, 0], [1.0, 1], [1.02, 1]])
    assert nad(expert, agent, CARTPOLE_GRID, "sum") == pytest.approx(15.0)
    assert nad(expert, agent, CARTPOLE_GRID, "mean") == pytest.approx(7.5)
    with pytest.raises(ValueError):
        nad(expert, agent, CARTPOLE_GRID, "max")  # type: ignore[arg-type]


def test_empty_slices() -> None:
    # Neither visits action 1: that slice contributes 0.
    assert nad(np.array([[0.0, 0]]), np.array([[0.0, 0]]), CARTPOLE_GRID) == 0.0
    # Only the expert visits action 1: that slice scores the diameter, 48 cells.
    got = nad(np.array([[0.0, 0], [0.0, 1]]), np.array([[0.0, 0]]), CARTPOLE_GRID)
    assert got == pytest.approx(48.0)


def test_identical_accruals_are_zero() -> None:
    rng = np.random.default_rng(0)
    pts = rng.integers(0, 7, size=(100, 2)).astype(float)
    assert nad(pts, pts[::-1], GRIDWORLD_GRID) == pytest.approx(0.0, abs=1e-12)


def test_nad_on_grid_inputs_picks_the_grid_columns() -> None:
    from iclpipe.metrics.nad import nad_on_grid_inputs

    # Points over (action, row, col); the grid's inputs are (row, col).
    expert = np.array([[5.0, 0.0, 0.0], [1.0, 0.0, 1.0]])
    agent = np.array([[2.0, 0.0, 1.0], [7.0, 0.0, 1.0]])
    got = nad_on_grid_inputs(
        expert, agent, ("action", "row", "col"), ("row", "col"), GRIDWORLD_GRID
    )
    # Half the mass moves one cell: 0.5, as nad on the (row, col) columns alone.
    assert got == pytest.approx(0.5)
    assert got == nad(expert[:, 1:], agent[:, 1:], GRIDWORLD_GRID)
    assert (
        nad_on_grid_inputs(expert, agent, ("action", "row"), ("row", "col"), GRIDWORLD_GRID) is None
    )
    assert nad_on_grid_inputs(expert, agent, ("action", "row", "col"), ("row", "col"), None) is None
