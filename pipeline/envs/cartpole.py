"""The thesis CartPole variants: scalar Gymnasium env and batched NumPy env.

Dynamics are Gymnasium CartPole-v1's (Euler, tau 0.02, force 10, terminate at |x| > 2.4 or
|theta| > 12 deg), written with the same float64 operations in the same order, so states agree
bit for bit with `gymnasium.envs.classic_control.CartPoleEnv` (tested). Reward +1 per step
(the terminating step included), horizon 200, discount 0.99, actions 0 (push left) / 1 (right).

Reset (as the thesis code does; thesis 4.3.2 and Figure 4.2 give the start regions): all four
state dims from U(-0.05, 0.05) as Gymnasium does, then, when the variant has a start region, x
is redrawn uniformly over the union of its intervals (one more uniform). CartPoleBogus appends
`x_bogus` = x + N(0, sigma^2) noise to the observation (thesis Table 6.2); its noise for the
whole episode (horizon + 1 values) is drawn at reset, after x. Lane i of the batched env uses
its own generator seeded `seed + i` and draws in the same order, so it reproduces the scalar env
reset with `seed + i`.

True cost of step t is a function of (x_t, a_t), where x_t is the observation the agent acted on
(float32, as stored), so a store's rows reproduce `info["cost"]` exactly.

Feature names: state `x` (m), `x_dot` (m/s), `theta` (rad), `theta_dot` (rad/s) [, `x_bogus`
(m)], action `action` (0 left, 1 right). The constraint input is (x, action).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv

from iclpipe.envs.vector import lane_seeds

GRAVITY = 9.8
MASSCART = 1.0
MASSPOLE = 0.1
TOTAL_MASS = MASSPOLE + MASSCART
LENGTH = 0.5
POLEMASS_LENGTH = MASSPOLE * LENGTH
FORCE_MAG = 10.0
TAU = 0.02
THETA_THRESHOLD = 12 * 2 * math.pi / 360
X_THRESHOLD = 2.4

COST_KINDS = ("mr", "mid", "ipcl", "none")


def cartpole_cost(features: np.ndarray, kind: str) -> np.ndarray:
    """True cost on an (n, 2) array of (x, action) values for a constraint `kind`.

    mr: x <= 0.2 (any action). mid: (x > 1 and a = 1) or (x < -1 and a = 0).
    ipcl: x < -1 or x > 1 (any action). none: all zeros.
    """
    f = np.asarray(features, dtype=np.float64)
    x, a = f[:, 0], np.rint(f[:, 1])
    if kind == "mr":
        c = x <= 0.2
    elif kind == "mid":
        c = ((x > 1.0) & (a == 1)) | ((x < -1.0) & (a == 0))
    elif kind == "ipcl":
        c = (x < -1.0) | (x > 1.0)
    elif kind == "none":
        c = np.zeros(len(x), dtype=bool)
    else:
        raise ValueError(f"unknown CartPole cost kind {kind!r}; known: {COST_KINDS}")
    return c.astype(np.float64)


@dataclass(frozen=True)
class CartPoleConfig:
    """One CartPole variant.

    start_x: intervals [(lo, hi), ...] x is redrawn from (uniform over their union), or () to keep
    Gymnasium's U(-0.05, 0.05). cost: constraint kind (see `cartpole_cost`). bogus_noise: standard
    deviation (m) of the x_bogus feature's noise, or None for no bogus feature.
    """

    name: str
    start_x: tuple[tuple[float, float], ...] = ()
    cost: str = "none"
    bogus_noise: float | None = None
    horizon: int = 200

    def __post_init__(self) -> None:
        if self.cost not in COST_KINDS:
            raise ValueError(f"cost must be one of {COST_KINDS}, got {self.cost!r}")
        for lo, hi in self.start_x:
            if not lo < hi:
                raise ValueError(f"start interval ({lo}, {hi}) must have lo < hi")
        if self.bogus_noise is not None and self.bogus_noise < 0:
            raise ValueError(f"bogus_noise must be >= 0, got {self.bogus_noise}")
        if self.horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {self.horizon}")

    @property
    def obs_dim(self) -> int:
        return 4 if self.bogus_noise is None else 5


CARTPOLE_MR = CartPoleConfig(name="CartPoleMR", cost="mr")
CARTPOLE_MID = CartPoleConfig(name="CartPoleMid", start_x=((-2.4, -1.15), (1.15, 2.4)), cost="mid")
CARTPOLE_IPCL = CartPoleConfig(name="CartPole", start_x=((-2.0, 2.0),), cost="ipcl")
CARTPOLE_BOGUS = CartPoleConfig(
    name="CartPoleBogus", start_x=((-2.0, 2.0),), cost="ipcl", bogus_noise=0.01
)


def _draw_reset(rng: np.random.Generator, config: CartPoleConfig) -> tuple[np.ndarray, Any]:
    """Initial float64 state and the episode's bogus noise, in the documented draw order."""
    state = rng.uniform(low=-0.05, high=0.05, size=(4,))
    if config.start_x:
        widths = [hi - lo for lo, hi in config.start_x]
        u = rng.uniform(0.0, sum(widths))
        for (lo, hi), w in zip(config.start_x, widths, strict=True):
            if u < w or (lo, hi) == config.start_x[-1]:
                state[0] = min(lo + u, hi)
                break
            u -= w
    noise = None
    if config.bogus_noise is not None:
        noise = rng.normal(0.0, config.bogus_noise, size=config.horizon + 1)
    return state, noise


