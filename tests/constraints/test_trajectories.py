"""Padded trajectories and batched discounted costs agree with the numpy metric path."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from iclpipe.constraints.network import ConstraintNet
from iclpipe.constraints.trajectories import PaddedTrajectories, discounted_costs, mixture_costs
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


def test_discounted_costs_over_some_points() -> None:
    batch = PaddedTrajectories.from_arrays([np.ones((3, 1)), np.ones((2, 1))])
    points = torch.tensor([[1.0, 0.0, 1.0], [0.0, 1.0, 1.0]])
    jc = discounted_costs(lambda x: x[:, 0], batch, 0.5, points)
    # 1 + 0.25 on the first; 0.5 on the second (its third step is padding).
    assert jc.tolist() == pytest.approx([1.25, 0.5])


def test_mixture_costs_raise_only_the_novel_points_and_stop_at_the_cap() -> None:
    # A table constraint over 3 states; both trajectories share state 0 (the expert's too).
    table = torch.tensor([0.2, 0.1, 0.3], requires_grad=True)

    def constraint(x: torch.Tensor) -> torch.Tensor:
        return table[x[:, 0].long()]

    batch = PaddedTrajectories.from_arrays([np.array([[0.0], [1.0]]), np.array([[0.0], [2.0]])])
    novel = torch.tensor([[0.0, 1.0], [0.0, 1.0]])
    jc = mixture_costs(constraint, batch, 1.0, novel)
    assert jc.tolist() == pytest.approx([0.3, 0.5])  # the whole trajectories' costs
    (grad,) = torch.autograd.grad(jc.sum(), table)
    assert grad.tolist() == [0.0, 1.0, 1.0]  # nothing raises the shared state
    (grad,) = torch.autograd.grad(mixture_costs(constraint, batch, 1.0).sum(), table)
    assert grad.tolist() == [2.0, 1.0, 1.0]
    # Above the cap (0.4) the second trajectory is infeasible enough: no gradient from it.
    jc = mixture_costs(constraint, batch, 1.0, novel, cap=0.4)
    assert jc.tolist() == pytest.approx([0.3, 0.4])
    (grad,) = torch.autograd.grad(jc.sum(), table)
    assert grad.tolist() == [0.0, 1.0, 0.0]
