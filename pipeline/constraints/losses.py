"""Losses of constraint adjustment (ICL, IPCL) and of the PCRL feasibility step.

All take per-trajectory discounted costs Jc (tensors of shape (N,), differentiable in the
constraint's parameters where a gradient is wanted; see `trajectories.discounted_costs`).

- ICL penalty adjustment (eq. 4.20): -sum_i w_i Jc(tau_i) + lambda * hinge, the hinge
  relu(Jc(tau_E) - beta) taken per expert trajectory and averaged (the gridworld code) or on
  the mean expert cost (the other environments). lambda = 15 in the code.
- ICL Lagrangian adjustment (Appendix A.3, eq. A.1): -sum_i w_i Jc(tau_i) +
  lambda * (mean_E Jc - beta) for the constraint, projected gradient descent on lambda.
- IPCL: the smooth indicator h (eq. 5.10) approximates 1[Jc <= beta]; adjustment loss
  (Algorithm 5 line 12, as coded) sum_i w_i p(tau_i) - alpha * 1[delta > mean_E p] * mean_E p.
- PCRL feasibility (Lemma 4): a surrogate whose gradient in the policy parameters is
  -grad P(Jc <= beta); its second term needs Jc differentiable in the actions, obtained by
  reparameterizing them (Gumbel-softmax for discrete actions, rsample for Gaussians).
"""

from __future__ import annotations

import math
from typing import Literal

import torch

Hinge = Literal["per_trajectory", "mean"]


def _check_weights(jc_mix: torch.Tensor, weights: torch.Tensor) -> None:
    if jc_mix.shape != weights.shape or jc_mix.ndim != 1:
        raise ValueError(
            f"jc_mix {tuple(jc_mix.shape)} and weights {tuple(weights.shape)} "
            "must be equal-length vectors"
        )


def expert_hinge(jc_expert: torch.Tensor, beta: float, hinge: Hinge) -> torch.Tensor:
    """mean_j relu(Jc_j - beta) ("per_trajectory") or relu(mean_j Jc_j - beta) ("mean")."""
    if hinge == "per_trajectory":
        return torch.relu(jc_expert - beta).mean()
    if hinge == "mean":
        return torch.relu(jc_expert.mean() - beta)
    raise ValueError(f"hinge must be 'per_trajectory' or 'mean', not {hinge!r}")


def icl_adjustment_loss(
    jc_mix: torch.Tensor,
    weights: torch.Tensor,
    jc_expert: torch.Tensor,
    beta: float,
    penalty: float = 15.0,
    hinge: Hinge = "per_trajectory",
) -> torch.Tensor:
    """Eq. 4.20: raise the mixture's cost, keep the expert's cost within beta."""
    _check_weights(jc_mix, weights)
    return -(weights * jc_mix).sum() + penalty * expert_hinge(jc_expert, beta, hinge)


def icl_lagrangian_loss(
    jc_mix: torch.Tensor,
    weights: torch.Tensor,
    jc_expert: torch.Tensor,
    beta: float,
    multiplier: float,
) -> torch.Tensor:
    """The constraint's side of eq. A.1 at a fixed multiplier lambda >= 0 (ascent on c)."""
    _check_weights(jc_mix, weights)
    if multiplier < 0:
        raise ValueError(f"the multiplier must be >= 0, got {multiplier}")
    return -(weights * jc_mix).sum() + multiplier * (jc_expert.mean() - beta)


def update_multiplier(multiplier: float, jc_expert_mean: float, beta: float, lr: float) -> float:
    """Descent on lambda in eq. A.1: d/d(lambda) = -(J_E - beta), projected onto lambda >= 0."""
    return max(0.0, multiplier + lr * (jc_expert_mean - beta))


def smooth_indicator(jc: torch.Tensor, beta: float, eps: float = 0.1) -> torch.Tensor:
    """h(Jc, beta) = 0.5 - 0.5 t / sqrt(t^2 + eps), t = Jc - beta: a smooth 1[Jc <= beta]."""
    if eps <= 0:
        raise ValueError(f"eps must be > 0, got {eps}")
    t = jc - beta
    return 0.5 - 0.5 * t / torch.sqrt(t * t + eps)


def smooth_indicator_grad(jc: torch.Tensor, beta: float, eps: float = 0.1) -> torch.Tensor:
    """dh/dJc = -(eps / 2) / (t^2 + eps)^(3/2), the factor of Lemmas 4 and 5."""
    t = jc - beta
    return -0.5 * eps / (t * t + eps) ** 1.5


