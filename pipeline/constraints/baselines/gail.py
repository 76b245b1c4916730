"""GAIL-Constraint (thesis 4.3.3, after Malik et al. 2021): GAIL whose discriminator is the
constraint.

    c      <- a fresh ConstraintNet, read as P(agent | s, a)
    pi     <- a fresh PPO policy
    for each PPO epoch (iterations x rl_epochs in all, one PPO run):
        collect episodes with pi; reward r(s, a) = r0(s, a) + log(1 - c(s, a))
        PPO step on r
        discriminator step(s): binary cross-entropy, agent (s, a) -> 1, expert (s, a) -> 0
        every rl_epochs epochs: evaluate (CMSE, NAD, satisfaction) -> history

The run uses `train_ppo` with its EpochHooks (reward override, after-update callback), so the
generator is the project's PPO and the discriminator moves between its epochs, as GAIL does.
Settings (Table B.2): discount of the env, at most 2000 steps per epoch (4000 MuJoCo), PPO
value-loss coefficient 0.5 and gradient clip 0.5, 2M steps in all (0.4M highD, 3.5M MuJoCo).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import polars as pl
import torch

from iclpipe.constraints.baselines.common import (
    BaselineResult,
    Setup,
    baseline_ppo,
    check_features,
    check_positive,
    episodes_for,
    evaluate,
    final_metrics,
    new_constraint,
    prepare,
    should_evaluate,
    step_inputs,
)
from iclpipe.constraints.baselines.losses import gail_discriminator_loss, gail_reward
from iclpipe.constraints.network import ConstraintNet
from iclpipe.envs.registry import get_spec
from iclpipe.metrics.nad import Combine
from iclpipe.rl.buffers import EpisodeBatch
from iclpipe.rl.policies import Policy
from iclpipe.rl.ppo import EpochHooks, train_ppo
from iclpipe.rl.threads import single_threaded

# (iterations, PPO epochs per iteration): Table B.2's total steps / steps per epoch, split into
# 10 evaluations (MuJoCo 3.5M / 4000 = 875 epochs, rounded to 10 x 88).
_FAMILY_SCHEDULE: dict[str, tuple[int, int]] = {
    "gridworld": (10, 100),
    "cartpole": (10, 100),
    "highway": (10, 20),
    "highd": (10, 20),
    "mujoco": (10, 88),
    "exid": (10, 350),
}


@dataclass(frozen=True)
class GailParams:
    """Settings of one GAIL-Constraint run; None fields take the env's or its family's value.

    beta: threshold of the satisfaction metric only (GAIL has no budget; spec.beta).
    features: the discriminator's inputs (spec.constraint_features). iterations x rl_epochs:
    PPO epochs in all, evaluated every `eval_every` iterations and after the last.
    episodes_per_epoch: parallel episodes per PPO epoch (default ceil(Table B.2 steps per
    epoch / horizon)). discriminator_steps: full-batch Adam steps (lr discriminator_lr) on the
    epoch's agent steps against all expert steps, after each PPO epoch. reward_floor: 1 - c
    is floored here so log(1 - c) stays finite.
    """

    env_id: str
    seed: int = 1
    beta: float | None = None
    features: tuple[str, ...] | None = None
    iterations: int | None = None
    rl_epochs: int | None = None
    episodes_per_epoch: int | None = None
    discriminator_lr: float = 5e-4
    discriminator_steps: int = 1
    reward_floor: float = 1e-6
    eval_every: int = 1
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
                "discriminator_lr",
                "discriminator_steps",
                "reward_floor",
                "eval_every",
                "eval_episodes",
            ),
        )

    def resolved(self) -> GailParams:
        spec = get_spec(self.env_id)
        iters, epochs = _FAMILY_SCHEDULE.get(spec.family, (10, 100))
        return replace(
            self,
            beta=spec.beta if self.beta is None else self.beta,
            features=spec.constraint_features if self.features is None else self.features,
            iterations=iters if self.iterations is None else self.iterations,
            rl_epochs=epochs if self.rl_epochs is None else self.rl_epochs,
            episodes_per_epoch=episodes_for(spec)
            if self.episodes_per_epoch is None
            else self.episodes_per_epoch,
        )


def learn_gail(params: GailParams, expert_steps: pl.DataFrame) -> BaselineResult:
    """Run GAIL-Constraint on the expert's steps table; deterministic on CPU for a seed."""
    with single_threaded():
        return _learn(params.resolved(), expert_steps)


