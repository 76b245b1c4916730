"""Padded trajectories and batched discounted costs agree with the numpy metric path."""

from __future__ import annotations

import numpy as np
import torch

from iclpipe.constraints.network import ConstraintNet
from iclpipe.constraints.trajectories import PaddedTrajectories, discounted_costs
from iclpipe.metrics.satisfaction import trajectory_costs


def test_padding_mask_and_points() -> None:
    trajs = [np.array([[0.0, 1], [2, 3]]), np.array([[4.0, 5]]), np.array([[6.0, 7]] * 3)]
    batch = PaddedTrajectories.from_arrays(trajs)
    assert batch.inputs.shape == (3, 3, 2) and batch.lengths.tolist() == [2, 1, 3]
    assert batch.mask().sum() == 6
    assert np.array_equal(batch.points(), np.concatenate(trajs))
    sub = batch.select([1])
    assert sub.inputs.shape == (1, 1, 2)
    both = PaddedTrajectories.concat([sub, batch])
    assert both.lengths.tolist() == [1, 2, 1, 3]
    assert [t.tolist() for t in both.to_arrays()[1:]] == [t.tolist() for t in trajs]


def test_discounted_costs_match_metrics() -> None:
    rng = np.random.default_rng(0)
    trajs = [rng.normal(size=(n, 2)) for n in (5, 1, 9, 3)]
    net = ConstraintNet(2, generator=torch.Generator().manual_seed(0))
    batch = PaddedTrajectories.from_arrays(trajs)
    got = discounted_costs(net, batch, gamma=0.9).detach().double().numpy()
    expected = trajectory_costs(net.numpy_fn(), trajs, gamma=0.9)
    np.testing.assert_allclose(got, expected, rtol=1e-5)
    weights = batch.discount_weights(0.5)
    assert weights[1].tolist() == [1.0] + [0.0] * 8
