"""Returns, advantages and the statistics on them, for every PPO variant (one copy of each).

Arrays are padded (episode, step) grids as `iclpipe.rl.buffers.EpisodeBatch` holds them: `mask`
(E, T) marks the real steps, `truncated` (E, T) the steps where the horizon cut an episode
that had not ended. Padding contributes nothing and reads back as 0.

- `returns_to_go`: the Monte-Carlo return G_t = sum_{k >= t} gamma^(k - t) x_k of each step.
- `gae`: GAE(lambda) advantages (thesis eq. 2.31-2.32), bootstrapping from V(final obs) only
  where the horizon cut the episode: a time limit is not a terminal state of the MDP, so its
  value is not zero (Pardo et al. 2018, "Time Limits in Reinforcement Learning").
- `normalize`: per-batch zero mean and unit std of the advantages PPO steps on.
- `explained_variance`: how much of the targets' variance a value net's predictions explain.
"""

from __future__ import annotations

import numpy as np
import torch


def returns_to_go(per_step: np.ndarray, mask: np.ndarray, gamma: float) -> np.ndarray:
    """Discounted sum from each step to its episode's end, G_t, shape (E, T) (0 on padding)."""
    x = np.where(mask, per_step, 0.0).astype(np.float64)
    out = np.zeros_like(x)
    acc = np.zeros(x.shape[0])
    for t in range(x.shape[1] - 1, -1, -1):
        acc = x[:, t] + gamma * acc
        out[:, t] = acc
    return np.where(mask, out, 0.0)


def gae(
    per_step: np.ndarray,
    v: np.ndarray,
    v_final: np.ndarray,
    mask: np.ndarray,
    truncated: np.ndarray,
    gamma: float,
    lam: float,
) -> np.ndarray:
    """GAE(lambda) advantages (E, T) of a per-step signal given V (E, T) on every step and
    V (E,) on each episode's final obs; an episode cut by the horizon bootstraps from
    V(final obs), one that ended from 0. lam = 1 gives G_t - V(s_t), lam = 0 the TD error."""
    e, t_max = mask.shape
    adv = np.zeros((e, t_max))
    last = np.zeros(e)
    for t in range(t_max - 1, -1, -1):
        live = mask[:, t]
        ends_here = live & ((t == t_max - 1) | ~mask[:, min(t + 1, t_max - 1)])
        v_next = np.where(
            ends_here, np.where(truncated[:, t], v_final, 0.0), v[:, min(t + 1, t_max - 1)]
        )
        delta = per_step[:, t] + gamma * v_next - v[:, t]
        last = np.where(live, delta + gamma * lam * np.where(ends_here, 0.0, last), 0.0)
        adv[:, t] = last
    return adv


def normalize(x: torch.Tensor) -> torch.Tensor:
    """(x - mean) / (std + 1e-8); a single value is only centred (its std is undefined)."""
    return (x - x.mean()) / (x.std() + 1e-8) if len(x) > 1 else x - x.mean()


def explained_variance(pred: np.ndarray, target: np.ndarray) -> float:
    """1 - Var(target - pred) / Var(target): 1 for a perfect value net, 0 for one no better than
    the targets' mean, negative for a worse one. Constant targets leave nothing to explain:
    0 (a finite value, so that histories compare equal and stay valid JSON)."""
    var = float(np.var(target))
    return 0.0 if var == 0.0 else 1.0 - float(np.var(target - pred)) / var
