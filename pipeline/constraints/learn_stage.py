"""The `learn` stage: learn a constraint from an expert store and write a run directory.

    RUN/
      params.json              the stage params as given and as resolved (env defaults filled in)
      metrics.json             method, env, seed, beta, delta, cmse, nad, satisfaction, ...,
                               and the recovery metrics (iclpipe.metrics.recovery)
      grid.parquet             learned and true cost at every point of the metric grid
      history.json             one record per outer iteration (CMSE/NAD per iteration, Fig. A.1)
      constraint.safetensors   the learned constraint network (no pickle)
      policy.safetensors       the last constrained-RL policy
      figures/*.png            constraint map with expert accrual, accruals, cost histogram, history
      lineage.json             input hashes, code version, params, times

The run directory is built in a temporary sibling and renamed into place only when complete,
so a failed or killed run leaves nothing behind and never half-replaces an earlier run.

The environment is a registered id (`env`) or an env card (`env_card`, iclpipe.envs.card); the
constraint's inputs are the env's, `features`, or what a `select-features` ranking selected
(`features_from`, optionally its first `top`): thesis chapter 6's "rank, then learn".
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from types import SimpleNamespace
from typing import Any, Literal

import numpy as np
import polars as pl

from iclpipe.constraints.baselines import BASELINE_METHODS
from iclpipe.errors import IclpipeError
from iclpipe.metrics.nad import Combine
from iclpipe.provenance import code_version, host_info, sha256_tree, utc_now

DEFAULT_ENV = "iclpipe/GridworldA-v0"
Method = Literal["icl", "icl-beta-delta", "ipcl", "gail-constraint", "icrl", "uaicrl"]
METHODS: tuple[str, ...] = ("icl", "icl-beta-delta", "ipcl", "gail-constraint", "icrl", "uaicrl")
BUILT_METHODS: tuple[str, ...] = (
    "icl",
    "icl-beta-delta",
    "ipcl",
    "gail-constraint",
    "icrl",
    "uaicrl",
)


@dataclass(frozen=True)
class LearnParams:
    """Parameters of `iclpipe learn`. None fields take the env's (or env family's) default."""

    expert: str = field(metadata={"input": True})
    """Expert trajectory store."""
    env: str = DEFAULT_ENV
    """Environment id; left at its default when `env_card` is given."""
    method: str = "icl"
    """icl | icl-beta-delta | ipcl | gail-constraint | icrl | uaicrl (baselines: see
    pipeline/constraints/baselines/run.py for how these params map onto theirs)."""
    beta: float | None = None
    """None: the env's beta; for ipcl and icl-beta-delta the IPCL chapter's (spec.ipcl_beta)."""
    delta: float | None = None
    beta_delta: str = "product"
    """For icl-beta-delta: `product` = beta(1-delta) (Theorem 2) or `log` = beta + ln(1-delta)."""
    features: tuple[str, ...] | None = None
    """Constraint inputs; default the thesis's inputs for the env; ("all",): every state and
    action feature of the env (Table 6.1's all-feature runs)."""
    iterations: int | None = None
    seed: int = 1
    rl_epochs: int | None = None
    snapshot_every: int | None = None
    adjust_outer: int | None = None
    adjust_inner: int | None = None
    mixture: str = "flow"
    """flow (the method) | uniform | none (Appendix A.1)."""
    adjustment: str = "penalty"
    """penalty (eq. 4.20) | lagrangian (Appendix A.3)."""
    episodes_per_epoch: int | None = None
    """PPO episodes per epoch (default: ICL/IPCL 20; baselines ceil(Table B.2/B.3 steps per
    epoch / horizon))."""
    eval_episodes: int = 50
    mixture_trajectories: int = 50
    nad_tolerance: float = -1.0
    flow_epochs: int | None = None
    expert_episodes: int | None = None
    """Driving envs: learn from at most this many of the store's usable egos (seeded draw)."""
    alpha: float = 15.0
    """IPCL: weight of the expert term of the adjustment loss (15; Table B.7 has 1 for Ant/HC)."""
    ipcl_eps: float = 0.1
    """IPCL: smoothing of the indicator of Jc <= beta (eq. 5.10; 0.1, the thesis code's value).
    The indicator is flat once |Jc - beta| >> sqrt(eps), so an env whose Jc spans tens (the
    robots) may want more (see ipcl.IpclSettings)."""
    initial_cost: float | None = None
    """ICL and IPCL: the constraint's value everywhere at the start (None: the env family's;
    ICL 0.01 on gridworlds, 1e-3 on highD, else 0.5, see IclParams; IPCL 0.02 on CartPole,
    else 0.5, see ipcl.IpclSettings)."""
    obs_norm: bool = False
    """ICL and IPCL with a PPO forward step: running observation normalisation there
    (`PPOParams.obs_norm`); off by default (docs/reproduction.md has its measurement)."""
    env_card: str | None = field(default=None, metadata={"input": True})
    """An env card (TOML, iclpipe.envs.card) describing the environment, instead of `env`."""
    features_from: str | None = field(default=None, metadata={"input": True})
    """A `select-features` ranking (its ranking.json, or the folder holding it): learn on the
    features it selected, or on its first `top` ranked; instead of `features`."""
    top: int | None = None
    """With `features_from`: the first `top` features of the ranking instead of its selection."""

    def __post_init__(self) -> None:
        if self.features is not None and self.features_from is not None:
            raise IclpipeError(
                "features and features_from are both given",
                "name the constraint inputs (features) or take them from a ranking "
                "(features_from), not both",
            )
        if self.top is not None and self.features_from is None:
            raise IclpipeError(
                f"top = {self.top} is given without features_from",
                "pass the ranking to take the first features of (--features-from), or drop --top",
            )
        if self.top is not None and self.top < 1:
            raise IclpipeError(f"top must be >= 1, got {self.top}", "pass --top K with K >= 1")
        if self.env_card is not None and self.env != DEFAULT_ENV:
            raise IclpipeError(
                f"both an environment id ({self.env}) and an env card ({self.env_card}) are given",
                "pass one of them: --env ID or --env-card CARD",
            )
        if self.method not in METHODS:
            raise IclpipeError(
                f"unknown method {self.method!r}", f"use one of: {', '.join(METHODS)}"
            )
        if self.beta is not None and not self.beta > 0:
            raise IclpipeError(
                f"beta must be > 0, got {self.beta}", "pass a positive threshold with --beta"
            )
        if self.delta is not None and not 0.0 < self.delta < 1.0:
            raise IclpipeError(
                f"delta must lie in (0, 1), got {self.delta}",
                "pass a probability strictly between 0 and 1 with --delta",
            )
        if self.initial_cost is not None and not 0.0 < self.initial_cost < 1.0:
            raise IclpipeError(
                f"initial_cost must lie in (0, 1), got {self.initial_cost}",
                "pass the constraint's starting value strictly between 0 and 1",
            )
        if not self.ipcl_eps > 0:
            raise IclpipeError(
                f"ipcl_eps must be > 0, got {self.ipcl_eps}",
                "pass a positive smoothing with --ipcl-eps",
            )
        if self.beta_delta not in ("product", "log"):
            raise IclpipeError(
                f"beta_delta must be product or log, got {self.beta_delta!r}",
                "use product (beta(1-delta), Theorem 2) or log (beta + ln(1-delta))",
            )


def _check_expert(store: Any, spec: Any, features: tuple[str, ...]) -> None:
    """The expert store must come from this env (when it says so) and hold the inputs."""
    have = store.feature_names(("state", "action"))
    env_names = list(spec.feature_names)
    recorded = store.info.provenance.get("parameters", {}).get("env")
    if recorded is not None and recorded != spec.id:
        raise IclpipeError(
            f"the expert store {store.path} was made from {recorded}, not {spec.id}; "
            f"store features: {', '.join(have)}; env features: {', '.join(env_names)}",
            f"pass --env {recorded}, or an expert store made from {spec.id}",
        )
    missing = [f for f in features if f not in have]
    if missing:
        raise IclpipeError(
            f"the expert store {store.path} lacks the constraint input(s) {', '.join(missing)}; "
            f"store features: {', '.join(have)}; env {spec.id} features: {', '.join(env_names)}",
            "pick --features among the store's features, or use an expert store of this env",
        )


def ranked_features(path: str | Path, top: int | None, spec: Any) -> tuple[str, ...]:
    """The constraint inputs a `select-features` ranking gives (`path`: its ranking.json or
    the folder holding it): its first `top` ranked features, else the ones it selected. The
    file must be a ranking (schemas/ranking.v1.json) and every feature one of the env's."""
    from iclpipe import schemas
    from iclpipe.features.selection import SCHEMA_FILE

    given = Path(path)
    file = given / "ranking.json" if given.is_dir() else given
    if not file.is_file():
        raise IclpipeError(
            f"the ranking {file} does not exist",
            "pass the ranking.json (or the --out folder) of a finished `iclpipe select-features`",
        )
    try:
        ranking = json.loads(file.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise IclpipeError(
            f"the ranking {file} is not valid JSON ({e})",
            "pass the ranking.json that `iclpipe select-features` wrote, unedited",
        ) from None
    problems = schemas.errors(SCHEMA_FILE, ranking)
    if problems:
        raise IclpipeError(
            f"{file} is not a feature ranking (schemas/{SCHEMA_FILE}): {problems[0]}",
            "pass the ranking.json that `iclpipe select-features` wrote, unedited",
        )
    if top is not None:
        ranked = list(dict.fromkeys(e["feature"] for e in ranking["ranking"]))
        if top > len(ranked):
            raise IclpipeError(
                f"--top {top} asks for more features than the ranking {file} has ({len(ranked)})",
                f"pass --top {len(ranked)} or less",
            )
        names = tuple(ranked[:top])
    else:
        names = tuple(ranking["selected"])
        if not names:
            raise IclpipeError(
                f"the ranking {file} selected no features (no p-value at or below alpha "
                f"{ranking['alpha']})",
                "pass --top K to learn on its first K ranked features, or rank again with a "
                "larger alpha",
            )
    unknown = [n for n in names if n not in spec.feature_names]
    if unknown:
        raise IclpipeError(
            f"the ranking {file} picked {', '.join(unknown)}, which {spec.id} does not have "
            f"(its features: {', '.join(spec.feature_names)})",
            "rank the stores of this environment, or learn in the environment they came from",
        )
    return names


def box_nad(
    spec: Any,
    policy: Any,
    steps: pl.DataFrame,
    episodes: int,
    seed: int,
    combine: Combine,
) -> float | None:
    """NAD (thesis eq. 4.24) of the final policy against the expert on a box grid over the
    expert's range of the constraint features: for an env without a metric grid (a card that
    names none), where the learner's own NAD is None. None for more than three features, where
    a box grid is too coarse to mean anything."""
    from iclpipe.constraints.run_figures import agent_points
    from iclpipe.metrics.nad import nad
    from iclpipe.metrics.recovery import box_grid

    names = tuple(spec.constraint_features)
    expert = steps.select(list(names)).drop_nulls().to_numpy().astype(np.float64)
    if policy is None or len(names) > 3 or not len(expert):
        return None
    grid = box_grid(names, expert, count=50 if len(names) <= 2 else 20)
    agent = np.concatenate(
        agent_points(SimpleNamespace(policy=policy), spec, names, episodes, seed)
    )
    return nad(expert, agent, grid, combine)


def method_beta(params: LearnParams, spec: Any) -> float | None:
    """The threshold a run uses: --beta, else None (the env's beta) for the ICL chapter's
    methods and the IPCL chapter's threshold (spec.ipcl_beta, as UAICRL) for ipcl and
    icl-beta-delta."""
    if params.beta is None and params.method in ("ipcl", "icl-beta-delta"):
        return float(spec.ipcl_beta)
    return params.beta


def learn(
    params: LearnParams,
    out: Path,
    *,
    force: bool = False,
    on_iteration: Callable[[dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Run the chosen method and write the run directory `out`; returns metrics.json's content.
    `on_iteration` receives each ICL/IPCL iteration's history record as it is made (progress;
    the baselines report at the end only)."""
    from iclpipe.constraints.icl import IclParams, learn_icl
    from iclpipe.rl.policies import save_policy
    from iclpipe.store import Store
    from iclpipe.store.atomic import atomic_dir, check_target, input_paths

    if params.method not in BUILT_METHODS:
        raise IclpipeError(
            f"method {params.method!r} is not built yet in this version of iclpipe",
            f"use one of: {', '.join(BUILT_METHODS)}",
        )
    from iclpipe.envs.card import spec_for

    inputs = input_paths(params)
    # Refuse a bad --out (an input, something iclpipe did not write) before any training.
    check_target(out, replace=force, kind="run", inputs=inputs)
    spec = spec_for(None if params.env_card is not None else params.env, params.env_card)
    env_id = spec.id
    store = Store(params.expert)
    given_features = (
        ranked_features(params.features_from, params.top, spec)
        if params.features_from is not None
        else params.features
    )
    features = (
        tuple(spec.feature_names)
        if given_features == ("all",)
        else given_features or tuple(spec.constraint_features)
    )
    env_kwargs: tuple[tuple[str, Any], ...] = ()
    if spec.family in ("highd", "exid"):
        # Driving envs are built from the expert store itself (pipeline/constraints/driving.py).
        from iclpipe.constraints.driving import prepare_driving_expert

        env_kwargs, steps = prepare_driving_expert(
            spec, store.path, features, params.expert_episodes, params.seed
        )
    else:
        _check_expert(store, spec, features)
        needed = list(dict.fromkeys(["episode", "step", *spec.feature_names, *features]))
        available = set(store.info.step_columns())
        steps = store.steps(columns=[c for c in needed if c in available])
    if steps.height == 0:
        raise IclpipeError(
            f"the expert store {store.path} has no steps", "pass a store with expert episodes"
        )
    ipcl_settings = None
    if params.method == "ipcl":
        from iclpipe.constraints.ipcl import IpclSettings

        given = IpclSettings(
            alpha=params.alpha, eps=params.ipcl_eps, initial_cost=params.initial_cost
        )
        ipcl_settings = replace(given, initial_cost=given.start(spec.family))
    icl_params = IclParams(
        env_id=env_id,
        seed=params.seed,
        beta=method_beta(params, spec),
        delta=params.delta,
        beta_delta="off" if params.method != "icl-beta-delta" else params.beta_delta,  # type: ignore[arg-type]
        features=features,
        iterations=params.iterations,
        nad_tolerance=params.nad_tolerance,
        mixture=params.mixture,  # type: ignore[arg-type]
        adjustment=params.adjustment,  # type: ignore[arg-type]
        adjust_outer=params.adjust_outer,
        adjust_inner=params.adjust_inner,
        mixture_trajectories=params.mixture_trajectories,
        flow_epochs=params.flow_epochs,
        rl_epochs=params.rl_epochs,
        snapshot_every=params.snapshot_every,
        episodes_per_epoch=20 if params.episodes_per_epoch is None else params.episodes_per_epoch,
        eval_episodes=params.eval_episodes,
        # IPCL's start is IpclSettings' (its own family defaults).
        initial_cost=(params.initial_cost if ipcl_settings is None else ipcl_settings.initial_cost),
        env_kwargs=env_kwargs,
        # The IPCL chapter's tables (IPCL and ICL w/ beta(1-delta), Table 5.3) combine
        # CartPole's per-action NADs by their mean, the ICL tables (4.3) by their sum.
        nad_combine="mean" if params.method in ("ipcl", "icl-beta-delta") else "sum",
        rl_overrides=(("obs_norm", True),) if params.obs_norm else (),
    )
    started = utc_now()
    # The code that runs is the code at the start: a checkout updated during a long run must
    # not relabel it.
    version = code_version()
    t0 = time.perf_counter()
    input_hash = sha256_tree(store.path)
    run_params: Any = icl_params.resolved()
    if params.method in BASELINE_METHODS:
        from iclpipe.constraints.baselines.run import learn_baseline

        result: Any = learn_baseline(params.method, params, env_id, features, steps, env_kwargs)
        run_params = result.params
    elif params.method == "ipcl":
        from iclpipe.constraints.icl import learn_ipcl

        result = learn_ipcl(icl_params, steps, ipcl_settings, on_iteration=on_iteration)
    else:
        result = learn_icl(icl_params, steps, on_iteration=on_iteration)
    wall = time.perf_counter() - t0
    metrics = dict(result.metrics)
    metrics["wall_seconds"] = round(wall, 3)
    metrics["method"] = params.method if params.method != "icl-beta-delta" else metrics["method"]
    if env_kwargs:
        from iclpipe.constraints.driving import driving_metrics

        # The run's own threshold (beta(1-delta) and IPCL runs differ from the env's beta).
        beta_used = metrics.get("learning_beta", metrics.get("beta"))
        metrics.update(
            driving_metrics(spec, result.constraint.numpy_fn(), features, steps, beta=beta_used)
        )
    learned_fn = result.constraint.numpy_fn()
    metrics.update(
        recovery_metrics(
            spec,
            features,
            learned_fn,
            result.policy,
            float(metrics["beta"]),
            params.eval_episodes,
            params.seed + EVAL_SEED_OFFSET,
            dict(env_kwargs),
        )
    )
    if spec.family == "card" and metrics.get("nad") is None:
        # A card that names no metric grid: NAD on a box over the expert's range.
        metrics["nad"] = box_nad(
            spec,
            result.policy,
            steps,
            params.eval_episodes,
            params.seed + EVAL_SEED_OFFSET,
            icl_params.nad_combine,
        )
    grid_table = run_grid_frame(
        spec, features, learned_fn, steps.select(list(features)).drop_nulls().to_numpy()
    )
    resolved = asdict(run_params)
    if ipcl_settings is not None:
        resolved["ipcl"] = asdict(ipcl_settings)
    lineage_inputs = {"expert": {"path": str(store.path), "sha256": input_hash}}
    for name, path in (("env_card", params.env_card), ("features_from", params.features_from)):
        if path is not None:
            lineage_inputs[name] = {"path": str(Path(path)), "sha256": sha256_tree(Path(path))}
    with atomic_dir(out, replace=force, kind="run", inputs=inputs) as tmp:
        _write_json(
            tmp / "params.json", {"given": asdict(params), "resolved": resolved, "env": env_id}
        )
        _write_json(tmp / "metrics.json", metrics)
        _write_json(tmp / "history.json", result.history)
        grid_table.write_parquet(tmp / "grid.parquet")
        from iclpipe.constraints.network import save_constraint

        save_constraint(result.constraint, tmp / "constraint.safetensors")
        save_policy(tmp / "policy.safetensors", result.policy, {"env": env_id})
        from iclpipe.constraints.run_figures import write_figures

        if env_kwargs:
            from iclpipe.constraints.driving import write_driving_figures

            figures = write_driving_figures(
                tmp / "figures", result, spec, steps, run_params, dict(env_kwargs), metrics
            )
        else:
            figures = write_figures(tmp / "figures", result, spec, steps, run_params)
        _write_json(
            tmp / "lineage.json",
            {
                "stage": "learn",
                "inputs": lineage_inputs,
                "params": asdict(params),
                "code_version": version,
                "started": started,
                "finished": utc_now(),
                "figures": figures,
                **host_info(),
            },
        )
    return metrics


EVAL_SEED_OFFSET = 7919
"""The final policy's evaluation episodes (figures, true satisfaction) use seed + this."""


def true_rollout_metrics(
    spec: Any,
    policy: Any,
    beta: float,
    episodes: int,
    seed: int,
    env_kwargs: dict[str, Any] | None = None,
) -> dict[str, float | None]:
    """true_satisfaction P(Jc <= beta) and true_mean_cost (mean Jc) of `episodes` fresh
    episodes of `policy` under the env's true cost (None without one): the episodes the
    figures draw, so `satisfaction` under the learned constraint has its counterpart."""
    if spec.cost_on_features is None:
        return {"true_satisfaction": None, "true_mean_cost": None}
    from iclpipe.constraints.run_figures import agent_points
    from iclpipe.metrics.satisfaction import satisfaction_probability, trajectory_costs

    trajectories = agent_points(
        SimpleNamespace(policy=policy),
        spec,
        tuple(spec.constraint_features),
        episodes,
        seed,
        env_kwargs,
    )
    jc = trajectory_costs(spec.cost_on_features, trajectories, float(spec.discount))
    return {
        "true_satisfaction": satisfaction_probability(jc, beta),
        "true_mean_cost": float(jc.mean()),
    }


def recovery_metrics(
    spec: Any,
    features: tuple[str, ...],
    learned: Any,
    policy: Any | None,
    beta: float,
    episodes: int,
    seed: int,
    env_kwargs: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """metrics.json's recovery keys (iclpipe.metrics.recovery.RECOVERY_KEYS): the grid metrics
    of `learned` (a numpy constraint) when the env's true constraint takes exactly these
    inputs, the final policy's true satisfaction (no policy: None) and the verdict."""
    from iclpipe.constraints.icl import true_cost_on
    from iclpipe.metrics.recovery import GRID_KEYS, grid_recovery, no_truth, verdict

    out = no_truth()
    true_fn = true_cost_on(spec, tuple(features))
    grid = spec.metric_grid
    if true_fn is not None and grid is not None:
        scores = grid_recovery(learned, true_fn, grid)
        out.update({k: scores[k] for k in GRID_KEYS})
        out["verdict"] = verdict(out["cmse_skill"], out["iou"])
    if policy is not None:
        out.update(true_rollout_metrics(spec, policy, beta, episodes, seed, env_kwargs))
    return out


def run_grid_frame(
    spec: Any, features: tuple[str, ...], learned: Any, expert_points: np.ndarray
) -> pl.DataFrame:
    """grid.parquet's table: the learned (and true) cost at every metric-grid point. Without a
    thesis grid for these inputs, one or two inputs get the box grid over the expert's range
    (`recovery.box_grid`) and more inputs an empty table with the same columns."""
    from iclpipe.constraints.icl import true_cost_on
    from iclpipe.metrics.cmse import evaluate_on_points
    from iclpipe.metrics.recovery import box_grid, grid_frame

    names = tuple(features)
    grid = spec.metric_grid if names == tuple(spec.constraint_features) else None
    true_fn = true_cost_on(spec, names)
    if grid is None and len(names) <= 2 and len(expert_points):
        grid = box_grid(names, expert_points)
    if grid is None:
        empty = np.zeros((0, len(names)))
        return grid_frame(names, empty, np.zeros(0), None)
    points = grid.points()
    cost = evaluate_on_points(learned, points, "learned constraint")
    truth = (
        evaluate_on_points(true_fn, points, "true constraint")
        if true_fn is not None and grid.name != "box"
        else None
    )
    return grid_frame(names, points, cost, truth)


def recovery_of_run(run: Path, metrics: dict[str, Any]) -> tuple[dict[str, Any], bool]:
    """`metrics` (a run's metrics.json) with the recovery keys, recomputed from the run's
    constraint.safetensors, policy.safetensors and params.json when a run made before they
    were recorded lacks them; returns (metrics, whether they were recomputed). A run without
    those files is returned as it is."""
    from iclpipe.metrics.recovery import RECOVERY_KEYS

    if all(k in metrics for k in RECOVERY_KEYS):
        return metrics, False
    constraint_file, params_file = run / "constraint.safetensors", run / "params.json"
    if not constraint_file.is_file() or not params_file.is_file() or "env" not in metrics:
        return metrics, False
    from iclpipe.constraints.network import load_constraint
    from iclpipe.envs.registry import get_spec
    from iclpipe.rl.policies import load_policy

    params = json.loads(params_file.read_text(encoding="utf-8"))
    given, resolved = params.get("given", {}), params.get("resolved", {})
    spec = get_spec(str(metrics["env"]))
    features = tuple(
        metrics.get("features") or resolved.get("features") or spec.constraint_features
    )
    policy_file = run / "policy.safetensors"
    policy = load_policy(policy_file)[0] if policy_file.is_file() else None
    env_kwargs = {str(k): v for k, v in resolved.get("env_kwargs") or ()}
    defaults = LearnParams(expert="", env=spec.id)
    recovered = recovery_metrics(
        spec,
        features,
        load_constraint(constraint_file).numpy_fn(),
        policy,
        float(metrics.get("beta") or spec.beta),
        int(given.get("eval_episodes", defaults.eval_episodes)),
        int(given.get("seed", defaults.seed)) + EVAL_SEED_OFFSET,
        env_kwargs,
    )
    return {**metrics, **recovered}, True


def _write_json(path: Path, obj: Any) -> None:
    path.write_text(json.dumps(obj, indent=2, default=_json_default) + "\n", encoding="utf-8")


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, tuple):
        return list(obj)
    raise TypeError(f"not JSON serializable: {type(obj).__name__}")