class _Discriminator:
    """The constraint as GAIL's discriminator: its reward and its update after each epoch."""

    def __init__(self, p: GailParams, setup: Setup, net: ConstraintNet) -> None:
        self.p, self.setup, self.net = p, setup, net
        self.opt = torch.optim.Adam(net.parameters(), lr=p.discriminator_lr)
        self.expert_x = torch.from_numpy(setup.expert.points().astype(np.float32))
        self.last: dict[str, float] = {}

    def reward(self, obs: np.ndarray, actions: np.ndarray, r0: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            c = self.net(step_inputs(obs, actions, self.setup.columns)).double()
        return gail_reward(torch.as_tensor(r0, dtype=torch.float64), c, self.p.reward_floor).numpy()

    def update(self, batch: EpisodeBatch) -> None:
        agent_x = step_inputs(batch.flat(batch.obs), batch.flat(batch.actions), self.setup.columns)
        for _ in range(self.p.discriminator_steps):
            c_agent, c_expert = self.net(agent_x), self.net(self.expert_x)
            loss = gail_discriminator_loss(c_agent, c_expert)
            self.opt.zero_grad()
            loss.backward()
            self.opt.step()
        self.last = {
            "discriminator_loss": float(loss.detach()),
            "c_agent_mean": float(c_agent.detach().mean()),
            "c_expert_mean": float(c_expert.detach().mean()),
        }


def _learn(p: GailParams, expert_steps: pl.DataFrame) -> BaselineResult:
    assert p.beta is not None and p.features is not None and p.iterations is not None
    assert p.rl_epochs is not None and p.episodes_per_epoch is not None
    started = time.perf_counter()
    setup = prepare(p.env_id, tuple(p.features), p.beta, expert_steps)
    spec, env_kwargs = setup.spec, dict(p.env_kwargs)
    rng = np.random.default_rng(p.seed)
    constraint = new_constraint(setup, p.seed)
    disc = _Discriminator(p, setup, constraint)
    history: list[dict[str, Any]] = []
    epochs = p.iterations * p.rl_epochs
    state = {"t0": time.perf_counter()}
    iterations, rl_epochs = p.iterations, p.rl_epochs

    def on_epoch(epoch: int, batch: EpisodeBatch, policy: Policy) -> None:
        disc.update(batch)
        if (epoch + 1) % rl_epochs:
            return
        iteration = (epoch + 1) // rl_epochs
        eval_seed = int(rng.integers(0, 2**31 - 1))
        if not should_evaluate(iteration, iterations, p.eval_every):
            return
        record = evaluate(
            setup, policy, constraint, p.eval_episodes, eval_seed, env_kwargs, p.nad_combine
        )
        record.update(
            {
                "iteration": iteration,
                "epochs": epoch + 1,
                **disc.last,
                "seconds": time.perf_counter() - state["t0"],
            }
        )
        history.append(record)
        state["t0"] = time.perf_counter()

    ppo = baseline_ppo(
        spec,
        algorithm="unconstrained",
        seed=p.seed,
        epochs=epochs,
        episodes_per_epoch=p.episodes_per_epoch,
        buffer_size=p.episodes_per_epoch * spec.horizon,
        env_kwargs=p.env_kwargs,
    )
    # Costs are only logged by the unconstrained PPO (the env's true cost where it has one).
    rl = train_ppo(ppo, None, hooks=EpochHooks(reward_fn=disc.reward, on_epoch=on_epoch))
    for record in history:
        record["rl_mean_shaped_return"] = rl.history[int(record["epochs"]) - 1]["mean_return"]
    metrics = final_metrics(
        "gail-constraint",
        setup,
        p.seed,
        history,
        started,
        None,
        p.beta,
        notes=("discriminator = constraint, reward r0 + log(1 - c)",),
    )
    return BaselineResult(p, constraint, rl.policy, history, metrics)
