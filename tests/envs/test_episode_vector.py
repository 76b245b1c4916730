"""EpisodeVectorEnv: lanes of different episode lengths collect in one wave."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from iclpipe.envs.vector import EpisodeVectorEnv, sync_vector
from iclpipe.rl.buffers import collect_episodes


class Countdown(gym.Env):  # type: ignore[type-arg]
    """Ends after a seed-dependent number of steps; reward = action, obs = steps left."""

    observation_space = gym.spaces.Box(-1.0, 100.0, shape=(1,))
    action_space = gym.spaces.Discrete(3)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self.left = int(self.np_random.integers(1, 8))
        return np.array([self.left], dtype=np.float32), {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        self.left -= 1
        return (
            np.array([self.left], dtype=np.float32),
            float(action),
            self.left == 0,
            False,
            {"cost": 0.5},
        )


def test_lanes_match_scalar_envs_and_stop_when_done() -> None:
    venv = sync_vector(Countdown, 6, "Disabled")
    assert isinstance(venv, EpisodeVectorEnv)
    batch = collect_episodes(venv, lambda obs, t: np.ones(len(obs), dtype=np.int64), 6, 50, seed=11)
    for i in range(6):
        env = Countdown()
        obs, _ = env.reset(seed=11 + i)
        assert batch.lengths[i] == int(obs[0])
        assert batch.terminated[i, batch.lengths[i] - 1]
        np.testing.assert_array_equal(batch.rewards[i, : batch.lengths[i]], 1.0)
        assert batch.costs[i, : batch.lengths[i]].tolist() == [0.5] * int(batch.lengths[i])
    assert len(set(batch.lengths.tolist())) > 1
