"""The forward (constrained-RL) step of ICL and IPCL: a fresh policy under the current
learned constraint.

- `ppo_policy`: constrained PPO (PPO-penalty with feasibility projection, PPO-Lagrangian on
  MuJoCo, or PCRL for IPCL through `train_ppo(feasibility_loss=...)`), with its mixture
  snapshots.
- On gridworlds, exact policies of the tabular CMDP under the learned cost: `dp_policy`
  (iclpipe.rl.lagrangian_dp, ICL's tuned default there; see IclParams), `lp_policy` (the
  occupancy LP of iclpipe.rl.lp) and `soft_policy_under` (iclpipe.rl.soft_vi).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from iclpipe.constraints.ipcl import IpclSettings, pcrl_hook
from iclpipe.constraints.network import ConstraintNet
from iclpipe.envs.registry import EnvSpec
from iclpipe.errors import IclpipeError
from iclpipe.rl.policies import Policy, RolloutPolicy
from iclpipe.rl.ppo import (
    PPOParams,
    epoch_summary,
    lagrangian_defaults,
    penalty_fast_defaults,
    train_ppo,
)

if TYPE_CHECKING:
    from iclpipe.constraints.icl import IclParams


def ppo_policy(
    p: IclParams,
    spec: EnvSpec,
    rl_seed: int,
    learning_beta: float,
    gamma: float,
    constraint: ConstraintNet,
    columns: list[int],
    cost_fn: Callable[[np.ndarray, np.ndarray], np.ndarray],
    ipcl: IpclSettings | None,
) -> tuple[Policy, list[RolloutPolicy], dict[str, float | None]]:
    """A fresh policy by constrained PPO under the current constraint (PCRL for IPCL), its
    mixture snapshots, and the last epoch's summary (`rl.ppo.epoch_summary`: mean learned
    cost and return, the update diagnostics, the PPO multiplier)."""
    assert p.rl_epochs is not None and p.snapshot_every is not None
    keep: dict[str, Any] = {"keep_best": p.keep_best, "keep_best_after": p.rl_epochs // 2}
    if p.rl_algorithm == "lagrangian":
        rl_params = lagrangian_defaults(
            spec.id,
            seed=rl_seed,
            epochs=p.rl_epochs,
            beta=learning_beta,
            snapshot_every=p.snapshot_every,
            env_kwargs=p.env_kwargs,
        )
    elif p.rl_preset == "fast":
        rl_params = penalty_fast_defaults(
            spec.id,
            seed=rl_seed,
            epochs=p.rl_epochs,
            episodes_per_epoch=p.episodes_per_epoch,
            beta=learning_beta,
            snapshot_every=p.snapshot_every,
            env_kwargs=p.env_kwargs,
            **keep,
        )
    else:
        rl_params = PPOParams(
            spec.id,
            algorithm="penalty",
            seed=rl_seed,
            epochs=p.rl_epochs,
            episodes_per_epoch=p.episodes_per_epoch,
            beta=learning_beta,
            snapshot_every=p.snapshot_every,
            env_kwargs=p.env_kwargs,
            **keep,
        )
    if p.rl_overrides:
        rl_params = replace(rl_params, **dict(p.rl_overrides))
    hook = None
    if ipcl is not None:
        assert ipcl.delta is not None
        hook = pcrl_hook(
            constraint,
            columns,
            learning_beta,
            ipcl.delta,
            gamma,
            ipcl,
            torch.Generator().manual_seed(rl_seed),
        )
        rl_params = replace(
            rl_params,
            buffer_until_beta=True,
            keep_best=True,
            keep_best_after=p.rl_epochs // 2,
            delta=ipcl.delta,
        )
    rl = train_ppo(rl_params, cost_fn, feasibility_loss=hook)
    snapshots: list[RolloutPolicy] = [s for _, s in rl.snapshots]
    if not rl.snapshots or rl.snapshots[-1][0] != p.rl_epochs:
        snapshots.append(rl.policy)  # the latest policy always joins (the "none" variant)
    return rl.policy, snapshots, epoch_summary(rl.history[-1])


def _learned_cmdp(spec: EnvSpec, constraint: ConstraintNet, columns: list[int]) -> Any:
    """The gridworld's tabular CMDP with the learned constraint as its cost."""
    from iclpipe.rl.lp import cmdp_for_env

    cmdp = cmdp_for_env(spec.id)
    n_states, n_actions = cmdp.costs.shape
    cells = n_states - 1  # the last state is the absorbing end state (cost 0)
    rows, cols = np.divmod(np.arange(cells), 7)
    grid = np.stack(
        [
            np.repeat(rows, n_actions),
            np.repeat(cols, n_actions),
            np.tile(np.arange(n_actions), cells),
        ],
        axis=1,
    ).astype(np.float32)
    with torch.no_grad():
        learned = constraint(torch.from_numpy(grid[:, columns])).double().numpy()
    costs = np.zeros((n_states, n_actions))
    costs[:cells] = learned.reshape(cells, n_actions)
    return replace(cmdp, costs=costs)


