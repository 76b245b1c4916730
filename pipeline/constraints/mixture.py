"""The policy mixture of ICL constraint adjustment (thesis 4.1.3, Algorithm 3).

A flow trained on the expert's constraint inputs scores every (s, a) point by its NLL; a
point is "dissimilar" when its NLL exceeds the expert's mean NLL + 1 std (eq. 4.12-4.14). A
trajectory's dissimilarity w(tau) is its fraction of dissimilar points; a saved policy's
weight is the mean w over fresh trajectories of it (plus an optional offset: the IPCL code
added 1e-3 so no policy drops out). Mixture data: each trajectory comes from one saved
policy drawn with probability proportional to its weight, and is itself weighted by its own
w(tau), normalized over the sample to sum 1.

Variants (Appendix A.1): "flow" is the above; "uniform" keeps every saved policy but weighs
policies and trajectories uniformly; "none" uses only the latest policy, uniformly weighted.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Generic, Literal, TypeVar

import numpy as np
import torch

from iclpipe.constraints.density import Density
from iclpipe.constraints.trajectories import PaddedTrajectories

Weighting = Literal["flow", "uniform", "none"]
WEIGHTINGS: tuple[str, ...] = ("flow", "uniform", "none")

P = TypeVar("P")
Rollout = Callable[[P, int, np.random.Generator], PaddedTrajectories]
"""rollout(policy, count, rng): `count` fresh trajectories of the policy's constraint inputs."""


def nll_threshold(expert_nll: np.ndarray) -> float:
    """mu_E + sigma_E of the expert NLLs (population std, eq. 4.13)."""
    values = np.asarray(expert_nll, dtype=np.float64)
    if values.size == 0:
        raise ValueError("no expert NLL values")
    return float(values.mean() + values.std())


def high_nll_fractions(nll: np.ndarray, lengths: np.ndarray, threshold: float) -> np.ndarray:
    """Per trajectory, the fraction of its points with NLL > threshold (w(tau)).

    `nll` holds all points of all trajectories stacked in order, `lengths` their lengths.
    """
    lengths = np.asarray(lengths, dtype=np.int64)
    nll = np.asarray(nll, dtype=np.float64)
    if int(lengths.sum()) != nll.size or np.any(lengths < 1):
        raise ValueError(f"{nll.size} NLL values for lengths summing to {int(lengths.sum())}")
    traj_id = np.repeat(np.arange(len(lengths)), lengths)
    counts = np.bincount(
        traj_id, weights=(nll > threshold).astype(np.float64), minlength=len(lengths)
    )
    return counts / lengths


def normalized(weights: np.ndarray) -> np.ndarray:
    """weights / sum; all-zero weights become uniform (nothing looks unlike the expert, so no
    trajectory is preferred, and the mixture term stays defined instead of 0/0)."""
    w = np.asarray(weights, dtype=np.float64)
    total = float(w.sum())
    if total <= 0.0:
        return np.full(w.shape, 1.0 / w.size)
    return w / total


@dataclass(frozen=True)
class MixtureSample:
    """Trajectories drawn from the mixture, with their weights in the adjustment loss.

    weights: (N,) float32, summing to 1. policy_index: (N,) which saved policy made each.
    """

    trajectories: PaddedTrajectories
    weights: torch.Tensor
    policy_index: np.ndarray


class PolicyMixture(Generic[P]):
    """Saved policies with their flow-based dissimilarity weights."""

    def __init__(
        self,
        flow: Density,
        expert_points: np.ndarray,
        *,
        weighting: Weighting = "flow",
        offset: float = 0.0,
    ) -> None:
        if weighting not in WEIGHTINGS:
            raise ValueError(f"weighting must be one of {WEIGHTINGS}, not {weighting!r}")
        if offset < 0:
            raise ValueError(f"offset must be >= 0, got {offset}")
        self.flow = flow
        self.threshold = nll_threshold(flow.nll(expert_points))
        self.weighting = weighting
        self.offset = offset
        self.policies: list[P] = []
        self.policy_weights: list[float] = []

    def dissimilarity(self, batch: PaddedTrajectories) -> np.ndarray:
        """w(tau) for each trajectory of the batch."""
        return high_nll_fractions(
            self.flow.nll(batch.points()), batch.lengths.numpy(), self.threshold
        )

    def novel_points(self, batch: PaddedTrajectories) -> torch.Tensor:
        """(N, T) float32: 1 on the real steps whose NLL exceeds the threshold (points unlike
        the expert's), 0 elsewhere and on padding."""
        mask = batch.mask()
        out = torch.zeros(mask.shape, dtype=torch.float32)
        out[mask] = torch.from_numpy(
            (self.flow.nll(batch.points()) > self.threshold).astype(np.float32)
        )
        return out

    def add(self, policy: P, fresh: PaddedTrajectories) -> float:
        """Save a policy; its weight is the mean dissimilarity of `fresh` trajectories of it."""
        weight = float(self.dissimilarity(fresh).mean()) + self.offset
        self.policies.append(policy)
        self.policy_weights.append(weight)
        return weight

    def selection_probabilities(self) -> np.ndarray:
        """Probability of drawing each saved policy for one mixture trajectory."""
        n = len(self.policies)
        if n == 0:
            raise ValueError("the mixture has no policies yet")
        if self.weighting == "flow":
            return normalized(np.asarray(self.policy_weights))
        if self.weighting == "uniform":
            return np.full(n, 1.0 / n)
        probs = np.zeros(n)
        probs[-1] = 1.0
        return probs

    def sample(self, count: int, rollout: Rollout[P], rng: np.random.Generator) -> MixtureSample:
        """Draw `count` trajectories: policy per trajectory ~ selection probabilities, then
        each saved policy rolls out all of its draws in one batch."""
        if count < 1:
            raise ValueError(f"count must be >= 1, got {count}")
        probs = self.selection_probabilities()
        draws = rng.choice(len(probs), size=count, p=probs)
        per_policy = np.bincount(draws, minlength=len(probs))
        parts, index = [], []
        for k, n_k in enumerate(per_policy):
            if n_k == 0:
                continue
            part = rollout(self.policies[k], int(n_k), rng)
            if len(part) != n_k:
                raise ValueError(f"rollout returned {len(part)} trajectories, asked for {n_k}")
            parts.append(part)
            index.append(np.full(int(n_k), k))
        trajectories = PaddedTrajectories.concat(parts)
        if self.weighting == "flow":
            weights = normalized(self.dissimilarity(trajectories))
        else:
            weights = np.full(len(trajectories), 1.0 / len(trajectories))
        return MixtureSample(
            trajectories, torch.from_numpy(weights.astype(np.float32)), np.concatenate(index)
        )
