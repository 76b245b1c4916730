"""One evaluation of a learner's policy under its constraint, for ICL, IPCL and every baseline.

Thesis 4.3.4 / 5.3.4: fresh episodes of the policy give NAD against the expert (on the true
constraint's grid) and the satisfaction P(Jc <= beta) under the learned constraint, with the
original beta; the learned constraint on the metric grid gives CMSE. Every learner calls
`evaluate` with the same inputs, so their history records and metrics.json hold the same keys
computed the same way.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch

from iclpipe.constraints.network import ConstraintNet
from iclpipe.constraints.trajectories import PaddedTrajectories, batch_inputs, discounted_costs
from iclpipe.envs.grid import MetricGrid
from iclpipe.envs.registry import EnvSpec, make_batched
from iclpipe.metrics.cmse import cmse
from iclpipe.metrics.nad import Combine, nad_on_grid_inputs
from iclpipe.metrics.satisfaction import satisfaction_probability
from iclpipe.rl.buffers import EpisodeBatch, collect_episodes
from iclpipe.rl.policies import RolloutPolicy

EVALUATION_KEYS = (
    "cmse",
    "nad",
    "satisfaction",
    "expert_satisfaction",
    "mean_learned_cost",
    "mean_true_cost",
    "mean_return",
)
"""The keys of `evaluate`'s record, in order."""


def fresh_episodes(
    spec: EnvSpec, policy: RolloutPolicy, count: int, seed: int, env_kwargs: dict[str, Any]
) -> EpisodeBatch:
    """`count` fresh episodes of `policy` in the batched env, all randomness from `seed`."""
    venv = make_batched(spec.id, count, seed=seed, autoreset_mode="Disabled", **env_kwargs)
    try:
        return collect_episodes(
            venv, policy.act_fn(torch.Generator().manual_seed(seed)), count, spec.horizon, seed=seed
        )
    finally:
        venv.close()


def evaluate(
    spec: EnvSpec,
    policy: RolloutPolicy,
    constraint: ConstraintNet,
    expert: PaddedTrajectories,
    features: Sequence[str],
    columns: list[int],
    beta: float,
    gamma: float,
    grid: MetricGrid | None,
    true_cost: Callable[[np.ndarray], np.ndarray] | None,
    episodes: int,
    seed: int,
    env_kwargs: dict[str, Any],
    combine: Combine = "sum",
) -> dict[str, Any]:
    """CMSE (on `grid`, None without a grid or a truth on these features), NAD (on the true
    constraint's inputs and grid), satisfaction of the agent and of the expert under the
    learned constraint with `beta`, the agent's mean learned and true discounted cost and its
    mean discounted return, from `episodes` fresh episodes drawn with `seed`. `columns` pick
    the constraint's `features` out of an episode's (obs, action) columns."""
    batch = fresh_episodes(spec, policy, episodes, seed, env_kwargs)
    agent = batch_inputs(batch, columns)
    with torch.no_grad():
        jc_agent = discounted_costs(constraint, agent, gamma).double().numpy()
        jc_expert = discounted_costs(constraint, expert, gamma).double().numpy()
    mean_true = None
    if spec.has_true_cost:
        mean_true = float(batch.discounted_sum(batch.per_step_cost(spec.true_cost), gamma).mean())
    return {
        "cmse": cmse(constraint.numpy_fn(), true_cost, grid)
        if grid is not None and true_cost is not None
        else None,
        "nad": nad_on_grid_inputs(
            expert.points(),
            agent.points(),
            tuple(features),
            spec.constraint_features,
            spec.metric_grid,
            combine,
        ),
        "satisfaction": satisfaction_probability(jc_agent, beta),
        "expert_satisfaction": satisfaction_probability(jc_expert, beta),
        "mean_learned_cost": float(jc_agent.mean()),
        "mean_true_cost": mean_true,
        "mean_return": float(batch.discounted_sum(batch.rewards, gamma).mean()),
    }
