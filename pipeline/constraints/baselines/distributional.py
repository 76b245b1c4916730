"""Risk-sensitive constrained RL with a distributional cost critic (UAICRL's forward step).

A PPO-Lagrangian whose cost critic is a quantile network Z_c(s) (N atoms at the QR-DQN
levels), trained by the quantile Huber loss on the distributional TD target
c_t + gamma Z_c(s_{t+1}) (zero after a terminal step, Z_c(final obs) after a cut). The
constraint is on the value at risk of the discounted cost: VaR_delta(Z_c(s_0)) <= beta, i.e.
P(Jc <= beta) >= delta, the probabilistic constraint of the thesis's chapter 5:

    per epoch:
        collect whole episodes (one per lane); per-step costs from cost_fn
        lambda <- max(0, lambda + lr_lambda (mean_episodes VaR_delta(Z_c(s_0)) - beta))
        reward advantages: GAE on V(s); cost advantages: GAE on V_c(s) = VaR_delta(Z_c(s))
        PPO on (norm(A_r) - lambda (A_c - mean A_c)) / (1 + lambda); V by MSE, Z_c by QR

`DistributionalPPO` keeps its networks, optimizer, multiplier and env lanes between
`train(epochs, cost_fn)` calls, so an outer learner continues one policy across iterations.
GAE, the normalisation and the clipped surrogate are the main PPO's (`iclpipe.rl.advantages`,
`iclpipe.rl.updates`), and each epoch's record carries the same diagnostics (approx_kl,
clip_fraction, entropy, explained_variance of V).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import torch

from iclpipe.constraints.baselines.losses import quantile_huber_loss, value_at_risk
from iclpipe.envs.registry import get_spec, make_batched
from iclpipe.rl.advantages import explained_variance, gae, normalize
from iclpipe.rl.buffers import EpisodeBatch, collect_episodes
from iclpipe.rl.policies import ObsNet, ValueNet, mlp, obs_scaling
from iclpipe.rl.ppo import CostFn, PPOParams, make_policy
from iclpipe.rl.updates import JointStep, UpdateStats, clipped_surrogate, epoch_minibatches


@dataclass(frozen=True)
class DistributionalParams:
    """Settings of the risk-sensitive PPO-Lagrangian. delta: the VaR level; beta: its budget.
    n_quantiles: atoms of the cost critic; kappa: Huber threshold of the quantile loss.
    lr: policy (Table B.8: 3e-5); value_lr: reward value net and cost critic."""

    env_id: str
    delta: float
    beta: float
    seed: int = 0
    episodes_per_epoch: int = 40
    n_quantiles: int = 100
    kappa: float = 1.0
    hidden: tuple[int, ...] = (64, 64)
    activation: Literal["relu", "tanh"] = "relu"
    lr: float = 3e-5
    value_lr: float = 5e-4
    clip: float = 0.1
    entropy_coef: float = 0.01
    gae_lambda: float = 0.97
    update_epochs: int = 10
    minibatch_size: int = 64
    value_coef: float = 0.5
    max_grad_norm: float = 0.5
    multiplier_init: float = 0.1
    multiplier_lr: float = 0.01
    init_log_std: float = -0.5
    env_kwargs: tuple[tuple[str, Any], ...] = field(default=())

    def __post_init__(self) -> None:
        if not 0.0 < self.delta < 1.0:
            raise ValueError(f"delta must lie in (0, 1), got {self.delta}")
        for name in ("episodes_per_epoch", "n_quantiles", "update_epochs", "minibatch_size"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        for name in ("lr", "value_lr", "clip", "multiplier_lr", "max_grad_norm"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not 0.0 <= self.gae_lambda <= 1.0:
            raise ValueError(f"gae_lambda must lie in [0, 1], got {self.gae_lambda}")


class QuantileCritic(ObsNet):
    """Z_c(s): MLP obs -> hidden -> n_quantiles atoms of the discounted cost-to-go."""

    kind = "quantile"

    def __init__(
        self,
        obs_dim: int,
        n_quantiles: int,
        hidden: Sequence[int],
        activation: str,
        shift: np.ndarray,
        scale: np.ndarray,
    ) -> None:
        super().__init__(obs_dim, hidden, activation, shift, scale)
        self.net = mlp([obs_dim, *self.hidden, n_quantiles], activation)

    def forward(self, obs: np.ndarray | torch.Tensor) -> torch.Tensor:
        return self.net(self.prep(obs))


class DistributionalPPO:
    """The forward learner; call `train` repeatedly to continue the same policy."""

    def __init__(self, p: DistributionalParams) -> None:
        self.p = p
        self.spec = get_spec(p.env_id)
        self.gamma = float(self.spec.discount)
        self.venv = make_batched(
            p.env_id,
            p.episodes_per_epoch,
            seed=p.seed,
            autoreset_mode="Disabled",
            **dict(p.env_kwargs),
        )
        obs_space, act_space = self.venv.single_observation_space, self.venv.single_action_space
        shift, scale = obs_scaling(obs_space)
        shape = PPOParams(
            p.env_id, hidden=p.hidden, activation=p.activation, init_log_std=p.init_log_std
        )
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(p.seed)
            self.policy = make_policy(self.spec, shape, obs_space, act_space)
            self.value = ValueNet(len(shift), p.hidden, p.activation, shift, scale)
            self.critic = QuantileCritic(
                len(shift), p.n_quantiles, p.hidden, p.activation, shift, scale
            )
        # The main PPO's fused Adam step with per-group clipping: the same update as an Adam
        # and clip_grad_norm_ per group, with less CPU time (benchmarks/quantile_loss_speed.py).
        self.step: Callable[[torch.Tensor], None] = JointStep(
            [
                (list(self.policy.parameters()), p.lr),
                ([*self.value.parameters(), *self.critic.parameters()], p.value_lr),
            ],
            p.max_grad_norm,
        )
        self.gen = torch.Generator().manual_seed(p.seed)
        self.rng = np.random.default_rng(p.seed)
        self.act = self.policy.act_fn(self.gen)
        self.multiplier = p.multiplier_init
        self.epochs_done = 0
        self.last_batch: EpisodeBatch | None = None

    def close(self) -> None:
        self.venv.close()

    def train(self, epochs: int, cost_fn: CostFn) -> list[dict[str, float]]:
        """Run `epochs` more epochs under `cost_fn`; one history record per epoch."""
        return [self._epoch(cost_fn) for _ in range(epochs)]

    def _var(self, obs: np.ndarray | torch.Tensor) -> torch.Tensor:
        return value_at_risk(self.critic(obs), self.p.delta)

    def _epoch(self, cost_fn: CostFn) -> dict[str, float]:
        p, batch = self.p, self._collect()
        costs = batch.per_step_cost(cost_fn)
        jc = batch.discounted_sum(costs, self.gamma)
        ret = batch.discounted_sum(batch.rewards, self.gamma)
        mask = batch.mask
        obs, actions = batch.flat(batch.obs), batch.flat(batch.actions)
        with torch.no_grad():
            logp_old = self.policy.log_prob(obs, actions)
            v, v_c = np.zeros(mask.shape), np.zeros(mask.shape)
            v[mask] = self.value(obs).numpy()
            v_final = self.value(batch.final_obs).numpy()
            atoms = self.critic(obs)
            v_c[mask] = value_at_risk(atoms, p.delta).numpy()
            atoms_final = self.critic(batch.final_obs)
            v_c_final = value_at_risk(atoms_final, p.delta).numpy()
            var_start = float(self._var(batch.obs[:, 0]).mean())
            target_atoms = self._td_atoms(batch, costs, atoms, atoms_final)
        # Multiplier first, on the critic's VaR of the start states' discounted cost.
        self.multiplier = max(0.0, self.multiplier + p.multiplier_lr * (var_start - p.beta))
        adv_r = gae(batch.rewards, v, v_final, mask, batch.truncated, self.gamma, p.gae_lambda)
        adv_c = gae(costs, v_c, v_c_final, mask, batch.truncated, self.gamma, p.gae_lambda)
        a_r = torch.as_tensor(adv_r[mask], dtype=torch.float32)
        a_c = torch.as_tensor(adv_c[mask], dtype=torch.float32)
        lam = self.multiplier
        adv_all = (normalize(a_r) - lam * (a_c - a_c.mean())) / (1.0 + lam)
        target_v = torch.as_tensor((adv_r + v)[mask], dtype=torch.float32)
        stats = self._update(obs, actions, logp_old, adv_all, target_v, target_atoms)
        self.epochs_done += 1
        return {
            "epoch": float(self.epochs_done),
            "mean_return": float(ret.mean()),
            "mean_cost": float(jc.mean()),
            "empirical_var": float(np.quantile(jc, p.delta)),
            "critic_var": var_start,
            "satisfaction_rate": float((jc <= p.beta).mean()),
            "multiplier": float(lam),
            "steps": float(mask.sum()),
            **stats,
            "explained_variance": explained_variance(v[mask], (adv_r + v)[mask]),
        }

    def _collect(self) -> EpisodeBatch:
        first = self.epochs_done == 0
        batch = collect_episodes(
            self.venv,
            self.act,
            self.p.episodes_per_epoch,
            self.spec.horizon,
            seed=self.p.seed if first else None,
        )
        self.last_batch = batch
        return batch

    def _td_atoms(
        self, batch: EpisodeBatch, costs: np.ndarray, atoms: torch.Tensor, atoms_final: torch.Tensor
    ) -> torch.Tensor:
        """Targets c_t + gamma Z(s_{t+1}) (n_steps, N) in flat (episode, step) order."""
        mask = batch.mask
        e, t_max = mask.shape
        n = atoms.shape[1]
        grid = torch.zeros((e, t_max, n))
        grid[torch.from_numpy(mask)] = atoms
        nxt = torch.zeros_like(grid)
        nxt[:, :-1] = grid[:, 1:]
        lengths = torch.as_tensor(batch.lengths, dtype=torch.int64)
        rows = torch.arange(e)
        last = lengths - 1
        cut = torch.from_numpy(batch.truncated[np.arange(e), batch.lengths - 1])
        nxt[rows, last] = torch.where(cut[:, None], atoms_final, torch.zeros_like(atoms_final))
        c = torch.as_tensor(costs, dtype=torch.float32)[:, :, None]
        target = c + self.gamma * nxt
        return target[torch.from_numpy(mask)]

    def _update(
        self,
        obs: np.ndarray,
        actions: np.ndarray,
        logp_old: torch.Tensor,
        adv: torch.Tensor,
        target_v: torch.Tensor,
        target_atoms: torch.Tensor,
    ) -> dict[str, float]:
        """`update_epochs` passes of PPO (policy), MSE (V) and QR (Z_c) minibatch steps; returns
        the update's diagnostics (`iclpipe.rl.updates.UpdateStats`)."""
        p = self.p
        n = len(obs)
        obs_t = torch.from_numpy(np.asarray(obs, dtype=np.float32).reshape(n, -1))
        stats = UpdateStats(p.clip)
        for idx in epoch_minibatches(self.rng, n, p.update_epochs, p.minibatch_size):
            pi_loss = clipped_surrogate(
                self.policy,
                obs[idx],
                actions[idx],
                logp_old[idx],
                adv[idx],
                p.clip,
                p.entropy_coef,
                stats,
            )
            o = obs_t[idx]
            v_loss = ((self.value(o) - target_v[idx]) ** 2).mean()
            z_loss = quantile_huber_loss(self.critic(o), target_atoms[idx], p.kappa)
            self.step(pi_loss + p.value_coef * (v_loss + z_loss))
        return stats.summary()
