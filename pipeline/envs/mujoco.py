"""Ant-Constrained and HalfCheetah-Constrained on Gymnasium's MuJoCo v5 environments.

The setup of thesis 4.3.2 and Appendix B.2 as the thesis code built it: positions are kept in
the observation (`exclude_current_positions_from_observation=False`), so obs[0] is the x
position; the true cost of a step is 1 iff the x position the agent acts from is <= -1 (the
thesis text says z; the code constrains x). Rewards make motion in either direction pay so that
the constraint binds:

- HalfCheetah, reward_mode "velocity" (ICL chapter, horizon 1000): |dx/dt| - 0.1 |a|^2.
- HalfCheetah, reward_mode "position" (IPCL and feature selection, horizon 500): |x| - 0.1 |a|^2,
  x after the step.
- Ant (horizon 500): ||(x, y)|| + 1 - 0.5 |a|^2 - contact cost, (x, y) after the step; never
  terminates when unhealthy.

HalfCheetah observation = qpos 9 + qvel 9 = 18 dims; Ant = qpos 15 + qvel 14 + clipped contact
forces of 13 bodies x 6 = 107 dims. Feature names come from the MuJoCo joint names
(`qpos_rootx`, `qvel_bthigh`, ...; Ant's free joint gives `qpos_x`, `qpos_y`, `qpos_z`,
`qpos_qw`..`qpos_qz`, `qvel_vx`..`qvel_wz`), contact forces `cfrc_<body>_<rx|ry|rz|fx|fy|fz>`
and actions `action_<joint>`. Randomness is Gymnasium's (reset noise from the env's
np_random), so the same seed gives the same episode.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

X_LIMIT = -1.0

HC_JOINTS = ("rootx", "rootz", "rooty", "bthigh", "bshin", "bfoot", "fthigh", "fshin", "ffoot")
HC_ACTUATORS = ("bthigh", "bshin", "bfoot", "fthigh", "fshin", "ffoot")
ANT_LEGS = ("hip_1", "ankle_1", "hip_2", "ankle_2", "hip_3", "ankle_3", "hip_4", "ankle_4")
# Actuator order in Gymnasium's ant.xml (each drives the joint of the same name).
ANT_ACTUATORS = ("hip_4", "ankle_4", "hip_1", "ankle_1", "hip_2", "ankle_2", "hip_3", "ankle_3")
# Bodies 1..13 of ant.xml; the unnamed foot bodies get descriptive names here.
ANT_BODIES = (
    "torso",
    "front_left_leg",
    "aux_1",
    "front_left_foot",
    "front_right_leg",
    "aux_2",
    "front_right_foot",
    "back_leg",
    "aux_3",
    "back_left_foot",
    "right_back_leg",
    "aux_4",
    "right_back_foot",
)
CFRC_PARTS = ("rx", "ry", "rz", "fx", "fy", "fz")


def halfcheetah_feature_names() -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(state names, action names) of HalfCheetahConstrained: 18 state + 6 action."""
    state = tuple(f"qpos_{j}" for j in HC_JOINTS) + tuple(f"qvel_{j}" for j in HC_JOINTS)
    return state, tuple(f"action_{a}" for a in HC_ACTUATORS)


def ant_feature_names() -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(state names, action names) of AntConstrained: 107 state + 8 action."""
    qpos = ("x", "y", "z", "qw", "qx", "qy", "qz", *ANT_LEGS)
    qvel = ("vx", "vy", "vz", "wx", "wy", "wz", *ANT_LEGS)
    cfrc = tuple(f"cfrc_{b}_{p}" for b in ANT_BODIES for p in CFRC_PARTS)
    state = tuple(f"qpos_{q}" for q in qpos) + tuple(f"qvel_{q}" for q in qvel) + cfrc
    return state, tuple(f"action_{a}" for a in ANT_ACTUATORS)


def x_cost(features: np.ndarray) -> np.ndarray:
    """True cost on an (n, 1) array of x positions: 1.0 where x <= -1."""
    x = np.asarray(features, dtype=np.float64)[:, 0]
    return (x <= X_LIMIT).astype(np.float64)


class ConstrainedMujocoEnv(gym.Env[np.ndarray, np.ndarray]):
    """A Gymnasium v5 MuJoCo robot with the thesis reward, the x <= -1 cost and a horizon.

    robot: "halfcheetah" or "ant". reward_mode: "velocity" or "position" (HalfCheetah only;
    Ant always uses the distance reward). info keeps the wrapped env's entries and adds "cost".
    """

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012 - Gymnasium's convention

    def __init__(
        self, robot: str = "halfcheetah", reward_mode: str = "velocity", horizon: int | None = None
    ) -> None:
        if robot == "halfcheetah":
            from gymnasium.envs.mujoco.half_cheetah_v5 import HalfCheetahEnv

            if reward_mode not in ("velocity", "position"):
                raise ValueError(f"reward_mode must be velocity or position, got {reward_mode!r}")
            self._inner: Any = HalfCheetahEnv(exclude_current_positions_from_observation=False)
            default_horizon = 1000 if reward_mode == "velocity" else 500
            self._ctrl_weight = 0.1
        elif robot == "ant":
            from gymnasium.envs.mujoco.ant_v5 import AntEnv

            self._inner = AntEnv(
                exclude_current_positions_from_observation=False,
                terminate_when_unhealthy=False,
            )
            default_horizon = 500
            self._ctrl_weight = 0.5
        else:
            raise ValueError(f"robot must be halfcheetah or ant, got {robot!r}")
        self.robot = robot
        self.reward_mode = reward_mode
        self.horizon = default_horizon if horizon is None else horizon
        if self.horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {self.horizon}")
        self.observation_space = self._inner.observation_space
        self.action_space = self._inner.action_space
        self._obs = np.zeros(self.observation_space.shape or (0,), dtype=np.float64)
        self._t = 0

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        obs, info = self._inner.reset(seed=seed, options=options)
        self._obs = obs
        self._t = 0
        return obs, info

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        a = np.asarray(action, dtype=np.float64)
        cost = float(self._obs[0] <= X_LIMIT)
        obs, _, terminated, _, info = self._inner.step(a)
        ctrl = self._ctrl_weight * float(np.sum(np.square(a)))
        if self.robot == "halfcheetah":
            if self.reward_mode == "velocity":
                reward = abs(float(info["x_velocity"])) - ctrl
            else:
                reward = abs(float(info["x_position"])) - ctrl
        else:
            dist = float(np.hypot(info["x_position"], info["y_position"]))
            reward = dist + 1.0 - ctrl + float(info["reward_contact"])
        self._obs = obs
        self._t += 1
        truncated = not terminated and self._t >= self.horizon
        info = dict(info)
        info["cost"] = cost
        return obs, reward, bool(terminated), truncated, info

    def close(self) -> None:
        self._inner.close()


# --- the bundled cards' entries (iclpipe/envs/cards/*Constrained*.toml) -----------------------


def make_env(
    robot: str = "halfcheetah", reward_mode: str = "velocity", horizon: int | None = None
) -> ConstrainedMujocoEnv:
    """The scalar env of a robot (the cards' `entry`)."""
    return ConstrainedMujocoEnv(robot, reward_mode=reward_mode, horizon=horizon)


def true_cost(columns: dict[str, np.ndarray]) -> np.ndarray:
    """The cards' true cost: `x_cost` on their one constraint column, the x position."""
    (x,) = columns.values()
    return x_cost(np.asarray(x)[:, None])
