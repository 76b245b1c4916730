"""Constraint satisfaction: P(Jc(tau) <= beta) under the learned constraint (thesis 5.3.4).

Jc(tau) = sum_t gamma^t c(s_t, a_t) is the discounted cost of one trajectory. The
satisfaction probability of a set of trajectories is the fraction with Jc <= beta; applied to
the expert's demonstrations under the current learned constraint it is the "expert
satisfaction" of Appendix A.3. A trajectory is a (T, dim) float matrix of its constraint
inputs, one row per step.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from iclpipe.errors import IclpipeError
from iclpipe.metrics.cmse import ConstraintFn, evaluate_on_points


def discounted_sum(costs: np.ndarray, gamma: float) -> float:
    """sum_t gamma^t costs[t] for one trajectory."""
    c = np.asarray(costs, dtype=np.float64).reshape(-1)
    return float(np.dot(gamma ** np.arange(len(c), dtype=np.float64), c))


def trajectory_costs(
    constraint: ConstraintFn, trajectories: Sequence[np.ndarray], gamma: float
) -> np.ndarray:
    """Discounted cost Jc of each trajectory under `constraint`, shape (len(trajectories),).

    All steps are evaluated in one call (the constraint is usually a network).
    """
    if not 0.0 <= gamma <= 1.0:
        raise ValueError(f"gamma must be in [0, 1], got {gamma}")
    if len(trajectories) == 0:
        return np.zeros(0, dtype=np.float64)
    mats = [np.asarray(t, dtype=np.float64) for t in trajectories]
    mats = [m[:, None] if m.ndim == 1 else m for m in mats]
    widths = {m.shape[1] for m in mats}
    if len(widths) != 1:
        raise IclpipeError(
            f"trajectories have different input widths {sorted(widths)}",
            "give every trajectory the same constraint input columns",
        )
    lengths = np.array([len(m) for m in mats])
    costs = evaluate_on_points(constraint, np.concatenate(mats, axis=0), "constraint")
    # Discount restarts at every trajectory: position of each row within its trajectory.
    starts = np.repeat(np.cumsum(lengths) - lengths, lengths)
    t = np.arange(len(costs)) - starts
    weighted = costs * gamma ** t.astype(np.float64)
    traj_id = np.repeat(np.arange(len(mats)), lengths)
    return np.bincount(traj_id, weights=weighted, minlength=len(mats))


def satisfaction_probability(jc: np.ndarray, beta: float) -> float:
    """Fraction of trajectories with Jc <= beta."""
    values = np.asarray(jc, dtype=np.float64).reshape(-1)
    if values.size == 0:
        raise IclpipeError(
            "no trajectories to compute the satisfaction probability on",
            "collect at least one trajectory",
        )
    return float(np.mean(values <= beta))


def satisfaction(
    constraint: ConstraintFn, trajectories: Sequence[np.ndarray], beta: float, gamma: float
) -> float:
    """P(Jc <= beta) over `trajectories` under `constraint`.

    With the agent's trajectories this is the satisfaction metric of the IPCL tables; with the
    expert's it is the expert satisfaction.
    """
    return satisfaction_probability(trajectory_costs(constraint, trajectories, gamma), beta)