def ipcl_adjustment_loss(
    jc_mix: torch.Tensor,
    weights: torch.Tensor,
    jc_expert: torch.Tensor,
    beta: float,
    delta: float,
    alpha: float = 15.0,
    eps: float = 0.1,
) -> torch.Tensor:
    """sum_i w_i p(tau_i) - alpha * 1[delta > mean_E p] * mean_E p (Algorithm 5, as coded).

    Lowers the mixture's satisfaction probability; while the expert's smoothed satisfaction
    is below delta, raises it. The indicator is not differentiated (it is the derivative of
    relu(delta - P_E) away from its kink, eq. 5.14).
    """
    _check_weights(jc_mix, weights)
    p_mix = smooth_indicator(jc_mix, beta, eps)
    p_expert = smooth_indicator(jc_expert, beta, eps).mean()
    active = float(delta > float(p_expert.detach()))
    return (weights * p_mix).sum() - alpha * active * p_expert


def pcrl_feasibility_loss(
    log_prob_sums: torch.Tensor,
    jc: torch.Tensor,
    jc_hat: torch.Tensor,
    beta: float,
    eps: float = 0.1,
) -> torch.Tensor:
    """Surrogate for the PCRL feasibility step (Lemma 4); minimize it to raise P(Jc <= beta).

    log_prob_sums: (N,) sum_t log pi(a~_t | s_t) of each trajectory, differentiable in the
        policy parameters (score-function term).
    jc: (N,) the trajectories' discounted costs, treated as constants (the weights h and
        eps / (t^2 + eps)^1.5).
    jc_hat: (N,) the discounted cost on the reparameterized actions a~, differentiable in
        the policy parameters through a~ (pathwise term).

    Returns -(mean(h * log_prob_sums) - 0.5 * mean(eps / (t^2 + eps)^1.5 * jc_hat)), whose
    gradient is minus the right side of eq. 5.15 estimated on the batch.
    """
    if not (log_prob_sums.shape == jc.shape == jc_hat.shape) or jc.ndim != 1:
        raise ValueError("log_prob_sums, jc and jc_hat must be equal-length vectors")
    jc_const = jc.detach()
    weight_h = smooth_indicator(jc_const, beta, eps)
    t = jc_const - beta
    weight_path = eps / (t * t + eps) ** 1.5
    loss1 = weight_h * log_prob_sums
    loss2 = weight_path * jc_hat
    return -(loss1.mean() - 0.5 * loss2.mean())


def gumbel_softmax(
    logits: torch.Tensor, temperature: float = 0.01, generator: torch.Generator | None = None
) -> torch.Tensor:
    """A relaxed one-hot sample softmax((logits + G) / temperature), G ~ Gumbel(0, 1).

    Written out (rather than `torch.nn.functional.gumbel_softmax`) so the noise comes from
    an explicit generator. At temperature 0.01 the sample is one-hot to float precision but
    still has a pathwise gradient in the logits.
    """
    if temperature <= 0:
        raise ValueError(f"temperature must be > 0, got {temperature}")
    u = torch.rand(logits.shape, generator=generator, dtype=logits.dtype)
    tiny = torch.finfo(logits.dtype).tiny
    exponential = -torch.log(u.clamp_min(tiny))
    gumbel = -torch.log(exponential.clamp_min(tiny))
    return torch.softmax((logits + gumbel) / temperature, dim=-1)


def relaxed_log_prob(logits: torch.Tensor, relaxed_onehot: torch.Tensor) -> torch.Tensor:
    """log pi(a~ | s) for a relaxed one-hot a~: sum_k a~_k log softmax(logits)_k."""
    return (relaxed_onehot * torch.log_softmax(logits, dim=-1)).sum(dim=-1)


def gaussian_rsample(
    mean: torch.Tensor, std: torch.Tensor, generator: torch.Generator | None = None
) -> torch.Tensor:
    """a~ = mean + std * N(0, I), differentiable in mean and std (VAE reparameterization)."""
    noise = torch.randn(mean.shape, generator=generator, dtype=mean.dtype)
    return mean + std * noise


def gaussian_log_prob(action: torch.Tensor, mean: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
    """log N(action; mean, diag(std^2)) summed over the last (action) dimension."""
    z = (action - mean) / std
    return (-0.5 * z * z - torch.log(std) - 0.5 * math.log(2.0 * math.pi)).sum(dim=-1)
