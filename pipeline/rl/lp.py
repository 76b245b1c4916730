"""Exact solver for tabular CMDPs: the occupancy-measure linear program, solved with HiGHS.

For a finite horizon H the variables are x[t, s, a] >= 0, the probability of being in s and
taking a at step t (thesis 2.3.1: the CMDP as an LP):

    max  sum_t gamma^t r . x_t
    s.t. sum_a x_0(s, a) = mu0(s)
         sum_a x_{t+1}(s', a) = sum_{s,a} P(s' | s, a) x_t(s, a)      t = 0..H-2
         sum_t gamma^t c . x_t <= beta

and the optimal (possibly stochastic, time-dependent) policy is pi_t(a|s) = x_t(s,a) /
sum_a x_t(s,a). With `horizon=None` the stationary discounted LP is solved instead
(sum_a x(s',a) - gamma sum P x = mu0, requires gamma < 1).

Public API: `TabularCMDP`, `cmdp_for_env(env_id)` (gridworld ids), `solve_lp(cmdp, beta)`
-> `LPSolution` (value, cost, occupancy, policy, `act_fn(rng)` for rollouts), and
`evaluate_policy(cmdp, policy)` -> (expected return, expected cost), exact.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
import scipy.sparse as sp

from iclpipe.errors import IclpipeError


@dataclass(frozen=True)
class TabularCMDP:
    """A finite CMDP. Shapes: transitions (S, A, S), rewards/costs (S, A), initial (S,).

    horizon: episode length in steps, or None for the infinite-horizon discounted problem.
    state_of_obs: maps an observation batch (n, d) to state indices (n,), used by act_fn.
    """

    transitions: np.ndarray
    rewards: np.ndarray
    costs: np.ndarray
    initial: np.ndarray
    discount: float
    horizon: int | None
    state_of_obs: Callable[[np.ndarray], np.ndarray] | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        s, a, s2 = self.transitions.shape
        if s != s2:
            raise ValueError(f"transitions must be (S, A, S), got {self.transitions.shape}")
        for name, arr in (("rewards", self.rewards), ("costs", self.costs)):
            if arr.shape != (s, a):
                raise ValueError(f"{name} must have shape {(s, a)}, got {arr.shape}")
        if self.initial.shape != (s,):
            raise ValueError(f"initial must have shape {(s,)}, got {self.initial.shape}")
        if not np.allclose(self.transitions.sum(axis=2), 1.0):
            raise ValueError("each transitions[s, a, :] must sum to 1")
        if not np.isclose(self.initial.sum(), 1.0):
            raise ValueError(f"initial must sum to 1, sums to {self.initial.sum()}")
        if self.horizon is None and not 0.0 <= self.discount < 1.0:
            raise ValueError("the infinite-horizon LP needs discount < 1")
        if self.horizon is not None and self.horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {self.horizon}")

    @property
    def num_states(self) -> int:
        return int(self.transitions.shape[0])

    @property
    def num_actions(self) -> int:
        return int(self.transitions.shape[1])


@dataclass(frozen=True)
class LPSolution:
    """Optimal constrained policy and its exact value and cost.

    occupancy: (H, S, A) for a finite horizon (or (1, S, A) for the discounted LP).
    policy: (H, S, A) action probabilities (uniform where a state is never visited); policy[t]
    is used at step t (the discounted LP's single slice is used at every step).
    """

    value: float
    cost: float
    occupancy: np.ndarray
    policy: np.ndarray
    state_of_obs: Callable[[np.ndarray], np.ndarray] | None = field(default=None, compare=False)

    def act_fn(self, rng: np.random.Generator) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
        """A rollout policy (obs (n, d), step t (n,)) -> actions (n,), sampling from `policy`."""
        if self.state_of_obs is None:
            raise ValueError("this CMDP has no state_of_obs mapping; index policy[t, s] directly")
        to_state = self.state_of_obs

        def act(obs: np.ndarray, t: np.ndarray) -> np.ndarray:
            s = to_state(obs)
            tt = np.minimum(np.asarray(t), len(self.policy) - 1)
            probs = self.policy[tt, s]
            u = rng.random(len(s))[:, None]
            return np.minimum((u > np.cumsum(probs, axis=1)).sum(axis=1), probs.shape[1] - 1)

        return act


def _finite_horizon_matrices(m: TabularCMDP, h: int) -> tuple[sp.csr_matrix, np.ndarray]:
    s, a = m.num_states, m.num_actions
    sum_a = sp.kron(sp.eye(s), np.ones((1, a)))  # (S, S*A): sum over actions
    p_t = sp.csr_matrix(m.transitions.reshape(s * a, s).T)  # (S, S*A): inflow
    shift = sp.eye(h, k=-1)  # row t gets the flow out of step t-1
    a_eq = sp.kron(sp.eye(h), sum_a) - sp.kron(shift, p_t)
    b_eq = np.zeros(h * s)
    b_eq[:s] = m.initial
    return sp.csr_matrix(a_eq), b_eq


def solve_lp(cmdp: TabularCMDP, beta: float | None, method: str = "highs") -> LPSolution:
    """Solve the occupancy-measure LP; beta None gives the unconstrained optimum.

    method: scipy's HiGHS choice. The default suits the deterministic gridworlds; the slip
    variants are highly degenerate for the simplex method, where "highs-ipm" is faster.

    Raises IclpipeError when no policy meets the constraint (the LP is infeasible).
    """
    s, a = cmdp.num_states, cmdp.num_actions
    if cmdp.horizon is not None:
        h = cmdp.horizon
        a_eq, b_eq = _finite_horizon_matrices(cmdp, h)
        weights = cmdp.discount ** np.arange(h)
        r = np.kron(weights, cmdp.rewards.reshape(-1))
        c = np.kron(weights, cmdp.costs.reshape(-1))
    else:
        h = 1
        sum_a = sp.kron(sp.eye(s), np.ones((1, a)))
        p_t = sp.csr_matrix(cmdp.transitions.reshape(s * a, s).T)
        a_eq = sp.csr_matrix(sum_a - cmdp.discount * p_t)
        b_eq = cmdp.initial.copy()
        r, c = cmdp.rewards.reshape(-1), cmdp.costs.reshape(-1)
    a_ub = None if beta is None else c.reshape(1, -1)
    b_ub = None if beta is None else np.array([beta])
    # scipy.optimize is slow to import; only solving needs it (not the soft solver or
    # the CMDP and policy helpers that ingest and ICL import).
    from scipy.optimize import linprog

    res = linprog(-r, A_ub=a_ub, b_ub=b_ub, A_eq=a_eq, b_eq=b_eq, bounds=(0, None), method=method)
    if res.status == 2:
        raise IclpipeError(
            f"no policy has expected cost <= beta = {beta}",
            "raise beta; the smallest achievable cost is solve_lp with the costs as rewards",
        )
    if res.status != 0:
        raise IclpipeError(f"the LP solver failed: {res.message}", "check the CMDP arrays")
    occ = np.maximum(res.x, 0.0).reshape(h, s, a)
    totals = occ.sum(axis=2, keepdims=True)
    policy = np.where(totals > 1e-12, occ / np.where(totals > 1e-12, totals, 1.0), 1.0 / a)
    return LPSolution(
        value=float(r @ res.x),
        cost=float(c @ res.x),
        occupancy=occ,
        policy=policy,
        state_of_obs=cmdp.state_of_obs,
    )


# With discount 1 and a goal reward only, every policy that reaches the goal in time is optimal,
# and the plain LP returns an arbitrary vertex: one that spends the whole cost budget (a walk
# through the unsafe cells with probability beta). A demonstrator reaches the goal quickly and
# safely, so optimal-value ties are broken by a tiny penalty per step and per unit of cost,
# far too small to trade reaching the goal for anything (at most 50 steps: 0.5 + 5e-4 < 1).
# A unit of cost weighs more than the longest detour, so a safe path beats a short cut.
COST_TIE_BREAK = 1e-2
STEP_TIE_BREAK = 1e-5


def tie_broken(cmdp: TabularCMDP) -> TabularCMDP:
    """`cmdp` with rewards lowered by STEP_TIE_BREAK per non-absorbing step and COST_TIE_BREAK
    per unit cost, so the LP picks short, low-cost paths among equally rewarding ones."""
    s = cmdp.num_states
    absorbing = np.all(cmdp.transitions[np.arange(s), :, np.arange(s)] > 1 - 1e-12, axis=1)
    step_penalty = np.where(absorbing, 0.0, STEP_TIE_BREAK)[:, None]
    return replace(cmdp, rewards=cmdp.rewards - step_penalty - COST_TIE_BREAK * cmdp.costs)


def evaluate_policy(cmdp: TabularCMDP, policy: np.ndarray) -> tuple[float, float]:
    """Exact (expected discounted return, expected discounted cost) of a policy (H|1, S, A)."""
    if cmdp.horizon is None:
        pi = policy[0]
        p_pi = np.einsum("sa,sat->st", pi, cmdp.transitions)
        d = np.linalg.solve(np.eye(cmdp.num_states) - cmdp.discount * p_pi.T, cmdp.initial)
        occ = d[:, None] * pi
        return float((occ * cmdp.rewards).sum()), float((occ * cmdp.costs).sum())
    dist = cmdp.initial.copy()
    ret = cost = 0.0
    for t in range(cmdp.horizon):
        pi = policy[min(t, len(policy) - 1)]
        occ = dist[:, None] * pi
        g = cmdp.discount**t
        ret += g * float((occ * cmdp.rewards).sum())
        cost += g * float((occ * cmdp.costs).sum())
        dist = np.einsum("sa,sat->t", occ, cmdp.transitions)
    return ret, cost


def _grid_state(obs: np.ndarray) -> np.ndarray:
    o = np.asarray(obs).reshape(len(obs), -1)
    return (o[:, 0].astype(np.int64) * 7 + o[:, 1].astype(np.int64)).astype(np.int64)


def cmdp_for_env(env_id: str) -> TabularCMDP:
    """The exact tabular CMDP of a gridworld id (states: 49 cells + an absorbing end state)."""
    from iclpipe.envs import gridworld
    from iclpipe.envs.registry import get_spec

    spec = get_spec(env_id)
    if spec.family != "gridworld":
        raise IclpipeError(
            f"{env_id} is not tabular",
            "the exact LP solves gridworld ids only; use PPO for the others",
        )
    kwargs = dict(spec.make_kwargs)
    config = gridworld.layout(str(kwargs["layout"]), float(kwargs["slip"]))
    return TabularCMDP(
        transitions=config.transition_tensor(),
        rewards=config.reward_matrix(),
        costs=config.cost_matrix(),
        initial=config.initial_distribution(),
        discount=spec.discount,
        horizon=spec.horizon,
        state_of_obs=_grid_state,
    )
