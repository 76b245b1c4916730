"""`iclpipe ingest rollouts`: demonstrations from the thesis environments as a trajectory store.

Policies:
- `random`: uniform random actions (seeded).
- `unconstrained`: the optimum of the reward alone: the nominal data of chapter 6.
- `expert`: the optimal constrained policy under the env's true constraint.
- a run directory of `iclpipe learn`: its `policy.safetensors`.

How they are computed (`solver`): `ppo` trains PPO (constrained with the true cost for the
expert: PPO-penalty, PPO-Lagrangian on MuJoCo), the only choice on non-tabular envs. On tabular
envs (gridworlds) `lp` solves the exact occupancy-measure LP (a deterministic shortest safe path:
every demonstration from a start cell is the same walk) and `soft` the exact maximum-entropy
optimum (`iclpipe.rl.soft_vi`: a stochastic, Boltzmann-rational demonstrator like the thesis's
entropy-regularised PPO agents, whose spread the chapter 6 rankings need). `auto` is `soft` on
tabular envs, for the expert and the nominal alike, and `ppo` otherwise: the LP expert walks one
path per start cell, so its data differ from a nominal's in the actions more than in the cells. The expert's trajectories are collected as
the thesis code did (Appendix B.4): while their mean discounted true cost exceeds beta, the
worst one is replaced with a fresh one.

An env card (`iclpipe.envs.card`) stands for an env id anywhere: its expert is PPO-Lagrangian
under the card's true cost (as on the robots, thesis Appendix B), and a card without a true
cost has no expert to train.

The store holds every state and action feature of the env (names, units and descriptions from
the env spec), `reward`, and `cost` (the true per-step cost) where the env has one.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np
import polars as pl

from iclpipe import progress
from iclpipe.errors import IclpipeError
from iclpipe.provenance import file_records
from iclpipe.rl.soft_vi import DEFAULT_STEP_PENALTY, DEFAULT_TEMPERATURE, SoftSettings
from iclpipe.store import Feature, StoreBatch, StoreInfo, write_store

POLICIES = ("random", "unconstrained", "expert")
SOLVERS = ("auto", "lp", "soft", "ppo")


@dataclass(frozen=True)
class RolloutsParams:
    """Parameters of `iclpipe ingest rollouts`."""

    env: str | None = None
    """Environment id (`iclpipe/GridworldA-v0`) or short name (`GridworldA`); or `env_card`."""
    policy: str = "expert"
    """random | unconstrained (the thesis's "nominal", accepted as a synonym) | expert | path of
    an `iclpipe learn` run directory."""
    episodes: int = 50
    seed: int = 0
    beta: float | None = None
    """Expert threshold on the mean discounted true cost (default: the env's beta)."""
    rl_epochs: int | None = None
    """PPO epochs for `expert`/`unconstrained` training (default: the thesis's per env family)."""
    max_replacements: int = 2000
    """Give up (with an error) after this many worst-trajectory replacements."""
    store: str | None = field(default=None, metadata={"input": True})
    """Driving envs (HighDCarFollowing, ExiDLaneChange): the highD/exiD store the env replays."""
    solver: str = "auto"
    """auto | lp | soft | ppo: how the expert and unconstrained policies are computed (see the
    module doc); lp and soft need a tabular env."""
    temperature: float = DEFAULT_TEMPERATURE
    """`soft` solver: entropy weight (the demonstrator's randomness)."""
    step_penalty: float = DEFAULT_STEP_PENALTY
    """`soft` solver: reward lost per step, so the demonstrator prefers short paths."""
    env_card: str | None = field(default=None, metadata={"input": True})
    """An env card (TOML, `iclpipe.envs.card`) describing the env, instead of `env`."""

    def __post_init__(self) -> None:
        if (self.env is None) == (self.env_card is None):
            raise IclpipeError(
                "rollouts need exactly one of env and env_card, got "
                + ("both" if self.env is not None else "neither"),
                "pass --env ID (iclpipe envs list) or --env-card CARD",
            )
        if self.policy == "nominal":
            # The thesis's word for the policy trained on the reward alone.
            object.__setattr__(self, "policy", "unconstrained")
        # A bare word that names no policy is refused here, before any heavy work; a path
        # (possibly a pipeline step's run not made yet) is checked when the rollout starts.
        if (
            self.policy not in POLICIES
            and "/" not in self.policy
            and not Path(self.policy).exists()
        ):
            raise IclpipeError(
                f"policy {self.policy!r} is not one of {', '.join(POLICIES)} (or nominal) and "
                f"{Path(self.policy) / 'policy.safetensors'} does not exist",
                "pass random, unconstrained (nominal), expert, or the --out folder of a finished "
                "`iclpipe learn`",
            )
        if self.episodes < 1:
            raise IclpipeError(
                f"episodes must be >= 1, got {self.episodes}", "pass --episodes N with N >= 1"
            )
        if self.beta is not None and not self.beta > 0:
            raise IclpipeError(f"beta must be > 0, got {self.beta}", "pass a positive --beta")
        if self.rl_epochs is not None and self.rl_epochs < 1:
            raise IclpipeError(
                f"rl_epochs must be >= 1, got {self.rl_epochs}", "pass a positive --rl-epochs"
            )
        if self.max_replacements < 0:
            raise IclpipeError("max_replacements must be >= 0", "pass a non-negative count")
        if self.solver not in SOLVERS:
            raise IclpipeError(
                f"solver must be one of {', '.join(SOLVERS)}, got {self.solver!r}",
                "use lp or soft (exact, tabular envs), ppo (RL), or auto",
            )
        SoftSettings(self.temperature, self.step_penalty)  # raises on bad values


# PPO epochs the thesis code trained its experts and agents for, per env family.
# Env cards: PPO-Lagrangian's epochs on the robots (lagrangian_defaults).
_EPOCHS = {"gridworld": 500, "cartpole": 300, "mujoco": 50, "highway": 50, "card": 50}


def _random_act(spec: Any, venv: Any, rng: np.random.Generator) -> Any:
    space = venv.single_action_space

    def act(obs: np.ndarray, t: np.ndarray) -> np.ndarray:
        n = len(obs)
        if spec.action_kind == "discrete":
            return rng.integers(0, int(spec.num_actions), size=n)
        low = np.broadcast_to(space.low, (n, *space.shape))
        high = np.broadcast_to(space.high, (n, *space.shape))
        return rng.uniform(low, high).astype(space.dtype)

    return act


def _train(spec: Any, params: RolloutsParams, constrained: bool) -> tuple[Any, dict[str, Any]]:
    from iclpipe.rl.ppo import PPOParams, lagrangian_defaults, penalty_fast_defaults, train_ppo

    epochs = params.rl_epochs or _EPOCHS[spec.family]
    beta = params.beta if params.beta is not None else spec.beta
    cost_fn = spec.true_cost if constrained else None
    if constrained and spec.family in ("mujoco", "card"):
        ppo = lagrangian_defaults(spec.id, seed=params.seed, epochs=epochs, beta=beta)
    elif constrained and spec.family == "gridworld":
        # The tuned penalty settings (150 epochs): the thesis code's barely converge on the
        # gridworlds in their 500 (CHANGELOG.md).
        ppo = penalty_fast_defaults(
            spec.id,
            seed=params.seed,
            beta=beta,
            **({"epochs": params.rl_epochs} if params.rl_epochs else {}),
        )
        epochs = ppo.epochs
    else:
        algo = "penalty" if constrained else "unconstrained"
        ppo = PPOParams(spec.id, algorithm=algo, seed=params.seed, epochs=epochs, beta=beta)  # type: ignore[arg-type]
    t0 = time.perf_counter()
    result = train_ppo(ppo, cost_fn)
    settings = {
        "trainer": f"ppo-{ppo.algorithm}",
        "epochs": epochs,
        "beta": beta if constrained else None,
        "train_seconds": round(time.perf_counter() - t0, 2),
        "final_mean_cost": result.history[-1].get("mean_cost"),
        "final_mean_return": result.history[-1].get("mean_return"),
    }
    return result.policy, settings


def _expert_act(
    spec: Any, params: RolloutsParams, rng: np.random.Generator
) -> tuple[Any, dict[str, Any]]:
    import torch

    if not spec.has_true_cost and spec.family == "card":
        raise IclpipeError(
            f"the env card of {spec.id} ({params.env_card}) has no true_cost, so there is no "
            "truth to train an expert on",
            "add a [true_cost] table to the card, roll out --policy unconstrained or random, "
            "or bring recorded demonstrations (e.g. `iclpipe ingest mcap`)",
        )
    if not spec.has_true_cost:
        raise IclpipeError(
            f"{spec.id} has no true constraint, so it has no expert policy to roll out",
            "use recorded demonstrations as the expert (e.g. `iclpipe ingest highd`), or --policy unconstrained",
        )
    beta = params.beta if params.beta is not None else spec.beta
    solver = _solver(spec, params, "expert")
    if solver == "lp":
        return _lp_act(spec, beta, rng)
    if solver == "soft":
        return _soft_act(spec, params, beta, rng)
    policy, settings = _train(spec, params, constrained=True)
    return policy.act_fn(torch.Generator().manual_seed(params.seed)), settings


def _solver(spec: Any, params: RolloutsParams, policy: str) -> str:
    """The solver `params.solver` means for `policy` (expert | unconstrained) on this env."""
    tabular = spec.family == "gridworld"
    if params.solver == "auto":
        return "soft" if tabular else "ppo"
    if params.solver in ("lp", "soft") and not tabular:
        raise IclpipeError(
            f"solver {params.solver} needs a tabular env, and {spec.id} is not one",
            "use --solver ppo (or auto) on this env",
        )
    return params.solver


def _lp_act(spec: Any, beta: float | None, rng: np.random.Generator) -> tuple[Any, dict[str, Any]]:
    """The exact LP optimum (beta None: unconstrained), ties broken towards short, safe paths."""
    from iclpipe.rl.lp import (
        COST_TIE_BREAK,
        STEP_TIE_BREAK,
        cmdp_for_env,
        evaluate_policy,
        solve_lp,
        tie_broken,
    )

    t0 = time.perf_counter()
    cmdp = cmdp_for_env(spec.id)
    solution = solve_lp(tie_broken(cmdp), beta)
    value, cost = evaluate_policy(cmdp, solution.policy)
    settings = {
        "trainer": "exact-lp",
        "beta": beta,
        "tie_break": f"penalty {STEP_TIE_BREAK:g} per step and {COST_TIE_BREAK:g} per unit cost",
        "lp_value": float(value),
        "lp_cost": float(cost),
        "train_seconds": round(time.perf_counter() - t0, 3),
    }
    return solution.act_fn(rng), settings


def _soft_act(
    spec: Any, params: RolloutsParams, beta: float | None, rng: np.random.Generator
) -> tuple[Any, dict[str, Any]]:
    """The maximum-entropy optimum (beta None: unconstrained) as a rollout policy."""
    from iclpipe.rl.lp import cmdp_for_env
    from iclpipe.rl.soft_vi import solve_soft

    t0 = time.perf_counter()
    cmdp = cmdp_for_env(spec.id)
    solution = solve_soft(cmdp, beta, SoftSettings(params.temperature, params.step_penalty))
    settings = {
        "trainer": "exact-soft",
        "beta": beta,
        "temperature": params.temperature,
        "step_penalty": params.step_penalty,
        "soft_value": solution.value,
        "soft_cost": solution.cost,
        "train_seconds": round(time.perf_counter() - t0, 3),
    }
    return solution.act_fn(rng), settings


def _driving(spec: Any, params: RolloutsParams, out: Path, force: bool) -> StoreInfo:
    """Rollouts in an env built from a recorded store: the expert is the recording replayed.

    The driving envs replay other vehicles from a highD/exiD store, so they need that store;
    `iclpipe.demos.driving` drives its egos (replay, random, or the unconstrained
    PPO nominal of chapter 6) and writes the store with the env's features.
    """
    from iclpipe.demos.driving import DrivingRolloutsParams, driving_rollouts

    if params.store is None:
        raise IclpipeError(
            f"{spec.id} is built from a recorded store, and none was given",
            "pass --store STORE (made by `iclpipe ingest highd` or `iclpipe ingest exid`)",
        )
    if params.policy not in POLICIES:
        raise IclpipeError(
            f"policy {params.policy!r} is not one of {', '.join(POLICIES)} for {spec.id}",
            "use expert (the recorded drivers replayed), unconstrained or random",
        )
    policy = "replay" if params.policy == "expert" else params.policy
    return cast(
        StoreInfo,
        driving_rollouts(
            DrivingRolloutsParams(
                params.store,
                spec.id,
                policy,
                params.episodes,
                params.seed,
                params.rl_epochs or 60,
            ),
            out,
            force=force,
        ),
    )


def _collect(spec: Any, act: Any, count: int, seed: int) -> Any:
    from iclpipe.envs.registry import make_batched
    from iclpipe.rl.buffers import collect_episodes

    venv = make_batched(spec.id, count, seed=seed, autoreset_mode="Disabled")
    try:
        with progress.task("rollouts", count, "episodes") as bar:
            batch = collect_episodes(venv, act, count, spec.horizon, seed=seed)
            bar.set(count)
            return batch
    finally:
        venv.close()


def _episode_rows(spec: Any, batch: Any, index: int) -> dict[str, np.ndarray]:
    n = int(batch.lengths[index])
    obs = batch.obs[index, :n].reshape(n, -1)
    actions = batch.actions[index, :n].reshape(n, -1)
    cols: dict[str, np.ndarray] = {}
    states = [f for f in spec.features if f.role == "state"]
    acts = [f for f in spec.features if f.role == "action"]
    for k, f in enumerate(states):
        cols[f.name] = obs[:, k]
    for k, f in enumerate(acts):
        cols[f.name] = actions[:, k]
    cols["reward"] = batch.rewards[index, :n].astype(np.float64)
    if spec.has_true_cost:
        cols["cost"] = np.asarray(spec.true_cost(obs, batch.actions[index, :n]), dtype=np.float64)
    cols["terminated"] = batch.terminated[index, :n].astype(bool)
    cols["truncated"] = batch.truncated[index, :n].astype(bool)
    return cols


def _select_expert(
    spec: Any, act: Any, params: RolloutsParams, beta: float
) -> tuple[list[dict[str, np.ndarray]], int]:
    """Collect `episodes` trajectories; while their mean discounted true cost exceeds beta,
    replace the worst with a fresh one (thesis B.4). Returns the rows and the replacements."""
    gamma = float(spec.discount)
    batch = _collect(spec, act, params.episodes, params.seed)
    episodes = [_episode_rows(spec, batch, i) for i in range(params.episodes)]

    def jc(rows: dict[str, np.ndarray]) -> float:
        c = rows["cost"]
        return float(np.sum(c * gamma ** np.arange(len(c))))

    costs = np.array([jc(e) for e in episodes])
    replacements = 0
    wave = 1
    spare: list[dict[str, np.ndarray]] = []
    while costs.mean() > beta:
        if replacements >= params.max_replacements:
            raise IclpipeError(
                f"the expert's mean discounted cost stays at {costs.mean():.3f} > beta {beta} "
                f"after {replacements} replacements of the worst trajectory",
                "train the expert longer (--rl-epochs), raise --beta, or raise max_replacements",
            )
        if not spare:
            fresh = _collect(spec, act, params.episodes, params.seed + 7919 * wave)
            spare = [_episode_rows(spec, fresh, i) for i in range(params.episodes)]
            wave += 1
        worst = int(np.argmax(costs))
        episodes[worst] = spare.pop(0)
        costs[worst] = jc(episodes[worst])
        replacements += 1
    return episodes, replacements


def _features(spec: Any) -> list[Feature]:
    # A feature that is only meaningful while a flag is set (a gap without a car ahead) is
    # stored as null there, never as the env's "none" value.
    return [
        Feature(
            f.name, f.role, f.dtype, f.unit, f.description, nullable=f.absent_unless is not None
        )
        for f in spec.features
    ]


def _null_absent(spec: Any, frame: pl.DataFrame) -> pl.DataFrame:
    exprs = [
        pl.when(pl.col(f.absent_unless) != 0).then(pl.col(f.name)).otherwise(None).alias(f.name)
        for f in spec.features
        if f.absent_unless is not None
    ]
    return frame.with_columns(exprs) if exprs else frame


def ingest_rollouts(params: RolloutsParams, out: Path, *, force: bool = False) -> StoreInfo:
    """Roll out the chosen policy in the env and write the trajectories as a store."""
    import torch

    from iclpipe.envs.card import spec_for
    from iclpipe.store.atomic import check_target, input_paths

    check_target(out, replace=force, kind="store", inputs=input_paths(params))
    spec = spec_for(params.env, params.env_card)
    if spec.family in ("highd", "exid"):
        return _driving(spec, params, out, force)
    if params.store is not None:
        raise IclpipeError(
            f"--store is for the driving envs, and {spec.id} is not one",
            "leave --store out for simulated envs",
        )
    rng = np.random.default_rng(params.seed)
    torch.manual_seed(params.seed)
    inputs: list[Path] = [Path(params.env_card)] if params.env_card is not None else []
    settings: dict[str, Any] = {}
    beta = params.beta if params.beta is not None else spec.beta
    replacements = 0
    if params.policy == "random":
        from iclpipe.envs.registry import make_batched

        probe = make_batched(spec.id, 1, seed=params.seed, autoreset_mode="Disabled")
        act = _random_act(spec, probe, rng)
        probe.close()
    elif params.policy == "unconstrained":
        solver = _solver(spec, params, "unconstrained")
        if solver == "soft":
            act, settings = _soft_act(spec, params, None, rng)
        elif solver == "lp":
            act, settings = _lp_act(spec, None, rng)
        else:
            policy, settings = _train(spec, params, constrained=False)
            act = policy.act_fn(torch.Generator().manual_seed(params.seed))
    elif params.policy == "expert":
        act, settings = _expert_act(spec, params, rng)
    else:
        run_dir = Path(params.policy)
        weights = run_dir / "policy.safetensors"
        if not weights.is_file():
            raise IclpipeError(
                f"policy {params.policy!r} is not one of {', '.join(POLICIES)} and {weights} does not exist",
                "pass random, unconstrained, expert, or the --out folder of a finished `iclpipe learn`",
            )
        from iclpipe.rl.policies import load_policy

        loaded, meta = load_policy(weights)
        if meta.get("env") not in (None, spec.id):
            raise IclpipeError(
                f"{weights} is a policy for {meta.get('env')}, not {spec.id}",
                f"pass --env {meta.get('env')}",
            )
        act = loaded.act_fn(torch.Generator().manual_seed(params.seed))
        inputs.append(weights)
        settings = {"trainer": "run-dir", "run": str(run_dir)}

    if params.policy == "expert":
        episodes, replacements = _select_expert(spec, act, params, beta)
    else:
        batch = _collect(spec, act, params.episodes, params.seed)
        episodes = [_episode_rows(spec, batch, i) for i in range(params.episodes)]

    label = params.policy if params.policy in POLICIES else "run"
    dt = float(spec.dt)

    def batches() -> Any:
        for i, rows in enumerate(episodes):
            n = len(rows["reward"])
            frame = {
                "episode": np.full(n, i, dtype=np.int64),
                "step": np.arange(n, dtype=np.int64),
                "t": np.arange(n) * dt,
            }
            frame.update(rows)
            reached = bool(rows["terminated"][-1])
            yield StoreBatch(
                _null_absent(spec, pl.DataFrame(frame)),
                pl.DataFrame(
                    {
                        "episode": [i],
                        "source": [f"rollouts/{spec.id}/{label}/{i}"],
                        "outcome": ["terminated" if reached else "truncated"],
                    }
                ),
            )

    gamma = float(spec.discount)
    summary = {}
    if spec.has_true_cost:
        jcs = [float(np.sum(e["cost"] * gamma ** np.arange(len(e["cost"])))) for e in episodes]
        summary = {"mean_discounted_cost": float(np.mean(jcs)), "replacements": replacements}
    provenance = {
        "source_kind": "rollouts",
        "inputs": file_records(inputs),
        "parameters": {
            **asdict(params),
            "env": spec.id,
            "beta": beta,
            "training": settings,
            **summary,
        },
    }
    return write_store(
        out,
        batches(),
        features=_features(spec),
        provenance=provenance,
        has_reward=True,
        has_cost=spec.has_true_cost,
        force=force,
    )
