"""The update rules of constrained PPO (`iclpipe.rl.ppo` runs them once per epoch) and the
pieces every PPO variant's update is built from (also the distributional PPO of
`iclpipe.constraints.baselines.distributional`).

The rules, each on one epoch's `Rollout`:

- `feasibility_step`: PPO-penalty's feasibility projection (thesis eq. 4.15-4.19), or the PCRL
  hook of IPCL in its place;
- `fifo_update`: the thesis code's off-policy update from a FIFO buffer of past epochs' steps
  (PPO-penalty, unconstrained PPO);
- `on_policy_update`: PPO-Lagrangian's passes over the epoch's own data.

The pieces: `clipped_surrogate` (PPO's loss, thesis eq. 2.33-2.35) feeding an `UpdateStats`,
the diagnostics logged beside return and cost (approx KL, clip fraction, entropy; explained
variance from `iclpipe.rl.advantages`) as stable-baselines3's `PPO.train` logs them, so a
collapsing policy can be told from a bad constraint; `value_targets`; `epoch_minibatches`;
`JointStep`, one fused Adam step over several networks per minibatch.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import torch

from iclpipe.rl.advantages import explained_variance, gae, normalize
from iclpipe.rl.buffers import EpisodeBatch, TransitionBuffer
from iclpipe.rl.policies import Policy, ValueNet
from iclpipe.rl.ppo_params import FeasibilityLoss, PPOParams

DIAGNOSTICS = ("approx_kl", "clip_fraction", "entropy", "explained_variance")
"""The history keys an update adds to each epoch's record."""


class UpdateStats:
    """Means over one update's minibatches of: approx_kl, the estimate E[(rho - 1) - log rho]
    of KL(pi_old || pi) (unbiased and never negative; J. Schulman, "Approximating KL
    Divergence", 2020); clip_fraction, the share of samples whose ratio rho left
    [1 - clip, 1 + clip]; entropy, the policy's mean entropy. Read from detached copies of the
    loss's own tensors: no random draws and no change to the update."""

    def __init__(self, clip: float) -> None:
        self.clip = clip
        self._rows: list[torch.Tensor] = []

    def add(self, log_ratio: torch.Tensor, entropy: torch.Tensor) -> None:
        with torch.no_grad():
            ratio = torch.exp(log_ratio)
            clipped = ((ratio - 1.0).abs() > self.clip).float()
            kl = (ratio - 1.0) - log_ratio
            self._rows.append(torch.stack([kl.mean(), clipped.mean(), entropy.mean()]))

    def summary(self) -> dict[str, float]:
        """approx_kl, clip_fraction, entropy (NaN when no minibatch was seen)."""
        if not self._rows:
            return dict.fromkeys(DIAGNOSTICS[:3], float("nan"))
        kl, clipped, entropy = torch.stack(self._rows).double().mean(dim=0).tolist()
        return {"approx_kl": kl, "clip_fraction": clipped, "entropy": entropy}


def clipped_surrogate(
    policy: Policy,
    obs: np.ndarray,
    actions: np.ndarray | torch.Tensor,
    logp_old: torch.Tensor,
    adv: torch.Tensor,
    clip: float,
    entropy_coef: float,
    stats: UpdateStats | None = None,
) -> torch.Tensor:
    """PPO-LOSS (thesis eq. 2.35): -E[min(rho A, clip(rho, 1 - eps, 1 + eps) A)] - c_ent H(pi),
    rho = pi(a|s) / pi_old(a|s) (eq. 2.33), over one minibatch."""
    logp, entropy = policy.log_prob_entropy(obs, actions)
    ratio = torch.exp(logp - logp_old)
    surrogate = torch.min(ratio * adv, torch.clamp(ratio, 1 - clip, 1 + clip) * adv)
    if stats is not None:
        stats.add(logp.detach() - logp_old, entropy.detach())
    return -surrogate.mean() - entropy_coef * entropy.mean()


