"""The occupancy-measure LP: optimal constrained gridworld policies, checked exactly."""

from __future__ import annotations

import numpy as np
import pytest

from iclpipe.envs.registry import make_batched
from iclpipe.errors import IclpipeError
from iclpipe.rl.buffers import collect_episodes
from iclpipe.rl.lp import TabularCMDP, cmdp_for_env, evaluate_policy, solve_lp


def test_gridworld_a_constrained_optimum_is_exact() -> None:
    # Solve time is measured in benchmarks/env_throughput.py, not asserted here.
    cmdp = cmdp_for_env("iclpipe/GridworldA-v0")
    sol = solve_lp(cmdp, 0.99)
    assert sol.value == pytest.approx(1.0, abs=1e-9)  # every start can reach the goal in time
    assert sol.cost <= 0.99 + 1e-9
    ret, cost = evaluate_policy(cmdp, sol.policy)
    assert (ret, cost) == (pytest.approx(sol.value, abs=1e-9), pytest.approx(sol.cost, abs=1e-9))
    # With beta = 0 the goal is still reachable around the unsafe row.
    safe = solve_lp(cmdp, 0.0)
    assert safe.value == pytest.approx(1.0, abs=1e-9) and safe.cost == pytest.approx(0.0, abs=1e-9)


def test_lp_policy_rollouts_match_its_exact_value() -> None:
    # beta 0.5 makes the optimum a stochastic mixture, so sampling matters.
    cmdp = cmdp_for_env("iclpipe/GridworldB-v0")
    sol = solve_lp(cmdp, 0.5)
    venv = make_batched("iclpipe/GridworldB-v0", 2000, seed=0, autoreset_mode="Disabled")
    batch = collect_episodes(venv, sol.act_fn(np.random.default_rng(0)), 2000, 50)
    ret = batch.discounted_sum(batch.rewards, 1.0).mean()
    cost = batch.discounted_sum(batch.costs, 1.0).mean()
    assert abs(ret - sol.value) < 0.03 and abs(cost - sol.cost) < 0.06


def test_discounted_lp_on_a_two_state_chain() -> None:
    # State 0: action 0 stays (reward 1, cost 1), action 1 moves to state 1 (absorbing, 0/0).
    p = np.zeros((2, 2, 2))
    p[0, 0, 0] = p[0, 1, 1] = p[1, :, 1] = 1.0
    r = np.array([[1.0, 0.0], [0.0, 0.0]])
    m = TabularCMDP(p, r, r.copy(), np.array([1.0, 0.0]), discount=0.5, horizon=None)
    sol = solve_lp(m, 1.0)  # unconstrained would earn 2 = 1 / (1 - 0.5)
    assert sol.value == pytest.approx(1.0) and sol.cost == pytest.approx(1.0)
    assert evaluate_policy(m, sol.policy) == (pytest.approx(1.0), pytest.approx(1.0))
    with pytest.raises(IclpipeError):
        solve_lp(TabularCMDP(p, r, np.ones((2, 2)), np.array([1.0, 0.0]), 0.5, None), 0.5)
