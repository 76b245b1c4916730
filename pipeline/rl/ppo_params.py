"""Settings and results of constrained PPO (`iclpipe.rl.ppo.train_ppo`), and its hook types.

`PPOParams` is one run's settings (its defaults are the thesis code's PPO-penalty, thesis
4.2.1); `lagrangian_defaults`, `penalty_fast_defaults` and `DRIVING_PPO` are the presets the
learners start from. `EpochHooks` and `FeasibilityLoss` are how other learners plug into the
loop (the GAIL and ICRL baselines, IPCL's PCRL); `PPOResult` is what a run returns.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np
import torch

from iclpipe.envs.registry import get_spec
from iclpipe.rl.buffers import EpisodeBatch
from iclpipe.rl.policies import Policy, ValueNet

CostFn = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""A per-step constraint: (obs (n, obs_dim), actions (n,) or (n, act_dim)) -> costs (n,)."""

Algorithm = Literal["penalty", "lagrangian", "unconstrained"]

FeasibilityLoss = Callable[[Policy, EpisodeBatch, np.ndarray, np.ndarray], "torch.Tensor | None"]
"""A feasibility step: (policy, batch, per-step costs (E, T), Jc (E,)) -> loss or None."""

RewardFn = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]
"""A reward override: (obs (n, obs_dim), actions, env rewards (n,)) -> rewards (n,)."""


@dataclass(frozen=True)
class EpochHooks:
    """Optional per-epoch hooks of train_ppo, for learners that train their own model beside
    the policy (the GAIL and ICRL baselines). reward_fn replaces the env reward of each
    collected batch before the PPO step (epoch history then reports that reward); on_epoch is
    called after each epoch's update with (epoch index, the epoch's batch, the policy);
    on_record with each epoch's history record once it is complete (a progress display:
    `iclpipe.rl.ppo.progress_line` formats one)."""

    reward_fn: RewardFn | None = None
    on_epoch: Callable[[int, EpisodeBatch, Policy], None] | None = None
    on_record: Callable[[dict[str, float]], None] | None = None


