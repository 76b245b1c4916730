"""Constrained PPO: PPO-penalty with feasibility projection (thesis 4.2.1) and PPO-Lagrangian.

One function, `train_ppo(params, cost_fn=None) -> PPOResult`, reads top to bottom:

    for each epoch:
        collect `episodes_per_epoch` whole episodes from the batched env (one per lane)
        per-step cost c_t = cost_fn(obs, action) (the true cost by default; ICL passes a net)
        algorithm "penalty":     feasibility projection, then a PPO step on the reward
        algorithm "lagrangian":  multiplier step on the mean episode cost, then a PPO step on
                                 (A_r - lam A_c) / (1 + lam)
        algorithm "unconstrained": a PPO step on the reward only

Feasibility projection (eq. 4.15-4.19, as the thesis code did it): for every collected
trajectory whose discounted cost Jc = sum_t gamma^t c_t is >= beta, one optimizer step (lr
`feasibility_lr`) on sum_t Gc_t log pi(a_t|s_t), Gc_t the discounted cost to go. The PPO step
uses lambda = 0 (`penalty` > 0 subtracts penalty * c_t from the reward of violating episodes).
PPO-penalty defaults are the code's: Monte-Carlo returns (gae_lambda None), FIFO buffer of
10,000 transitions, 25 minibatches of 64 per epoch, clip 0.1, entropy 0.01, Adam 5e-4, 64-64
ReLU. PPO-Lagrangian (`lagrangian_defaults`): tanh 64-64 Gaussian, GAE 0.97, reward and cost
value nets, on-policy epochs, multiplier lr 5e-2, updated with the mean episode *cost* (the
thesis code used the reward: a bug this project does not copy).

Speed (`benchmarks/ppo_speed.py` measures it): one fused Adam over policy, value and cost-value
nets with a single backward pass per minibatch (disjoint parameters, so the gradients equal
separate passes; gradient-norm clipping stays per network), log-probs and entropy from one
forward pass without torch.distributions, observations normalized once when they enter the FIFO
buffer, and the cost-value baseline fitted on the buffer inside the PPO minibatches (not in 25
extra steps). PCRL (IPCL) plugs in through `feasibility_loss`; `buffer_until_beta` and
`keep_best` are its buffer rule and early stopping.

Randomness: `seed` seeds the env lanes (seed + i), the network init and a torch.Generator for
action sampling, and an np.random.Generator for minibatches; torch runs single-threaded, so the
same params give the same result bit for bit on CPU.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np
import torch

from iclpipe.envs.registry import EnvSpec, get_spec, make_batched
from iclpipe.rl.buffers import EpisodeBatch, TransitionBuffer, collect_episodes
from iclpipe.rl.policies import CategoricalPolicy, GaussianPolicy, Policy, ValueNet, obs_scaling
from iclpipe.rl.threads import single_threaded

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
    called after each epoch's update with (epoch index, the epoch's batch, the policy)."""

    reward_fn: RewardFn | None = None
    on_epoch: Callable[[int, EpisodeBatch, Policy], None] | None = None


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
"""PPOParams fields for the 25 Hz driving envs (the nominal of `constraints.driving_data`, and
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
    steps). snapshots: (epoch, policy copy) pairs when snapshot_every > 0."""

    policy: Policy
    value: ValueNet
    history: list[dict[str, float]]
    snapshots: list[tuple[int, Policy]] = field(default_factory=list)
    multiplier: float = 0.0
    kept_best: bool = False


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


def _advantages(
    batch: EpisodeBatch, per_step: np.ndarray, value: ValueNet, gamma: float, lam: float | None
) -> tuple[np.ndarray, np.ndarray]:
    """(advantages, value targets) on real steps, flat in (episode, step) order."""
    with torch.no_grad():
        v = np.zeros(batch.mask.shape)
        v[batch.mask] = value(batch.flat(batch.obs)).numpy()
        v_final = value(batch.final_obs).numpy()
    if lam is None:
        returns = batch.to_go(per_step, gamma)
        return batch.flat(returns - v), batch.flat(returns)
    e, t_max = batch.mask.shape
    adv = np.zeros((e, t_max))
    last = np.zeros(e)
    for t in range(t_max - 1, -1, -1):
        live = batch.mask[:, t]
        ends_here = live & ((t == t_max - 1) | ~batch.mask[:, min(t + 1, t_max - 1)])
        # Bootstrap from V(final obs) where the episode was cut by the horizon, not ended.
        v_next = np.where(
            ends_here, np.where(batch.truncated[:, t], v_final, 0.0), v[:, min(t + 1, t_max - 1)]
        )
        delta = per_step[:, t] + gamma * v_next - v[:, t]
        last = np.where(live, delta + gamma * lam * np.where(ends_here, 0.0, last), 0.0)
        adv[:, t] = last
    return batch.flat(adv), batch.flat(adv + v)


