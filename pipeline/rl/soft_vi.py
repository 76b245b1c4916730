"""Maximum-entropy (soft) optimal policies of tabular CMDPs, by finite-horizon soft value iteration.

The exact LP (`iclpipe.rl.lp`) returns a deterministic shortest safe path: every demonstration
from a start cell is the same walk. The thesis trained its demonstrators with PPO and an entropy
bonus, so its experts and nominal agents were stochastic; feature rankings (chapter 6) depend on
that spread (on the gridworld the LP expert never moves straight down, so the action separates
expert from nominal better than the row does). This module gives the principled version of such a
demonstrator: the policy maximising  E[sum_t r_t] + temperature * H(pi)  (a Boltzmann-rational
agent, the demonstrator model of maximum-entropy IRL and of ICRL), computed exactly:

    Q_t(s, a) = r(s, a) + sum_s' P(s'|s, a) V_{t+1}(s'),   V_t(s) = T log sum_a exp(Q_t(s, a) / T)
    pi_t(a|s) = exp((Q_t(s, a) - V_t(s)) / T)

With a goal reward only and discount 1, every path that reaches the goal in time is equally good
and the soft optimum is close to a random walk, so a small per-step penalty (`step_penalty`, on
non-absorbing states) makes the demonstrator prefer short paths: the ratio temperature /
step_penalty sets how many extra steps it is willing to take (each costs a factor
exp(-step_penalty / temperature) in probability).

The constraint, as the thesis's experts met it (every kept trajectory has Jc <= beta):
- when beta is below the smallest positive cost of a (state, action) pair and the discount is 1,
  a trajectory meets it only by never incurring cost, so cost-bearing pairs are forbidden
  (their Q is -inf). This is the gridworlds' case (unit cost per unsafe cell, beta 0.99); from
  a start with no cost-free trajectory the demonstrator pays the least cost it can;
- otherwise the expected discounted cost must stay within beta: the Lagrangian
  r - lambda * c is solved for the smallest lambda whose soft optimum meets it (bisection; the
  expected cost falls as lambda grows).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from iclpipe.errors import IclpipeError
from iclpipe.rl.lp import LPSolution, TabularCMDP, evaluate_policy

DEFAULT_TEMPERATURE = 0.05
DEFAULT_STEP_PENALTY = 0.01


@dataclass(frozen=True)
class SoftSettings:
    temperature: float = DEFAULT_TEMPERATURE
    step_penalty: float = DEFAULT_STEP_PENALTY

    def __post_init__(self) -> None:
        if not self.temperature > 0:
            raise IclpipeError(
                f"temperature must be > 0, got {self.temperature}", "pass a positive --temperature"
            )
        if not self.step_penalty >= 0:
            raise IclpipeError(
                f"step_penalty must be >= 0, got {self.step_penalty}",
                "pass a non-negative --step-penalty",
            )


def _absorbing(cmdp: TabularCMDP) -> np.ndarray:
    s = cmdp.num_states
    return np.all(cmdp.transitions[np.arange(s), :, np.arange(s)] > 1 - 1e-12, axis=1)


def soft_policy(cmdp: TabularCMDP, rewards: np.ndarray, temperature: float) -> np.ndarray:
    """Soft-optimal (H, S, A) policy for `rewards` (S, A), -inf entries forbidding pairs.

    Raises IclpipeError when a state the start distribution can produce has no allowed action.
    """
    # scipy.special is slow to import; modules that only need the settings skip it.
    from scipy.special import logsumexp

    if cmdp.horizon is None:
        raise IclpipeError(
            "the soft solver needs a finite horizon", "use the LP solver for discounted CMDPs"
        )
    s, a = rewards.shape
    h = cmdp.horizon
    p = cmdp.transitions.reshape(s * a, s)
    v = np.zeros(s)
    policy = np.empty((h, s, a))
    # All-forbidden rows give logsumexp(-inf) and -inf - -inf: expected, handled below.
    with np.errstate(invalid="ignore", divide="ignore"):
        for t in range(h - 1, -1, -1):
            q = rewards + cmdp.discount * (p @ np.where(np.isfinite(v), v, 0.0)).reshape(s, a)
            q = np.where(np.isfinite(rewards), q, -np.inf)
            # Moving into a state with no allowed action is as bad as a forbidden pair.
            dead = ~np.isfinite(v)
            if dead.any():
                q = np.where(cmdp.transitions[:, :, dead].sum(axis=2) > 0, -np.inf, q)
            v = temperature * logsumexp(q / temperature, axis=1)
            pi = np.exp((q - v[:, None]) / temperature)
            # States with no allowed action never occur on a policy's path (their entry moves
            # are forbidden above); give them a uniform row so the table stays a distribution.
            pi[~np.isfinite(v)] = 1.0 / a
            policy[t] = pi
    reachable = cmdp.initial > 0
    if not np.all(np.isfinite(v[reachable])):
        bad = int(np.flatnonzero(reachable & ~np.isfinite(v))[0])
        raise IclpipeError(
            f"from start state {bad} every trajectory incurs cost, so no policy keeps every "
            "trajectory within beta",
            "raise --beta above the smallest cost, or use the lp solver (expected-cost constraint)",
        )
    return policy


def solve_soft(
    cmdp: TabularCMDP,
    beta: float | None,
    settings: SoftSettings = SoftSettings(),
    *,
    expected_cost: bool = False,
) -> LPSolution:
    """The maximum-entropy optimum under the constraint (None: unconstrained); see the module doc.

    expected_cost: always use the expected-cost (Lagrangian) form, never the forbidding one
    (for learned costs in (0, 1), where "no trajectory incurs cost" is not the constraint).
    """
    absorbing = _absorbing(cmdp)
    base = cmdp.rewards - np.where(absorbing, 0.0, settings.step_penalty)[:, None]
    temperature = settings.temperature
    if beta is None:
        policy = soft_policy(cmdp, base, temperature)
    else:
        positive = cmdp.costs[cmdp.costs > 0]
        if positive.size == 0:
            policy = soft_policy(cmdp, base, temperature)
        elif not expected_cost and cmdp.discount == 1.0 and beta < positive.min():
            policy = _forbidding(cmdp, base, temperature)
        else:
            policy = _lagrangian(cmdp, base, beta, temperature)
    value, cost = evaluate_policy(cmdp, policy)
    occupancy = _occupancy(cmdp, policy)
    return LPSolution(float(value), float(cost), occupancy, policy, cmdp.state_of_obs)


UNAVOIDABLE_WEIGHT = 1e3
"""Reward lost per unit of cost where a start state leaves no cost-free trajectory: far more than
any reward or step penalty of a horizon, so every avoidable cost is still avoided."""


def _forbidding(cmdp: TabularCMDP, base: np.ndarray, temperature: float) -> np.ndarray:
    """Cost-bearing pairs forbidden; when some start state has no cost-free trajectory (a
    start inside the unsafe set, as on GridworldO), each unit of cost instead weighs
    UNAVOIDABLE_WEIGHT, so the demonstrator pays the least cost it can and no more."""
    try:
        return soft_policy(cmdp, np.where(cmdp.costs > 0, -np.inf, base), temperature)
    except IclpipeError:
        return soft_policy(cmdp, base - UNAVOIDABLE_WEIGHT * cmdp.costs, temperature)


def _lagrangian(cmdp: TabularCMDP, base: np.ndarray, beta: float, temperature: float) -> np.ndarray:
    def at(lam: float) -> tuple[np.ndarray, float]:
        pi = soft_policy(cmdp, base - lam * cmdp.costs, temperature)
        return pi, evaluate_policy(cmdp, pi)[1]

    pi, cost = at(0.0)
    if cost <= beta:
        return pi
    lo, hi = 0.0, 1.0
    pi_hi, cost_hi = at(hi)
    while cost_hi > beta:
        lo, hi = hi, hi * 4.0
        if hi > 1e6:
            raise IclpipeError(
                f"no soft policy meets the expected cost {beta} (the least found is {cost_hi:.4g})",
                "raise --beta, or use the lp solver",
            )
        pi_hi, cost_hi = at(hi)
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        pi_mid, cost_mid = at(mid)
        if cost_mid > beta:
            lo = mid
        else:
            hi, pi_hi = mid, pi_mid
    return pi_hi


def _occupancy(cmdp: TabularCMDP, policy: np.ndarray) -> np.ndarray:
    assert cmdp.horizon is not None
    dist = cmdp.initial.copy()
    occ = np.empty_like(policy)
    for t in range(cmdp.horizon):
        occ[t] = dist[:, None] * policy[t]
        dist = np.einsum("sa,sat->t", occ[t], cmdp.transitions)
    return occ
