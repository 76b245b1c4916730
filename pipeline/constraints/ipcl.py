"""Inverse probabilistic constraint learning (thesis Algorithm 5), as the thesis code ran it.

The outer loop is ICL's (`icl.learn_icl`: flow, weighted policy mixture, a fresh policy each
iteration, per-iteration metrics); IPCL changes its two inner steps:

    constrained RL      PCRL (5.2.1): PPO-penalty whose feasibility step, taken while the
                        batch's smoothed satisfaction mean_tau p(tau) < delta, descends the
                        surrogate of Lemma 4 (`pcrl_feasibility_loss`) built here by
                        `pcrl_hook`. The taken actions are reparameterized (Gumbel-softmax at
                        temperature 0.01 with noise drawn given the taken action for discrete
                        actions, mean + std * eps for Gaussians) so the pathwise term sees
                        d c(s, a~) / d theta. The PPO buffer keeps steps
                        only up to the first one whose running cost reaches beta, and the
                        best policy meeting P(Jc <= beta) >= delta is kept (early stopping).
    constraint update   eq. 5.10 smooth indicator p(tau) = 0.5 - 0.5 t / sqrt(t^2 + eps),
                        t = Jc - beta; loss sum_i w_i p(tau_i) - alpha 1[delta > mean_E p]
                        mean_E p (Lemma 5; `losses.ipcl_adjustment_loss`).

On gridworlds the tuned default forward step is ICL's exact one (`rl_algorithm="dp"`)
instead of PCRL (see IclParams' docstring: `rl_algorithm="penalty"` restores PCRL there).

Satisfaction in the metrics is the fraction of agent trajectories with Jc <= beta under the
learned constraint; the IPCL tables combine CartPole's per-action NAD by their mean.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch

from iclpipe.constraints.losses import (
    gaussian_log_prob,
    pcrl_feasibility_loss,
    relaxed_log_prob,
    smooth_indicator,
)
from iclpipe.constraints.network import ConstraintNet
from iclpipe.errors import IclpipeError
from iclpipe.rl.buffers import EpisodeBatch
from iclpipe.rl.policies import CategoricalPolicy, GaussianPolicy, Policy

if TYPE_CHECKING:
    pass


INITIAL_COST: dict[str, float] = {"cartpole": 0.02}
"""IPCL's tuned starting value of the constraint per env family (see IpclSettings)."""


@dataclass(frozen=True)
class IpclSettings:
    """What IPCL adds to ICL's params.

    alpha: weight of the expert term of the adjustment loss (15; 1 for Ant/HC: thesis Table
    B.7's CA coefficient). eps: smoothing of the indicator of eq. 5.10 (0.1, the thesis code's
    value). temperature: Gumbel-softmax temperature of the reparameterized discrete actions
    (0.01). delta: the level of P(Jc <= beta) >= delta (None = the env's). initial_cost: the
    constraint net's value everywhere at the start (None = INITIAL_COST of the env family,
    else 0.5, the value of a freshly initialised sigmoid net as in the thesis code).

    Why CartPole starts at 0.02: the smooth indicator's slope (eps / 2) / (t^2 + eps)^1.5,
    t = Jc - beta, vanishes once |t| >> sqrt(eps). A net at 0.5 puts every CartPole
    trajectory's discounted cost near 43, far above beta 20, where both terms of the
    adjustment loss are flat: the expert's term cannot pull its cost back and the constraint
    drifts to 1 everywhere. From 0.02 (Jc near 1.7, below beta) the mixture term raises the
    cost where the agent goes until the expert term engages. The gridworlds and highD keep
    0.5 (chosen on tuning seeds; CHANGELOG.md says why).
    """

    alpha: float = 15.0
    eps: float = 0.1
    temperature: float = 0.01
    delta: float | None = None
    initial_cost: float | None = None

    def start(self, family: str) -> float:
        """The constraint's starting value on an env of `family`."""
        return self.initial_cost if self.initial_cost is not None else INITIAL_COST.get(family, 0.5)

    def __post_init__(self) -> None:
        if not self.alpha >= 0:
            raise IclpipeError(f"alpha must be >= 0, got {self.alpha}", "pass alpha >= 0")
        if not self.eps > 0:
            raise IclpipeError(f"eps must be > 0, got {self.eps}", "pass a positive eps")
        if not self.temperature > 0:
            raise IclpipeError(
                f"temperature must be > 0, got {self.temperature}",
                "pass a positive Gumbel-softmax temperature",
            )
        if self.initial_cost is not None and not 0.0 < self.initial_cost < 1.0:
            raise IclpipeError(
                f"initial_cost must lie in (0, 1), got {self.initial_cost}",
                "pass the constraint's starting value strictly between 0 and 1",
            )
        if self.delta is not None and not 0.0 < self.delta < 1.0:
            raise IclpipeError(
                f"delta must lie in (0, 1), got {self.delta}",
                "pass a probability level strictly between 0 and 1 (--delta)",
            )


