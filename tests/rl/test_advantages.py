"""Returns, GAE, normalisation and explained variance against naive loops and hand values."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from iclpipe.rl.advantages import explained_variance, gae, normalize, returns_to_go


@st.composite
def episodes(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Padded episodes: (per_step, v, v_final, mask, truncated) with E episodes of lengths
    1..T, each cut by the horizon (truncated at its last step) or ended there."""
    e = draw(st.integers(1, 4))
    t_max = draw(st.integers(1, 6))
    lengths = draw(st.lists(st.integers(1, t_max), min_size=e, max_size=e))
    cut = draw(st.lists(st.booleans(), min_size=e, max_size=e))
    values = st.floats(-5.0, 5.0, allow_nan=False)
    per_step = np.array(draw(st.lists(values, min_size=e * t_max, max_size=e * t_max)))
    v = np.array(draw(st.lists(values, min_size=e * t_max, max_size=e * t_max)))
    v_final = np.array(draw(st.lists(values, min_size=e, max_size=e)))
    mask = np.arange(t_max)[None, :] < np.array(lengths)[:, None]
    truncated = np.zeros((e, t_max), dtype=bool)
    truncated[np.arange(e), np.array(lengths) - 1] = cut
    return per_step.reshape(e, t_max), v.reshape(e, t_max), v_final, mask, truncated


def naive_returns(per_step: np.ndarray, mask: np.ndarray, gamma: float) -> np.ndarray:
    out = np.zeros(mask.shape)
    for i in range(mask.shape[0]):
        length = int(mask[i].sum())
        for t in range(length):
            out[i, t] = sum(gamma ** (k - t) * per_step[i, k] for k in range(t, length))
    return out


def naive_gae(
    per_step: np.ndarray,
    v: np.ndarray,
    v_final: np.ndarray,
    mask: np.ndarray,
    truncated: np.ndarray,
    gamma: float,
    lam: float,
) -> np.ndarray:
    """Thesis eq. 2.31-2.32 term by term: A_t = sum_k (gamma lam)^(k - t) Delta_k, with
    V(s_L) = V(final obs) after a cut and 0 after an end."""
    out = np.zeros(mask.shape)
    for i in range(mask.shape[0]):
        length = int(mask[i].sum())
        after = v_final[i] if truncated[i, length - 1] else 0.0
        v_next = [*v[i, 1:length], after]
        deltas = [per_step[i, k] + gamma * v_next[k] - v[i, k] for k in range(length)]
        for t in range(length):
            out[i, t] = sum((gamma * lam) ** (k - t) * deltas[k] for k in range(t, length))
    return out


@settings(max_examples=60, deadline=None)
@given(episodes(), st.floats(0.0, 1.0))
def test_returns_to_go_match_the_naive_sums(data, gamma: float) -> None:
    per_step, _, _, mask, _ = data
    got = returns_to_go(per_step, mask, gamma)
    np.testing.assert_allclose(got, naive_returns(per_step, mask, gamma), rtol=1e-9, atol=1e-9)
    assert np.all(got[~mask] == 0.0)


@settings(max_examples=60, deadline=None)
@given(episodes(), st.floats(0.0, 1.0), st.floats(0.0, 1.0))
def test_gae_matches_the_naive_sums(data, gamma: float, lam: float) -> None:
    per_step, v, v_final, mask, truncated = data
    got = gae(per_step, v, v_final, mask, truncated, gamma, lam)
    want = naive_gae(per_step, v, v_final, mask, truncated, gamma, lam)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)
    assert np.all(got[~mask] == 0.0)


@settings(max_examples=40, deadline=None)
@given(episodes(), st.floats(0.0, 1.0))
def test_gae_one_on_ended_episodes_is_the_return_minus_v(data, gamma: float) -> None:
    per_step, v, v_final, mask, _ = data
    ended = np.zeros(mask.shape, dtype=bool)
    got = gae(per_step, v, v_final, mask, ended, gamma, 1.0)
    want = np.where(mask, returns_to_go(per_step, mask, gamma) - v, 0.0)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)


def test_gae_bootstraps_only_cut_episodes() -> None:
    # Two steps of cost 1, V = 0, V(final obs) = 2, gamma 0.5, lambda 1:
    # ended: A = [1 + 0.5, 1]; cut: A_1 = 1 + 0.5 * 2 = 2, A_0 = 1 + 0.5 * 2 = 2.
    c, v, mask = np.ones((1, 2)), np.zeros((1, 2)), np.ones((1, 2), dtype=bool)
    ended = gae(c, v, np.array([2.0]), mask, np.array([[False, False]]), 0.5, 1.0)
    assert ended.tolist() == [[1.5, 1.0]]
    cut = gae(c, v, np.array([2.0]), mask, np.array([[False, True]]), 0.5, 1.0)
    assert cut.tolist() == [[2.0, 2.0]]


def test_normalize_by_hand() -> None:
    # mean 2, unbiased std 1.
    got = normalize(torch.tensor([1.0, 2.0, 3.0]))
    assert torch.allclose(got, torch.tensor([-1.0, 0.0, 1.0]))
    assert normalize(torch.tensor([5.0])).tolist() == [0.0]


def test_explained_variance_by_hand() -> None:
    target = np.array([1.0, 2.0, 3.0, 4.0])
    assert explained_variance(target, target) == 1.0
    assert explained_variance(np.full(4, 2.5), target) == 0.0
    # Residuals [1, 1, -1, -1] have variance 1; the targets 1.25: 1 - 1 / 1.25 = 0.2.
    assert explained_variance(target + np.array([-1.0, -1.0, 1.0, 1.0]), target) == (
        pytest.approx(0.2)
    )
    assert explained_variance(np.zeros(3), np.ones(3)) == 0.0
