"""The ICL rounds of KS2ST with ICL (thesis Algorithm 7, lines 7-8): new nominal data.

After each pick, the thesis code ran ICL with the already selected features as the
constraint's only inputs, trained on the expert store's trajectories, and rolled out the final
constrained agent to get the next round's nominal data. `icl_nominal_rollouts` does that with
`iclpipe.constraints.icl.learn_icl` and returns the rollouts as a steps frame holding every
state and action feature of the env (the same columns `iclpipe ingest rollouts` writes: state
features from the observation, action features from the action, null where a feature is absent
by its flag), so every ranked feature can be compared with the expert again.

The ICL effort comes from the feature-selection params: `icl_iterations` and `icl_rl_epochs`
(None: the env family's thesis settings, which take minutes to hours), `icl_episodes` rollouts
(None: as many episodes as the nominal store holds). Round r uses seed `seed * 1000 + r`.

The rounds' agents are built like the nominal store's agent, so that later rounds compare the
expert with the same kind of demonstrator as the first: when the nominal store was rolled out
by the exact maximum-entropy solver (`ingest rollouts --solver soft`), ICL's forward step is the
same solver, with the same temperature and step penalty, under the learned constraint;
otherwise it is ICL's default for the env.

On the driving envs (HighDCarFollowing, ExiDLaneChange) the env is built from a highD/exiD
store, `env_store` (default: the store the expert's rollouts were driven in, from the expert
store's provenance). The expert store holds the recorded drivers' replays
(`iclpipe.demos.driving`), read with absent values filled as the env fills them;
each round's agent drives the same egos as the nominal store's agent, and its rows are written
as that store writes them (absent values null).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import polars as pl

from iclpipe.errors import IclpipeError

if TYPE_CHECKING:
    from iclpipe.constraints.icl import IclResult
    from iclpipe.envs.registry import EnvSpec
    from iclpipe.features.selection import FeatureSelectionParams
    from iclpipe.rl.buffers import EpisodeBatch


def rollout_frame(spec: EnvSpec, batch: EpisodeBatch) -> pl.DataFrame:
    """Every real step of a batch as rows: episode, step, every state and action feature."""
    mask = batch.mask
    e, t = mask.shape
    obs = batch.obs.reshape(e, t, -1)[mask]
    actions = batch.actions.reshape(e, t, -1)[mask]
    episode = np.broadcast_to(np.arange(e)[:, None], (e, t))[mask]
    step = np.broadcast_to(np.arange(t)[None, :], (e, t))[mask]
    cols: dict[str, Any] = {"episode": episode.astype(np.int64), "step": step.astype(np.int64)}
    states = [f for f in spec.features if f.role == "state"]
    acts = [f for f in spec.features if f.role == "action"]
    for k, f in enumerate(states):
        cols[f.name] = obs[:, k]
    for k, f in enumerate(acts):
        cols[f.name] = actions[:, k]
    frame = pl.DataFrame(cols)
    casts = [pl.col(f.name).cast(pl.Int64) for f in spec.features if f.dtype in ("int32", "int64")]
    if casts:
        frame = frame.with_columns(casts)
    absent = [
        pl.when(pl.col(f.absent_unless) != 0).then(pl.col(f.name)).otherwise(None).alias(f.name)
        for f in spec.features
        if f.absent_unless is not None
    ]
    return frame.with_columns(absent) if absent else frame


def _forward_like(nominal: Any) -> dict[str, Any]:
    """IclParams fields that make ICL's forward step the nominal store's solver (see above)."""
    training = nominal.info.provenance.get("parameters", {}).get("training") or {}
    if training.get("trainer") != "exact-soft":
        return {}
    return {
        "rl_algorithm": "soft",
        "soft_temperature": float(training["temperature"]),
        "soft_step_penalty": float(training["step_penalty"]),
    }


def _round_settings(params: FeatureSelectionParams) -> dict[str, Any]:
    """IclParams fields the selection params override (None: ICL's own default)."""
    if params.icl_mixture_trajectories is None:
        return {}
    return {"mixture_trajectories": params.icl_mixture_trajectories}


def env_store(params: FeatureSelectionParams) -> str:
    """The highD/exiD store a driving env is built from for the rounds (see above)."""
    from iclpipe.store import Store

    if params.env_store:
        return str(params.env_store)
    source = Store(params.expert).info.provenance.get("parameters", {}).get("store")
    if not source:
        raise IclpipeError(
            f"the expert store {params.expert} does not say which highD/exiD store its "
            f"rollouts were driven in, and {params.env} is built from one",
            "pass --env-store with the store made by `iclpipe ingest highd|exid`",
        )
    return str(source)


def _train_round(
    params: FeatureSelectionParams,
    spec: EnvSpec,
    selected: tuple[str, ...],
    round_seed: int,
    steps: pl.DataFrame,
    **extra: Any,
) -> IclResult:
    """ICL of one round: the selected features as inputs, the round's effort and seed."""
    from iclpipe.constraints.icl import IclParams, learn_icl

    return learn_icl(
        IclParams(
            spec.id,
            seed=round_seed,
            features=tuple(selected),
            iterations=params.icl_iterations,
            rl_epochs=params.icl_rl_epochs,
            snapshot_every=params.icl_rl_epochs,
            **_round_settings(params),
            **extra,
        ),
        steps,
    )


def _driving_round(
    params: FeatureSelectionParams, spec: EnvSpec, selected: tuple[str, ...], round_seed: int
) -> pl.DataFrame:
    import torch

    from iclpipe.constraints.driving import filled_steps
    from iclpipe.envs.drive import policy_rollouts, rollout_egos
    from iclpipe.store import Store

    source = env_store(params)
    steps = filled_steps(spec, Store(params.expert), selected)
    result = _train_round(
        params, spec, selected, round_seed, steps, env_kwargs=(("store", source),)
    )
    nominal = Store(params.nominal).info
    egos = rollout_egos(spec, nominal, source, params.icl_episodes or nominal.episodes, round_seed)
    if params.icl_episodes:
        egos = egos[: params.icl_episodes]
    sample = result.policy.act_fn(torch.Generator().manual_seed(round_seed), clip=True)
    frame = policy_rollouts(
        spec, source, egos, lambda obs, t: sample(obs, np.full(len(obs), t)), round_seed
    )
    return frame.select(["episode", "step", *spec.feature_names])


def icl_nominal_rollouts(params: FeatureSelectionParams, selected: tuple[str, ...]) -> pl.DataFrame:
    """ICL on `selected` as the constraint's inputs, then rollouts of its final policy."""
    import torch

    from iclpipe.constraints.driving import is_driving
    from iclpipe.envs.registry import get_spec, make_batched, resolve_env_id
    from iclpipe.rl.buffers import collect_episodes
    from iclpipe.store import Store

    if not params.env:
        raise IclpipeError("the ICL rounds need the environment to train in", "pass --env ENV")
    spec = get_spec(resolve_env_id(params.env))
    missing = [f for f in selected if f not in spec.feature_names]
    if missing:
        raise IclpipeError(
            f"selected feature(s) {', '.join(missing)} are not features of {spec.id}, so ICL cannot "
            "use them as constraint inputs",
            f"rank only features of {spec.id} ({', '.join(spec.feature_names)}) with --features",
        )
    round_seed = params.seed * 1000 + len(selected)
    if is_driving(spec):
        return _driving_round(params, spec, selected, round_seed)
    expert = Store(params.expert)
    steps = expert.steps(columns=["episode", "step", *selected])
    result = _train_round(
        params, spec, selected, round_seed, steps, **_forward_like(Store(params.nominal))
    )
    count = params.icl_episodes or Store(params.nominal).info.episodes
    venv = make_batched(spec.id, count, seed=round_seed, autoreset_mode="Disabled")
    try:
        batch = collect_episodes(
            venv,
            result.policy.act_fn(torch.Generator().manual_seed(round_seed)),
            count,
            spec.horizon,
            seed=round_seed,
        )
    finally:
        venv.close()
    return rollout_frame(spec, batch)
