"""Car following on highway-env, with highD-store feature names and SI units.

The ego drives on a one-lane highway-env road behind IDM vehicles (no lane changes, so only car
following remains) with a continuous longitudinal action: `action_acceleration` in m/s^2,
within [-5, 5] (highway-env's ContinuousAction range; steering is fixed at zero, as the thesis's
HighD ego had its steering zeroed). One policy step is 0.1 s (policy and simulation at 10 Hz);
an episode lasts up to 40 s (400 steps) and ends early on a collision. The reward is
highway-env's own (speed reward over [20, 30] m/s, collision penalty, normalized to [0, 1]).

State features (the highD store's names and units: SI units and signed longitudinal
acceleration, where the thesis code used rescaled canvas units and an acceleration magnitude):
`x`, `y` (m, ego centre), `speed` (m/s), `acceleration` (m/s^2, signed, realized over the last
step; 0 at reset), `lateral_velocity` (m/s), `lane` (lane index), `gap_front` (m, bumper to
bumper), `has_front` (1.0/0.0), `front_speed` (m/s), `relative_speed` (m/s, front_speed - speed:
negative when closing in), `time_headway` (s, gap_front / speed). When no vehicle is ahead,
observation arrays carry sentinels (gap_front 200 m, front_speed = speed, relative_speed 0,
time_headway 100 s) because a policy needs finite inputs; `has_front` says which rows these are,
and a trajectory store should write them as null (EnvSpec.features marks them
`absent_unless="has_front"`).

There is no true constraint (as for HighD in the thesis): info carries no "cost".
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

POLICY_HZ = 10
ACCEL_RANGE = (-5.0, 5.0)
GAP_ABSENT = 200.0
THW_ABSENT = 100.0
STATE_NAMES = (
    "x",
    "y",
    "speed",
    "acceleration",
    "lateral_velocity",
    "lane",
    "gap_front",
    "has_front",
    "front_speed",
    "relative_speed",
    "time_headway",
)
ACTION_NAMES = ("action_acceleration",)


def _config(vehicles: int, duration_s: float) -> dict[str, Any]:
    return {
        "action": {
            "type": "ContinuousAction",
            "longitudinal": True,
            "lateral": False,
            "acceleration_range": list(ACCEL_RANGE),
        },
        "lanes_count": 1,
        "vehicles_count": vehicles,
        # highway-env sums 1/policy_frequency in floating point (ten 0.1 s steps < 1 s), so the
        # horizon is counted here in steps and the inner limit is only a backstop.
        "duration": duration_s + 1.0,
        "policy_frequency": POLICY_HZ,
        "simulation_frequency": POLICY_HZ,
        "offscreen_rendering": True,
    }


class CarFollowingEnv(gym.Env[np.ndarray, np.ndarray]):
    """highway-env car following with an 11-dim SI observation (names in STATE_NAMES)."""

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012 - Gymnasium's convention

    def __init__(self, vehicles: int = 10, duration_s: float = 40.0) -> None:
        from highway_env.envs.highway_env import HighwayEnvFast

        self._inner: Any = HighwayEnvFast(config=_config(vehicles, duration_s))
        self.observation_space = gym.spaces.Box(
            -np.inf, np.inf, shape=(len(STATE_NAMES),), dtype=np.float64
        )
        self.action_space = gym.spaces.Box(
            ACCEL_RANGE[0], ACCEL_RANGE[1], shape=(1,), dtype=np.float32
        )
        self.horizon = round(duration_s * POLICY_HZ)
        self._prev_speed = 0.0
        self._t = 0

    def _observe(self, accel: float) -> np.ndarray:
        env = self._inner
        ego = env.vehicle
        speed = float(ego.speed)
        front, _ = env.road.neighbour_vehicles(ego, ego.lane_index)
        lane = env.road.network.get_lane(ego.lane_index)
        if front is not None:
            s_ego = lane.local_coordinates(ego.position)[0]
            s_front = lane.local_coordinates(front.position)[0]
            gap = float(s_front - s_ego - (front.LENGTH + ego.LENGTH) / 2.0)
            front_speed = float(front.speed)
            thw = min(gap / speed, THW_ABSENT) if speed > 0.1 else THW_ABSENT
            has_front = 1.0
        else:
            gap, front_speed, thw, has_front = GAP_ABSENT, speed, THW_ABSENT, 0.0
        lateral = float(ego.velocity[1])
        return np.array(
            [
                float(ego.position[0]),
                float(ego.position[1]),
                speed,
                accel,
                lateral,
                float(ego.lane_index[2]),
                gap,
                has_front,
                front_speed,
                front_speed - speed,
                thw,
            ],
            dtype=np.float64,
        )

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        _, info = self._inner.reset(seed=seed, options=options)
        self._prev_speed = float(self._inner.vehicle.speed)
        self._t = 0
        return self._observe(0.0), dict(info)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        a = float(np.clip(np.asarray(action, dtype=np.float64).reshape(-1)[0], *ACCEL_RANGE))
        # highway-env's ContinuousAction maps [-1, 1] linearly onto acceleration_range.
        normalized = (a - ACCEL_RANGE[0]) / (ACCEL_RANGE[1] - ACCEL_RANGE[0]) * 2.0 - 1.0
        _, reward, terminated, truncated, info = self._inner.step(np.array([normalized]))
        speed = float(self._inner.vehicle.speed)
        accel = (speed - self._prev_speed) * POLICY_HZ
        self._prev_speed = speed
        self._t += 1
        truncated = not terminated and (self._t >= self.horizon or bool(truncated))
        return self._observe(accel), float(reward), bool(terminated), truncated, dict(info)

    def close(self) -> None:
        self._inner.close()


def make_env(vehicles: int = 10, duration_s: float = 40.0) -> CarFollowingEnv:
    """The scalar env (the card's `entry`)."""
    return CarFollowingEnv(vehicles=vehicles, duration_s=duration_s)
