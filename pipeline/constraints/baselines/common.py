"""What the baseline learners share: expert data, constraint nets, rollouts, evaluation.

Every baseline evaluates the same way ICL does (thesis 4.3.4 / 5.3.4): fresh episodes of its
policy give NAD against the expert and the satisfaction P(Jc <= beta) under the learned
constraint (original beta); the learned constraint on the thesis grid gives CMSE. Results are
shaped like `iclpipe.constraints.icl.IclResult` (constraint, policy, history, metrics with the
same keys), so the learn stage writes the same run directory for every method.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import polars as pl
import torch

from iclpipe.constraints.icl import expert_trajectories, true_cost_on
from iclpipe.constraints.network import ConstraintNet
from iclpipe.constraints.trajectories import PaddedTrajectories
from iclpipe.envs.grid import MetricGrid
from iclpipe.envs.registry import EnvSpec, get_spec
from iclpipe.errors import IclpipeError
from iclpipe.metrics.evaluate import evaluate as evaluate_policy
from iclpipe.metrics.nad import Combine
from iclpipe.rl.policies import Policy
from iclpipe.rl.ppo import PPOParams

# PPO steps per epoch of thesis Tables B.2/B.3 per env family (gridworld, cartpole, highD:
# 2000; MuJoCo: 4000). This project's PPO collects whole episodes, so an epoch runs
# ceil(steps / horizon) episodes in parallel: at most that many steps.
STEPS_PER_EPOCH: dict[str, int] = {
    "gridworld": 2000,
    "cartpole": 2000,
    "highway": 2000,
    "highd": 2000,
    "mujoco": 4000,
    "exid": 1000,
}


@dataclass
class BaselineResult:
    """What every baseline learner returns (the fields of IclResult). params: the learner's
    resolved params; history: one record per evaluated iteration; metrics: the last record's
    values plus run facts (method, env, seed, beta, ...)."""

    params: Any
    constraint: ConstraintNet
    policy: Policy
    history: list[dict[str, Any]]
    metrics: dict[str, Any]
    flow_losses: tuple[float, ...] = ()


@dataclass(frozen=True)
class Setup:
    """The env facts and expert data a run needs, derived once from its params."""

    spec: EnvSpec
    features: tuple[str, ...]
    columns: list[int]
    expert: PaddedTrajectories
    grid: MetricGrid | None
    true_cost: Callable[[np.ndarray], np.ndarray] | None
    gamma: float
    beta: float


def check_features(env_id: str, features: Sequence[str]) -> None:
    names = get_spec(env_id).feature_names
    unknown = [f for f in features if f not in names]
    if unknown:
        raise IclpipeError(
            f"constraint features {unknown} are not features of {env_id}",
            f"choose among {list(names)}",
        )


def check_positive(owner: object, names: Sequence[str], strict: bool = True) -> None:
    """IclpipeError naming the field when one of `names` (numbers or None) is not positive."""
    for name in names:
        value = getattr(owner, name)
        if value is None:
            continue
        if (strict and not value > 0) or (not strict and not value >= 0):
            bound = "> 0" if strict else ">= 0"
            raise IclpipeError(f"{name} must be {bound}, got {value}", f"pass {name} {bound}")


def prepare(
    env_id: str, features: tuple[str, ...], beta: float, expert_steps: pl.DataFrame
) -> Setup:
    spec = get_spec(env_id)
    names = spec.feature_names
    grid = spec.metric_grid if features == spec.constraint_features else None
    true_cost = true_cost_on(spec, features)
    return Setup(
        spec,
        features,
        [names.index(f) for f in features],
        expert_trajectories(expert_steps, features, env_id),
        grid,
        true_cost,
        float(spec.discount),
        float(beta),
    )


def episodes_for(spec: EnvSpec, steps: int | None = None) -> int:
    """Episodes per PPO epoch that give at most `steps` (default: the thesis's) steps."""
    total = STEPS_PER_EPOCH.get(spec.family, 2000) if steps is None else steps
    return max(1, math.ceil(total / spec.horizon))


def baseline_ppo(spec: EnvSpec, **overrides: Any) -> PPOParams:
    """The PPO of the GAIL/ICRL baselines: Table B.1 (lr 5e-4, 64-64, minibatch 64, clip 0.1,
    entropy 0.01, 25 updates per epoch) with Tables B.2/B.3's value-loss coefficient 0.5 and
    gradient clip 0.5; continuous-action envs use a tanh Gaussian policy with GAE 0.97, clip
    0.2 and no entropy bonus (the thesis's MuJoCo PPO, Table B.7)."""
    continuous = spec.action_kind == "continuous"
    base = PPOParams(
        env_id=spec.id,
        lr=5e-4,
        value_lr=5e-4,
        minibatch_size=64,
        minibatches=25,
        value_coef=0.5,
        max_grad_norm=0.5,
        activation="tanh" if continuous else "relu",
        gae_lambda=0.97 if continuous else None,
        clip=0.2 if continuous else 0.1,
        entropy_coef=0.0 if continuous else 0.01,
    )
    return replace(base, **overrides)


def step_inputs(obs: np.ndarray, actions: np.ndarray, columns: list[int]) -> torch.Tensor:
    """Constraint inputs (n, k) float32 of flat (obs, action) rows."""
    o = np.asarray(obs, dtype=np.float64).reshape(len(obs), -1)
    a = np.asarray(actions, dtype=np.float64).reshape(len(o), -1)
    return torch.from_numpy(np.concatenate([o, a], axis=1)[:, columns].astype(np.float32))


def cost_fn_of(
    constraint: ConstraintNet, columns: list[int]
) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """The constraint as a PPO cost function (obs, actions) -> (n,) float64; it reads the
    net's current weights at each call, so updates of the net reach the running PPO."""

    def cost(obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return constraint(step_inputs(obs, actions, columns)).double().numpy()

    return cost


def new_constraint(setup: Setup, seed: int, hidden: tuple[int, ...] = (64, 64)) -> ConstraintNet:
    """Inputs scaled to [-1, 1] over the metric grid's box where the thesis has one, else over
    the expert's range (as ICL does), so the same seed gives every method the same start."""
    if setup.grid is not None:
        low = [a.values[0] for a in setup.grid.axes]
        high = [a.values[-1] for a in setup.grid.axes]
    else:
        pts = setup.expert.points()
        low, high = list(pts.min(axis=0)), list(pts.max(axis=0))
    return ConstraintNet.for_bounds(
        low,
        high,
        hidden=hidden,
        feature_names=list(setup.features),
        generator=torch.Generator().manual_seed(seed),
    )


def evaluate(
    setup: Setup,
    policy: Policy,
    constraint: ConstraintNet,
    episodes: int,
    seed: int,
    env_kwargs: dict[str, Any],
    nad_combine: Combine = "sum",
) -> dict[str, Any]:
    """`iclpipe.metrics.evaluate.evaluate` (the evaluation ICL and IPCL use) on this setup's
    env, expert, inputs, beta, grid and truth."""
    return evaluate_policy(
        setup.spec,
        policy,
        constraint,
        setup.expert,
        setup.features,
        setup.columns,
        setup.beta,
        setup.gamma,
        setup.grid,
        setup.true_cost,
        episodes,
        seed,
        env_kwargs,
        nad_combine,
    )


def should_evaluate(iteration: int, iterations: int, every: int) -> bool:
    """Evaluate every `every` iterations (1-based) and always after the last one."""
    return iteration == iterations or iteration % every == 0


def final_metrics(
    method: str,
    setup: Setup,
    seed: int,
    history: list[dict[str, Any]],
    started: float,
    delta: float | None,
    learning_beta: float,
    notes: Sequence[str] = (),
) -> dict[str, Any]:
    """metrics.json's content: ICL's keys (the last evaluation's values) plus notes."""
    if not history:
        raise IclpipeError(f"{method} finished without an evaluation", "run at least one iteration")
    last = history[-1]
    return {
        "method": method,
        "env": setup.spec.id,
        "seed": seed,
        "beta": setup.beta,
        "delta": delta,
        "learning_beta": learning_beta,
        "beta_delta": "off",
        "features": list(setup.features),
        "cmse": last["cmse"],
        "nad": last["nad"],
        "satisfaction": last["satisfaction"],
        "expert_satisfaction": last["expert_satisfaction"],
        "mean_true_cost": last["mean_true_cost"],
        "mean_return": last["mean_return"],
        "iterations": int(last["iteration"]),
        "wall_seconds": time.perf_counter() - started,
        "notes": list(notes),
    }
