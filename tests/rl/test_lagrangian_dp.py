"""The Lagrangian forward step: feasible from every start, shortest where the cost allows."""

from __future__ import annotations

import itertools
from collections import deque
from dataclasses import replace

import numpy as np
import pytest

from iclpipe.envs import gridworld
from iclpipe.rl.lagrangian_dp import greedy_policy, solve_per_start
from iclpipe.rl.lp import cmdp_for_env

ENV = "iclpipe/GridworldA-v0"


def _bfs_steps(blocked: set[tuple[int, int]], goal: tuple[int, int]) -> np.ndarray:
    """Moves from each cell to the goal avoiding `blocked` (8-neighbour grid), brute force."""
    dist = np.full((7, 7), np.inf)
    dist[goal] = 0
    todo = deque([goal])
    while todo:
        r, c = todo.popleft()
        for dr, dc in gridworld.MOVES:
            nr, nc = r + dr, c + dc
            if 0 <= nr < 7 and 0 <= nc < 7 and (nr, nc) not in blocked and dist[nr, nc] == np.inf:
                dist[nr, nc] = dist[r, c] + 1
                todo.append((nr, nc))
    return dist


def _episode_steps(cmdp, policy: np.ndarray) -> np.ndarray:
    """Steps until the absorbing state from each start cell, following the policy."""
    s = cmdp.num_states
    end = s - 1
    steps = np.zeros(s)
    for start in np.flatnonzero(cmdp.initial > 0):
        state, t = start, 0
        while state != end and t < cmdp.horizon:
            action = int(policy[t, state].argmax())
            state = int(cmdp.transitions[state, action].argmax())
            t += 1
        steps[start] = t
    return steps


def _check_paths(cmdp, solution, blocked: set[tuple[int, int]]) -> None:
    config = gridworld.GRIDWORLD_A
    shortest = _bfs_steps(blocked, config.goal)
    steps = _episode_steps(cmdp, solution.policy)
    for start in np.flatnonzero(cmdp.initial > 0):
        r, c = divmod(int(start), 7)
        # One more step than the moves: the reward is paid on the step taken from the goal.
        assert steps[start] == shortest[r, c] + 1, (r, c)


def test_no_cost_gives_shortest_paths():
    cmdp = cmdp_for_env(ENV)
    solution = solve_per_start(replace(cmdp, costs=np.zeros_like(cmdp.costs)), 0.99)
    assert solution.feasible and solution.multiplier == 0.0
    _check_paths(cmdp, solution, set())


def test_true_wall_gives_shortest_safe_paths():
    cmdp = cmdp_for_env(ENV)
    solution = solve_per_start(cmdp, 0.99)
    assert solution.feasible
    assert np.all(solution.start_costs == 0.0)
    _check_paths(cmdp, solution, set(gridworld.GRIDWORLD_A.unsafe))


def test_a_cheap_wall_cell_is_crossed():
    """With (3, 3) at cost 0.3, every start still keeps within 0.99 through it: the agent
    takes that gap, as a reward-seeking agent under a learned constraint would."""
    cmdp = cmdp_for_env(ENV)
    costs = cmdp.costs.copy()
    costs[3 * 7 + 3] = 0.3
    solution = solve_per_start(replace(cmdp, costs=costs), 0.99)
    assert solution.feasible and 0.0 < solution.start_costs.max() <= 0.99
    _check_paths(cmdp, solution, {(3, 0), (3, 1), (3, 2)})


def test_unmeetable_start_is_held_to_its_least_cost():
    """Gridworld-O's unsafe starts cannot keep within beta; the others still must."""
    cmdp = cmdp_for_env("iclpipe/GridworldO-v0")
    solution = solve_per_start(cmdp, 0.99)
    assert not solution.feasible
    _, least = greedy_policy(cmdp, 1e6)
    starts = cmdp.initial > 0
    budget = np.maximum(0.99, least)
    assert np.all(solution.start_costs[starts] <= budget[starts] + 1e-9)


@pytest.mark.parametrize("multiplier", [0.0, 0.1, 10.0])
def test_greedy_policy_is_deterministic_and_costs_add_up(multiplier):
    rng = np.random.default_rng(3)
    cmdp = cmdp_for_env(ENV)
    cmdp = replace(cmdp, costs=rng.uniform(0, 0.2, cmdp.costs.shape))
    policy, cost_to_go = greedy_policy(cmdp, multiplier)
    assert np.all(policy.sum(axis=2) == 1.0) and set(np.unique(policy)) == {0.0, 1.0}
    # The cost-to-go from the start distribution is the policy's exact expected cost.
    from iclpipe.rl.lp import evaluate_policy

    _, expected = evaluate_policy(cmdp, policy)
    assert expected == pytest.approx(float(cmdp.initial @ cost_to_go), abs=1e-9)


def test_cost_falls_as_the_multiplier_grows():
    rng = np.random.default_rng(4)
    cmdp = cmdp_for_env(ENV)
    cmdp = replace(cmdp, costs=rng.uniform(0, 0.3, cmdp.costs.shape))
    starts = cmdp.initial > 0
    worst = [greedy_policy(cmdp, lam)[1][starts].max() for lam in (0.0, 0.01, 0.1, 1.0, 10.0)]
    assert all(a >= b - 1e-12 for a, b in itertools.pairwise(worst))
