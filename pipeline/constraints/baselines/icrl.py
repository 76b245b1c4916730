"""ICRL (Malik et al. 2021, "Inverse Constrained Reinforcement Learning"), thesis Table B.3.

Maximum-entropy constraint inference with a neural feasibility zeta = 1 - c:

    c   <- a fresh ConstraintNet; pi <- a fresh PPO-Lagrangian policy (one run throughout)
    for i in 1..iterations:
        forward:  rl_epochs PPO-Lagrangian epochs on the reward with per-step cost c, budget 0
                  (multiplier from 0.1, lr 0.01), continuing the same policy and multiplier
        backward: agent samples x_N (the last forward epoch's episodes, or fresh rollouts),
                  c_old <- c; up to `backward_iterations` Adam steps on the per-trajectory
                      (sum_E [-log(1 - c) + reg c]) / N_E + (sum_N [w log(1 - c) + reg c]) / N_N
                  with per-step importance weights w = (1 - c) / (1 - c_old) (mean 1); stop
                  once KL(old || new) >= forward_kl or KL(new || old) >= backward_kl
        every eval_every iterations: CMSE, NAD, satisfaction -> history

The whole run is one `train_ppo` call whose after-update hook runs the backward step every
`rl_epochs` epochs; the cost function reads the net's current weights, so the forward
problem follows the constraint. `backward_update` is shared with the UAICRL-style learner.
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np
import polars as pl
import torch

from iclpipe.constraints.baselines.common import (
    BaselineResult,
    Setup,
    baseline_ppo,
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
from iclpipe.constraints.baselines.losses import icrl_backward_loss, icrl_importance_weights
from iclpipe.constraints.network import ConstraintNet
from iclpipe.constraints.trajectories import PaddedTrajectories, batch_inputs
from iclpipe.envs.registry import get_spec
from iclpipe.errors import IclpipeError
from iclpipe.metrics.evaluate import fresh_episodes
from iclpipe.metrics.nad import Combine
from iclpipe.rl.buffers import EpisodeBatch
from iclpipe.rl.policies import Policy
from iclpipe.rl.ppo import EpochHooks, epoch_summary, train_ppo
from iclpipe.rl.threads import single_threaded

# ICRL iterations per env family (Table B.3: 200 gridworld/cartpole, 40 highD, 125 MuJoCo,
# 250 ExiD). PPO epochs per iteration = forward timesteps 10000 / steps per epoch.
_FAMILY_ITERATIONS: dict[str, int] = {
    "gridworld": 200,
    "cartpole": 200,
    "highway": 40,
    "highd": 40,
    "mujoco": 125,
    "exid": 250,
}
FORWARD_STEPS = 10_000
Likelihood = Literal["trajectory", "step"]


@dataclass(frozen=True)
class IcrlParams:
    """Settings of one ICRL run; None fields take the env's or Table B.3's value.

    beta: threshold of the satisfaction metric only (spec.beta); ICRL's own budget is
    `budget` (0). iterations: ICRL iterations; rl_epochs: PPO epochs per iteration
    (ceil(10000 forward steps / steps per epoch)); episodes_per_epoch: default
    ceil(steps per epoch / horizon). backward_rollouts: agent episodes per backward step, 0 =
    the last forward epoch's episodes. forward_kl / backward_kl: early-stopping bounds on
    KL(old || new) and KL(new || old); regularization: coefficient of the cost term.
    likelihood: "trajectory" (per-trajectory sums, the max-ent gradient) or "step" (per-step
    means as in Malik et al.'s code, which over-weights cells shared with the expert when the
    agent's episodes are shorter).
    """

    env_id: str
    seed: int = 1
    beta: float | None = None
    features: tuple[str, ...] | None = None
    iterations: int | None = None
    rl_epochs: int | None = None
    episodes_per_epoch: int | None = None
    budget: float = 0.0
    multiplier_init: float = 0.1
    multiplier_lr: float = 0.01
    backward_iterations: int = 5
    backward_rollouts: int = 0
    forward_kl: float = 10.0
    backward_kl: float = 2.5
    regularization: float = 0.6
    likelihood: Likelihood = "trajectory"
    constraint_lr: float = 5e-4
    hidden: tuple[int, ...] = (64, 64)
    eval_every: int | None = None
    eval_episodes: int = 50
    nad_combine: Combine = "sum"
    env_kwargs: tuple[tuple[str, Any], ...] = field(default=())

    def __post_init__(self) -> None:
        get_spec(self.env_id)
        if self.features is not None:
            check_features(self.env_id, self.features)
        check_positive(
            self,
            (
                "beta",
                "iterations",
                "rl_epochs",
                "episodes_per_epoch",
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
            self, ("budget", "multiplier_init", "backward_rollouts", "regularization"), strict=False
        )
        if self.likelihood not in ("trajectory", "step"):
            raise IclpipeError(
                f"likelihood must be trajectory or step, not {self.likelihood!r}",
                "pick trajectory or step",
            )

    def resolved(self) -> IcrlParams:
        spec = get_spec(self.env_id)
        iterations = (
            _FAMILY_ITERATIONS.get(spec.family, 200) if self.iterations is None else self.iterations
        )
        episodes = (
            episodes_for(spec) if self.episodes_per_epoch is None else self.episodes_per_epoch
        )
        epochs = (
            max(1, math.ceil(FORWARD_STEPS / (episodes * spec.horizon)))
            if self.rl_epochs is None
            else self.rl_epochs
        )
        return replace(
            self,
            beta=spec.beta if self.beta is None else self.beta,
            features=spec.constraint_features if self.features is None else self.features,
            iterations=iterations,
            rl_epochs=epochs,
            episodes_per_epoch=episodes,
            eval_every=max(1, iterations // 10) if self.eval_every is None else self.eval_every,
        )


def backward_update(
    constraint: ConstraintNet,
    optimizer: torch.optim.Optimizer,
    expert: Samples,
    nominal: Samples,
    iterations: int,
    forward_kl: float,
    backward_kl: float,
    regularization: float,
    likelihood: Likelihood = "trajectory",
) -> dict[str, float]:
    """ICRL's backward step on expert and agent samples, the agent's drawn under the
    constraint's current weights; returns the steps taken, last loss and KL estimates.
    likelihood "trajectory" sums each side's terms per trajectory (the max-ent gradient);
    "step" averages them per step (Malik et al.'s code)."""
    per_step = likelihood == "step"
    n_expert = len(expert.x) if per_step else expert.trajectories
    n_nominal = len(nominal.x) if per_step else nominal.trajectories
    with torch.no_grad():
        c_old = copy.deepcopy(constraint)(nominal.x)
    steps, loss_value = 0, float("nan")
    kl_old_new = kl_new_old = 0.0
    for _ in range(iterations):
        c_nominal = constraint(nominal.x)
        iw = icrl_importance_weights(c_nominal.detach(), c_old)
        kl_old_new, kl_new_old = iw.kl_old_new, iw.kl_new_old
        if steps > 0 and (kl_old_new >= forward_kl or kl_new_old >= backward_kl):
            break
        loss = icrl_backward_loss(
            constraint(expert.x), c_nominal, iw.weights, regularization, n_expert, n_nominal
        )
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        steps += 1
        loss_value = float(loss.detach())
    return {
        "backward_steps": float(steps),
        "backward_loss": loss_value,
        "kl_old_new": kl_old_new,
        "kl_new_old": kl_new_old,
    }


@dataclass(frozen=True)
class Samples:
    """Constraint inputs x (n_steps, k) float32 of `trajectories` whole trajectories."""

    x: torch.Tensor
    trajectories: int

    @classmethod
    def of(cls, padded: PaddedTrajectories) -> Samples:
        return cls(torch.from_numpy(padded.points().astype(np.float32)), len(padded))


def nominal_samples(
    setup: Setup,
    batch: EpisodeBatch,
    policy: Policy,
    count: int,
    rng: np.random.Generator,
    env_kwargs: dict[str, Any],
) -> Samples:
    """Agent samples for a backward step: `batch`'s episodes, or `count` fresh episodes of
    `policy` when count > 0."""
    if count > 0:
        batch = fresh_episodes(
            setup.spec, policy, count, int(rng.integers(0, 2**31 - 1)), env_kwargs
        )
    return Samples.of(batch_inputs(batch, setup.columns))


def learn_icrl(params: IcrlParams, expert_steps: pl.DataFrame) -> BaselineResult:
    """Run ICRL on the expert's steps table; deterministic on CPU for a seed."""
    with single_threaded():
        return _learn(params.resolved(), expert_steps)


def _learn(p: IcrlParams, expert_steps: pl.DataFrame) -> BaselineResult:
    assert p.beta is not None and p.features is not None and p.iterations is not None
    assert p.rl_epochs is not None and p.episodes_per_epoch is not None
    assert p.eval_every is not None
    started = time.perf_counter()
    setup = prepare(p.env_id, tuple(p.features), p.beta, expert_steps)
    spec, env_kwargs = setup.spec, dict(p.env_kwargs)
    rng = np.random.default_rng(p.seed)
    constraint = new_constraint(setup, p.seed, p.hidden)
    optimizer = torch.optim.Adam(constraint.parameters(), lr=p.constraint_lr)
    expert = Samples.of(setup.expert)
    history: list[dict[str, Any]] = []
    state: dict[str, Any] = {"t0": time.perf_counter(), "backward": {}}
    iterations, rl_epochs, eval_every = p.iterations, p.rl_epochs, p.eval_every

    def on_epoch(epoch: int, batch: EpisodeBatch, policy: Policy) -> None:
        if (epoch + 1) % rl_epochs:
            return
        iteration = (epoch + 1) // rl_epochs
        nominal = nominal_samples(setup, batch, policy, p.backward_rollouts, rng, env_kwargs)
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
        if not should_evaluate(iteration, iterations, eval_every):
            return
        record = evaluate(
            setup, policy, constraint, p.eval_episodes, eval_seed, env_kwargs, p.nad_combine
        )
        record.update(
            {
                "iteration": iteration,
                "epochs": epoch + 1,
                **info,
                "seconds": time.perf_counter() - state["t0"],
            }
        )
        history.append(record)
        state["t0"] = time.perf_counter()

    ppo = baseline_ppo(
        spec,
        algorithm="lagrangian",
        seed=p.seed,
        epochs=p.iterations * p.rl_epochs,
        episodes_per_epoch=p.episodes_per_epoch,
        beta=p.budget,
        multiplier_init=p.multiplier_init,
        multiplier_lr=p.multiplier_lr,
        env_kwargs=p.env_kwargs,
    )
    rl = train_ppo(ppo, cost_fn_of(constraint, setup.columns), hooks=EpochHooks(on_epoch=on_epoch))
    for record in history:
        forward = rl.history[int(record["epochs"]) - 1]
        record["multiplier"] = forward["multiplier"]
        record.update(
            {k: v for k, v in epoch_summary(forward).items() if k != "rl_final_multiplier"}
        )
    metrics = final_metrics("icrl", setup, p.seed, history, started, None, p.budget)
    return BaselineResult(p, constraint, rl.policy, history, metrics)
