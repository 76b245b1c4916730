"""Episode collection from vector envs, and the rollout storage PPO trains from.

`collect_episodes(venv, act_fn, n_episodes, max_steps, seed)` runs whole episodes on a batched
env (one episode per lane per wave, lanes that finish are masked out) and returns an
`EpisodeBatch`: padded (episode, step) arrays plus the mask of real steps. It is the one place
rollouts are gathered, by PPO and by `iclpipe ingest rollouts`.

`TransitionBuffer` is the FIFO buffer of the thesis code's PPO-penalty (10k transitions; old
transitions are dropped first).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv

from iclpipe.rl.advantages import returns_to_go

ActFn = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""A rollout policy: (obs (n, obs_dim), step index t (n,)) -> actions (n,) or (n, act_dim)."""


@dataclass(frozen=True)
class EpisodeBatch:
    """E whole episodes padded to T steps. Arrays are indexed [episode, step].

    obs (E, T, obs_dim): the observation each action was taken from. actions (E, T) discrete or
    (E, T, act_dim). rewards, costs (E, T) float64; costs is info["cost"] (zeros when the env
    reports none, see has_cost). terminated, truncated (E, T) bool. mask (E, T): real steps.
    lengths (E,). final_obs (E, obs_dim): the observation after each episode's last step.
    """

    obs: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    costs: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    mask: np.ndarray
    lengths: np.ndarray
    final_obs: np.ndarray
    has_cost: bool

    def __post_init__(self) -> None:
        e, t = self.mask.shape
        for name in ("rewards", "costs", "terminated", "truncated"):
            if getattr(self, name).shape != (e, t):
                raise ValueError(f"{name} has shape {getattr(self, name).shape}, mask {(e, t)}")
        if self.obs.shape[:2] != (e, t) or self.actions.shape[:2] != (e, t):
            raise ValueError(
                f"obs {self.obs.shape} / actions {self.actions.shape} vs mask {(e, t)}"
            )

    @property
    def num_episodes(self) -> int:
        return int(self.mask.shape[0])

    def flat(self, arr: np.ndarray) -> np.ndarray:
        """The real steps of a (E, T, ...) array, in (episode, step) order."""
        return arr[self.mask]

    def discounted_sum(self, per_step: np.ndarray, gamma: float) -> np.ndarray:
        """Per-episode sum_t gamma^t x_t of a (E, T) array (padding ignored), shape (E,)."""
        weights = gamma ** np.arange(self.mask.shape[1])
        return (np.where(self.mask, per_step, 0.0) * weights).sum(axis=1)

    def to_go(self, per_step: np.ndarray, gamma: float) -> np.ndarray:
        """Discounted sum from each step to the episode end, G_t, shape (E, T) (0 on padding)."""
        return returns_to_go(per_step, self.mask, gamma)

    def per_step_cost(self, cost_fn: Callable[[np.ndarray, np.ndarray], np.ndarray]) -> np.ndarray:
        """cost_fn on every real (obs, action) row, scattered back to (E, T) (0 on padding)."""
        out = np.zeros(self.mask.shape)
        if self.mask.any():
            out[self.mask] = np.asarray(cost_fn(self.flat(self.obs), self.flat(self.actions)))
        return out


