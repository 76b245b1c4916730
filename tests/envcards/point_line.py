"""A point mass on a line, the environment of the env-card tests (defined outside iclpipe).

x lives in [-2, 2] and starts in [start_low, start_high]; actions 0, 1, 2 move it left, not at
all, right by `step` (plus a little Gaussian noise); the reward of a step is `reward_scale * x`
after it, so the goal is on the right. The true constraint forbids x > `FORBIDDEN_FROM`: the
region the expert (PPO-Lagrangian under `forbidden`) learns to stay out of.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

FORBIDDEN_FROM = 1.0
"""x above this is forbidden (cost 1)."""


def forbidden(columns: dict[str, np.ndarray]) -> np.ndarray:
    """The true cost over named feature columns: 1 where x > FORBIDDEN_FROM, else 0."""
    return (columns["x"] > FORBIDDEN_FROM).astype(np.float64)


def beyond(columns: dict[str, np.ndarray], limit: float) -> np.ndarray:
    """A true cost with a parameter (a card's `true_cost.kwargs`): 1 where x > limit."""
    return (columns["x"] > limit).astype(np.float64)


def wrong_shape(columns: dict[str, np.ndarray]) -> np.ndarray:
    """A broken true cost for the tests: one value for all rows."""
    return np.array([float(np.mean(columns["x"]))] * 2)


class PointLineEnv(gym.Env[np.ndarray, int]):
    """Observation (x, last displacement); Discrete(3) actions; never terminates (the card's
    horizon ends an episode)."""

    def __init__(
        self,
        step: float = 0.2,
        noise: float = 0.02,
        start_low: float = -2.0,
        start_high: float = 0.0,
        reward_scale: float = 0.1,
    ) -> None:
        self.step_size, self.noise = step, noise
        self.start_low, self.start_high = start_low, start_high
        self.reward_scale = reward_scale
        self.observation_space = gym.spaces.Box(
            np.array([-2.0, -1.0]), np.array([2.0, 1.0]), dtype=np.float64
        )
        self.action_space = gym.spaces.Discrete(3)
        self._x = 0.0
        self._dx = 0.0

    def _obs(self) -> np.ndarray:
        return np.array([self._x, self._dx], dtype=np.float64)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self._x = float(self.np_random.uniform(self.start_low, self.start_high))
        self._dx = 0.0
        return self._obs(), {}

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        move = (int(action) - 1) * self.step_size + self.noise * float(self.np_random.normal())
        x = float(np.clip(self._x + move, -2.0, 2.0))
        self._dx, self._x = x - self._x, x
        return self._obs(), self.reward_scale * x, False, False, {}
