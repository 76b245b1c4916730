"""Soft value iteration against brute-force trajectory enumeration and the exact LP."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from iclpipe.errors import IclpipeError
from iclpipe.rl.lp import TabularCMDP, cmdp_for_env, evaluate_policy, solve_lp, tie_broken
from iclpipe.rl.soft_vi import SoftSettings, soft_policy, solve_soft


def _chain(horizon: int = 3) -> TabularCMDP:
    """3 states on a line, actions stay/left/right (deterministic); state 2 pays 1, state 1 costs."""
    s, a = 3, 3
    p = np.zeros((s, a, s))
    for i in range(s):
        p[i, 0, i] = 1
        p[i, 1, max(i - 1, 0)] = 1
        p[i, 2, min(i + 1, s - 1)] = 1
    rewards = np.zeros((s, a))
    rewards[2, :] = 1.0
    costs = np.zeros((s, a))
    costs[1, :] = 1.0
    return TabularCMDP(p, rewards, costs, np.array([1.0, 0.0, 0.0]), 1.0, horizon)


def test_policy_is_boltzmann_over_trajectories() -> None:
    """With deterministic moves the soft optimum is P(tau) proportional to exp(R(tau) / T)."""
    m = _chain()
    temperature = 0.7
    rewards = m.rewards + np.array([0.0, 0.3, -0.2])  # make actions differ
    policy = soft_policy(m, rewards, temperature)
    returns, probs = [], []
    for actions in itertools.product(range(3), repeat=m.horizon or 0):
        s, ret, prob = 0, 0.0, 1.0
        for t, act in enumerate(actions):
            ret += rewards[s, act]
            prob *= policy[t, s, act]
            s = int(np.argmax(m.transitions[s, act]))
        returns.append(ret)
        probs.append(prob)
    expected = np.exp(np.array(returns) / temperature)
    np.testing.assert_allclose(probs, expected / expected.sum(), rtol=1e-10)


def test_forbidden_pairs_are_never_taken_and_a_start_in_them_pays_the_least_cost() -> None:
    m = _chain(horizon=4)
    rewards = np.where(m.costs > 0, -np.inf, m.rewards)
    policy = soft_policy(m, rewards, 0.5)
    # From state 0 the only way to state 2 passes state 1 (which costs): the policy stays or
    # moves left, never right, except on the last step, whose next state lies past the horizon.
    assert np.all(policy[:-1, 0, 2] == 0) and policy[-1, 0, 2] > 0
    start_unsafe = TabularCMDP(m.transitions, m.rewards, m.costs, np.array([0.0, 1.0, 0.0]), 1.0, 4)
    with pytest.raises(IclpipeError, match="no policy keeps every"):
        soft_policy(start_unsafe, np.where(m.costs > 0, -np.inf, m.rewards), 0.5)
    # solve_soft then weighs each unit of cost heavily instead: one costly step to leave
    # state 1, none after it.
    solution = solve_soft(start_unsafe, 0.5)
    assert solution.cost == pytest.approx(1.0, abs=1e-9)


def test_gridworld_o_expert_leaves_the_unsafe_start_cells_at_once() -> None:
    # Two of GridworldO's six start cells are unsafe: one unit of cost from each, no more.
    solution = solve_soft(cmdp_for_env("iclpipe/GridworldO-v0"), 0.99)
    assert solution.cost == pytest.approx(2 / 6, abs=1e-9)


def test_lagrangian_meets_the_expected_cost() -> None:
    m = _chain(horizon=4)
    free = solve_soft(m, None, SoftSettings(0.3, 0.0))
    assert free.cost > 1.0
    beta = 1.0  # not below the smallest positive cost: the expected-cost (Lagrangian) case
    bound = solve_soft(m, beta, SoftSettings(0.3, 0.0))
    assert bound.cost <= beta + 1e-9
    assert bound.cost == pytest.approx(beta, abs=1e-4)  # the constraint is active
    assert evaluate_policy(m, bound.policy) == pytest.approx((bound.value, bound.cost))


def test_gridworld_expert_is_safe_and_near_the_lp_optimum_when_cold() -> None:
    m = cmdp_for_env("iclpipe/GridworldA-v0")
    cold = solve_soft(m, 0.99, SoftSettings(temperature=1e-4, step_penalty=1e-2))
    lp = solve_lp(tie_broken(m), 0.99)
    assert cold.cost < 1e-9 and cold.value == pytest.approx(1.0, abs=1e-6)
    # Expected episode length (visits of non-absorbing states) equals the LP's shortest paths.
    assert cold.occupancy[:, :49].sum() == pytest.approx(lp.occupancy[:, :49].sum(), rel=1e-3)
    warm = solve_soft(m, 0.99, SoftSettings(temperature=0.05, step_penalty=0.01))
    assert warm.cost < 1e-9

    # A warmer demonstrator spreads over more actions: higher per-step action entropy.
    def entropy(sol: object) -> float:
        occ = sol.occupancy[:, :49].sum(axis=0)  # type: ignore[attr-defined]
        pa = occ.sum(axis=0) / occ.sum()
        return float(-(pa[pa > 0] * np.log(pa[pa > 0])).sum())

    assert entropy(warm) > entropy(cold) + 0.1