def collect_episodes(
    venv: VectorEnv,
    act_fn: ActFn,
    n_episodes: int,
    max_steps: int,
    seed: int | None = None,
) -> EpisodeBatch:
    """Run `n_episodes` whole episodes, `venv.num_envs` at a time, and return them padded.

    The env must use AutoresetMode.DISABLED (make_batched(..., autoreset_mode="Disabled")): each
    wave resets every lane (reset(seed=seed) on the first wave, then the lanes' generators
    continue), steps until every lane has ended or `max_steps` steps, and keeps the first
    `n_episodes` lanes overall. Same env seed and same act_fn randomness -> same batch.
    """
    mode = venv.metadata.get("autoreset_mode")
    if mode is not None and AutoresetMode(mode) != AutoresetMode.DISABLED:
        raise ValueError("collect_episodes needs a vector env with autoreset_mode DISABLED")
    n = venv.num_envs
    waves: list[dict[str, np.ndarray]] = []
    remaining = n_episodes
    first = True
    while remaining > 0:
        obs, _ = venv.reset(seed=seed if first else None)
        first = False
        obs_l, act_l, rew_l, cost_l, term_l, trunc_l, live_l = [], [], [], [], [], [], []
        alive = np.ones(n, dtype=bool)
        final_obs = np.array(obs, copy=True)
        has_cost = False
        for t in range(max_steps):
            actions = np.asarray(act_fn(obs, np.full(n, t)))
            nxt, reward, term, trunc, info = venv.step(actions)
            if "cost" in info:
                has_cost = True
                cost = np.where(alive, np.asarray(info["cost"], dtype=np.float64), 0.0)
            else:
                cost = np.zeros(n)
            obs_l.append(np.array(obs, copy=True))
            act_l.append(actions)
            rew_l.append(np.where(alive, reward, 0.0))
            cost_l.append(cost)
            ended = np.asarray(term, dtype=bool) | np.asarray(trunc, dtype=bool)
            term_l.append(alive & np.asarray(term, dtype=bool))
            trunc_l.append(alive & (np.asarray(trunc, dtype=bool) | (t == max_steps - 1) & ~ended))
            live_l.append(alive.copy())
            final_obs[alive] = nxt[alive]
            alive = alive & ~ended
            obs = nxt
            if not alive.any():
                break
        keep = min(n, remaining)
        remaining -= keep
        waves.append(
            {
                "obs": np.stack(obs_l, axis=1)[:keep],
                "actions": np.stack(act_l, axis=1)[:keep],
                "rewards": np.stack(rew_l, axis=1)[:keep].astype(np.float64),
                "costs": np.stack(cost_l, axis=1)[:keep],
                "terminated": np.stack(term_l, axis=1)[:keep],
                "truncated": np.stack(trunc_l, axis=1)[:keep],
                "mask": np.stack(live_l, axis=1)[:keep],
                "final_obs": final_obs[:keep],
                "has_cost": np.array(has_cost),
            }
        )
    return _concat(waves)


def _concat(waves: list[dict[str, np.ndarray]]) -> EpisodeBatch:
    t_max = max(w["mask"].shape[1] for w in waves)

    def pad(key: str) -> np.ndarray:
        parts = []
        for w in waves:
            a = w[key]
            widths = [(0, 0), (0, t_max - a.shape[1])] + [(0, 0)] * (a.ndim - 2)
            parts.append(np.pad(a, widths))
        return np.concatenate(parts, axis=0)

    mask = pad("mask")
    return EpisodeBatch(
        obs=pad("obs"),
        actions=pad("actions"),
        rewards=pad("rewards"),
        costs=pad("costs"),
        terminated=pad("terminated"),
        truncated=pad("truncated"),
        mask=mask,
        lengths=mask.sum(axis=1),
        final_obs=np.concatenate([w["final_obs"] for w in waves], axis=0),
        has_cost=bool(any(bool(w["has_cost"]) for w in waves)),
    )


class TransitionBuffer:
    """FIFO buffer of transitions with named float/int columns, capacity `capacity` rows."""

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self.capacity = capacity
        self._cols: dict[str, np.ndarray] = {}

    def __len__(self) -> int:
        return 0 if not self._cols else len(next(iter(self._cols.values())))

    def add(self, **columns: np.ndarray) -> None:
        """Append rows (all columns the same length); the oldest rows beyond capacity go."""
        lengths = {len(v) for v in columns.values()}
        if len(lengths) != 1:
            raise ValueError(
                f"columns have different lengths: { {k: len(v) for k, v in columns.items()} }"
            )
        if self._cols and set(columns) != set(self._cols):
            raise ValueError(f"columns {sorted(columns)} differ from {sorted(self._cols)}")
        for k, v in columns.items():
            old = self._cols.get(k)
            merged = v if old is None else np.concatenate([old, v], axis=0)
            self._cols[k] = merged[-self.capacity :]

    def get(self, name: str) -> np.ndarray:
        return self._cols[name]