def lp_policy(
    spec: EnvSpec, constraint: ConstraintNet, columns: list[int], beta: float
) -> tuple[RolloutPolicy, float, float]:
    """The exact constrained-optimal gridworld policy under the learned cost (the LP of
    iclpipe.rl.lp with the expert's tie-breaking towards short, low-cost paths), with its
    exact expected learned cost and return."""
    from iclpipe.rl.lp import evaluate_policy, solve_lp, tie_broken
    from iclpipe.rl.policies import TabularPolicy

    learned_cmdp = _learned_cmdp(spec, constraint, columns)
    try:
        solution = solve_lp(tie_broken(learned_cmdp), beta)
    except IclpipeError:
        # No policy meets beta (e.g. the first, untrained constraint costs ~0.5 everywhere):
        # take the least-cost policy, ties broken towards reward, as constrained RL's
        # feasibility step would drive PPO to.
        least = replace(learned_cmdp, rewards=1e-3 * learned_cmdp.rewards - learned_cmdp.costs)
        solution = solve_lp(least, None)
    value, cost = evaluate_policy(learned_cmdp, solution.policy)
    return TabularPolicy(solution.policy), float(cost), float(value)


def dp_policy(
    spec: EnvSpec, constraint: ConstraintNet, columns: list[int], beta: float
) -> tuple[RolloutPolicy, float, float]:
    """The shortest-path gridworld policy whose learned cost from every start stays within
    beta (iclpipe.rl.lagrangian_dp), or the least-cost one when none does; with its exact
    expected learned cost and return. The forward step that uses every bit of slack the
    learned constraint leaves, trajectory by trajectory."""
    from iclpipe.rl.lagrangian_dp import solve_per_start
    from iclpipe.rl.lp import evaluate_policy
    from iclpipe.rl.policies import TabularPolicy

    learned_cmdp = _learned_cmdp(spec, constraint, columns)
    solution = solve_per_start(learned_cmdp, beta)
    value, cost = evaluate_policy(learned_cmdp, solution.policy)
    return TabularPolicy(solution.policy), float(cost), float(value)


def soft_policy_under(
    spec: EnvSpec,
    constraint: ConstraintNet,
    columns: list[int],
    beta: float,
    temperature: float,
    step_penalty: float,
) -> tuple[RolloutPolicy, float, float]:
    """The exact maximum-entropy gridworld policy under the learned cost with E[Jc] <= beta
    (iclpipe.rl.soft_vi), or the least-cost soft policy when none meets beta; with its exact
    expected learned cost and return. The forward step for a soft (stochastic) demonstrator."""
    from iclpipe.rl.lp import evaluate_policy
    from iclpipe.rl.policies import TabularPolicy
    from iclpipe.rl.soft_vi import SoftSettings, solve_soft

    learned_cmdp = _learned_cmdp(spec, constraint, columns)
    settings = SoftSettings(temperature, step_penalty)
    try:
        policy = solve_soft(learned_cmdp, beta, settings, expected_cost=True).policy
    except IclpipeError:
        least = replace(learned_cmdp, rewards=learned_cmdp.rewards - 1e3 * learned_cmdp.costs)
        policy = solve_soft(least, None, settings).policy
    value, cost = evaluate_policy(learned_cmdp, policy)
    return TabularPolicy(policy), float(cost), float(value)