@dataclass(frozen=True)
class PPOParams:
    """Settings of one constrained-RL run; None fields take the env spec's value.

    epochs: PPO epochs; each collects `episodes_per_epoch` whole episodes in parallel.
    gamma: discount of returns and of Jc (spec.discount). beta: cost threshold (spec.beta).
    gae_lambda: None = Monte-Carlo returns minus V(s); a float = GAE(lambda).
    minibatches x minibatch_size: gradient steps per epoch ("penalty": sampled from the FIFO
    buffer; "lagrangian": `update_epochs` passes over the epoch's data in such minibatches).
    snapshot_every: keep a copy of the policy every this many epochs (0 = none), for ICL's
    mixture. env_kwargs: extra make_batched arguments as (name, value) pairs.
    feasibility_baseline: use Gc_t - Vc(s_t) instead of Gc_t in the projection (same expected
    gradient, lower variance; the thesis code used no baseline). feasibility_batched: one step
    on the sum over violating trajectories instead of one step per trajectory (the code's).
    feasibility_optimizer: the projection's optimizer (Adam; the IPCL code's CartPole PCRL
    used SGD at 5e-2).
    buffer_until_beta: keep only the steps up to the first one where the running Jc reaches
    beta (the IPCL code's PCRL buffer). keep_best: return the policy with the best mean return
    among epochs (from `keep_best_after` on) whose rollouts were feasible (mean Jc <= beta, or
    with `delta` set the fraction of Jc <= beta >= delta): the IPCL code's early stopping.
    """

    env_id: str
    algorithm: Algorithm = "penalty"
    seed: int = 0
    epochs: int = 500
    episodes_per_epoch: int = 20
    hidden: tuple[int, ...] = (64, 64)
    activation: Literal["relu", "tanh"] = "relu"
    lr: float = 5e-4
    value_lr: float = 5e-4
    clip: float = 0.1
    entropy_coef: float = 0.01
    value_coef: float = 1.0
    minibatches: int = 25
    minibatch_size: int = 64
    update_epochs: int = 10
    buffer_size: int = 10_000
    gamma: float | None = None
    gae_lambda: float | None = None
    beta: float | None = None
    feasibility_lr: float = 2.5e-5
    feasibility_optimizer: Literal["adam", "sgd"] = "adam"
    feasibility_baseline: bool = False
    feasibility_batched: bool = False
    penalty: float = 0.0
    multiplier_lr: float = 5e-2
    multiplier_init: float = 0.0
    init_log_std: float = -0.5
    max_grad_norm: float | None = 0.5
    snapshot_every: int = 0
    env_kwargs: tuple[tuple[str, Any], ...] = ()
    buffer_until_beta: bool = False
    keep_best: bool = False
    keep_best_after: int = 0
    delta: float | None = None
    obs_norm: bool = False
    """Running observation normalisation: the networks' input shift and scale follow the mean
    and standard deviation of every observation collected so far (`policies.RunningMoments`),
    updated after each epoch's collection; the saved policy carries them. Off: the fixed map
    from the observation space's bounds (the identity for unbounded Box spaces)."""

    def __post_init__(self) -> None:
        if self.algorithm not in ("penalty", "lagrangian", "unconstrained"):
            raise ValueError(
                f"algorithm must be penalty|lagrangian|unconstrained: {self.algorithm}"
            )
        for name in (
            "epochs",
            "episodes_per_epoch",
            "minibatches",
            "minibatch_size",
            "update_epochs",
            "buffer_size",
        ):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        for name in ("lr", "value_lr", "clip", "feasibility_lr", "multiplier_lr"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.feasibility_optimizer not in ("adam", "sgd"):
            raise ValueError(
                f"feasibility_optimizer must be adam or sgd: {self.feasibility_optimizer}"
            )
        if self.gae_lambda is not None and not 0.0 <= self.gae_lambda <= 1.0:
            raise ValueError(f"gae_lambda must be in [0, 1], got {self.gae_lambda}")
        if self.delta is not None and not 0.0 < self.delta < 1.0:
            raise ValueError(f"delta must be in (0, 1), got {self.delta}")
        if self.gamma is not None and not 0.0 < self.gamma <= 1.0:
            raise ValueError(f"gamma must be in (0, 1], got {self.gamma}")


def lagrangian_defaults(env_id: str, **overrides: Any) -> PPOParams:
    """PPO-Lagrangian as the thesis ran it (Ant, HalfCheetah, ExiD): about 4000 steps/epoch."""
    spec = get_spec(env_id)
    base = PPOParams(
        env_id=env_id,
        algorithm="lagrangian",
        epochs=50,
        episodes_per_epoch=max(1, math.ceil(4000 / spec.horizon)),
        activation="tanh",
        lr=3e-4,
        value_lr=1e-3,
        clip=0.2,
        entropy_coef=0.0,
        gae_lambda=0.97,
        minibatch_size=256,
        update_epochs=10,
    )
    return replace(base, **overrides)


DRIVING_PPO: dict[str, Any] = {
    "activation": "tanh",
    "lr": 1e-3,
    "value_lr": 3e-3,
    "minibatches": 200,
    "minibatch_size": 256,
    "gae_lambda": 0.9,
    "init_log_std": 0.3,
}
"""PPOParams fields for the 25 Hz driving envs (the nominal of `demos.driving`, and
ICL's forward step on highD): more and larger minibatches, higher learning rates and GAE, since
one acceleration there moves the return very little (CHANGELOG.md has the measurements)."""


def penalty_fast_defaults(env_id: str, **overrides: Any) -> PPOParams:
    """PPO-penalty tuned for the gridworlds' 150 epochs (the tests' and ICL's tuned settings).

    Differs from the thesis code's settings (PPOParams defaults: 500 epochs, lambda 0,
    per-trajectory projection steps at lr 2.5e-5): a small reward penalty lambda = 0.2 on
    violating episodes (below the goal reward, so 'never move' does not win), a cost-value
    baseline in the projection and one projection step per epoch at lr 3e-3, and a 4,000
    transition FIFO buffer so PPO forgets old violating paths sooner.
    """
    base = PPOParams(
        env_id=env_id,
        epochs=150,
        penalty=0.2,
        feasibility_lr=3e-3,
        feasibility_baseline=True,
        feasibility_batched=True,
        buffer_size=4000,
    )
    return replace(base, **overrides)


@dataclass
class PPOResult:
    """Outcome of train_ppo. history: one dict per epoch (mean_return, mean_cost = mean
    discounted cost under cost_fn, violation_rate = fraction with Jc > beta, multiplier,
    steps, and the update's diagnostics: approx_kl, clip_fraction, entropy,
    explained_variance, see `iclpipe.rl.updates.UpdateStats`). snapshots: (epoch, policy
    copy) pairs when snapshot_every > 0."""

    policy: Policy
    value: ValueNet
    history: list[dict[str, float]]
    snapshots: list[tuple[int, Policy]] = field(default_factory=list)
    multiplier: float = 0.0
    kept_best: bool = False
