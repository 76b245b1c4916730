"""Policy and value networks for PPO (torch MLPs), their rollout interface and safetensors I/O.

- `CategoricalPolicy` (discrete actions) and `GaussianPolicy` (continuous, state-independent
  log std) share `dist(obs)`, `log_prob(obs, actions)`, `entropy(obs)` and
  `act_fn(generator, deterministic=False, clip=False)`, which returns the NumPy rollout callable
  `(obs (n, d), t (n,)) -> actions` that `iclpipe.rl.buffers.collect_episodes` expects.
  Sampling draws from the given `torch.Generator` only, so a seeded generator gives the same
  actions on every run.
- Observations are scaled by a fixed affine map from the env's observation space (finite
  bounds -> [-1, 1], infinite bounds unchanged); the map is part of the saved weights.
- `save_policy(path, policy)` / `load_policy(path)`: safetensors, with the architecture in the
  file's metadata (no pickle).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import nn

_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)
_HALF_LOG_2PI_E = 0.5 + _HALF_LOG_2PI


def mlp(sizes: Sequence[int], activation: str) -> nn.Sequential:
    """Linear layers of the given sizes with `activation` ("relu" or "tanh") between them."""
    act: type[nn.Module] = {"relu": nn.ReLU, "tanh": nn.Tanh}[activation]
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(act())
    return nn.Sequential(*layers)


def obs_scaling(space: gym.Space) -> tuple[np.ndarray, np.ndarray]:
    """(shift, scale) so (obs - shift) / scale maps finite bounds onto [-1, 1]."""
    if isinstance(space, gym.spaces.MultiDiscrete):
        n = np.asarray(space.nvec, dtype=np.float64).reshape(-1)
        return (n - 1) / 2.0, np.maximum((n - 1) / 2.0, 1.0)
    if isinstance(space, gym.spaces.Box):
        low = np.asarray(space.low, dtype=np.float64).reshape(-1)
        high = np.asarray(space.high, dtype=np.float64).reshape(-1)
        finite = np.isfinite(low) & np.isfinite(high) & (high - low < 1e6)
        lo, hi = np.where(finite, low, 0.0), np.where(finite, high, 0.0)
        shift = (hi + lo) / 2.0
        scale = np.where(finite, np.maximum((hi - lo) / 2.0, 1e-8), 1.0)
        return shift, scale
    raise ValueError(f"unsupported observation space {space}")


class RunningMoments:
    """Mean and variance of every row seen so far, merged batch by batch (Chan et al.'s
    parallel form of Welford's update), for running observation normalisation."""

    def __init__(self, dim: int) -> None:
        self.count = 0
        self.mean = np.zeros(dim)
        self.m2 = np.zeros(dim)

    def update(self, rows: np.ndarray) -> None:
        x = np.asarray(rows, dtype=np.float64).reshape(-1, len(self.mean))
        n = len(x)
        if n == 0:
            return
        mean, m2 = x.mean(axis=0), ((x - x.mean(axis=0)) ** 2).sum(axis=0)
        total = self.count + n
        delta = mean - self.mean
        self.mean = self.mean + delta * (n / total)
        self.m2 = self.m2 + m2 + delta**2 * (self.count * n / total)
        self.count = total

    @property
    def std(self) -> np.ndarray:
        """Population standard deviation, at least 1e-8 (a constant input stays finite)."""
        var = self.m2 / max(self.count, 1)
        return np.maximum(np.sqrt(var), 1e-8)


class ObsNet(nn.Module):
    """A network on scaled observations: holds the affine map (obs - shift) / scale (identity
    when not given) and the MLP's shape; subclasses add `net`."""

    kind = "base"
    obs_shift: torch.Tensor
    obs_scale: torch.Tensor

    def __init__(
        self,
        obs_dim: int,
        hidden: Sequence[int],
        activation: str,
        shift: np.ndarray | None = None,
        scale: np.ndarray | None = None,
    ) -> None:
        super().__init__()
        self.obs_dim = obs_dim
        self.hidden = tuple(int(h) for h in hidden)
        self.activation = activation
        shift = np.zeros(obs_dim) if shift is None else shift
        scale = np.ones(obs_dim) if scale is None else scale
        self.register_buffer("obs_shift", torch.as_tensor(shift, dtype=torch.float32))
        self.register_buffer("obs_scale", torch.as_tensor(scale, dtype=torch.float32))

    def set_obs_scaling(self, shift: np.ndarray, scale: np.ndarray) -> None:
        """Replace the input map (running observation normalisation)."""
        with torch.no_grad():
            self.obs_shift.copy_(torch.as_tensor(shift, dtype=torch.float32))
            self.obs_scale.copy_(torch.as_tensor(scale, dtype=torch.float32))

    def prep(self, obs: np.ndarray | torch.Tensor) -> torch.Tensor:
        if torch.is_tensor(obs):
            o = obs.to(torch.float32).reshape(-1, self.obs_dim)
        else:
            o = torch.from_numpy(np.asarray(obs, dtype=np.float32).reshape(-1, self.obs_dim))
        return (o - self.obs_shift) / self.obs_scale

    def config(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "obs_dim": self.obs_dim,
            "hidden": list(self.hidden),
            "activation": self.activation,
        }


class CategoricalPolicy(ObsNet):
    """pi(a|s) = softmax(MLP(s)) over `num_actions` actions."""

    kind = "categorical"

    def __init__(
        self,
        obs_dim: int,
        num_actions: int,
        hidden: Sequence[int] = (64, 64),
        activation: str = "relu",
        shift: np.ndarray | None = None,
        scale: np.ndarray | None = None,
    ) -> None:
        super().__init__(obs_dim, hidden, activation, shift, scale)
        self.num_actions = num_actions
        self.net = mlp([obs_dim, *self.hidden, num_actions], activation)

    def config(self) -> dict[str, Any]:
        return {**super().config(), "num_actions": self.num_actions}

    def dist(self, obs: np.ndarray | torch.Tensor) -> torch.distributions.Categorical:
        return torch.distributions.Categorical(logits=self.net(self.prep(obs)))

    def logits(self, obs: Any) -> torch.Tensor:
        return self.net(self.prep(obs))

    def log_prob(self, obs: Any, actions: Any) -> torch.Tensor:
        return self.log_prob_entropy(obs, actions)[0]

    def entropy(self, obs: Any) -> torch.Tensor:
        logp = torch.log_softmax(self.logits(obs), dim=1)
        return -(logp.exp() * logp).sum(dim=1)

    def log_prob_entropy(self, obs: Any, actions: Any) -> tuple[torch.Tensor, torch.Tensor]:
        """(log pi(a|s), entropy of pi(.|s)) from one forward pass, without the
        torch.distributions objects (their argument checks dominate small PPO minibatches)."""
        a = actions if torch.is_tensor(actions) else torch.from_numpy(np.asarray(actions))
        a = a.to(torch.int64).reshape(-1, 1)
        logp_all = torch.log_softmax(self.logits(obs), dim=1)
        entropy = -(logp_all.exp() * logp_all).sum(dim=1)
        return logp_all.gather(1, a).reshape(-1), entropy

    def act_fn(
        self, generator: torch.Generator, deterministic: bool = False, clip: bool = False
    ) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
        def act(obs: np.ndarray, t: np.ndarray) -> np.ndarray:
            with torch.no_grad():
                logits = self.net(self.prep(obs))
                if deterministic:
                    return logits.argmax(dim=1).numpy()
                probs = torch.softmax(logits, dim=1)
                return torch.multinomial(probs, 1, generator=generator).reshape(-1).numpy()

        return act


class GaussianPolicy(ObsNet):
    """pi(a|s) = N(MLP(s), diag(exp(log_std))^2), log_std a learned state-independent vector."""

    kind = "gaussian"
    action_low: torch.Tensor
    action_high: torch.Tensor

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        hidden: Sequence[int] = (64, 64),
        activation: str = "tanh",
        shift: np.ndarray | None = None,
        scale: np.ndarray | None = None,
        init_log_std: float = -0.5,
        action_low: np.ndarray | None = None,
        action_high: np.ndarray | None = None,
    ) -> None:
        super().__init__(obs_dim, hidden, activation, shift, scale)
        self.act_dim = act_dim
        self.net = mlp([obs_dim, *self.hidden, act_dim], activation)
        self.log_std = nn.Parameter(torch.full((act_dim,), float(init_log_std)))
        low = np.full(act_dim, -np.inf) if action_low is None else action_low
        high = np.full(act_dim, np.inf) if action_high is None else action_high
        self.register_buffer("action_low", torch.as_tensor(low, dtype=torch.float32))
        self.register_buffer("action_high", torch.as_tensor(high, dtype=torch.float32))

    def config(self) -> dict[str, Any]:
        return {**super().config(), "act_dim": self.act_dim}

    def dist(self, obs: Any) -> torch.distributions.Normal:
        return torch.distributions.Normal(self.net(self.prep(obs)), torch.exp(self.log_std))

    def log_prob(self, obs: Any, actions: Any) -> torch.Tensor:
        return self.log_prob_entropy(obs, actions)[0]

    def entropy(self, obs: Any) -> torch.Tensor:
        n = self.prep(obs).shape[0]
        return (_HALF_LOG_2PI_E + self.log_std).sum().expand(n)

    def log_prob_entropy(self, obs: Any, actions: Any) -> tuple[torch.Tensor, torch.Tensor]:
        """(log pi(a|s), entropy) from one forward pass, written out (no torch.distributions)."""
        a = actions if torch.is_tensor(actions) else torch.from_numpy(np.asarray(actions))
        a = a.to(torch.float32).reshape(-1, self.act_dim)
        mean = self.net(self.prep(obs))
        z = (a - mean) * torch.exp(-self.log_std)
        logp = (-0.5 * z * z - self.log_std - _HALF_LOG_2PI).sum(dim=1)
        entropy = (_HALF_LOG_2PI_E + self.log_std).sum().expand(len(logp))
        return logp, entropy

    def act_fn(
        self, generator: torch.Generator, deterministic: bool = False, clip: bool = False
    ) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
        """Unclipped samples by default (PPO's log-probs need them; MuJoCo clamps controls);
        clip=True clips to the action bounds, for data that should hold executed actions."""

        def act(obs: np.ndarray, t: np.ndarray) -> np.ndarray:
            with torch.no_grad():
                mean = self.net(self.prep(obs))
                a = mean
                if not deterministic:
                    noise = torch.randn(mean.shape, generator=generator)
                    a = mean + torch.exp(self.log_std) * noise
                if clip:
                    a = torch.maximum(torch.minimum(a, self.action_high), self.action_low)
                return a.numpy().astype(np.float64)

        return act