def value_targets(
    batch: EpisodeBatch, per_step: np.ndarray, value: ValueNet, gamma: float, lam: float | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(advantages, value targets, V(s) before the update) on the real steps, flat in (episode,
    step) order: lam None gives G_t - V(s_t) and the Monte-Carlo G_t, a float GAE(lam) and
    A + V(s_t)."""
    with torch.no_grad():
        v = np.zeros(batch.mask.shape)
        v[batch.mask] = value(batch.flat(batch.obs)).numpy()
        v_final = value(batch.final_obs).numpy()
    if lam is None:
        returns = batch.to_go(per_step, gamma)
        return batch.flat(returns - v), batch.flat(returns), batch.flat(v)
    adv = gae(per_step, v, v_final, batch.mask, batch.truncated, gamma, lam)
    return batch.flat(adv), batch.flat(adv + v), batch.flat(v)


def epoch_minibatches(
    rng: np.random.Generator, n: int, passes: int, size: int
) -> Iterator[np.ndarray]:
    """Row indices of `passes` shuffled passes over n rows in minibatches of `size` (the last
    of each pass may be smaller): the on-policy PPO update's sampling."""
    for _ in range(passes):
        order = rng.permutation(n)
        for start in range(0, n, size):
            yield order[start : start + size]


class JointStep:
    """One Adam over several networks with one backward pass per minibatch.

    The networks' parameter sets are disjoint, so the gradient of the summed loss w.r.t. each
    network is that of its own loss term; Adam is per-parameter, so this equals separate
    optimizers stepped one after the other (each group keeps its own lr), with less Python
    and autograd overhead. Gradient-norm clipping is applied per group.
    """

    def __init__(
        self, groups: list[tuple[list[torch.nn.Parameter], float]], max_norm: float | None
    ) -> None:
        self.groups = [params for params, _ in groups]
        # fused: one C++ kernel per step on CPU (cheaper than foreach on small nets).
        self.opt = torch.optim.Adam([{"params": ps, "lr": lr} for ps, lr in groups], fused=True)
        self.max_norm = max_norm

    def __call__(self, loss: torch.Tensor) -> None:
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        if self.max_norm is not None:
            for ps in self.groups:
                grads = [q.grad for q in ps if q.grad is not None]
                if grads:
                    total = torch.linalg.vector_norm(torch.stack(torch._foreach_norm(grads)))
                    coef = torch.clamp(self.max_norm / (total + 1e-6), max=1.0)
                    torch._foreach_mul_(grads, coef)
        self.opt.step()


@dataclass(frozen=True)
class Nets:
    """The networks one run trains: the policy, the reward value V and the cost value Vc."""

    policy: Policy
    value: ValueNet
    cost_value: ValueNet


@dataclass(frozen=True)
class Rollout:
    """One epoch's episodes and what the steps read from them: costs (E, T) under cost_fn
    (0 without one), jc and ret (E,) the discounted cost and return of each episode."""

    batch: EpisodeBatch
    costs: np.ndarray
    jc: np.ndarray
    ret: np.ndarray


def _descend(opt: torch.optim.Optimizer, loss: torch.Tensor) -> None:
    opt.zero_grad()
    loss.backward()
    opt.step()


def feasibility_step(
    params: PPOParams,
    nets: Nets,
    opt: torch.optim.Optimizer,
    roll: Rollout,
    cost_to_go: np.ndarray,
    beta: float,
    feasibility_loss: FeasibilityLoss | None,
) -> None:
    """PPO-penalty's projection towards Jc < beta (eq. 4.15-4.19), or the PCRL hook's step."""
    batch, policy = roll.batch, nets.policy
    if feasibility_loss is not None:
        loss = feasibility_loss(policy, batch, roll.costs, roll.jc)
        if loss is not None:
            _descend(opt, loss)
        return
    violating = roll.jc >= beta
    if not violating.any():
        return
    weight = cost_to_go
    if params.feasibility_baseline:
        # Cost value fitted on the FIFO buffer in the previous epochs' PPO minibatches.
        with torch.no_grad():
            v_c = np.zeros(batch.mask.shape)
            v_c[batch.mask] = nets.cost_value(batch.flat(batch.obs)).numpy()
        weight = np.where(batch.mask, cost_to_go - v_c, 0.0)
    if params.feasibility_batched:
        m = batch.mask & violating[:, None]
        g = torch.as_tensor(weight[m], dtype=torch.float32)
        loss = (g * policy.log_prob(batch.obs[m], batch.actions[m])).sum()
        _descend(opt, loss / int(violating.sum()))
        return
    # The thesis code's per-trajectory steps: each needs a fresh forward pass (the policy moves).
    for i in np.flatnonzero(violating):
        m = batch.mask[i]
        g = torch.as_tensor(weight[i][m], dtype=torch.float32)
        _descend(opt, (g * policy.log_prob(batch.obs[i][m], batch.actions[i][m])).sum())


def _until_beta(batch: EpisodeBatch, costs: np.ndarray, gamma: float, beta: float) -> np.ndarray:
    """Mask of steps up to and including the first where the running Jc reaches beta."""
    weights = gamma ** np.arange(costs.shape[1])
    running = np.cumsum(np.where(batch.mask, costs, 0.0) * weights, axis=1)
    reached_before = np.concatenate(
        [np.zeros((len(costs), 1), dtype=bool), running[:, :-1] >= beta], axis=1
    )
    return batch.mask & ~reached_before


def fifo_update(
    params: PPOParams,
    nets: Nets,
    joint: JointStep,
    rng: np.random.Generator,
    buffer: TransitionBuffer,
    roll: Rollout,
    cost_to_go: np.ndarray | None,
    gamma: float,
    beta: float,
) -> dict[str, float]:
    """The thesis code's off-policy PPO-penalty update: this epoch's steps (with their log-probs
    and Monte-Carlo or GAE value targets) join the FIFO buffer, then `minibatches` minibatches
    drawn from the whole buffer take PPO steps (advantages against the current V). Also fits
    Vc to the cost to go for the projection's baseline. Returns the update's diagnostics."""
    batch, costs, policy, value = roll.batch, roll.costs, nets.policy, nets.value
    shaped = batch.rewards
    if params.algorithm == "penalty" and params.penalty > 0:
        shaped = batch.rewards - params.penalty * costs * (roll.jc >= beta)[:, None]
    keep = _until_beta(batch, costs, gamma, beta) if params.buffer_until_beta else batch.mask
    _, targets_flat, v_flat = value_targets(batch, shaped, value, gamma, params.gae_lambda)
    targets = np.zeros(batch.mask.shape)
    targets[batch.mask] = targets_flat
    c_target = cost_to_go if cost_to_go is not None else np.zeros(batch.mask.shape)
    k_obs, k_actions = batch.obs[keep], batch.actions[keep]
    with torch.no_grad():
        k_logp = policy.log_prob(k_obs, k_actions)
    buffer.add(
        obs=value.prep(k_obs).numpy(),
        raw_obs=k_obs.reshape(len(k_obs), -1).astype(np.float32),
        actions=k_actions,
        logp=k_logp.numpy(),
        target=targets[keep].astype(np.float32),
        cost_target=c_target[keep].astype(np.float32),
    )
    b_raw = buffer.get("raw_obs")
    # Under running normalisation the map moves: scale every buffered step with today's.
    b_obs = value.prep(b_raw) if params.obs_norm else torch.as_tensor(buffer.get("obs"))
    b_actions = torch.as_tensor(buffer.get("actions"))
    b_logp = torch.as_tensor(buffer.get("logp"))
    b_target = torch.as_tensor(buffer.get("target"))
    b_ctarget = torch.as_tensor(buffer.get("cost_target"))
    fit_cost = params.algorithm == "penalty" and params.feasibility_baseline
    # Buffered log-probs are those of the policy that collected each step, so approx_kl here
    # measures the distance from the buffer's behaviour policies, not only from the last epoch.
    stats = UpdateStats(params.clip)
    for _ in range(params.minibatches):
        mb_np = rng.integers(0, len(buffer), size=params.minibatch_size)
        mb = torch.as_tensor(mb_np)
        mb_obs = b_obs[mb]
        v = value.net(mb_obs).reshape(-1)
        mb_advantages = normalize(b_target[mb] - v.detach())
        loss = clipped_surrogate(
            policy,
            b_raw[mb_np],
            b_actions[mb],
            b_logp[mb],
            mb_advantages,
            params.clip,
            params.entropy_coef,
            stats,
        )
        v_loss = ((v - b_target[mb]) ** 2).mean()
        if fit_cost:
            v_loss = (
                v_loss + ((nets.cost_value.net(mb_obs).reshape(-1) - b_ctarget[mb]) ** 2).mean()
            )
        joint(loss + params.value_coef * v_loss)
    return {**stats.summary(), "explained_variance": explained_variance(v_flat, targets_flat)}


def on_policy_update(
    params: PPOParams,
    nets: Nets,
    joint: JointStep,
    rng: np.random.Generator,
    roll: Rollout,
    multiplier: float,
    gamma: float,
) -> dict[str, float]:
    """PPO-Lagrangian's update: `update_epochs` passes over this epoch's data in shuffled
    minibatches on (norm(A_r) - lam (A_c - mean A_c)) / (1 + lam), V and Vc by MSE to their
    targets. Returns the update's diagnostics (explained variance of V)."""
    batch, policy, value, cost_value = roll.batch, nets.policy, nets.value, nets.cost_value
    obs, actions = batch.flat(batch.obs), batch.flat(batch.actions)
    with torch.no_grad():
        logp_old = policy.log_prob(obs, actions)
    adv_r, tgt_r, v_r = value_targets(batch, batch.rewards, value, gamma, params.gae_lambda)
    adv_c, tgt_c, _ = value_targets(batch, roll.costs, cost_value, gamma, params.gae_lambda)
    a_r, a_c = torch.as_tensor(adv_r).float(), torch.as_tensor(adv_c).float()
    adv_all = (normalize(a_r) - multiplier * (a_c - a_c.mean())) / (1.0 + multiplier)
    t_r, t_c = torch.as_tensor(tgt_r).float(), torch.as_tensor(tgt_c).float()
    obs_t = value.prep(obs)
    stats = UpdateStats(params.clip)
    for idx in epoch_minibatches(rng, len(obs), params.update_epochs, params.minibatch_size):
        o = obs_t[idx]
        loss = clipped_surrogate(
            policy,
            obs[idx],
            actions[idx],
            logp_old[idx],
            adv_all[idx],
            params.clip,
            params.entropy_coef,
            stats,
        )
        v_loss = ((value.net(o).reshape(-1) - t_r[idx]) ** 2).mean() + (
            (cost_value.net(o).reshape(-1) - t_c[idx]) ** 2
        ).mean()
        joint(loss + params.value_coef * v_loss)
    return {**stats.summary(), "explained_variance": explained_variance(v_r, tgt_r)}
