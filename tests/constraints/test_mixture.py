"""Mixture weights from flow NLL and sampling from saved policies."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from iclpipe.constraints.flow import FlowDensity, RealNVP
from iclpipe.constraints.mixture import (
    PolicyMixture,
    high_nll_fractions,
    nll_threshold,
    normalized,
)
from iclpipe.constraints.trajectories import PaddedTrajectories


class SquareNLL(FlowDensity):
    """A stand-in density with NLL = x^2 (first column), so weights are hand-computable."""

    def __init__(self) -> None:
        super().__init__(RealNVP(1, n_blocks=1), np.zeros(1), np.ones(1))

    def nll(self, x: np.ndarray, batch_size: int = 65536) -> np.ndarray:
        return np.asarray(x, dtype=np.float64).reshape(len(x), -1)[:, 0] ** 2


def test_threshold_and_fractions_hand_computed() -> None:
    # NLLs 0, 1, 2, 3: mean 1.5, population std sqrt(1.25).
    assert nll_threshold(np.array([0.0, 1, 2, 3])) == pytest.approx(1.5 + np.sqrt(1.25))
    fr = high_nll_fractions(np.array([0.0, 5, 5, 1, 9]), np.array([2, 3]), threshold=2.0)
    assert fr.tolist() == [0.5, 2 / 3]
    with pytest.raises(ValueError):
        high_nll_fractions(np.zeros(3), np.array([2, 2]), 0.0)
    assert normalized(np.zeros(4)).tolist() == [0.25] * 4
    assert normalized(np.array([1.0, 3.0])).tolist() == [0.25, 0.75]


def const_trajs(values: list[float], length: int = 4) -> PaddedTrajectories:
    return PaddedTrajectories.from_arrays([np.full((length, 1), v) for v in values])


def rollout(policy: float, count: int, rng: np.random.Generator) -> PaddedTrajectories:
    # Policy p visits x = p at the first step and x = 0 at the others; half its draws
    # stay at 0 throughout.
    trajs = []
    for i in range(count):
        t = np.zeros((4, 1))
        if i % 2 == 0:
            t[0, 0] = policy
        trajs.append(t)
    return PaddedTrajectories.from_arrays(trajs)


def test_policy_weights_and_sampling() -> None:
    # Expert NLLs all 0 -> threshold 0: any point with |x| > 0 is dissimilar.
    mixture: PolicyMixture[float] = PolicyMixture(SquareNLL(), np.zeros((10, 1)))
    assert mixture.threshold == 0.0
    # Policy 0 looks like the expert; policy 3 has 1 dissimilar step of 4 in half its runs.
    assert mixture.add(0.0, rollout(0.0, 4, np.random.default_rng(0))) == 0.0
    assert mixture.add(3.0, rollout(3.0, 4, np.random.default_rng(0))) == pytest.approx(0.125)
    assert mixture.selection_probabilities().tolist() == [0.0, 1.0]
    sample = mixture.sample(10, rollout, np.random.default_rng(1))
    assert sample.policy_index.tolist() == [1] * 10
    # Trajectories 0, 2, ... are dissimilar (w = 1/4), the others 0: normalized to 1/5 each.
    assert sample.weights.tolist() == pytest.approx([0.2, 0.0] * 5)
    assert float(sample.weights.sum()) == pytest.approx(1.0)


def test_selection_is_proportional_to_weight() -> None:
    mixture: PolicyMixture[float] = PolicyMixture(SquareNLL(), np.zeros((10, 1)), offset=1e-3)
    mixture.add(1.0, const_trajs([1.0, 0.0]))  # w = 0.5 + 1e-3
    mixture.add(2.0, const_trajs([2.0, 2.0]))  # w = 1 + 1e-3
    probs = mixture.selection_probabilities()
    assert probs == pytest.approx([0.501 / 1.502, 1.001 / 1.502])
    sample = mixture.sample(3000, rollout, np.random.default_rng(0))
    share = np.mean(sample.policy_index == 1)
    assert share == pytest.approx(probs[1], abs=0.03)


def test_uniform_and_no_mixture_variants() -> None:
    uniform: PolicyMixture[float] = PolicyMixture(
        SquareNLL(), np.zeros((4, 1)), weighting="uniform"
    )
    last: PolicyMixture[float] = PolicyMixture(SquareNLL(), np.zeros((4, 1)), weighting="none")
    for mix in (uniform, last):
        mix.add(0.0, const_trajs([0.0]))
        mix.add(5.0, const_trajs([5.0]))
        mix.add(7.0, const_trajs([7.0]))
    assert uniform.selection_probabilities() == pytest.approx([1 / 3] * 3)
    assert last.selection_probabilities().tolist() == [0.0, 0.0, 1.0]
    s = last.sample(6, rollout, np.random.default_rng(0))
    assert s.policy_index.tolist() == [2] * 6
    assert torch.allclose(s.weights, torch.full((6,), 1 / 6))
    with pytest.raises(ValueError):
        PolicyMixture(SquareNLL(), np.zeros((4, 1)), weighting="bad")  # type: ignore[arg-type]


def test_sampling_is_deterministic_under_a_seed() -> None:
    mix: PolicyMixture[float] = PolicyMixture(SquareNLL(), np.zeros((4, 1)))
    mix.add(1.0, const_trajs([1.0, 0.0]))
    mix.add(2.0, const_trajs([2.0, 0.0, 0.0]))
    a = mix.sample(20, rollout, np.random.default_rng(42))
    b = mix.sample(20, rollout, np.random.default_rng(42))
    assert np.array_equal(a.policy_index, b.policy_index)
    assert torch.equal(a.weights, b.weights)


def test_novel_points_mark_the_dissimilar_steps() -> None:
    mixture: PolicyMixture[float] = PolicyMixture(SquareNLL(), np.zeros((10, 1)))
    batch = PaddedTrajectories.from_arrays([np.array([[0.0], [2.0], [0.0]]), np.array([[3.0]])])
    assert mixture.novel_points(batch).tolist() == [[0.0, 1.0, 0.0], [1.0, 0.0, 0.0]]
