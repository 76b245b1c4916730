"""Losses of the baseline constraint learners (GAIL-Constraint, ICRL, UAICRL-style).

Costs c(s, a) are the ConstraintNet's outputs in [0, 1] (0 safe, 1 unsafe). ICRL (Malik et al.
2021) writes its constraint as a feasibility zeta = 1 - c; the functions here take c and do the
conversion, so every learner stores the same kind of net.

- GAIL-Constraint (thesis 4.3.3): the discriminator is the constraint, read as the probability
  that (s, a) came from the agent, trained by binary cross-entropy (agent 1, expert 0); the
  generator's reward is r0(s, a) + log(1 - c(s, a)).
- ICRL backward step: gradient ascent on the maximum-entropy log-likelihood, per trajectory
      (1/N_E) sum_E log zeta(s, a) - (1/N_N) sum_N w_i log zeta(s_i, a_i)
  with w the self-normalized importance weights zeta_new / zeta_old of agent samples drawn
  under the constraint the agent was trained on (per step here), plus the regularizer
  reg * (sum_E c / N_E + sum_N c / N_N) that keeps costs low where the data does not need
  them. The KL
  estimates between the reweighted and the sampling distributions stop the backward
  iterations early.
- UAICRL's distributional cost critic: quantile regression with the quantile Huber loss
  (QR-DQN) and VaR at level delta read off the quantile atoms.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

_EPS = 1e-6


def _check_cost(c: torch.Tensor, what: str) -> None:
    if c.ndim != 1:
        raise ValueError(f"{what} must be a vector of per-step costs, got shape {tuple(c.shape)}")


def gail_discriminator_loss(c_agent: torch.Tensor, c_expert: torch.Tensor) -> torch.Tensor:
    """Binary cross-entropy with c = P(agent): -(mean log c_agent + mean log(1 - c_expert))."""
    _check_cost(c_agent, "c_agent")
    _check_cost(c_expert, "c_expert")
    agent = torch.log(c_agent.clamp(_EPS, 1.0))
    expert = torch.log((1.0 - c_expert).clamp(_EPS, 1.0))
    return -(agent.mean() + expert.mean())


def gail_reward(r0: torch.Tensor, c: torch.Tensor, floor: float = 1e-6) -> torch.Tensor:
    """r0 + log(1 - c), with 1 - c floored at `floor` so a cost of exactly 1 stays finite."""
    if floor <= 0:
        raise ValueError(f"floor must be > 0, got {floor}")
    return r0 + torch.log((1.0 - c).clamp_min(floor))


@dataclass(frozen=True)
class ImportanceWeights:
    """Self-normalized per-step importance weights (mean 1) and the KL estimates they give.

    weights (N,): w_i / mean(w), w_i = zeta_new(x_i) / zeta_old(x_i) for x_i drawn under the
    old constraint's policy. kl_old_new estimates KL(old || new) = E_old[-log w]; kl_new_old
    estimates KL(new || old) = E_old[w log w] (ICRL's forward and backward KL).
    """

    weights: torch.Tensor
    kl_old_new: float
    kl_new_old: float


def icrl_importance_weights(c_new: torch.Tensor, c_old: torch.Tensor) -> ImportanceWeights:
    """Per-step weights zeta_new / zeta_old (zeta = 1 - c) of samples taken under c_old."""
    _check_cost(c_new, "c_new")
    if c_new.shape != c_old.shape:
        raise ValueError(f"c_new {tuple(c_new.shape)} and c_old {tuple(c_old.shape)} differ")
    with torch.no_grad():
        ratio = (1.0 - c_new).clamp_min(_EPS) / (1.0 - c_old).clamp_min(_EPS)
        w = ratio / ratio.mean()
        log_w = torch.log(w.clamp_min(_EPS))
        return ImportanceWeights(w, float((-log_w).mean()), float((w * log_w).mean()))


def icrl_backward_loss(
    c_expert: torch.Tensor,
    c_nominal: torch.Tensor,
    weights: torch.Tensor,
    regularization: float,
    expert_trajectories: int,
    nominal_trajectories: int,
) -> torch.Tensor:
    """Minus the max-ent log-likelihood of the expert plus the cost regularizer, per trajectory:

        (-sum_E log(1 - c) + reg sum_E c) / N_E + (sum_N w log(1 - c) + reg sum_N c) / N_N

    over the steps of N_E expert and N_N agent (nominal) trajectories, `weights` the (mean-1)
    importance weights of the agent steps. The likelihood of a trajectory is the product over
    its steps, so sums per trajectory (not means per step) are what its gradient needs: a
    per-step mean over-weights the shorter set's shared cells (start cells, the goal). With
    equal lengths T this is T times the per-step form of Malik et al.'s code (same Adam steps).
    """
    _check_cost(c_expert, "c_expert")
    _check_cost(c_nominal, "c_nominal")
    if weights.shape != c_nominal.shape:
        raise ValueError(
            f"weights {tuple(weights.shape)} and c_nominal {tuple(c_nominal.shape)} differ"
        )
    if regularization < 0:
        raise ValueError(f"regularization must be >= 0, got {regularization}")
    if expert_trajectories < 1 or nominal_trajectories < 1:
        raise ValueError(
            f"need >= 1 trajectory per side, got {expert_trajectories} and {nominal_trajectories}"
        )
    log_zeta_e = torch.log((1.0 - c_expert).clamp_min(_EPS))
    log_zeta_n = torch.log((1.0 - c_nominal).clamp_min(_EPS))
    expert = (-log_zeta_e + regularization * c_expert).sum() / expert_trajectories
    nominal = (weights.detach() * log_zeta_n + regularization * c_nominal).sum()
    return expert + nominal / nominal_trajectories


def quantile_levels(n: int) -> torch.Tensor:
    """The QR-DQN quantile midpoints tau_i = (2i + 1) / (2n), i = 0..n-1."""
    if n < 1:
        raise ValueError(f"need at least one quantile, got {n}")
    return (2.0 * torch.arange(n, dtype=torch.float32) + 1.0) / (2.0 * n)


def quantile_huber_loss(
    pred: torch.Tensor, target: torch.Tensor, kappa: float = 1.0
) -> torch.Tensor:
    """QR-DQN loss of predicted atoms pred (B, N) against target samples target (B, M).

    mean over batch of sum_i mean_j |tau_i - 1[u_ij < 0]| * H_kappa(u_ij) / kappa, with
    u_ij = target_j - pred_i and H the Huber loss (kappa = 0: the plain quantile loss).
    The target carries no gradient (a TD target).

    Computed from the sorted targets instead of the B x N x M pairs: for each atom the
    targets split into four runs (u < -kappa, -kappa <= u < 0, 0 <= u <= kappa, u > kappa)
    on each of which the loss is linear or quadratic in the target, so prefix sums of t and
    t^2 (float64) give the loss and its gradient in O(B (N + M) log(N + M)) instead of the
    dense pairs' O(B N M) memory traffic (benchmarks/quantile_loss_speed.py compares them).
    """
    if pred.ndim != 2 or target.ndim != 2 or pred.shape[0] != target.shape[0]:
        raise ValueError(
            f"pred (B, N) and target (B, M) expected, got {tuple(pred.shape)} "
            f"and {tuple(target.shape)}"
        )
    if kappa < 0:
        raise ValueError(f"kappa must be >= 0, got {kappa}")
    return _SortedQuantileHuber.apply(pred, target.detach(), float(kappa))


def _target_counts(ts: np.ndarray, below: np.ndarray, at_or_below: np.ndarray) -> np.ndarray:
    """Per row, how many of the sorted targets ts (B, M) lie strictly under each query of
    `below` and at or under each query of `at_or_below` (both (B, *)); columns in that order.

    One argsort of queries and targets together: a query's count is the number of targets
    sorted before it. A stable sort with `below` first and `at_or_below` last puts tied
    targets after the first kind and before the second. Without `at_or_below` queries tied
    targets may fall either side, which the callers accept only where the loss is smooth.
    (Flat indexing and int32 sums: NumPy's per-axis gather/scatter are slower at this size.)
    """
    b, nb, m = ts.shape[0], below.shape[1], ts.shape[1]
    values = np.concatenate([below, ts, at_or_below], axis=1)
    width = values.shape[1]
    order = np.argsort(values, axis=1, kind="stable" if at_or_below.shape[1] else "quicksort")
    is_target = (order >= nb) & (order < nb + m)
    before = np.cumsum(is_target, axis=1, dtype=np.int32)
    counts = np.empty((b, width), dtype=np.intp)
    counts.ravel()[order + np.arange(0, b * width, width)[:, None]] = before
    return np.concatenate([counts[:, :nb], counts[:, nb + m :]], axis=1)


def _sorted_quantile_huber(
    p: np.ndarray, target: np.ndarray, kappa: float
) -> tuple[float, np.ndarray]:
    """Summed loss and its gradient in p, float64, before the 1 / (B M) scaling."""
    b, n = p.shape
    m = target.shape[1]
    ts = np.sort(target, axis=1)
    s1 = np.zeros((b, m + 1))
    np.cumsum(ts, axis=1, out=s1[:, 1:])  # s1[:, j] = sum of t_<j
    tau = (2.0 * np.arange(n) + 1.0) / (2.0 * n)
    under = 1.0 - tau  # weight of targets under the atom (u < 0)
    total = s1[:, -1:]

    rows = np.arange(0, b * (m + 1), m + 1)[:, None]

    def prefix(sums: np.ndarray, count: np.ndarray) -> np.ndarray:
        return sums.ravel()[count + rows]  # sums[row, count]

    if kappa == 0:
        # u = 0 ties must count on neither side: |u| has gradient 0 there.
        counts = _target_counts(ts, p, p)
        lo, hi = counts[:, :n], counts[:, n:]
        n_above = m - hi
        loss = under * (lo * p - prefix(s1, lo)) + tau * (total - prefix(s1, hi) - n_above * p)
        return float(loss.sum()), under * lo - tau * n_above
    # The loss is continuously differentiable in u away from u = 0, where both sides'
    # terms vanish, so a tied target may sit in either neighbouring run.
    k = kappa
    s2 = np.zeros((b, m + 1))
    np.cumsum(ts * ts, axis=1, out=s2[:, 1:])
    counts = _target_counts(ts, np.concatenate([p - k, p, p + k], axis=1), np.empty((b, 0)))
    a, mid, z = counts[:, :n], counts[:, n : 2 * n], counts[:, 2 * n :]
    s1a, s1m, s1z = prefix(s1, a), prefix(s1, mid), prefix(s1, z)
    s2a, s2m, s2z = prefix(s2, a), prefix(s2, mid), prefix(s2, z)

    def squares(s2_run: np.ndarray, s1_run: np.ndarray, count: np.ndarray) -> np.ndarray:
        # sum over a run of (t - p)^2, clamped at 0 against the prefix sums' rounding
        return np.maximum(s2_run - 2.0 * p * s1_run + count * p * p, 0.0)

    far_under = a * (p - 0.5 * k) - s1a  # sum of |u| - k/2
    near_under = squares(s2m - s2a, s1m - s1a, mid - a) / (2.0 * k)
    near_over = squares(s2z - s2m, s1z - s1m, z - mid) / (2.0 * k)
    far_over = (total - s1z) - (m - z) * (p + 0.5 * k)
    loss = under * (far_under + near_under) + tau * (near_over + far_over)
    grad = under * (a + ((mid - a) * p - (s1m - s1a)) / k) + tau * (
        ((z - mid) * p - (s1z - s1m)) / k - (m - z)
    )
    return float(loss.sum()), grad


class _SortedQuantileHuber(torch.autograd.Function):
    """The quantile Huber loss with its gradient in pred, both from prefix sums (NumPy:
    its small-array sorts are faster than torch's on CPU)."""

    @staticmethod
    def forward(ctx: Any, pred: torch.Tensor, target: torch.Tensor, kappa: float) -> torch.Tensor:
        b, m = pred.shape[0], target.shape[1]
        p = pred.detach().cpu().numpy().astype(np.float64)
        t = target.detach().cpu().numpy().astype(np.float64)
        loss, grad = _sorted_quantile_huber(p, t, kappa)
        scale = 1.0 / (m * b)
        ctx.save_for_backward(torch.from_numpy(grad * scale).to(pred.dtype))
        return torch.tensor(loss * scale, dtype=pred.dtype)

    @staticmethod
    def backward(ctx: Any, grad_output: torch.Tensor) -> tuple[torch.Tensor | None, ...]:
        (grad,) = ctx.saved_tensors
        return grad_output * grad, None, None


def value_at_risk(atoms: torch.Tensor, level: float) -> torch.Tensor:
    """VaR_level of each row of quantile atoms (B, N) at levels quantile_levels(N).

    The atoms are sorted first (a network's atoms need not be monotone), then interpolated
    linearly between the two levels around `level` (clamped to the outermost atoms).
    """
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must lie in (0, 1), got {level}")
    if atoms.ndim != 2:
        raise ValueError(f"atoms must be (B, N), got {tuple(atoms.shape)}")
    n = atoms.shape[1]
    sorted_atoms = torch.sort(atoms, dim=1).values
    if n == 1:
        return sorted_atoms[:, 0]
    position = min(max(level * n - 0.5, 0.0), n - 1.0)
    lo = int(position)
    hi = min(lo + 1, n - 1)
    frac = position - lo
    return (1.0 - frac) * sorted_atoms[:, lo] + frac * sorted_atoms[:, hi]
