"""Helpers shared by the batched environments and the Gymnasium vector envs.

The batched NumPy envs (gridworld, CartPole) and the Gymnasium vector envs used for MuJoCo and
highway-env share one convention: `reset(seed=s)` seeds lane i with `s + i`, so lane i of a
batched env reproduces the scalar env reset with seed `s + i`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, SyncVectorEnv


def lane_seeds(seed: int | Sequence[int] | None, n: int) -> list[int | None]:
    """Per-lane seeds: int s -> s + i (Gymnasium's vector convention), a sequence is used as is."""
    if seed is None:
        return [None] * n
    if isinstance(seed, int):
        return [seed + i for i in range(n)]
    if len(seed) != n:
        raise ValueError(f"got {len(seed)} seeds for {n} environments")
    return [int(s) for s in seed]


class EpisodeVectorEnv(gym.vector.VectorEnv):
    """Scalar envs stepped together for whole-episode collection (autoreset DISABLED).

    Gymnasium's SyncVectorEnv refuses to step a lane that has ended until it is reset, but
    `collect_episodes` steps every lane until the last one ends (masking finished lanes). Here
    a finished lane is simply not stepped again: it repeats its last observation with reward 0
    and no new end flags, so lanes of different episode lengths (highway crashes, ExiD exits)
    collect in one wave. Lane i is the scalar env seeded `seed + i`, as in SyncVectorEnv.
    """

    def __init__(self, make_one: Callable[[], gym.Env], num_envs: int) -> None:
        self.envs = [make_one() for _ in range(num_envs)]
        first = self.envs[0]
        self.num_envs = num_envs
        self.single_observation_space = first.observation_space
        self.single_action_space = first.action_space
        self.observation_space = gym.vector.utils.batch_space(first.observation_space, num_envs)
        self.action_space = gym.vector.utils.batch_space(first.action_space, num_envs)
        self.metadata = {**getattr(first, "metadata", {}), "autoreset_mode": AutoresetMode.DISABLED}
        self._done = np.zeros(num_envs, dtype=bool)
        self._last_obs: list[Any] = [None] * num_envs

    def reset(
        self, *, seed: Any = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        seeds = lane_seeds(seed, self.num_envs)
        infos: list[dict[str, Any]] = []
        for i, env in enumerate(self.envs):
            obs, info = env.reset(seed=seeds[i], options=options)
            self._last_obs[i] = obs
            infos.append(info)
        self._done[:] = False
        return np.stack(self._last_obs), _merge_infos(infos)

    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        n = self.num_envs
        rewards = np.zeros(n)
        terminated = np.zeros(n, dtype=bool)
        truncated = np.zeros(n, dtype=bool)
        infos: list[dict[str, Any]] = []
        for i, env in enumerate(self.envs):
            if self._done[i]:
                infos.append({})
                continue
            obs, r, term, trunc, info = env.step(actions[i])
            self._last_obs[i] = obs
            rewards[i], terminated[i], truncated[i] = float(r), bool(term), bool(trunc)
            self._done[i] = bool(term) or bool(trunc)
            infos.append(info)
        return np.stack(self._last_obs), rewards, terminated, truncated, _merge_infos(infos)

    def close(self, **kwargs: Any) -> None:
        for env in self.envs:
            env.close()


def _merge_infos(infos: list[dict[str, Any]]) -> dict[str, Any]:
    """Per-lane info dicts as arrays (a lane without a key gets 0), the vector-env convention."""
    keys = {k for info in infos for k in info}
    merged: dict[str, Any] = {}
    for key in keys:
        values = [info.get(key, 0) for info in infos]
        try:
            merged[key] = np.asarray(values, dtype=np.float64)
        except (TypeError, ValueError):
            merged[key] = np.asarray(values, dtype=object)
    return merged


def sync_vector(
    make_one: Callable[[], gym.Env],
    num_envs: int,
    autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
) -> gym.vector.VectorEnv:
    """`num_envs` copies: Gymnasium's SyncVectorEnv, or EpisodeVectorEnv for DISABLED autoreset."""
    if num_envs < 1:
        raise ValueError(f"num_envs must be >= 1, got {num_envs}")
    if AutoresetMode(autoreset_mode) == AutoresetMode.DISABLED:
        return EpisodeVectorEnv(make_one, num_envs)
    return SyncVectorEnv(
        [make_one for _ in range(num_envs)], autoreset_mode=AutoresetMode(autoreset_mode)
    )


class DefaultSeed(gym.vector.VectorWrapper):
    """Seeds the first reset() that is given no seed with `seed` (lane i gets seed + i).

    Lets `make_batched(env_id, n, seed)` return a seeded vector env for every family: the
    batched NumPy envs take the seed in their constructor, Gymnasium vector envs get this.
    """

    def __init__(self, env: gym.vector.VectorEnv, seed: int | None) -> None:
        super().__init__(env)
        self._pending = seed

    def reset(self, *, seed: Any = None, options: dict[str, Any] | None = None) -> Any:
        if seed is None and self._pending is not None:
            seed = self._pending
        self._pending = None
        return self.env.reset(seed=seed, options=options)