def _ppo_loss(
    policy: Policy,
    obs: Any,
    actions: Any,
    logp_old: torch.Tensor,
    adv: torch.Tensor,
    clip: float,
    entropy_coef: float,
) -> torch.Tensor:
    logp, entropy = policy.log_prob_entropy(obs, actions)
    ratio = torch.exp(logp - logp_old)
    surrogate = torch.min(ratio * adv, torch.clamp(ratio, 1 - clip, 1 + clip) * adv)
    return -surrogate.mean() - entropy_coef * entropy.mean()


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


def _step(
    opt: torch.optim.Optimizer, loss: torch.Tensor, params: Any, max_norm: float | None
) -> None:
    opt.zero_grad()
    loss.backward()
    if max_norm is not None:
        torch.nn.utils.clip_grad_norm_(params, max_norm)
    opt.step()


def _norm(x: torch.Tensor) -> torch.Tensor:
    return (x - x.mean()) / (x.std() + 1e-8) if len(x) > 1 else x - x.mean()


def train_ppo(
    params: PPOParams,
    cost_fn: CostFn | None = None,
    feasibility_loss: FeasibilityLoss | None = None,
    hooks: EpochHooks | None = None,
) -> PPOResult:
    """Train a policy on `params.env_id` under the constraint `cost_fn` (default: the env's
    true cost; "unconstrained" ignores it except for logging). Returns the final policy (or,
    with keep_best, the best feasible one), value net, per-epoch history and snapshots.

    feasibility_loss replaces the feasibility projection of "penalty" (the PCRL hook of
    IPCL, Algorithm 5): called each epoch with (policy, batch, per-step costs, Jc), it returns
    a loss to take one `feasibility_lr` step on, or None to skip the step. hooks (EpochHooks):
    a reward override and an after-update callback per epoch (GAIL, ICRL baselines)."""
    spec = get_spec(params.env_id)
    gamma = spec.discount if params.gamma is None else params.gamma
    beta = spec.beta if params.beta is None else params.beta
    if cost_fn is None and spec.has_true_cost:
        cost_fn = spec.true_cost
    if cost_fn is None and params.algorithm != "unconstrained":
        raise ValueError(f"{spec.id} has no true cost: pass cost_fn for {params.algorithm}")
    with single_threaded():
        return _train(params, spec, gamma, beta, cost_fn, feasibility_loss, hooks or EpochHooks())


def _until_beta(batch: EpisodeBatch, costs: np.ndarray, gamma: float, beta: float) -> np.ndarray:
    """Mask of steps up to and including the first where the running Jc reaches beta."""
    weights = gamma ** np.arange(costs.shape[1])
    running = np.cumsum(np.where(batch.mask, costs, 0.0) * weights, axis=1)
    reached_before = np.concatenate(
        [np.zeros((len(costs), 1), dtype=bool), running[:, :-1] >= beta], axis=1
    )
    return batch.mask & ~reached_before


def _feasible(jc: np.ndarray, beta: float, delta: float | None) -> bool:
    if delta is None:
        return float(jc.mean()) <= beta
    return float((jc <= beta).mean()) >= delta