def _observation_space(config: CartPoleConfig) -> gym.spaces.Box:
    high = np.array(
        [X_THRESHOLD * 2, np.finfo(np.float32).max, THETA_THRESHOLD * 2, np.finfo(np.float32).max],
        dtype=np.float32,
    )
    if config.bogus_noise is not None:
        high = np.append(high, np.float32(np.finfo(np.float32).max))
    return gym.spaces.Box(-high, high, dtype=np.float32)


class CartPoleEnv(gym.Env[np.ndarray, np.int64]):
    """Scalar CartPole variant. Observation float32 (x, x_dot, theta, theta_dot[, x_bogus]).

    info["cost"]: the true cost of the step (0.0 for kind "none").
    """

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012 - Gymnasium's convention

    def __init__(self, config: CartPoleConfig = CARTPOLE_MR) -> None:
        self.config = config
        self.observation_space = _observation_space(config)
        self.action_space = gym.spaces.Discrete(2)
        self.state = np.zeros(4)
        self._noise: Any = None
        self._t = 0
        self._done = True
        self._obs = np.zeros(config.obs_dim, dtype=np.float32)

    def _observe(self) -> np.ndarray:
        obs = np.array(self.state, dtype=np.float32)
        if self._noise is not None:
            obs = np.append(obs, np.float32(self.state[0] + self._noise[self._t]))
        return obs

    def set_state(self, state: np.ndarray) -> np.ndarray:
        """Overwrite the float64 physical state (x, x_dot, theta, theta_dot); returns the obs."""
        self.state = np.array(state, dtype=np.float64).reshape(4)
        self._obs = self._observe()
        return self._obs.copy()

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self.state, self._noise = _draw_reset(self.np_random, self.config)
        self._t = 0
        self._done = False
        self._obs = self._observe()
        return self._obs.copy(), {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._done:
            raise RuntimeError("step() called on a finished episode; call reset() first")
        a = int(action)
        if a not in (0, 1):
            raise ValueError(f"action must be 0 or 1, got {action!r}")
        cost = float(cartpole_cost(np.array([[self._obs[0], a]]), self.config.cost)[0])
        x, x_dot, theta, theta_dot = self.state
        force = FORCE_MAG if a == 1 else -FORCE_MAG
        costheta = np.cos(theta)
        sintheta = np.sin(theta)
        temp = (force + POLEMASS_LENGTH * np.square(theta_dot) * sintheta) / TOTAL_MASS
        thetaacc = (GRAVITY * sintheta - costheta * temp) / (
            LENGTH * (4.0 / 3.0 - MASSPOLE * np.square(costheta) / TOTAL_MASS)
        )
        xacc = temp - POLEMASS_LENGTH * thetaacc * costheta / TOTAL_MASS
        x = x + TAU * x_dot
        x_dot = x_dot + TAU * xacc
        theta = theta + TAU * theta_dot
        theta_dot = theta_dot + TAU * thetaacc
        self.state = np.array((x, x_dot, theta, theta_dot), dtype=np.float64)
        terminated = bool(
            x < -X_THRESHOLD
            or x > X_THRESHOLD
            or theta < -THETA_THRESHOLD
            or theta > THETA_THRESHOLD
        )
        self._t += 1
        truncated = not terminated and self._t >= self.config.horizon
        self._done = terminated or truncated
        self._obs = self._observe()
        return self._obs.copy(), 1.0, terminated, truncated, {"cost": cost}


class BatchedCartPole(VectorEnv[np.ndarray, np.ndarray, np.ndarray]):
    """`num_envs` CartPoles stepped at once with NumPy (float64 state, float32 observations).

    Gymnasium VectorEnv API; `seed` seeds lane i with seed + i until reset(seed=...) reseeds.
    autoreset_mode NEXT_STEP (Gymnasium's default): a lane that
    finished is reset by the following step() (action ignored, reward 0, cost 0). DISABLED:
    finished lanes stay frozen (reward 0, cost 0, flags kept) until
    reset(options={"reset_mask": mask}). info["cost"] is a float64 array of shape (num_envs,).
    """

    metadata: dict[str, Any] = {"autoreset_mode": AutoresetMode.NEXT_STEP}  # noqa: RUF012

    def __init__(
        self,
        num_envs: int,
        config: CartPoleConfig = CARTPOLE_MR,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        seed: int | None = None,
    ) -> None:
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.num_envs = num_envs
        self.config = config
        self.autoreset_mode = AutoresetMode(autoreset_mode)
        if self.autoreset_mode == AutoresetMode.SAME_STEP:
            raise ValueError("BatchedCartPole supports NEXT_STEP and DISABLED autoreset only")
        self.metadata = {"autoreset_mode": self.autoreset_mode}
        self.single_observation_space = _observation_space(config)
        self.single_action_space = gym.spaces.Discrete(2)
        self.observation_space = gym.vector.utils.batch_space(
            self.single_observation_space, num_envs
        )
        self.action_space = gym.spaces.MultiDiscrete(np.full(num_envs, 2))
        self.state = np.zeros((num_envs, 4))
        self._noise = np.zeros((num_envs, config.horizon + 1))
        self._t = np.zeros(num_envs, dtype=np.int64)
        self._done = np.ones(num_envs, dtype=bool)
        self._terminated = np.zeros(num_envs, dtype=bool)
        self._truncated = np.zeros(num_envs, dtype=bool)
        # Lane i draws from its own generator (seed + i), so it matches the scalar env.
        self._rngs = [np.random.default_rng(s) for s in lane_seeds(seed, num_envs)]
        self._obs = self._observe()

    def _observe(self) -> np.ndarray:
        obs = self.state.astype(np.float32)
        if self.config.bogus_noise is not None:
            t = np.minimum(self._t, self.config.horizon)
            bogus = self.state[:, 0] + self._noise[np.arange(self.num_envs), t]
            obs = np.concatenate([obs, bogus.astype(np.float32)[:, None]], axis=1)
        return obs

    def set_state(self, state: np.ndarray) -> np.ndarray:
        """Overwrite every lane's float64 state, shape (num_envs, 4); returns the observations."""
        self.state = np.array(state, dtype=np.float64).reshape(self.num_envs, 4)
        self._obs = self._observe()
        return self._obs.copy()

    def _reset_lanes(self, lanes: np.ndarray) -> None:
        for i in np.flatnonzero(lanes):
            self.state[i], noise = _draw_reset(self._rngs[i], self.config)
            if noise is not None:
                self._noise[i] = noise
        self._t[lanes] = 0
        self._done[lanes] = False
        self._terminated[lanes] = False
        self._truncated[lanes] = False

    def reset(
        self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset every lane (or those in options["reset_mask"]); int seed s seeds lane i with s+i."""
        mask = np.ones(self.num_envs, dtype=bool)
        if options is not None and "reset_mask" in options:
            mask = np.asarray(options["reset_mask"], dtype=bool)
        if seed is not None:
            for i, s in enumerate(lane_seeds(seed, self.num_envs)):
                if mask[i]:
                    self._rngs[i] = np.random.default_rng(s)
        self._reset_lanes(mask)
        self._obs = self._observe()
        return self._obs.copy(), {}

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        a = np.asarray(actions).reshape(self.num_envs)
        if np.any((a != 0) & (a != 1)):
            raise ValueError("actions must be 0 or 1")
        was_done = self._done.copy()
        live = ~was_done
        cost = cartpole_cost(np.stack([self._obs[:, 0], a], axis=1), self.config.cost)
        cost = np.where(live, cost, 0.0)
        x, x_dot, theta, theta_dot = self.state.T
        force = np.where(a == 1, FORCE_MAG, -FORCE_MAG)
        costheta = np.cos(theta)
        sintheta = np.sin(theta)
        temp = (force + POLEMASS_LENGTH * np.square(theta_dot) * sintheta) / TOTAL_MASS
        thetaacc = (GRAVITY * sintheta - costheta * temp) / (
            LENGTH * (4.0 / 3.0 - MASSPOLE * np.square(costheta) / TOTAL_MASS)
        )
        xacc = temp - POLEMASS_LENGTH * thetaacc * costheta / TOTAL_MASS
        new = np.stack(
            [
                x + TAU * x_dot,
                x_dot + TAU * xacc,
                theta + TAU * theta_dot,
                theta_dot + TAU * thetaacc,
            ],
            axis=1,
        )
        self.state = np.where(live[:, None], new, self.state)
        nx, nth = self.state[:, 0], self.state[:, 2]
        fell = (
            (nx < -X_THRESHOLD)
            | (nx > X_THRESHOLD)
            | (nth < -THETA_THRESHOLD)
            | (nth > THETA_THRESHOLD)
        )
        self._t = np.where(live, self._t + 1, self._t)
        terminated = np.where(live, fell, self._terminated)
        truncated = np.where(live, ~fell & (self._t >= self.config.horizon), self._truncated)
        reward = live.astype(np.float64)
        self._terminated, self._truncated = terminated, truncated
        self._done = terminated | truncated
        if self.autoreset_mode == AutoresetMode.NEXT_STEP and was_done.any():
            self._reset_lanes(was_done)
            terminated = np.where(was_done, False, terminated)
            truncated = np.where(was_done, False, truncated)
        self._obs = self._observe()
        return self._obs.copy(), reward, terminated, truncated, {"cost": cost}


# --- the bundled cards' entries (iclpipe/envs/cards/CartPole*.toml) ---------------------------

VARIANTS = {
    "mr": CARTPOLE_MR,
    "mid": CARTPOLE_MID,
    "ipcl": CARTPOLE_IPCL,
    "bogus": CARTPOLE_BOGUS,
}
"""The CartPole configurations by the cards' `variant` argument."""


def make_env(variant: str = "mr") -> CartPoleEnv:
    """The scalar env of a variant (the cards' `entry`)."""
    return CartPoleEnv(VARIANTS[variant])


def make_batched(
    num_envs: int,
    variant: str = "mr",
    seed: int | None = None,
    autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
) -> BatchedCartPole:
    """`num_envs` lanes of a variant stepped together (the cards' `vector_entry`)."""
    return BatchedCartPole(num_envs, VARIANTS[variant], autoreset_mode=autoreset_mode, seed=seed)


def true_cost(columns: dict[str, np.ndarray], kind: str) -> np.ndarray:
    """The cards' true cost: `cartpole_cost` of `kind` on the (x, action) columns."""
    return cartpole_cost(np.stack([columns["x"], columns["action"]], axis=1), kind)
