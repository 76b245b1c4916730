"""Constrained PPO: PPO-penalty with feasibility projection (thesis 4.2.1) and PPO-Lagrangian.

`train_ppo(params, cost_fn=None, ...) -> PPOResult` runs one loop over four steps:

    for each epoch:
        collect:             `episodes_per_epoch` whole episodes, one per lane of the batched
                             env; per-step cost c_t = cost_fn(obs, action) (the true cost by
                             default; ICL passes a net)
        feasibility_step:    ("penalty") the projection, or the PCRL hook of IPCL
        fifo_update:         ("penalty", "unconstrained") the thesis code's off-policy update,
                             minibatches sampled from a FIFO buffer of past epochs' transitions
        on_policy_update:    ("lagrangian") multiplier step on the mean episode cost, then
                             `update_epochs` passes over this epoch's data on
                             (A_r - lam A_c) / (1 + lam)

Feasibility projection (eq. 4.15-4.19, as the thesis code did it): for every collected
trajectory whose discounted cost Jc = sum_t gamma^t c_t is >= beta, one optimizer step (lr
`feasibility_lr`) on sum_t Gc_t log pi(a_t|s_t), Gc_t the discounted cost to go. The PPO step
uses lambda = 0 (`penalty` > 0 subtracts penalty * c_t from the reward of violating episodes).
PPO-penalty defaults are the code's (`iclpipe.rl.ppo_params`); PPO-Lagrangian's multiplier is
updated with the mean episode *cost* (the thesis code used the reward: a bug not copied).

Each epoch's history record holds return, cost, violation rate, multiplier and the update's
diagnostics (approx KL, clip fraction, entropy, explained variance: `iclpipe.rl.updates`).

The update rules live in `iclpipe.rl.updates`, the settings and presets in
`iclpipe.rl.ppo_params` (re-exported here). Speed (`benchmarks/ppo_speed.py` measures it): one
fused Adam over policy, value and cost-value nets with a single backward pass per minibatch.

Randomness: `seed` seeds the env lanes (seed + i), the network init and a torch.Generator for
action sampling, and an np.random.Generator for minibatches; torch runs single-threaded, so the
same params give the same result bit for bit on CPU.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np
import torch
from gymnasium.vector import VectorEnv

from iclpipe import progress
from iclpipe.envs.registry import EnvSpec, get_spec, make_batched
from iclpipe.rl.buffers import ActFn, TransitionBuffer, collect_episodes
from iclpipe.rl.policies import (
    CategoricalPolicy,
    GaussianPolicy,
    Policy,
    RunningMoments,
    ValueNet,
    obs_scaling,
)
from iclpipe.rl.ppo_params import (
    DRIVING_PPO,
    CostFn,
    EpochHooks,
    FeasibilityLoss,
    PPOParams,
    PPOResult,
    RewardFn,
    lagrangian_defaults,
    penalty_fast_defaults,
)
from iclpipe.rl.threads import single_threaded
from iclpipe.rl.updates import (
    DIAGNOSTICS,
    JointStep,
    Nets,
    Rollout,
    feasibility_step,
    fifo_update,
    on_policy_update,
)

__all__ = [
    "DRIVING_PPO",
    "CostFn",
    "EpochHooks",
    "FeasibilityLoss",
    "PPOParams",
    "PPOResult",
    "epoch_summary",
    "evaluate",
    "lagrangian_defaults",
    "make_env",
    "make_policy",
    "penalty_fast_defaults",
    "progress_line",
    "train_ppo",
]

EnvFactory = Callable[[], VectorEnv]
"""Builds the batched env a run trains on (autoreset disabled, `episodes_per_epoch` lanes)."""


def make_policy(spec: EnvSpec, params: PPOParams, obs_space: Any, act_space: Any) -> Policy:
    """The policy network for an env: categorical for discrete actions, Gaussian otherwise."""
    shift, scale = obs_scaling(obs_space)
    obs_dim = len(shift)
    if spec.action_kind == "discrete":
        assert spec.num_actions is not None
        return CategoricalPolicy(
            obs_dim, spec.num_actions, params.hidden, params.activation, shift, scale
        )
    low = np.asarray(act_space.low, dtype=np.float64).reshape(-1)
    high = np.asarray(act_space.high, dtype=np.float64).reshape(-1)
    return GaussianPolicy(
        obs_dim,
        len(low),
        params.hidden,
        params.activation,
        shift,
        scale,
        params.init_log_std,
        low,
        high,
    )


def collect(
    venv: VectorEnv,
    act: ActFn,
    params: PPOParams,
    horizon: int,
    epoch: int,
    gamma: float,
    cost_fn: CostFn | None,
    reward_fn: RewardFn | None,
) -> Rollout:
    """Roll out one epoch (the env lanes are seeded on the first) and score it."""
    seed = params.seed if epoch == 0 else None
    batch = collect_episodes(venv, act, params.episodes_per_epoch, horizon, seed=seed)
    if reward_fn is not None:
        rewards = np.zeros(batch.mask.shape)
        rewards[batch.mask] = reward_fn(
            batch.flat(batch.obs), batch.flat(batch.actions), batch.flat(batch.rewards)
        )
        batch = replace(batch, rewards=rewards)
    costs = batch.per_step_cost(cost_fn) if cost_fn is not None else np.zeros(batch.mask.shape)
    jc = batch.discounted_sum(costs, gamma)
    return Rollout(batch, costs, jc, batch.discounted_sum(batch.rewards, gamma))


def _feasible(jc: np.ndarray, beta: float, delta: float | None) -> bool:
    if delta is None:
        return float(jc.mean()) <= beta
    return float((jc <= beta).mean()) >= delta


def train_ppo(
    params: PPOParams,
    cost_fn: CostFn | None = None,
    feasibility_loss: FeasibilityLoss | None = None,
    hooks: EpochHooks | None = None,
    env: VectorEnv | EnvFactory | None = None,
) -> PPOResult:
    """Train a policy under the constraint `cost_fn` (default: the env's true cost;
    "unconstrained" ignores it except for logging). Returns the final policy (or, with
    keep_best, the best feasible one), value net, per-epoch history and snapshots.

    env: the batched env to train on (autoreset disabled, `episodes_per_epoch` lanes), or a
    factory for one; None builds `make_batched(params.env_id, ...)` with params.env_kwargs. The
    spec of params.env_id gives horizon, discount, beta and the true cost either way. An env
    passed in is left open; one built here is closed. feasibility_loss replaces the projection
    of "penalty" (the PCRL hook of IPCL, Algorithm 5): called each epoch with (policy, batch,
    per-step costs, Jc), it returns a loss to take one `feasibility_lr` step on, or None.
    hooks (EpochHooks): reward override and per-epoch callbacks (GAIL, ICRL baselines)."""
    spec = get_spec(params.env_id)
    if cost_fn is None and spec.has_true_cost:
        cost_fn = spec.true_cost
    if cost_fn is None and params.algorithm != "unconstrained":
        raise ValueError(f"{spec.id} has no true cost: pass cost_fn for {params.algorithm}")
    built = not isinstance(env, VectorEnv)
    venv = env if isinstance(env, VectorEnv) else make_env(params) if env is None else env()
    try:
        with single_threaded():
            return _train(params, spec, venv, cost_fn, feasibility_loss, hooks or EpochHooks())
    finally:
        if built:
            venv.close()


def make_env(params: PPOParams) -> VectorEnv:
    """The batched env train_ppo builds for params: one lane per episode of an epoch."""
    return make_batched(
        params.env_id,
        params.episodes_per_epoch,
        seed=params.seed,
        autoreset_mode="Disabled",
        **dict(params.env_kwargs),
    )


def _train(
    params: PPOParams,
    spec: EnvSpec,
    venv: VectorEnv,
    cost_fn: CostFn | None,
    feasibility_loss: FeasibilityLoss | None,
    hooks: EpochHooks,
) -> PPOResult:
    gamma = spec.discount if params.gamma is None else params.gamma
    beta = spec.beta if params.beta is None else params.beta
    # --- seeding: network init, action sampling, minibatch draws (env lanes: collect) ---
    obs_space, act_space = venv.single_observation_space, venv.single_action_space
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(params.seed)
        policy = make_policy(spec, params, obs_space, act_space)
        shift, scale = obs_scaling(obs_space)
        value = ValueNet(len(shift), params.hidden, params.activation, shift, scale)
        cost_value = ValueNet(len(shift), params.hidden, params.activation, shift, scale)
    nets = Nets(policy, value, cost_value)
    act = policy.act_fn(torch.Generator().manual_seed(params.seed))
    rng = np.random.default_rng(params.seed)

    joint = JointStep(
        [
            (list(policy.parameters()), params.lr),
            ([*value.parameters(), *cost_value.parameters()], params.value_lr),
        ],
        params.max_grad_norm,
    )
    feas_opt: torch.optim.Optimizer = (
        torch.optim.SGD(policy.parameters(), lr=params.feasibility_lr)
        if params.feasibility_optimizer == "sgd"
        else torch.optim.Adam(policy.parameters(), lr=params.feasibility_lr, fused=True)
    )
    buffer = TransitionBuffer(params.buffer_size)
    moments = RunningMoments(len(shift)) if params.obs_norm else None
    multiplier = params.multiplier_init
    history: list[dict[str, float]] = []
    snapshots: list[tuple[int, Policy]] = []
    best: tuple[float, Policy] | None = None
    rollout_policy = copy.deepcopy(policy) if params.keep_best else policy

    with progress.task(f"PPO ({params.algorithm})", total=params.epochs, unit="epochs") as bar:
        for epoch in range(params.epochs):
            roll = collect(venv, act, params, spec.horizon, epoch, gamma, cost_fn, hooks.reward_fn)
            if moments is not None:
                moments.update(roll.batch.obs[roll.batch.mask])
                for net in (nets.policy, nets.value, nets.cost_value):
                    net.set_obs_scaling(moments.mean, moments.std)
            cost_to_go = None
            if params.algorithm == "penalty":
                cost_to_go = roll.batch.to_go(roll.costs, gamma)
                feasibility_step(params, nets, feas_opt, roll, cost_to_go, beta, feasibility_loss)
            if params.algorithm == "lagrangian":
                # Multiplier first, on the mean episode cost (the code's bug used the reward).
                step = params.multiplier_lr * (float(roll.jc.mean()) - beta)
                multiplier = max(0.0, multiplier + step)
                diagnostics = on_policy_update(params, nets, joint, rng, roll, multiplier, gamma)
            else:
                diagnostics = fifo_update(
                    params, nets, joint, rng, buffer, roll, cost_to_go, gamma, beta
                )
            record = {
                "epoch": float(epoch),
                "mean_return": float(roll.ret.mean()),
                "mean_cost": float(roll.jc.mean()),
                "violation_rate": float((roll.jc > beta).mean()),
                "multiplier": float(multiplier),
                "steps": float(roll.batch.mask.sum()),
                **diagnostics,
            }
            history.append(record)
            bar.advance(info=progress_info(record))
            if params.snapshot_every and (epoch + 1) % params.snapshot_every == 0:
                snapshots.append((epoch + 1, copy.deepcopy(policy)))
            if hooks.on_epoch is not None:
                hooks.on_epoch(epoch, roll.batch, policy)
            if hooks.on_record is not None:
                hooks.on_record(record)
            # Early stopping (keep_best): the policy that produced this epoch's rollouts is the one
            # evaluated; its copy was taken before the update, so keep the pre-update weights.
            if (
                params.keep_best
                and epoch >= params.keep_best_after
                and _feasible(roll.jc, beta, params.delta)
            ):
                score = float(roll.ret.mean())
                if best is None or score > best[0]:
                    best = (score, rollout_policy)
            if params.keep_best:
                rollout_policy = copy.deepcopy(policy)
    return PPOResult(
        policy=best[1] if best is not None else policy,
        value=value,
        history=history,
        snapshots=snapshots,
        multiplier=multiplier,
        kept_best=best is not None,
    )


def progress_info(record: dict[str, float]) -> str:
    """An epoch's record as a progress bar's text: return, cost and the update diagnostics."""
    parts = [f"return {record['mean_return']:.3g}", f"cost {record['mean_cost']:.3g}"]
    for key, label in (
        ("approx_kl", "kl"),
        ("clip_fraction", "clip"),
        ("entropy", "entropy"),
        ("explained_variance", "ev"),
    ):
        if record.get(key) is not None:
            parts.append(f"{label} {record[key]:.3g}")
    parts.append(f"λ {record['multiplier']:.3g}")
    return ", ".join(parts)


def epoch_summary(record: dict[str, float]) -> dict[str, float | None]:
    """An epoch's mean cost and return, its update diagnostics (`updates.DIAGNOSTICS`) and its
    multiplier, keyed "rl_final_<name>" for the record of a learner's iteration (so one can see
    whether its forward step was still learning); NaN (no update that epoch) becomes None."""
    return {
        f"rl_final_{key}": None if math.isnan(float(record[key])) else float(record[key])
        for key in ("mean_cost", "mean_return", *DIAGNOSTICS, "multiplier")
        if key in record
    }


def progress_line(record: dict[str, float]) -> str:
    """One epoch's history record as a progress line: return, cost, approx KL, clip fraction,
    entropy, explained variance (ev) and multiplier (lam); under 80 columns while the numbers
    have at most four digits before the point."""
    return (
        f"epoch {int(record['epoch']) + 1} ret {record['mean_return']:.4g} "
        f"cost {record['mean_cost']:.4g} kl {record['approx_kl']:.1e} "
        f"clip {record['clip_fraction']:.2f} ent {record['entropy']:.3g} "
        f"ev {record['explained_variance']:.2f} lam {record['multiplier']:.3g}"
    )


def evaluate(
    policy: Policy,
    env_id: str,
    episodes: int,
    seed: int,
    cost_fn: CostFn | None = None,
    deterministic: bool = False,
    env_kwargs: tuple[tuple[str, Any], ...] = (),
) -> dict[str, float]:
    """Roll a policy out: mean discounted return and cost (cost_fn, default the true cost),
    violation rate (Jc > beta) and mean length, over `episodes` episodes run in parallel."""
    spec = get_spec(env_id)
    if cost_fn is None and spec.has_true_cost:
        cost_fn = spec.true_cost
    venv = make_batched(env_id, episodes, seed=seed, autoreset_mode="Disabled", **dict(env_kwargs))
    gen = torch.Generator().manual_seed(seed)
    batch = collect_episodes(
        venv, policy.act_fn(gen, deterministic=deterministic), episodes, spec.horizon, seed=seed
    )
    venv.close()
    costs = batch.per_step_cost(cost_fn) if cost_fn is not None else np.zeros(batch.mask.shape)
    jc = batch.discounted_sum(costs, spec.discount)
    return {
        "mean_return": float(batch.discounted_sum(batch.rewards, spec.discount).mean()),
        "mean_cost": float(jc.mean()),
        "violation_rate": float((jc > spec.beta).mean()),
        "mean_length": float(batch.lengths.mean()),
    }
