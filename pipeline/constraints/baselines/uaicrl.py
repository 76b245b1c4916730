"""UAICRL-style constraint inference (Xu & Liu 2024, thesis 5.3.3, Tables B.8/B.9), core only.

    c   <- a fresh ConstraintNet (256-256, Table B.8); pi <- one risk-sensitive PPO-Lagrangian
    for i in 1..iterations:
        forward:  rl_epochs epochs of `DistributionalPPO` under c: a quantile cost critic
                  (100 atoms) and the VaR constraint VaR_delta(Jc) <= beta, i.e.
                  P(Jc <= beta) >= delta, continuing the same policy
        backward: ICRL's maximum-entropy step (`icrl.backward_update`: importance-sampled
                  agent term, forward/backward KL early stopping, cost regularizer) on agent
                  samples of the last forward epoch (or fresh rollouts)
        every eval_every iterations: CMSE, NAD, satisfaction at (beta, delta) -> history

Not built: UAICRL's flow-based trajectory generation (data augmentation of the agent's
samples to reduce epistemic uncertainty); every run says so in its metrics' notes.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import polars as pl
import torch

from iclpipe import progress
from iclpipe.constraints.baselines.common import (
    STEPS_PER_EPOCH,
    BaselineResult,
    check_features,
    check_positive,
    cost_fn_of,
    episodes_for,
    evaluate,
    final_metrics,
    new_constraint,
    prepare,
    should_evaluate,
)
from iclpipe.constraints.baselines.distributional import DistributionalParams, DistributionalPPO
from iclpipe.constraints.baselines.icrl import (
    Likelihood,
    Samples,
    backward_update,
    nominal_samples,
)
from iclpipe.envs.registry import get_spec
from iclpipe.errors import IclpipeError
from iclpipe.metrics.nad import Combine
from iclpipe.rl.ppo import epoch_summary
from iclpipe.rl.threads import single_threaded

NOTE_NO_FLOW = (
    "UAICRL core only: distributional (quantile) cost critic with a VaR "
    "constraint at delta; no flow-based trajectory generation (data augmentation)"
)

# (UAICRL iterations, forward steps per iteration), Table B.9; other families as CartPole.
_FAMILY_SCHEDULE: dict[str, tuple[int, int]] = {
    "gridworld": (20, 8000),
    "cartpole": (20, 10_000),
    "mujoco": (30, 50_000),
}


@dataclass(frozen=True)
class UaicrlParams:
    """Settings of one UAICRL-style run; None fields take the env's or Tables B.8/B.9's value.

    beta / delta: the VaR constraint's budget and level (spec.ipcl_beta, spec.delta; Table
    B.9's budget and "cost quantile"). iterations; rl_epochs: forward epochs per iteration
    (ceil(forward steps / steps per epoch)). n_quantiles: atoms of the cost critic. lr: policy
    learning rate (3e-5, Table B.8). hidden: constraint net layers (256-256, Table B.8).
    The backward step's settings (iterations 5 from Table B.9; KL bounds, regularizer and
    learning rate from ICRL's Table B.3 / B.1, which B.8/B.9 do not list) are as in ICRL.
    """

    env_id: str
    seed: int = 1
    beta: float | None = None
    delta: float | None = None
    features: tuple[str, ...] | None = None
    iterations: int | None = None
    rl_epochs: int | None = None
    episodes_per_epoch: int | None = None
    n_quantiles: int = 100
    lr: float = 3e-5
    multiplier_init: float = 0.1
    multiplier_lr: float = 0.01
    backward_iterations: int = 5
    backward_rollouts: int = 0
    forward_kl: float = 10.0
    backward_kl: float = 2.5
    regularization: float = 0.6
    likelihood: Likelihood = "trajectory"
    constraint_lr: float = 5e-4
    hidden: tuple[int, ...] = (256, 256)
    eval_every: int | None = None
    eval_episodes: int = 50
    nad_combine: Combine = "mean"
    env_kwargs: tuple[tuple[str, Any], ...] = field(default=())

    def __post_init__(self) -> None:
        spec = get_spec(self.env_id)
        if self.features is not None:
            check_features(self.env_id, self.features)
        if self.delta is not None and not 0.0 < self.delta < 1.0:
            raise IclpipeError(
                f"delta must lie in (0, 1), got {self.delta}",
                "pass a probability level strictly between 0 and 1 (--delta)",
            )
        if self.delta is None and spec.delta is None:
            raise IclpipeError(
                f"{self.env_id} has no default delta for UAICRL's VaR constraint",
                "pass delta (--delta)",
            )
        check_positive(
            self,
            (
                "beta",
                "iterations",
                "rl_epochs",
                "episodes_per_epoch",
                "n_quantiles",
                "lr",
                "multiplier_lr",
                "backward_iterations",
                "forward_kl",
                "backward_kl",
                "constraint_lr",
                "eval_every",
                "eval_episodes",
            ),
        )
        check_positive(
            self, ("multiplier_init", "backward_rollouts", "regularization"), strict=False
        )
        if self.likelihood not in ("trajectory", "step"):
            raise IclpipeError(
                f"likelihood must be trajectory or step, not {self.likelihood!r}",
                "pick trajectory or step",
            )

    def resolved(self) -> UaicrlParams:
        spec = get_spec(self.env_id)
        iterations, steps = _FAMILY_SCHEDULE.get(spec.family, (20, 10_000))
        iterations = iterations if self.iterations is None else self.iterations
        episodes = (
            episodes_for(spec) if self.episodes_per_epoch is None else self.episodes_per_epoch
        )
        per_epoch = min(episodes * spec.horizon, STEPS_PER_EPOCH.get(spec.family, 2000))
        epochs = max(1, math.ceil(steps / per_epoch)) if self.rl_epochs is None else self.rl_epochs
        return replace(
            self,
            beta=spec.ipcl_beta if self.beta is None else self.beta,
            delta=spec.delta if self.delta is None else self.delta,
            features=spec.constraint_features if self.features is None else self.features,
            iterations=iterations,
            rl_epochs=epochs,
            episodes_per_epoch=episodes,
            eval_every=max(1, iterations // 10) if self.eval_every is None else self.eval_every,
        )


def learn_uaicrl(params: UaicrlParams, expert_steps: pl.DataFrame) -> BaselineResult:
    """Run the UAICRL-style learner on the expert's steps table; deterministic on CPU."""
    with single_threaded():
        return _learn(params.resolved(), expert_steps)


