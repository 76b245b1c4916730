"""Discounted trajectory costs and satisfaction probability, hand-computed."""

from __future__ import annotations

import numpy as np
import pytest

from iclpipe.errors import IclpipeError
from iclpipe.metrics.satisfaction import (
    discounted_sum,
    satisfaction,
    satisfaction_probability,
    trajectory_costs,
)


def cost_is_x(x: np.ndarray) -> np.ndarray:
    return x[:, 0]


def test_discounted_costs_restart_per_trajectory() -> None:
    trajs = [np.array([[1.0], [1.0], [1.0]]), np.array([[2.0]]), np.array([[0.0], [4.0]])]
    jc = trajectory_costs(cost_is_x, trajs, gamma=0.5)
    assert jc.tolist() == [1.75, 2.0, 2.0]
    assert discounted_sum(np.array([1.0, 1.0, 1.0]), 0.5) == 1.75
    assert trajectory_costs(cost_is_x, trajs, gamma=1.0).tolist() == [3.0, 2.0, 4.0]
    assert trajectory_costs(cost_is_x, [], gamma=1.0).shape == (0,)


def test_satisfaction_counts_jc_at_most_beta() -> None:
    trajs = [np.array([[1.0], [1.0], [1.0]]), np.array([[2.0]]), np.array([[0.0], [4.0]])]
    # Jc with gamma 0.5: 1.75, 2, 2 -> with beta 2 all satisfy (<= is inclusive).
    assert satisfaction(cost_is_x, trajs, beta=2.0, gamma=0.5) == 1.0
    assert satisfaction(cost_is_x, trajs, beta=1.9, gamma=0.5) == pytest.approx(1 / 3)
    assert satisfaction_probability(np.array([0.0, 1.0, 2.0, 3.0]), 1.5) == 0.5
    with pytest.raises(IclpipeError):
        satisfaction_probability(np.zeros(0), 1.0)


def test_inputs_are_checked() -> None:
    with pytest.raises(IclpipeError, match="widths"):
        trajectory_costs(cost_is_x, [np.zeros((2, 1)), np.zeros((2, 2))], 1.0)
    with pytest.raises(ValueError):
        trajectory_costs(cost_is_x, [np.zeros((2, 1))], 1.5)
