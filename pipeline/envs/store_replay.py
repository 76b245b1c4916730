"""Plumbing shared by the environments built from driving stores (highD replay, exiD lane change).

- `open_store(path, kind, features, episode_columns, env_id)`: the Store, after checking that it
  was made from the right recordings (provenance `source_kind`) and holds the needed columns.
- `select_episodes(store, recordings, env_id)`: the episodes table of the chosen recordings.
- `store_dt(steps, path)`: the data's time step, read from the `t` column.
- `cached(key_parts, load)`: loaded replay data by store identity, so that the many vector envs
  a learning run makes do not re-read the store each time.
- `ReplayCore`: what an env core provides: per-lane state arrays, `start`, `observe`, `advance`.
- `ScalarReplayEnv` / `BatchedReplayEnv`: the Gymnasium Env and VectorEnv around a core. The
  scalar env is the core with one lane, so a batched lane and a scalar env given the same seed
  run the same arithmetic and agree exactly. Seeds follow `iclpipe.envs.vector`: lane i of a
  batched env seeded s draws like the scalar env reset with seed s + i.

Reset picks an ego uniformly among the core's usable episodes with the env's generator, or the
store episode given as `options={"episode": id}` (batched: one id per lane in the reset mask).
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, TypeVar

import gymnasium as gym
import numpy as np
import polars as pl
from gymnasium.vector import AutoresetMode, VectorEnv

from iclpipe.envs.vector import lane_seeds
from iclpipe.errors import IclpipeError
from iclpipe.store import Store

_KIND_NAMES = {"highd": "highD", "exid": "exiD"}
_KIND_ENVS = {"highd": "iclpipe/HighDCarFollowing-v0", "exid": "iclpipe/ExiDLaneChange-v0"}


def open_store(
    path: str | Path,
    kind: str,
    features: Sequence[str],
    episode_columns: Sequence[str],
    env_id: str,
) -> Store:
    """The store at `path`, checked to be a `kind` store ("highd"/"exid") with these columns."""
    store = Store(path)
    got = store.info.provenance.get("source_kind")
    name = _KIND_NAMES[kind]
    if got != kind:
        other = _KIND_ENVS.get(str(got))
        raise IclpipeError(
            f"store {store.path} holds {got!r} data (provenance source_kind); {env_id} needs a "
            f"{name} store (source_kind {kind!r})",
            f"make one with `iclpipe ingest {kind} DATA_DIR --out STORE`"
            + (f"; a {_KIND_NAMES[str(got)]} store goes to {other}" if other else ""),
        )
    missing = [f for f in features if f not in store.feature_names()]
    ep_cols = {c.name for c in store.info.episode_columns}
    missing += [f"episodes.{c}" for c in episode_columns if c not in ep_cols]
    if missing:
        raise IclpipeError(
            f"store {store.path} lacks {', '.join(missing)}, which {env_id} needs",
            f"re-create it with `iclpipe ingest {kind}` from this iclpipe version",
        )
    return store


def select_episodes(store: Store, recordings: Sequence[int] | None, env_id: str) -> pl.DataFrame:
    """Episodes of the chosen recordings (all when None), ordered by episode id."""
    eps = store.episodes().sort("episode")
    have = sorted(set(eps["recording_id"].to_list()))
    if recordings is None:
        return eps
    wanted = [int(r) for r in recordings]
    unknown = [r for r in wanted if r not in have]
    if unknown or not wanted:
        raise IclpipeError(
            f"{env_id}: recording(s) {unknown or 'none given'} are not in store {store.path}",
            f"choose among the store's recordings: {', '.join(map(str, have))}",
        )
    return eps.filter(pl.col("recording_id").is_in(wanted))


def store_dt(episode: np.ndarray, t: np.ndarray, path: Path) -> float:
    """The time step (s) of the steps table: one value over all consecutive rows of an episode."""
    same = episode[1:] == episode[:-1]
    diffs = (t[1:] - t[:-1])[same]
    if diffs.size == 0:
        raise IclpipeError(
            f"store {path}: no episode has two steps, so its time step is unknown",
            "ingest recordings with tracks longer than one frame",
        )
    # t is step / rate in floating point; rounding to 1e-9 s gives the rate's step back exactly.
    dt = float(np.round(np.median(diffs), 9))
    if not dt > 0 or np.max(np.abs(diffs - dt)) > 1e-6 * max(dt, 1.0):
        raise IclpipeError(
            f"store {path}: time steps vary (from {diffs.min():g} to {diffs.max():g} s)",
            "the environment replays data recorded at one fixed rate; re-create the store",
        )
    return dt


_T = TypeVar("_T")
_CACHE: OrderedDict[tuple[Any, ...], Any] = OrderedDict()
_CACHE_SIZE = 4


def cached(key: tuple[Any, ...], store_path: str | Path, load: Callable[[], _T]) -> _T:
    """`load()` once per (store identity, key); the store's info.json mtime and size are part of
    the identity, so a re-written store is read again."""
    info = Path(store_path) / "info.json"
    try:
        st = info.stat()
        ident: tuple[Any, ...] = (str(Path(store_path).resolve()), st.st_mtime_ns, st.st_size)
    except OSError:
        return load()  # the loader raises the proper error for a missing store
    full = (*ident, *key)
    if full in _CACHE:
        _CACHE.move_to_end(full)
        return _CACHE[full]
    value = load()
    _CACHE[full] = value
    while len(_CACHE) > _CACHE_SIZE:
        _CACHE.popitem(last=False)
    return value


class ReplayCore(Protocol):
    """State of `n` lanes; every method works on whole arrays."""

    n: int
    n_egos: int
    """Number of usable ego episodes to draw from."""
    obs_dim: int
    act_dim: int
    act_low: np.ndarray
    act_high: np.ndarray

    def ego_index(self, episode: int) -> int:
        """Index of store episode `episode` among the usable egos (IclpipeError if not usable)."""
        ...

    def obs_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Finite (low, high) of each observation column: the envs' observation spaces."""
        ...

    def start(self, lanes: np.ndarray, egos: np.ndarray) -> None:
        """Put lanes (indices) at step 0 of the given egos."""
        ...

    def observe(self) -> np.ndarray:
        """(n, obs_dim) float64 observations of the current state."""
        ...

    def advance(
        self, actions: np.ndarray, live: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Step the `live` lanes with (n, act_dim) actions; others keep their state.

        Returns (obs, reward, terminated, truncated), each with n rows (reward 0 off `live`).
        """
        ...


def _draw(core: ReplayCore, rng: np.random.Generator) -> int:
    return int(rng.integers(core.n_egos))


class ScalarReplayEnv(gym.Env[np.ndarray, np.ndarray]):
    """One lane of a core as a Gymnasium Env. `seed` seeds the first reset given no seed."""

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012 - Gymnasium's convention

    def __init__(self, core: ReplayCore, seed: int | None = None) -> None:
        if core.n != 1:
            raise ValueError(f"a scalar env needs a one-lane core, got {core.n} lanes")
        self.core = core
        self.observation_space = gym.spaces.Box(*core.obs_bounds(), dtype=np.float64)
        self.action_space = gym.spaces.Box(
            core.act_low.astype(np.float32), core.act_high.astype(np.float32), dtype=np.float32
        )
        self._pending_seed = seed
        self._done = True

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        if seed is None and self._pending_seed is not None:
            seed = self._pending_seed
        self._pending_seed = None
        super().reset(seed=seed)
        if options is not None and options.get("episode") is not None:
            ego = self.core.ego_index(int(options["episode"]))
        else:
            ego = _draw(self.core, self.np_random)
        self.core.start(np.array([0]), np.array([ego]))
        self._done = False
        return self.core.observe()[0], {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._done:
            raise RuntimeError("step() called on a finished episode; call reset() first")
        a = np.asarray(action, dtype=np.float64).reshape(1, self.core.act_dim)
        obs, reward, term, trunc = self.core.advance(a, np.array([True]))
        self._done = bool(term[0] or trunc[0])
        return obs[0], float(reward[0]), bool(term[0]), bool(trunc[0]), {}


class BatchedReplayEnv(VectorEnv[np.ndarray, np.ndarray, np.ndarray]):
    """`core.n` lanes stepped at once (Gymnasium VectorEnv API).

    autoreset_mode NEXT_STEP: a lane that finished is reset by the following step() (its action
    ignored, reward 0). DISABLED: finished lanes stay frozen (reward 0, flags kept) until
    reset(options={"reset_mask": mask}). There is no true cost, so info holds no "cost".
    """

    metadata: dict[str, Any] = {"autoreset_mode": AutoresetMode.NEXT_STEP}  # noqa: RUF012

    def __init__(
        self,
        core: ReplayCore,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        seed: int | None = None,
    ) -> None:
        n = core.n
        self.core = core
        self.num_envs = n
        self.autoreset_mode = AutoresetMode(autoreset_mode)
        if self.autoreset_mode == AutoresetMode.SAME_STEP:
            raise ValueError("the replay envs support NEXT_STEP and DISABLED autoreset only")
        self.metadata = {"autoreset_mode": self.autoreset_mode}
        obs_low, obs_high = core.obs_bounds()
        self.single_observation_space = gym.spaces.Box(obs_low, obs_high, dtype=np.float64)
        low, high = core.act_low.astype(np.float32), core.act_high.astype(np.float32)
        self.single_action_space = gym.spaces.Box(low, high, dtype=np.float32)
        self.observation_space = gym.spaces.Box(
            np.tile(obs_low, (n, 1)), np.tile(obs_high, (n, 1)), dtype=np.float64
        )
        self.action_space = gym.spaces.Box(
            np.tile(low, (n, 1)), np.tile(high, (n, 1)), dtype=np.float32
        )
        self._rngs = [np.random.default_rng(s) for s in lane_seeds(seed, n)]
        self._done = np.ones(n, dtype=bool)
        self._terminated = np.zeros(n, dtype=bool)
        self._truncated = np.zeros(n, dtype=bool)
        self._obs = np.zeros((n, core.obs_dim))

    def _reset_lanes(self, lanes: np.ndarray, episodes: Sequence[int] | None = None) -> None:
        idx = np.flatnonzero(lanes)
        if episodes is not None:
            egos = np.array(
                [self.core.ego_index(int(episodes[int(i)])) for i in idx], dtype=np.int64
            )
        else:
            egos = np.array([_draw(self.core, self._rngs[i]) for i in idx], dtype=np.int64)
        self.core.start(idx, egos)
        self._done[idx] = False
        self._terminated[idx] = False
        self._truncated[idx] = False
        self._obs[idx] = self.core.observe()[idx]

    def reset(
        self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset every lane (or those in options["reset_mask"]); int seed s seeds lane i with
        s + i; options["episode"]: one store episode id per lane instead of random draws."""
        mask = np.ones(self.num_envs, dtype=bool)
        if options is not None and "reset_mask" in options:
            mask = np.asarray(options["reset_mask"], dtype=bool).reshape(self.num_envs)
        if seed is not None:
            for i, s in enumerate(lane_seeds(seed, self.num_envs)):
                if mask[i]:
                    self._rngs[i] = np.random.default_rng(s)
        episodes = None if options is None else options.get("episode")
        if episodes is not None and len(episodes) != self.num_envs:
            raise ValueError(f"options['episode'] needs {self.num_envs} ids, got {len(episodes)}")
        self._reset_lanes(mask, episodes)
        return self._obs.copy(), {}

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        a = np.asarray(actions, dtype=np.float64).reshape(self.num_envs, self.core.act_dim)
        was_done = self._done.copy()
        live = ~was_done
        obs, reward, term, trunc = self.core.advance(a, live)
        self._obs = np.where(live[:, None], obs, self._obs)
        terminated = np.where(live, term, self._terminated)
        truncated = np.where(live, trunc, self._truncated)
        self._terminated, self._truncated = terminated, truncated
        self._done = terminated | truncated
        reward = np.where(live, reward, 0.0)
        if self.autoreset_mode == AutoresetMode.NEXT_STEP and was_done.any():
            self._reset_lanes(was_done)
            terminated = np.where(was_done, False, terminated)
            truncated = np.where(was_done, False, truncated)
        return self._obs.copy(), reward, terminated, truncated, {}


@dataclass(frozen=True)
class ReplayFamily:
    """How a replay env is built from a store: its id and params class, the loader of the
    store's replayable data, the core, and the words of its errors (the highD and exiD envs
    differ in these alone)."""

    env_id: str
    params_cls: Callable[..., Any]
    load: Callable[[Any], Any]
    core_cls: Callable[[Any, Any, int], Any]
    dataset: str
    """As the errors name it: "highD" or "exiD"."""
    fields: str
    """The params' fields, for the error on an unknown one."""
    tuples: tuple[str, ...] = ()
    """Options given as lists that the params hold as tuples."""

    def params(self, store: Any, recordings: Any, options: dict[str, Any]) -> Any:
        if store is None:
            raise IclpipeError(
                f"{self.env_id} is built from a {self.dataset} store, and none was given",
                f'pass store=PATH (gymnasium.make("{self.env_id}", store=PATH)); make one with '
                f"`iclpipe ingest {self.dataset.lower()} DATA_DIR --out PATH`",
            )
        recs = (
            None
            if recordings is None
            else tuple(
                int(r) for r in ([recordings] if isinstance(recordings, int) else recordings)
            )
        )
        options = {k: tuple(v) if k in self.tuples else v for k, v in options.items()}
        try:
            return self.params_cls(store=str(store), recordings=recs, **options)
        except TypeError as e:
            raise IclpipeError(
                f"{self.env_id}: {e}",
                f"use the fields of {self.params_cls.__name__}: {self.fields}",
            ) from None

    def make(
        self, store: Any, recordings: Any, seed: int | None, options: dict[str, Any]
    ) -> ScalarReplayEnv:
        """The scalar env; `seed` seeds the first reset given no seed."""
        p = self.params(store, recordings, options)
        return ScalarReplayEnv(self.core_cls(self.load(p), p, 1), seed=seed)

    def make_batched(
        self,
        num_envs: int,
        store: Any,
        recordings: Any,
        seed: int | None,
        autoreset_mode: AutoresetMode | str,
        options: dict[str, Any],
    ) -> BatchedReplayEnv:
        """`num_envs` egos stepped together; lane i agrees with make(seed=seed + i)."""
        if num_envs < 1:
            raise IclpipeError(f"num_envs must be >= 1, got {num_envs}", "pass a positive count")
        p = self.params(store, recordings, options)
        return BatchedReplayEnv(self.core_cls(self.load(p), p, num_envs), autoreset_mode, seed)