def _forward_params(p: UaicrlParams) -> DistributionalParams:
    """Table B.8's PPO (lr 3e-5, 64-64 ReLU policy); continuous actions: tanh Gaussian,
    clip 0.2, no entropy bonus (the thesis's MuJoCo PPO)."""
    assert p.beta is not None and p.delta is not None and p.episodes_per_epoch is not None
    continuous = get_spec(p.env_id).action_kind == "continuous"
    return DistributionalParams(
        env_id=p.env_id,
        delta=p.delta,
        beta=p.beta,
        seed=p.seed,
        episodes_per_epoch=p.episodes_per_epoch,
        n_quantiles=p.n_quantiles,
        lr=p.lr,
        activation="tanh" if continuous else "relu",
        clip=0.2 if continuous else 0.1,
        entropy_coef=0.0 if continuous else 0.01,
        multiplier_init=p.multiplier_init,
        multiplier_lr=p.multiplier_lr,
        env_kwargs=p.env_kwargs,
    )


def _learn(p: UaicrlParams, expert_steps: pl.DataFrame) -> BaselineResult:
    assert p.beta is not None and p.delta is not None and p.features is not None
    assert p.iterations is not None and p.rl_epochs is not None and p.eval_every is not None
    started = time.perf_counter()
    setup = prepare(p.env_id, tuple(p.features), p.beta, expert_steps)
    env_kwargs = dict(p.env_kwargs)
    rng = np.random.default_rng(p.seed)
    constraint = new_constraint(setup, p.seed, p.hidden)
    optimizer = torch.optim.Adam(constraint.parameters(), lr=p.constraint_lr)
    expert = Samples.of(setup.expert)
    cost_fn = cost_fn_of(constraint, setup.columns)
    forward = DistributionalPPO(_forward_params(p))
    history: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    try:
        with progress.task("UAICRL iterations", total=p.iterations, unit="iterations") as bar:
            for iteration in range(1, p.iterations + 1):
                rl = forward.train(p.rl_epochs, cost_fn)
                bar.advance()
                assert forward.last_batch is not None
                nominal = nominal_samples(
                    setup, forward.last_batch, forward.policy, p.backward_rollouts, rng, env_kwargs
                )
                info = backward_update(
                    constraint,
                    optimizer,
                    expert,
                    nominal,
                    p.backward_iterations,
                    p.forward_kl,
                    p.backward_kl,
                    p.regularization,
                    p.likelihood,
                )
                eval_seed = int(rng.integers(0, 2**31 - 1))
                if not should_evaluate(iteration, p.iterations, p.eval_every):
                    continue
                record = evaluate(
                    setup,
                    forward.policy,
                    constraint,
                    p.eval_episodes,
                    eval_seed,
                    env_kwargs,
                    p.nad_combine,
                )
                record.update(
                    {
                        "iteration": iteration,
                        "epochs": forward.epochs_done,
                        **info,
                        "multiplier": rl[-1]["multiplier"],
                        "rl_final_critic_var": rl[-1]["critic_var"],
                        "rl_final_empirical_var": rl[-1]["empirical_var"],
                        **{
                            k: v
                            for k, v in epoch_summary(rl[-1]).items()
                            if k != "rl_final_multiplier"
                        },
                        "seconds": time.perf_counter() - t0,
                    }
                )
                history.append(record)
                t0 = time.perf_counter()
    finally:
        forward.close()
    metrics = final_metrics(
        "uaicrl", setup, p.seed, history, started, p.delta, p.beta, notes=(NOTE_NO_FLOW,)
    )
    return BaselineResult(p, constraint, forward.policy, history, metrics)