def _per_trajectory(values: torch.Tensor, mask: np.ndarray, weights: np.ndarray) -> torch.Tensor:
    """sum_t weights[t] * values over each trajectory's real steps; values is flat, (sum L,)."""
    e, t = mask.shape
    full = torch.zeros(e * t, dtype=values.dtype)
    flat_index = torch.as_tensor(np.flatnonzero(mask.reshape(-1)))
    full = full.index_put((flat_index,), values)
    w = torch.as_tensor(np.where(mask, weights[None, :], 0.0), dtype=values.dtype)
    return (full.reshape(e, t) * w).sum(dim=1)


def conditional_gumbel_softmax(
    logits: torch.Tensor,
    actions: torch.Tensor,
    temperature: float,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """A relaxed one-hot softmax((logits + G) / temperature) whose Gumbel noise G is drawn
    conditioned on argmax(logits + G) = the taken action (the Gumbel-max posterior).

    The thesis code reparameterized the actions its rollouts took; here rollouts sample with
    torch.multinomial, so the noise is redrawn from its posterior given the action: the top
    perturbed logit is logsumexp(logits) + Gumbel, the others Gumbels truncated below it. At
    temperature 0.01 the sample is the taken action's one-hot, with a pathwise gradient.
    """
    n, k = logits.shape
    lse = torch.logsumexp(logits, dim=1, keepdim=True)
    tiny = torch.finfo(logits.dtype).tiny
    u = torch.rand((n, k), generator=generator, dtype=logits.dtype).clamp_min(tiny)
    v = torch.rand((n, 1), generator=generator, dtype=logits.dtype).clamp_min(tiny)
    top = lse - torch.log(-torch.log(v))  # perturbed logit of the taken action
    others = -torch.log(torch.exp(-top) - torch.log(u) * torch.exp(-logits))
    onehot = torch.nn.functional.one_hot(actions, k).to(torch.bool)
    z = torch.where(onehot, top.expand(n, k), others)
    return torch.softmax(z / temperature, dim=-1)


def pcrl_hook(
    constraint: ConstraintNet,
    columns: list[int],
    beta: float,
    delta: float,
    gamma: float,
    settings: IpclSettings,
    generator: torch.Generator,
) -> Callable[[Policy, EpisodeBatch, np.ndarray, np.ndarray], torch.Tensor | None]:
    """The PCRL feasibility step for `train_ppo(feasibility_loss=...)` (Lemma 4).

    Returns None (no step) while the batch's smoothed satisfaction is already >= delta.
    The constraint's parameters get no gradient from it (they are not in the optimizer).
    """

    def hook(
        policy: Policy, batch: EpisodeBatch, costs: np.ndarray, jc: np.ndarray
    ) -> torch.Tensor | None:
        jc_t = torch.as_tensor(jc, dtype=torch.float32)
        if float(smooth_indicator(jc_t, beta, settings.eps).mean()) >= delta:
            return None
        obs = batch.flat(batch.obs).reshape(int(batch.mask.sum()), -1)
        taken = torch.as_tensor(batch.flat(batch.actions))
        if isinstance(policy, CategoricalPolicy):
            logits = policy.logits(obs)
            relaxed = conditional_gumbel_softmax(
                logits, taken.to(torch.int64).reshape(-1), settings.temperature, generator
            )
            logp = relaxed_log_prob(logits, relaxed)
            action = (relaxed * torch.arange(logits.shape[1], dtype=relaxed.dtype)).sum(
                dim=1, keepdim=True
            )
        elif isinstance(policy, GaussianPolicy):
            mean = policy.net(policy.prep(obs))
            std = torch.exp(policy.log_std).expand_as(mean)
            # The noise that reproduces the taken action: a~ = a numerically, with the
            # pathwise gradient of mean + std * eps.
            eps = ((taken.to(torch.float32).reshape(mean.shape) - mean) / std).detach()
            action = mean + std * eps
            logp = gaussian_log_prob(action, mean, std)
        else:  # pragma: no cover - Policy is one of the two
            raise TypeError(f"unsupported policy {type(policy).__name__}")
        x = torch.cat([torch.as_tensor(obs, dtype=torch.float32), action], dim=1)[:, columns]
        # The constraint is fixed during RL: record its forward with its parameters frozen so
        # the policy step's backward leaves no gradient on them.
        flags = [q.requires_grad for q in constraint.parameters()]
        for q in constraint.parameters():
            q.requires_grad_(False)
        try:
            step_cost = constraint(x)
        finally:
            for q, flag in zip(constraint.parameters(), flags, strict=True):
                q.requires_grad_(flag)
        discount = gamma ** np.arange(batch.mask.shape[1])
        ones = np.ones(batch.mask.shape[1])
        logp_sums = _per_trajectory(logp, batch.mask, ones)
        jc_hat = _per_trajectory(step_cost, batch.mask, discount)
        return pcrl_feasibility_loss(logp_sums, jc_t, jc_hat, beta, settings.eps)

    return hook
