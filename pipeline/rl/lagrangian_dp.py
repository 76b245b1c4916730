"""Deterministic constrained RL for finite-horizon tabular CMDPs, by Lagrangian search.

The occupancy LP (`iclpipe.rl.lp`) constrains the *expected* cost, so its optimum may mix a
short cut through the unsafe cells with a detour, spending the budget in probability; every
trajectory of such a policy is then either safe or a violation. ICL's forward step needs the
policy that a reward-seeking agent takes when each of its trajectories must keep within beta
(the gridworld expert's own per-trajectory constraint): a short path whose cost stays at or
below beta, however that cost is spread over the path.

Objective: E[R] - step_penalty * E[steps], subject to J_c(pi | s0) <= beta from every start
s0. The solution here is the Lagrangian one: backward induction gives the greedy deterministic
policy for r - step_penalty - lambda * c, each start's cost of that policy does not increase
with lambda, and bisection finds the smallest lambda whose policy meets the constraint from
every start. That is the constrained optimum wherever one multiplier suffices (no duality
gap); otherwise it is the best policy of the Lagrangian family, always feasible. The step
penalty makes the agent prefer short paths: with discount 1 and a goal reward alone every path
that arrives is optimal, and nothing would pull the agent towards cells a learned constraint
leaves open.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from iclpipe.rl.lp import TabularCMDP

STEP_PENALTY = 1e-3
"""Reward lost per step: small against the goal reward 1 (50 steps cost 0.05), large against
the solver's tolerance, so among paths that reach the goal the shortest feasible one wins."""
_LAMBDA_MAX = 1e6
_BISECTIONS = 60


@dataclass(frozen=True)
class DPSolution:
    """A deterministic policy (H, S, A) (one-hot rows), its multiplier and exact per-start cost.

    feasible: whether beta can be met from every start (see `solve_per_start`).
    start_costs: (S,) expected discounted cost from each state at t = 0 (0 where mu0 is 0).
    """

    policy: np.ndarray
    multiplier: float
    feasible: bool
    start_costs: np.ndarray


def greedy_policy(
    cmdp: TabularCMDP, multiplier: float, step_penalty: float = STEP_PENALTY
) -> tuple[np.ndarray, np.ndarray]:
    """Backward induction on r - step_penalty - multiplier * c (absorbing states pay nothing).

    Returns the deterministic policy (H, S, A) and the cost-to-go from every state at t = 0.
    Ties go to the lower-cost action, then to the lower action index.
    """
    if cmdp.horizon is None:
        raise ValueError("the Lagrangian search needs a finite-horizon CMDP")
    s, a = cmdp.num_states, cmdp.num_actions
    idx = np.arange(s)
    absorbing = np.all(cmdp.transitions[idx, :, idx] > 1 - 1e-12, axis=1)
    reward = cmdp.rewards - np.where(absorbing, 0.0, step_penalty)[:, None]
    gamma = cmdp.discount
    v_lag = np.zeros(s)
    v_cost = np.zeros(s)
    policy = np.zeros((cmdp.horizon, s, a))
    for t in range(cmdp.horizon - 1, -1, -1):
        q_cost = cmdp.costs + gamma * cmdp.transitions @ v_cost
        q_lag = reward - multiplier * cmdp.costs + gamma * cmdp.transitions @ v_lag
        best = q_lag.max(axis=1, keepdims=True)
        # Among (numerically) equal Lagrangian values, the cheapest action.
        tied = q_lag >= best - 1e-12 * max(1.0, float(np.abs(best).max()))
        choice = np.where(tied, q_cost, np.inf).argmin(axis=1)
        policy[t, idx, choice] = 1.0
        v_lag = q_lag[idx, choice]
        v_cost = q_cost[idx, choice]
    return policy, v_cost


def solve_per_start(
    cmdp: TabularCMDP, beta: float, step_penalty: float = STEP_PENALTY
) -> DPSolution:
    """The best deterministic policy whose expected cost from every start is <= beta.

    A start from which even the least-cost policy exceeds beta (Gridworld-O's unsafe starts)
    is held to that least cost instead, so one bad start does not make every other start's
    constraint moot; `feasible` then says False.
    """
    if not beta >= 0:
        raise ValueError(f"beta must be >= 0, got {beta}")
    starts = cmdp.initial > 0
    least_policy, least_costs = greedy_policy(cmdp, _LAMBDA_MAX, step_penalty)
    budget = np.maximum(beta, least_costs + 1e-9)
    feasible = bool(np.all(least_costs[starts] <= beta))

    def meets(costs: np.ndarray) -> bool:
        return bool(np.all(costs[starts] <= budget[starts]))

    policy, costs = greedy_policy(cmdp, 0.0, step_penalty)
    if meets(costs):
        return DPSolution(policy, 0.0, feasible, np.where(starts, costs, 0.0))
    # Bisection in log10(lambda): the multipliers that matter span many orders of magnitude.
    lo_log, hi_log = -9.0, float(np.log10(_LAMBDA_MAX))
    best_policy, best_costs = least_policy, least_costs
    for _ in range(_BISECTIONS):
        mid = (lo_log + hi_log) / 2
        policy, costs = greedy_policy(cmdp, 10.0**mid, step_penalty)
        if meets(costs):
            hi_log, best_policy, best_costs = mid, policy, costs
        else:
            lo_log = mid
        if hi_log - lo_log < 1e-6:
            break
    return DPSolution(best_policy, 10.0**hi_log, feasible, np.where(starts, best_costs, 0.0))
