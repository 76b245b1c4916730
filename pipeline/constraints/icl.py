"""Inverse constraint learning (thesis Algorithm 1), as the thesis code ran it.

    flow f  <- maximum likelihood on the expert's constraint inputs (once)
    c       <- a fresh ConstraintNet (in -> 64 -> 64 -> 1, sigmoid)
    for i in 1..n:
        pi_i  <- constrained RL under c from a fresh policy (PPO-penalty with feasibility
                 projection; PPO-Lagrangian on MuJoCo), snapshots every `snapshot_every`
                 epochs join the policy mixture, weighted by flow dissimilarity
        c     <- constraint adjustment: `adjust_outer` times draw `mixture_trajectories`
                 mixture trajectories, then `adjust_inner` Adam steps on eq. 4.20 (or the
                 Lagrangian of Appendix A.3)
        history += CMSE, NAD, satisfaction of pi_i under c
        stop if NAD(expert, pi_i) <= nad_tolerance

`learn_icl(params, expert_steps)` runs it on a steps table of a trajectory store and returns
the learned constraint, the last policy and the per-iteration history. Variants: mixture
"flow" (the method), "uniform" and "none" (Appendix A.1); adjustment "penalty" or
"lagrangian" (A.3); `beta_delta` "product" runs ICL with beta(1 - delta) (Theorem 2) and "log"
the beta + ln(1 - delta) that the thesis script actually ran.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np
import polars as pl
import torch

from iclpipe import progress
from iclpipe.constraints.density import CountDensity, Density
from iclpipe.constraints.flow import fit_flow
from iclpipe.constraints.forward_rl import dp_policy, lp_policy, ppo_policy, soft_policy_under
from iclpipe.constraints.ipcl import IpclSettings
from iclpipe.constraints.losses import (
    Hinge,
    icl_adjustment_loss,
    icl_lagrangian_loss,
    ipcl_adjustment_loss,
    update_multiplier,
)
from iclpipe.constraints.mixture import WEIGHTINGS, PolicyMixture, Weighting
from iclpipe.constraints.network import ConstraintNet
from iclpipe.constraints.trajectories import (
    PaddedTrajectories,
    batch_inputs,
    discounted_costs,
    mixture_costs,
)
from iclpipe.envs.grid import MetricGrid
from iclpipe.envs.registry import EnvSpec, get_spec
from iclpipe.errors import IclpipeError
from iclpipe.metrics.evaluate import evaluate, fresh_episodes
from iclpipe.metrics.nad import Combine
from iclpipe.rl.policies import RolloutPolicy
from iclpipe.rl.ppo import DRIVING_PPO
from iclpipe.rl.soft_vi import DEFAULT_STEP_PENALTY, DEFAULT_TEMPERATURE
from iclpipe.rl.threads import single_threaded

BetaDelta = Literal["off", "product", "log"]
Adjustment = Literal["penalty", "lagrangian"]

# Per env family, the thesis code's settings (thesis Appendix B) ...
THESIS_SETTINGS: dict[str, dict[str, Any]] = {
    "gridworld": {
        "iterations": 10,
        "rl_epochs": 500,
        "snapshot_every": 250,
        "adjust": 20,
        "hinge": "per_trajectory",
        "rl_algorithm": "penalty",
    },
    "cartpole": {
        "iterations": 10,
        "rl_epochs": 300,
        "snapshot_every": 150,
        "adjust": 20,
        "hinge": "mean",
        "rl_algorithm": "penalty",
    },
    "mujoco": {
        "iterations": 5,
        "rl_epochs": 50,
        "snapshot_every": 50,
        "adjust": 25,
        "hinge": "mean",
        "rl_algorithm": "lagrangian",
    },
    "highway": {
        "iterations": 3,
        "rl_epochs": 50,
        "snapshot_every": 25,
        "adjust": 25,
        "hinge": "mean",
        "rl_algorithm": "penalty",
    },
    # The driving-data envs: highD as the code's highD runs, exiD PPO-Lagrangian 5 x 50.
    "highd": {
        "iterations": 3,
        "rl_epochs": 50,
        "snapshot_every": 25,
        "adjust": 25,
        "hinge": "mean",
        "rl_algorithm": "penalty",
    },
    "exid": {
        "iterations": 5,
        "rl_epochs": 50,
        "snapshot_every": 50,
        "adjust": 25,
        "hinge": "mean",
        "rl_algorithm": "lagrangian",
    },
}
# Env cards (a user's own environment) start from the CartPole settings: the thesis's choice
# for a small control task; `iclpipe learn`'s flags override them.
THESIS_SETTINGS["card"] = dict(THESIS_SETTINGS["cartpole"])
for _family in THESIS_SETTINGS.values():
    # The code's networks start at sigmoid(~0) = 0.5 everywhere; its flow trains 20 epochs of
    # minibatch 64 at Adam 5e-4 on the raw inputs.
    _family.update(
        rl_preset="thesis",
        keep_best=False,
        mixture_cap=0.0,
        initial_cost=0.5,
        flow_epochs=20,
        flow_batch_size=64,
        flow_lr=5e-4,
        flow_dequantize=False,
        constraint_lr=5e-4,
        fresh_optimizer=False,
        mixture_points="all",
        density="flow",
    )

# ... and this project's defaults (IclParams' docstring says what departs and why).
TUNED_SETTINGS: dict[str, dict[str, Any]] = {
    "gridworld": {
        **THESIS_SETTINGS["gridworld"],
        "rl_algorithm": "dp",
        "rl_preset": "fast",
        "rl_epochs": 150,
        "snapshot_every": 75,
        "keep_best": True,
        "mixture_cap": 1.2,
        "initial_cost": 0.01,
        "flow_epochs": 20,
        "flow_batch_size": 256,
        "flow_lr": 3e-3,
        "flow_dequantize": True,
        "constraint_lr": 5e-3,
        "fresh_optimizer": True,
        "density": "counts",
        "mixture_points": "novel",
    },
    "cartpole": dict(THESIS_SETTINGS["cartpole"]),
    "mujoco": dict(THESIS_SETTINGS["mujoco"]),
    "highway": dict(THESIS_SETTINGS["highway"]),
    "highd": {
        **THESIS_SETTINGS["highd"],
        "iterations": 6,
        "rl_epochs": 30,
        "snapshot_every": 15,
        "rl_overrides": tuple(DRIVING_PPO.items()),
        "initial_cost": 1e-3,
    },
    "exid": dict(THESIS_SETTINGS["exid"]),
    "card": dict(THESIS_SETTINGS["card"]),
}


def effective_beta(beta: float, delta: float | None, variant: BetaDelta) -> float:
    """The expected-cost threshold ICL runs with: beta, beta(1 - delta) or beta + ln(1 - delta)."""
    if variant == "off":
        return beta
    if delta is None:
        raise IclpipeError(f"beta_delta={variant!r} needs delta", "pass delta in (0, 1)")
    if variant == "product":
        return beta * (1.0 - delta)
    if variant == "log":
        return beta + math.log(1.0 - delta)
    raise IclpipeError(
        f"beta_delta must be off, product or log, not {variant!r}", "pick one of off, product, log"
    )


@dataclass(frozen=True)
class IclParams:
    """Settings of one ICL run. None fields take the env's or the env family's value.

    env_id: registered env id. beta: the constraint threshold (spec.beta); delta: IPCL level,
    only used with beta_delta != "off" (spec.delta). features: the constraint's input columns
    (spec.constraint_features). iterations: outer ICL iterations; nad_tolerance: stop once
    NAD <= this (negative = never). rl_epochs / snapshot_every: PPO epochs per iteration and
    the mixture snapshot period. adjust_outer x adjust_inner: constraint adjustment steps,
    each outer step on `mixture_trajectories` freshly drawn mixture trajectories. penalty:
    lambda of eq. 4.20. hinge: "per_trajectory" | "mean". eval_episodes: agent trajectories for
    NAD / satisfaction. rl_overrides: extra PPOParams fields as (name, value) pairs, applied
    last. initial_cost: the constraint net's value everywhere at the start, in (0, 1).
    density: "flow" (the thesis's RealNVP) or "counts" (the smoothed cell frequencies of
    integer-valued inputs, `density.CountDensity`); flow_*: the flow's training
    (flow_dequantize: model integer-valued inputs as unit cells). mixture_points: "all" raises
    a mixture trajectory's cost on every point, "novel" only on its points the density finds
    unlike the expert's (NLL above the threshold of eq. 4.13). fresh_optimizer: a new Adam
    state for each iteration's adjustment.

    settings: "thesis" resolves the None fields from THESIS_SETTINGS, the thesis code's
    values. "tuned" (the default) uses TUNED_SETTINGS; where it departs, and why:

    - Gridworlds, forward step "dp" (iclpipe.rl.lagrangian_dp): the exact shortest path whose
      learned cost stays within beta from every start. ICL learns a constraint from the
      crossings its agents try, so the agent must use whatever slack the learned constraint
      leaves (the occupancy LP instead prefers the cheapest path among equally rewarding ones,
      never tries a cheap crossing, and leaves such cells unlearned).
    - Gridworlds, the expert density is the table of cell frequencies: on 49 cells it is the
      maximum-likelihood density in closed form, where a flow fitted in a few hundred steps
      left never-visited cells (GridworldB's block) more likely than visited ones.
    - Gridworlds, mixture_points "novel": eq. 4.20 raises the cost on every point of a
      mixture trajectory, and the points every trajectory shares (the goal) are the cheapest
      to raise until the expert's hinge binds; that constraint (cost beta at the goal) explains
      the expert and leaves the unsafe cells unlearned. Raising only the points unlike the
      expert's keeps eq. 4.20's trajectory weights and cap and puts the cost where the agent
      and the expert differ.
    - Gridworlds, adjustment: Adam at 5e-3 with a fresh state per iteration, a start at 0.01
      and mixture costs clamped at 1.2 beta. The start keeps the first adjustment from driving
      the sigmoid into saturation; the clamp stops raising a trajectory's cost once it is
      infeasible, with a margin so the forward step does not find it feasible again.
    - Gridworld PPO runs: rl_preset "fast" (ppo.penalty_fast_defaults) and keep_best.
    - CartPole and the robots: the code's settings.
    - highD: PPO with rl.ppo.DRIVING_PPO's settings, 6 iterations x 30 epochs and a start
      at 1e-3: at 25 Hz one acceleration moves the return very little, and with beta 0.1 the
      expert's per-step cost budget is about beta (1 - gamma).
    - IPCL (learn_ipcl) uses PPO with the PCRL hook wherever it uses PPO.

    docs/reproduction.md holds the measurements behind each choice; CHANGELOG.md the history.
    """

    env_id: str
    seed: int = 1
    beta: float | None = None
    delta: float | None = None
    beta_delta: BetaDelta = "off"
    features: tuple[str, ...] | None = None
    iterations: int | None = None
    nad_tolerance: float = -1.0
    mixture: Weighting = "flow"
    mixture_offset: float = 0.0
    adjustment: Adjustment = "penalty"
    penalty: float = 15.0
    hinge: Hinge | None = None
    multiplier_lr: float = 0.05
    adjust_outer: int | None = None
    adjust_inner: int | None = None
    mixture_trajectories: int = 50
    constraint_lr: float | None = None
    flow_epochs: int | None = None
    flow_batch_size: int | None = None
    flow_lr: float | None = None
    flow_blocks: int = 5
    flow_dequantize: bool | None = None
    fresh_optimizer: bool | None = None
    mixture_points: Literal["all", "novel"] | None = None
    density: Literal["flow", "counts"] | None = None
    rl_algorithm: Literal["penalty", "lagrangian", "lp", "dp", "soft"] | None = None
    soft_temperature: float = DEFAULT_TEMPERATURE
    soft_step_penalty: float = DEFAULT_STEP_PENALTY
    rl_epochs: int | None = None
    snapshot_every: int | None = None
    episodes_per_epoch: int = 20
    settings: Literal["tuned", "thesis"] = "tuned"
    rl_preset: Literal["thesis", "fast"] | None = None
    keep_best: bool | None = None
    mixture_cap: float | None = None
    initial_cost: float | None = None
    rl_overrides: tuple[tuple[str, Any], ...] = field(default=())
    eval_episodes: int = 50
    nad_combine: Combine = "sum"
    env_kwargs: tuple[tuple[str, Any], ...] = field(default=())

    def __post_init__(self) -> None:
        spec = get_spec(self.env_id)
        if self.beta is not None and not self.beta > 0:
            raise IclpipeError(
                f"beta must be > 0, got {self.beta}",
                "pass a positive constraint threshold (--beta)",
            )
        if self.delta is not None and not 0.0 < self.delta < 1.0:
            raise IclpipeError(
                f"delta must lie in (0, 1), got {self.delta}",
                "pass a probability level strictly between 0 and 1 (--delta)",
            )
        if self.density == "counts" and not all(discrete_features(spec, self.input_features)):
            raise IclpipeError(
                f"density 'counts' needs integer-valued constraint inputs; {self.env_id}'s "
                f"{', '.join(self.input_features)} are not all integers",
                "use density='flow' (the default outside the gridworlds)",
            )
        if self.beta_delta not in ("off", "product", "log"):
            raise IclpipeError(
                f"beta_delta must be off, product or log, not {self.beta_delta!r}",
                "pick one of off, product, log",
            )
        if self.beta_delta != "off" and self.delta is None and spec.delta is None:
            raise IclpipeError(
                f"{self.env_id} has no default delta for beta_delta {self.beta_delta!r}",
                "pass delta (--delta)",
            )
        if self.settings not in ("tuned", "thesis"):
            raise IclpipeError(
                f"settings must be tuned or thesis, not {self.settings!r}", "pick tuned or thesis"
            )
        if self.mixture not in WEIGHTINGS:
            raise IclpipeError(
                f"mixture must be one of {list(WEIGHTINGS)}, not {self.mixture!r}",
                "pick flow, uniform or none",
            )
        if self.adjustment not in ("penalty", "lagrangian"):
            raise IclpipeError(
                f"adjustment must be penalty or lagrangian, not {self.adjustment!r}",
                "pick penalty or lagrangian",
            )
        if self.rl_algorithm in ("lp", "dp", "soft") and spec.family != "gridworld":
            raise IclpipeError(
                f"rl_algorithm {self.rl_algorithm} solves tabular envs only, and "
                f"{spec.id} is not one",
                "use penalty or lagrangian (PPO)",
            )
        if not self.soft_temperature > 0 or not self.soft_step_penalty >= 0:
            raise IclpipeError(
                "soft_temperature must be > 0 and soft_step_penalty >= 0",
                "pass a positive temperature and a non-negative step penalty",
            )
        names = spec.feature_names
        unknown = [f for f in self.input_features if f not in names]
        if unknown:
            raise IclpipeError(
                f"constraint features {unknown} are not features of {spec.id}",
                f"choose among {list(names)}",
            )
        for name in ("iterations", "adjust_outer", "adjust_inner", "rl_epochs", "snapshot_every"):
            value = getattr(self, name)
            if value is not None and value < 1:
                raise IclpipeError(f"{name} must be >= 1, got {value}", f"pass a positive {name}")
        for name in (
            "mixture_trajectories",
            "episodes_per_epoch",
            "eval_episodes",
            "flow_epochs",
            "flow_batch_size",
            "flow_blocks",
        ):
            if getattr(self, name) is not None and getattr(self, name) < 1:
                raise IclpipeError(
                    f"{name} must be >= 1, got {getattr(self, name)}", f"pass a positive {name}"
                )
        if self.initial_cost is not None and not 0.0 < self.initial_cost < 1.0:
            raise IclpipeError(
                f"initial_cost must lie in (0, 1), got {self.initial_cost}",
                "pass the constraint's starting value strictly between 0 and 1",
            )
        for name in ("constraint_lr", "flow_lr", "multiplier_lr"):
            if getattr(self, name) is not None and not getattr(self, name) > 0:
                raise IclpipeError(
                    f"{name} must be > 0, got {getattr(self, name)}", f"pass a positive {name}"
                )

    @property
    def spec(self) -> EnvSpec:
        return get_spec(self.env_id)

    @property
    def input_features(self) -> tuple[str, ...]:
        return (
            self.features
            if self.features is not None
            else get_spec(self.env_id).constraint_features
        )

    def resolved(self) -> IclParams:
        """These params with every None filled in from the env spec and family defaults
        (TUNED_SETTINGS, or THESIS_SETTINGS with settings="thesis")."""
        spec = self.spec
        table = THESIS_SETTINGS if self.settings == "thesis" else TUNED_SETTINGS
        d = table[spec.family]

        def pick(name: str, key: str | None = None) -> Any:
            value = getattr(self, name)
            return d[key or name] if value is None else value

        return replace(
            self,
            beta=spec.beta if self.beta is None else self.beta,
            delta=spec.delta if self.delta is None else self.delta,
            features=self.input_features,
            iterations=pick("iterations"),
            hinge=pick("hinge"),
            adjust_outer=pick("adjust_outer", "adjust"),
            adjust_inner=pick("adjust_inner", "adjust"),
            rl_algorithm=pick("rl_algorithm"),
            rl_epochs=pick("rl_epochs"),
            snapshot_every=pick("snapshot_every"),
            rl_preset=pick("rl_preset"),
            keep_best=pick("keep_best"),
            mixture_cap=pick("mixture_cap"),
            initial_cost=pick("initial_cost"),
            flow_epochs=pick("flow_epochs"),
            flow_batch_size=pick("flow_batch_size"),
            flow_lr=pick("flow_lr"),
            flow_dequantize=pick("flow_dequantize"),
            constraint_lr=pick("constraint_lr"),
            fresh_optimizer=pick("fresh_optimizer"),
            mixture_points=pick("mixture_points"),
            density=pick("density"),
            # The family's PPO overrides first, the caller's on top (idempotent when resolved twice).
            rl_overrides=tuple(
                {**dict(d.get("rl_overrides", ())), **dict(self.rl_overrides)}.items()
            ),
        )

    @property
    def learning_beta(self) -> float:
        r = self.resolved()
        assert r.beta is not None
        return effective_beta(r.beta, r.delta, r.beta_delta)


@dataclass
class IclResult:
    """What learn_icl returns. history: one dict per ICL iteration (cmse, nad, satisfaction,
    expert_satisfaction, mean_true_cost, mean_return, mixture weights, seconds); metrics: the
    last iteration's values plus run facts (method, env, seed, beta, ...)."""

    params: IclParams
    constraint: ConstraintNet
    policy: RolloutPolicy
    history: list[dict[str, Any]]
    metrics: dict[str, Any]
    flow_losses: tuple[float, ...] = ()


# --- data plumbing ------------------------------------------------------------------------


def column_index(spec: EnvSpec, features: tuple[str, ...]) -> list[int]:
    """Positions of `features` in the env's (obs columns, then action columns) rows."""
    names = spec.feature_names
    return [names.index(f) for f in features]


def expert_trajectories(
    steps: pl.DataFrame, features: tuple[str, ...], env_id: str
) -> PaddedTrajectories:
    """The expert's constraint inputs, one trajectory per episode, ordered by step."""
    if steps.height == 0:
        raise IclpipeError(
            "the expert store has no steps", "pass a store with at least one expert episode"
        )
    missing = [c for c in ("episode", "step", *features) if c not in steps.columns]
    if missing:
        feature_cols = [
            c
            for c in steps.columns
            if c not in ("episode", "step", "t", "reward", "cost", "terminated", "truncated")
        ]
        raise IclpipeError(
            f"the expert store lacks columns {missing} needed as constraint inputs for "
            f"{env_id}; the store has features {feature_cols}",
            f"write the expert from {env_id} (its features: "
            f"{list(get_spec(env_id).feature_names)}) or pick --features among the store's",
        )
    frame = steps.select(["episode", "step", *features]).sort(["episode", "step"])
    nulls = [c for c in features if frame[c].null_count() > 0]
    if nulls:
        raise IclpipeError(
            f"the expert store has null (absent) values in {nulls}",
            "pick constraint inputs that are present on every step",
        )
    values = frame.select(list(features)).to_numpy().astype(np.float64)
    episodes = frame["episode"].to_numpy()
    bounds = np.flatnonzero(np.diff(episodes)) + 1
    return PaddedTrajectories.from_arrays(np.split(values, bounds))


def discrete_features(spec: EnvSpec, features: tuple[str, ...]) -> list[bool]:
    """Which constraint inputs take integer values (the flow dequantizes those)."""
    dtypes = {f.name: f.dtype for f in spec.features}
    return [dtypes[name].startswith(("int", "uint")) for name in features]


def true_cost_on(
    spec: EnvSpec, features: tuple[str, ...]
) -> Callable[[np.ndarray], np.ndarray] | None:
    """The true cost as a function of these constraint inputs, when they are exactly the true
    constraint's inputs (None otherwise, or when the env has no true cost)."""
    if spec.cost_on_features is None or features != spec.constraint_features:
        return None
    return spec.cost_on_features


def _rollout_fn(
    spec: EnvSpec, columns: list[int], env_kwargs: dict[str, Any]
) -> Callable[[RolloutPolicy, int, np.random.Generator], PaddedTrajectories]:
    def rollout(policy: RolloutPolicy, count: int, rng: np.random.Generator) -> PaddedTrajectories:
        seed = int(rng.integers(0, 2**31 - 1))
        return batch_inputs(fresh_episodes(spec, policy, count, seed, env_kwargs), columns)

    return rollout


def _new_constraint(
    spec: EnvSpec,
    features: tuple[str, ...],
    grid: MetricGrid | None,
    expert: PaddedTrajectories,
    seed: int,
) -> ConstraintNet:
    """Inputs normalized to [-1, 1] over the metric grid's box where the thesis defines one
    (so the map does not depend on the expert), else over the expert's range."""
    if grid is not None:
        low = [a.values[0] for a in grid.axes]
        high = [a.values[-1] for a in grid.axes]
    else:
        pts = expert.points()
        low, high = list(pts.min(axis=0)), list(pts.max(axis=0))
    return ConstraintNet.for_bounds(
        low, high, feature_names=list(features), generator=torch.Generator().manual_seed(seed)
    )


# --- the algorithm ---------------------------------------------------------------------------


def learn_icl(
    params: IclParams,
    expert_steps: pl.DataFrame,
    *,
    on_iteration: Callable[[dict[str, Any]], None] | None = None,
    ipcl: IpclSettings | None = None,
) -> IclResult:
    """Run ICL on the expert's steps (a trajectory store's steps table) and return the result.

    With `ipcl` settings this is IPCL (Algorithm 5; call it through `learn_ipcl`): PCRL
    instead of PPO-penalty's projection and the smooth-indicator adjustment loss.
    Deterministic on CPU: every random draw comes from generators seeded by params.seed.
    """
    with single_threaded():
        return _learn(params.resolved(), params, expert_steps, on_iteration, ipcl)


def _learn(
    p: IclParams,
    given: IclParams,
    expert_steps: pl.DataFrame,
    on_iteration: Callable[[dict[str, Any]], None] | None,
    ipcl: IpclSettings | None = None,
) -> IclResult:
    started = time.perf_counter()
    spec = p.spec
    features = p.input_features
    assert p.iterations and p.adjust_outer and p.adjust_inner and p.rl_epochs
    assert p.snapshot_every and p.hinge and p.beta is not None
    assert p.flow_epochs and p.flow_batch_size and p.flow_lr and p.constraint_lr
    beta = p.beta
    learning_beta = effective_beta(beta, p.delta, p.beta_delta)
    gamma = spec.discount
    grid = spec.metric_grid if features == spec.constraint_features else None
    true_cost = true_cost_on(spec, features)
    columns = column_index(spec, features)
    env_kwargs = dict(p.env_kwargs)
    rng = np.random.default_rng(p.seed)

    expert = expert_trajectories(expert_steps, features, spec.id)
    expert_points = expert.points()
    flow: Density
    if p.density == "counts":
        flow = CountDensity(expert_points)
    else:
        flow = fit_flow(
            expert_points,
            epochs=p.flow_epochs,
            batch_size=p.flow_batch_size,
            lr=p.flow_lr,
            n_blocks=p.flow_blocks,
            seed=p.seed,
            discrete=discrete_features(spec, features) if p.flow_dequantize else None,
        )
    mixture: PolicyMixture[RolloutPolicy] = PolicyMixture(
        flow, expert_points, weighting=p.mixture, offset=p.mixture_offset
    )
    constraint = _new_constraint(spec, features, grid, expert, p.seed)
    # A start of 0.5 adds logit(0.5) = 0 to the bias, leaving the net as it is.
    assert p.initial_cost is not None
    constraint.start_at(p.initial_cost)
    optimizer = torch.optim.Adam(constraint.parameters(), lr=p.constraint_lr)
    rollout = _rollout_fn(spec, columns, env_kwargs)
    multiplier = 0.0
    history: list[dict[str, Any]] = []
    policy: RolloutPolicy | None = None

    def cost_fn(obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
        o = np.asarray(obs, dtype=np.float64).reshape(len(obs), -1)
        a = np.asarray(actions, dtype=np.float64).reshape(len(o), -1)
        x = np.concatenate([o, a], axis=1)[:, columns].astype(np.float32)
        with torch.no_grad():
            return constraint(torch.from_numpy(x)).double().numpy()

    label = "IPCL" if ipcl is not None else "ICL"
    with progress.task(f"{label} iterations", total=p.iterations, unit="iterations") as bar:
        for iteration in range(p.iterations):
            t0 = time.perf_counter()
            # --- constrained RL: a fresh policy under the current constraint ---
            rl_seed = p.seed * 1000 + iteration
            rl_final: dict[str, float | None]
            if p.rl_algorithm == "lp":
                policy, rl_cost, rl_return = lp_policy(spec, constraint, columns, learning_beta)
                snapshots = [policy]
                rl_final = {"rl_final_mean_cost": rl_cost, "rl_final_mean_return": rl_return}
            elif p.rl_algorithm == "dp":
                policy, rl_cost, rl_return = dp_policy(spec, constraint, columns, learning_beta)
                snapshots = [policy]
                rl_final = {"rl_final_mean_cost": rl_cost, "rl_final_mean_return": rl_return}
            elif p.rl_algorithm == "soft":
                policy, rl_cost, rl_return = soft_policy_under(
                    spec,
                    constraint,
                    columns,
                    learning_beta,
                    p.soft_temperature,
                    p.soft_step_penalty,
                )
                snapshots = [policy]
                rl_final = {"rl_final_mean_cost": rl_cost, "rl_final_mean_return": rl_return}
            else:
                policy, snapshots, rl_final = ppo_policy(
                    p, spec, rl_seed, learning_beta, gamma, constraint, columns, cost_fn, ipcl
                )
            weights = [mixture.add(s, rollout(s, p.mixture_trajectories, rng)) for s in snapshots]

            # --- constraint adjustment ---
            if p.fresh_optimizer:
                # A new problem each iteration (a new mixture): Adam's moment estimates from the
                # last one, often dominated by the first adjustment's large expert-hinge gradients,
                # would otherwise shrink every step of this one for hundreds of steps.
                optimizer = torch.optim.Adam(constraint.parameters(), lr=p.constraint_lr)
            losses = []
            for _ in range(p.adjust_outer):
                sample = mixture.sample(p.mixture_trajectories, rollout, rng)
                # mixture_points "novel": raise the cost only on the points unlike the expert's.
                novel = None
                if p.mixture_points == "novel":
                    novel = mixture.novel_points(sample.trajectories)
                for _ in range(p.adjust_inner):
                    # With a cap, a mixture trajectory's cost is raised only until it is
                    # infeasible enough (mixture_cap * beta), in every loss.
                    jc_mix = mixture_costs(
                        constraint,
                        sample.trajectories,
                        gamma,
                        novel,
                        float(p.mixture_cap) * learning_beta if p.mixture_cap else None,
                    )
                    jc_expert = discounted_costs(constraint, expert, gamma)
                    if ipcl is not None:
                        assert ipcl.delta is not None
                        loss = ipcl_adjustment_loss(
                            jc_mix,
                            sample.weights,
                            jc_expert,
                            learning_beta,
                            ipcl.delta,
                            ipcl.alpha,
                            ipcl.eps,
                        )
                    elif p.adjustment == "penalty":
                        loss = icl_adjustment_loss(
                            jc_mix, sample.weights, jc_expert, learning_beta, p.penalty, p.hinge
                        )
                    else:
                        loss = icl_lagrangian_loss(
                            jc_mix, sample.weights, jc_expert, learning_beta, multiplier
                        )
                    optimizer.zero_grad()
                    loss.backward()
                    optimizer.step()
                    if p.adjustment == "lagrangian":
                        multiplier = update_multiplier(
                            multiplier,
                            float(jc_expert.detach().mean()),
                            learning_beta,
                            p.multiplier_lr,
                        )
                    losses.append(float(loss.detach()))

            # --- evaluation of this iteration's policy under the adjusted constraint ---
            record = evaluate(
                spec,
                policy,
                constraint,
                expert,
                features,
                columns,
                beta,
                gamma,
                grid,
                true_cost,
                p.eval_episodes,
                int(rng.integers(0, 2**31 - 1)),
                env_kwargs,
                p.nad_combine,
            )
            record.update(
                {
                    "iteration": iteration + 1,
                    "mixture_weights": weights,
                    "adjust_loss_first": losses[0],
                    "adjust_loss_last": losses[-1],
                    "multiplier": multiplier,
                    **rl_final,
                    "seconds": time.perf_counter() - t0,
                }
            )
            history.append(record)
            bar.advance(info=iteration_info(record))
            if on_iteration is not None:
                on_iteration(record)
            if record["nad"] is not None and record["nad"] <= p.nad_tolerance:
                break

    assert policy is not None
    last = history[-1]
    metrics = {
        "method": "ipcl" if ipcl is not None else _method_name(p),
        "env": spec.id,
        "seed": p.seed,
        "beta": beta,
        "delta": p.delta,
        "learning_beta": learning_beta,
        "beta_delta": p.beta_delta,
        "features": list(features),
        "cmse": last["cmse"],
        "nad": last["nad"],
        "satisfaction": last["satisfaction"],
        "expert_satisfaction": last["expert_satisfaction"],
        "mean_true_cost": last["mean_true_cost"],
        "mean_return": last["mean_return"],
        "iterations": len(history),
        "wall_seconds": time.perf_counter() - started,
    }
    return IclResult(given, constraint, policy, history, metrics, flow.losses)


def _method_name(p: IclParams) -> str:
    name = "icl" if p.beta_delta == "off" else f"icl-beta-delta-{p.beta_delta}"
    if p.mixture != "flow":
        name += f"+mixture-{p.mixture}"
    if p.adjustment != "penalty":
        name += f"+{p.adjustment}"
    return name


def iteration_info(record: dict[str, Any]) -> str:
    """An iteration's record as a progress bar's text: the metrics it has."""
    parts = []
    for key in ("cmse", "iou", "nad", "satisfaction"):
        value = record.get(key)
        if isinstance(value, (int, float)):
            parts.append(f"{key} {value:.3g}")
    return ", ".join(parts)


def learn_ipcl(
    params: IclParams,
    expert_steps: pl.DataFrame,
    settings: IpclSettings | None = None,
    *,
    on_iteration: Callable[[dict[str, Any]], None] | None = None,
) -> IclResult:
    """Run IPCL on the expert's steps; same outputs (and metrics keys) as `learn_icl`.

    `params.delta` (or settings.delta, or the env's) is the probability level; IPCL needs one.
    """
    settings = settings or IpclSettings()
    delta = settings.delta if settings.delta is not None else params.delta
    if delta is None:
        delta = params.spec.delta
    if delta is None:
        raise IclpipeError(
            f"{params.env_id} has no default delta for IPCL", "pass --delta in (0, 1)"
        )
    if params.beta_delta != "off":
        raise IclpipeError(
            "IPCL learns with beta itself, not beta(1 - delta)", "leave beta_delta off for IPCL"
        )
    # The thesis code's IPCL added 1e-3 to every saved policy's weight so none drops out of the mixture.
    offset = params.mixture_offset if params.mixture_offset > 0 else 1e-3
    # The constraint starts at IPCL's own starting value, not ICL's family default.
    return learn_icl(
        replace(
            params,
            delta=delta,
            mixture_offset=offset,
            initial_cost=settings.start(params.spec.family),
        ),
        expert_steps,
        on_iteration=on_iteration,
        ipcl=replace(settings, delta=delta),
    )
