"""Driving the replay envs' recorded egos: which egos a store offers, one episode per ego
under any policy, and the episodes as store rows.

- `usable_episodes(spec, store)`: the store's episode ids the env replays as egos.
- `draw_egos(spec, store, count, seed)`: `count` of them, drawn with `seed` (the same draw for
  every policy, so expert and nominal rows differ by behaviour only).
- `drive(spec, store, egos, act, seed)`: one episode per ego, all lanes at once, actions from
  `act(obs, t)`; `episode_steps` turns an episode into store rows (absent values null, as
  ingest writes them); `policy_rollouts` does both.
- `rollout_egos(spec, nominal_info, store, count, seed)`: the egos a nominal store drove.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from iclpipe.envs.exid_lane import ExiDEnvParams, load_lane_changes
from iclpipe.envs.highd_replay import HighDEnvParams, load_traffic
from iclpipe.envs.registry import make_batched
from iclpipe.errors import IclpipeError


def usable_episodes(spec: Any, store_path: str | Path) -> np.ndarray:
    """Store episode ids the env uses as egos; the env's own IclpipeError for a store of the
    wrong kind, a store without usable ego tracks, or one it cannot read."""
    if spec.family == "highd":
        return np.asarray(load_traffic(HighDEnvParams(store=str(store_path))).ego_episode)
    if spec.family == "exid":
        return np.asarray(load_lane_changes(ExiDEnvParams(store=str(store_path))).ego_episode)
    raise IclpipeError(f"{spec.id} is not a driving env", "use HighDCarFollowing or ExiDLaneChange")


def draw_egos(spec: Any, store: str, episodes: int, seed: int) -> np.ndarray:
    """`episodes` of the env's usable egos (all when fewer), drawn with `seed`, sorted. Every
    policy of one (episodes, seed) drives the same egos, so expert and nominal rows differ by
    behaviour only, not by which recorded vehicles (lanes, traffic) they start from."""
    egos = usable_episodes(spec, store)
    rng = np.random.default_rng(seed)
    return np.sort(rng.choice(egos, size=min(episodes, egos.size), replace=False))


def drive(
    spec: Any, store: str, chosen: np.ndarray, act: Callable[..., np.ndarray], seed: int
) -> dict[str, np.ndarray]:
    """One episode per chosen ego, all lanes at once, actions from act(obs, t)."""
    n = len(chosen)
    venv = make_batched(spec.id, n, seed=seed, autoreset_mode="Disabled", store=store)
    try:
        obs, _ = venv.reset(options={"episode": [int(e) for e in chosen]})
        alive = np.ones(n, dtype=bool)
        cols: dict[str, list[np.ndarray]] = {
            k: [] for k in ("obs", "act", "rew", "term", "trunc", "live")
        }
        for t in range(spec.horizon):
            a = np.asarray(act(obs, t), dtype=np.float64).reshape(n, -1)
            nxt, rew, term, trunc, _ = venv.step(a.astype(np.float32))
            ended = np.asarray(term, bool) | np.asarray(trunc, bool)
            last = (t == spec.horizon - 1) & ~ended
            for k, v in (
                ("obs", obs),
                ("act", a),
                ("rew", np.where(alive, rew, 0.0)),
                ("term", alive & term),
                ("trunc", alive & (trunc | last)),
                ("live", alive.copy()),
            ):
                cols[k].append(np.array(v, copy=True))
            alive &= ~ended
            obs = nxt
            if not alive.any():
                break
    finally:
        venv.close()
    return {k: np.stack(v, axis=1) for k, v in cols.items()}


def episode_steps(spec: Any, data: dict[str, np.ndarray], i: int) -> pl.DataFrame:
    """Episode i of `_drive`'s output as store rows: episode, step, t, every state and action
    feature, reward and the end flags; absent values null, as ingest writes them."""
    states = [f for f in spec.features if f.role == "state"]
    acts = [f for f in spec.features if f.role == "action"]
    n = int(data["live"][i].sum())
    frame: dict[str, Any] = {
        "episode": np.full(n, i, dtype=np.int64),
        "step": np.arange(n, dtype=np.int64),
        "t": np.arange(n) * float(spec.dt),
    }
    for k, f in enumerate(states):
        frame[f.name] = data["obs"][i, :n, k]
    for k, f in enumerate(acts):
        frame[f.name] = data["act"][i, :n, k].astype(np.float64)
    frame["reward"] = data["rew"][i, :n].astype(np.float64)
    frame["terminated"] = data["term"][i, :n].astype(bool)
    frame["truncated"] = data["trunc"][i, :n].astype(bool)
    steps = pl.DataFrame(frame).with_columns(
        [pl.col(c.name).cast(pl.Int64) for c in states if c.dtype == "int64"]
        + [(pl.col(c.name) != 0) for c in states if c.dtype == "bool"]
    )
    # Placeholders (gap 200 m where no vehicle is ahead) become nulls, as in ingest.
    return steps.with_columns(
        [
            pl.when(pl.col(f.absent_unless)).then(pl.col(f.name)).otherwise(None).alias(f.name)
            for f in states
            if f.absent_unless is not None
        ]
    )


def policy_rollouts(
    spec: Any, store: str, egos: np.ndarray, act: Callable[..., np.ndarray], seed: int
) -> pl.DataFrame:
    """Every live step of one episode per ego driven by act(obs, t), as store rows."""
    data = drive(spec, store, egos, act, seed)
    return pl.concat([episode_steps(spec, data, i) for i in range(len(data["live"]))])


def rollout_egos(spec: Any, nominal_info: Any, store: str, count: int, seed: int) -> np.ndarray:
    """The egos a nominal store drove (from its provenance), else `count` usable ones."""
    training = nominal_info.provenance.get("parameters", {}).get("training") or {}
    egos = training.get("episodes")
    if isinstance(egos, list) and egos:
        return np.asarray(egos, dtype=np.int64)
    return draw_egos(spec, store, count, seed)