class TabularPolicy(nn.Module):
    """A time-dependent tabular policy pi_t(a | s) (the exact LP's solution on a gridworld),
    with the same rollout interface as the networks. obs -> state index is row * cols + col
    (the gridworld layout); steps past the table's horizon use its last slice."""

    kind = "tabular"
    table: torch.Tensor

    def __init__(self, table: np.ndarray | torch.Tensor, cols: int = 7) -> None:
        super().__init__()
        t = torch.as_tensor(np.asarray(table, dtype=np.float64))
        if t.ndim != 3:
            raise ValueError(f"table must be (H, S, A), got shape {tuple(t.shape)}")
        self.register_buffer("table", t)
        self.cols = cols
        self.obs_dim = 2
        self.num_actions = int(t.shape[2])

    def config(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "horizon": int(self.table.shape[0]),
            "states": int(self.table.shape[1]),
            "num_actions": self.num_actions,
            "cols": self.cols,
        }

    def probs(self, obs: np.ndarray, t: np.ndarray) -> torch.Tensor:
        o = np.asarray(obs).reshape(len(obs), -1).astype(np.int64)
        s = torch.as_tensor(o[:, 0] * self.cols + o[:, 1])
        tt = torch.as_tensor(np.minimum(np.asarray(t, dtype=np.int64), self.table.shape[0] - 1))
        return self.table[tt, s]

    def act_fn(
        self, generator: torch.Generator, deterministic: bool = False, clip: bool = False
    ) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
        def act(obs: np.ndarray, t: np.ndarray) -> np.ndarray:
            p = self.probs(obs, t)
            if deterministic:
                return p.argmax(dim=1).numpy()
            return torch.multinomial(p, 1, generator=generator).reshape(-1).numpy()

        return act