def _train(
    params: PPOParams,
    spec: EnvSpec,
    gamma: float,
    beta: float,
    cost_fn: CostFn | None,
    feasibility_loss: FeasibilityLoss | None,
    hooks: EpochHooks,
) -> PPOResult:
    # --- seeding: env lanes, network init, action sampling, minibatch draws ---
    venv = make_batched(
        spec.id,
        params.episodes_per_epoch,
        seed=params.seed,
        autoreset_mode="Disabled",
        **dict(params.env_kwargs),
    )
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(params.seed)
        policy = make_policy(spec, params, venv.single_observation_space, venv.single_action_space)
        shift, scale = obs_scaling(venv.single_observation_space)
        value = ValueNet(len(shift), params.hidden, params.activation, shift, scale)
        cost_value = ValueNet(len(shift), params.hidden, params.activation, shift, scale)
    gen = torch.Generator().manual_seed(params.seed)
    rng = np.random.default_rng(params.seed)
    act = policy.act_fn(gen)

    value_params = [*value.parameters(), *cost_value.parameters()]
    joint = JointStep(
        [(list(policy.parameters()), params.lr), (value_params, params.value_lr)],
        params.max_grad_norm,
    )
    feas_opt: torch.optim.Optimizer = (
        torch.optim.SGD(policy.parameters(), lr=params.feasibility_lr)
        if params.feasibility_optimizer == "sgd"
        else torch.optim.Adam(policy.parameters(), lr=params.feasibility_lr, fused=True)
    )
    buffer = TransitionBuffer(params.buffer_size)
    multiplier = params.multiplier_init
    history: list[dict[str, float]] = []
    snapshots: list[tuple[int, Policy]] = []
    best: tuple[float, Policy] | None = None
    rollout_policy = copy.deepcopy(policy) if params.keep_best else policy
    penalty_like = params.algorithm == "penalty"

    for epoch in range(params.epochs):
        # --- rollouts ---
        batch = collect_episodes(
            venv,
            act,
            params.episodes_per_epoch,
            spec.horizon,
            seed=params.seed if epoch == 0 else None,
        )
        if hooks.reward_fn is not None:
            rewards = np.zeros(batch.mask.shape)
            rewards[batch.mask] = hooks.reward_fn(
                batch.flat(batch.obs), batch.flat(batch.actions), batch.flat(batch.rewards)
            )
            batch = replace(batch, rewards=rewards)
        costs = batch.per_step_cost(cost_fn) if cost_fn is not None else np.zeros(batch.mask.shape)
        jc = batch.discounted_sum(costs, gamma)
        ret = batch.discounted_sum(batch.rewards, gamma)
        violating = jc >= beta
        obs, actions = batch.flat(batch.obs), batch.flat(batch.actions)
        cost_to_go = batch.to_go(costs, gamma) if penalty_like else None

        # --- feasibility step: PCRL hook, or the projection (batched or per trajectory) ---
        if penalty_like and feasibility_loss is not None:
            loss = feasibility_loss(policy, batch, costs, jc)
            if loss is not None:
                _step(feas_opt, loss, policy.parameters(), None)
        elif penalty_like and violating.any():
            assert cost_to_go is not None
            weight = cost_to_go
            if params.feasibility_baseline:
                # Cost value fitted on the FIFO buffer in the previous epochs' PPO minibatches.
                with torch.no_grad():
                    v_c = np.zeros(batch.mask.shape)
                    v_c[batch.mask] = cost_value(obs).numpy()
                weight = np.where(batch.mask, cost_to_go - v_c, 0.0)
            if params.feasibility_batched:
                m = batch.mask & violating[:, None]
                g = torch.as_tensor(weight[m], dtype=torch.float32)
                loss = (g * policy.log_prob(batch.obs[m], batch.actions[m])).sum()
                _step(feas_opt, loss / int(violating.sum()), policy.parameters(), None)
            else:
                # The thesis code's per-trajectory steps: log-probs of all violating
                # trajectories in one forward pass, then one step per trajectory would need a
                # fresh forward each (the policy moves), so they stay sequential.
                for i in np.flatnonzero(violating):
                    m = batch.mask[i]
                    g = torch.as_tensor(weight[i][m], dtype=torch.float32)
                    loss = (g * policy.log_prob(batch.obs[i][m], batch.actions[i][m])).sum()
                    _step(feas_opt, loss, policy.parameters(), None)

        # --- PPO update ---
        if params.algorithm == "lagrangian":
            with torch.no_grad():
                logp_old = policy.log_prob(obs, actions)
            # Multiplier first, on the mean episode cost (the code's bug used the reward).
            multiplier = max(0.0, multiplier + params.multiplier_lr * (float(jc.mean()) - beta))
            adv_r, tgt_r = _advantages(batch, batch.rewards, value, gamma, params.gae_lambda)
            adv_c, tgt_c = _advantages(batch, costs, cost_value, gamma, params.gae_lambda)
            a_r, a_c = torch.as_tensor(adv_r).float(), torch.as_tensor(adv_c).float()
            adv_all = (_norm(a_r) - multiplier * (a_c - a_c.mean())) / (1.0 + multiplier)
            t_r, t_c = torch.as_tensor(tgt_r).float(), torch.as_tensor(tgt_c).float()
            obs_t = value.prep(obs)
            n = len(obs)
            for _ in range(params.update_epochs):
                order = torch.as_tensor(rng.permutation(n))
                for start in range(0, n, params.minibatch_size):
                    idx = order[start : start + params.minibatch_size]
                    o = obs_t[idx]
                    loss = _ppo_loss(
                        policy,
                        obs[idx.numpy()],
                        actions[idx.numpy()],
                        logp_old[idx],
                        adv_all[idx],
                        params.clip,
                        params.entropy_coef,
                    )
                    v_loss = ((value.net(o).reshape(-1) - t_r[idx]) ** 2).mean() + (
                        (cost_value.net(o).reshape(-1) - t_c[idx]) ** 2
                    ).mean()
                    joint(loss + params.value_coef * v_loss)
        else:
            shaped = batch.rewards
            if penalty_like and params.penalty > 0:
                shaped = batch.rewards - params.penalty * costs * violating[:, None]
            keep = (
                _until_beta(batch, costs, gamma, beta) if params.buffer_until_beta else batch.mask
            )
            _, targets_all = _advantages(batch, shaped, value, gamma, params.gae_lambda)
            targets = np.zeros(batch.mask.shape)
            targets[batch.mask] = targets_all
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
            b_obs = torch.as_tensor(buffer.get("obs"))
            b_raw = buffer.get("raw_obs")
            b_actions = torch.as_tensor(buffer.get("actions"))
            b_logp = torch.as_tensor(buffer.get("logp"))
            b_target = torch.as_tensor(buffer.get("target"))
            b_ctarget = torch.as_tensor(buffer.get("cost_target"))
            fit_cost = penalty_like and params.feasibility_baseline
            for _ in range(params.minibatches):
                mb_np = rng.integers(0, len(buffer), size=params.minibatch_size)
                mb = torch.as_tensor(mb_np)
                mb_obs = b_obs[mb]
                v = value.net(mb_obs).reshape(-1)
                mb_advantages = _norm(b_target[mb] - v.detach())
                loss = _ppo_loss(
                    policy,
                    b_raw[mb_np],
                    b_actions[mb],
                    b_logp[mb],
                    mb_advantages,
                    params.clip,
                    params.entropy_coef,
                )
                v_loss = ((v - b_target[mb]) ** 2).mean()
                if fit_cost:
                    v_loss = (
                        v_loss + ((cost_value.net(mb_obs).reshape(-1) - b_ctarget[mb]) ** 2).mean()
                    )
                joint(loss + params.value_coef * v_loss)

        history.append(
            {
                "epoch": float(epoch),
                "mean_return": float(ret.mean()),
                "mean_cost": float(jc.mean()),
                "violation_rate": float((jc > beta).mean()),
                "multiplier": float(multiplier),
                "steps": float(batch.mask.sum()),
            }
        )
        if params.snapshot_every and (epoch + 1) % params.snapshot_every == 0:
            snapshots.append((epoch + 1, copy.deepcopy(policy)))
        if hooks.on_epoch is not None:
            hooks.on_epoch(epoch, batch, policy)
        # Early stopping (keep_best): the policy that produced this epoch's rollouts is the
        # one evaluated; its copy was taken before the update, so compare on this epoch's
        # data and keep the pre-update weights.
        if (
            params.keep_best
            and epoch >= params.keep_best_after
            and _feasible(jc, beta, params.delta)
        ):
            score = float(ret.mean())
            if best is None or score > best[0]:
                best = (score, rollout_policy)
        if params.keep_best:
            rollout_policy = copy.deepcopy(policy)
    venv.close()
    final = best[1] if best is not None else policy
    return PPOResult(
        policy=final,
        value=value,
        history=history,
        snapshots=snapshots,
        multiplier=multiplier,
        kept_best=best is not None,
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