Policy = CategoricalPolicy | GaussianPolicy
RolloutPolicy = CategoricalPolicy | GaussianPolicy | TabularPolicy
"""Anything with act_fn: PPO's networks or the exact LP's table (ICL's gridworld agents)."""


class ValueNet(ObsNet):
    """V(s): MLP obs -> hidden -> 1."""

    kind = "value"

    def __init__(
        self,
        obs_dim: int,
        hidden: Sequence[int] = (64, 64),
        activation: str = "relu",
        shift: np.ndarray | None = None,
        scale: np.ndarray | None = None,
    ) -> None:
        super().__init__(obs_dim, hidden, activation, shift, scale)
        self.net = mlp([obs_dim, *self.hidden, 1], activation)

    def forward(self, obs: Any) -> torch.Tensor:
        return self.net(self.prep(obs)).reshape(-1)


def save_policy(path: Path, policy: RolloutPolicy, metadata: dict[str, Any] | None = None) -> None:
    """Write the policy's weights and architecture to a safetensors file."""
    from safetensors.torch import save_file

    meta = {"config": json.dumps(policy.config()), "extra": json.dumps(metadata or {})}
    tensors = {k: v.detach().clone().contiguous() for k, v in policy.state_dict().items()}
    save_file(tensors, str(path), metadata=meta)


def load_policy(path: Path) -> tuple[RolloutPolicy, dict[str, Any]]:
    """Read a policy written by save_policy; returns (policy, the metadata dict saved with it)."""
    from safetensors import safe_open
    from safetensors.torch import load_file

    with safe_open(str(path), framework="pt") as f:
        meta = f.metadata() or {}
    if "config" not in meta:
        raise ValueError(f"{path} has no policy config in its metadata")
    cfg = json.loads(meta["config"])
    tensors = load_file(str(path))
    policy: RolloutPolicy
    if cfg["kind"] == "categorical":
        policy = CategoricalPolicy(
            cfg["obs_dim"], cfg["num_actions"], cfg["hidden"], cfg["activation"]
        )
    elif cfg["kind"] == "gaussian":
        policy = GaussianPolicy(cfg["obs_dim"], cfg["act_dim"], cfg["hidden"], cfg["activation"])
    elif cfg["kind"] == "tabular":
        policy = TabularPolicy(
            np.zeros((cfg["horizon"], cfg["states"], cfg["num_actions"])), cfg["cols"]
        )
    else:
        raise ValueError(f"{path}: unknown policy kind {cfg['kind']!r}")
    policy.load_state_dict(tensors)
    return policy, json.loads(meta.get("extra", "{}"))
