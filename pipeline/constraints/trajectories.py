"""Trajectories of constraint inputs as one padded tensor, for batched constraint losses.

Constraint adjustment evaluates the network on every step of 50 mixture trajectories and 50
expert trajectories, 400 times per ICL iteration; one (N, T, dim) tensor with a length per
trajectory makes that a single forward pass instead of a Python loop over trajectories.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch

if TYPE_CHECKING:
    from iclpipe.rl.buffers import EpisodeBatch


@dataclass(frozen=True)
class PaddedTrajectories:
    """N trajectories of constraint inputs.

    inputs: (N, T, dim) float32, row t of trajectory i is its step-t input for t < lengths[i],
        zero padding after.
    lengths: (N,) int64, each >= 1.
    """

    inputs: torch.Tensor
    lengths: torch.Tensor

    def __post_init__(self) -> None:
        if self.inputs.ndim != 3:
            raise ValueError(f"inputs must be (N, T, dim), got shape {tuple(self.inputs.shape)}")
        if self.lengths.shape != (self.inputs.shape[0],):
            raise ValueError(
                f"lengths shape {tuple(self.lengths.shape)} does not match "
                f"{self.inputs.shape[0]} trajectories"
            )
        if self.lengths.numel() and (
            int(self.lengths.min()) < 1 or int(self.lengths.max()) > self.inputs.shape[1]
        ):
            raise ValueError(
                f"lengths must lie in [1, {self.inputs.shape[1]}], got "
                f"{self.lengths.min().item()}..{self.lengths.max().item()}"
            )

    @classmethod
    def from_arrays(cls, trajectories: Sequence[np.ndarray]) -> PaddedTrajectories:
        """Pad a list of (T_i, dim) arrays (or (T_i,) for dim 1)."""
        if len(trajectories) == 0:
            raise ValueError("need at least one trajectory")
        mats = [np.asarray(t, dtype=np.float32) for t in trajectories]
        mats = [m[:, None] if m.ndim == 1 else m for m in mats]
        widths = {m.shape[1] for m in mats}
        if len(widths) != 1:
            raise ValueError(f"trajectories have different widths {sorted(widths)}")
        lengths = np.array([len(m) for m in mats], dtype=np.int64)
        out = np.zeros((len(mats), int(lengths.max()), widths.pop()), dtype=np.float32)
        for i, m in enumerate(mats):
            out[i, : len(m)] = m
        return cls(torch.from_numpy(out), torch.from_numpy(lengths))

    def __len__(self) -> int:
        return int(self.inputs.shape[0])

    @property
    def dim(self) -> int:
        return int(self.inputs.shape[2])

    def mask(self) -> torch.Tensor:
        """(N, T) bool, True on real steps."""
        return torch.arange(self.inputs.shape[1])[None, :] < self.lengths[:, None]

    def discount_weights(self, gamma: float) -> torch.Tensor:
        """(N, T) float32: gamma^t on real steps, 0 on padding."""
        t = torch.arange(self.inputs.shape[1], dtype=torch.float64)
        return (gamma**t)[None, :].to(torch.float32) * self.mask()

    def select(self, index: torch.Tensor | np.ndarray | Sequence[int]) -> PaddedTrajectories:
        idx = torch.as_tensor(np.asarray(index, dtype=np.int64))
        lengths = self.lengths[idx]
        horizon = int(lengths.max()) if lengths.numel() else 1
        return PaddedTrajectories(self.inputs[idx, :horizon], lengths)

    def points(self) -> np.ndarray:
        """All real steps stacked, (sum lengths, dim) float64 (for NAD and the flow)."""
        return self.inputs[self.mask()].double().numpy()

    def to_arrays(self) -> list[np.ndarray]:
        return [self.inputs[i, : int(n)].double().numpy() for i, n in enumerate(self.lengths)]

    @staticmethod
    def concat(parts: Sequence[PaddedTrajectories]) -> PaddedTrajectories:
        if not parts:
            raise ValueError("need at least one part")
        horizon = max(p.inputs.shape[1] for p in parts)
        padded = [
            torch.nn.functional.pad(p.inputs, (0, 0, 0, horizon - p.inputs.shape[1])) for p in parts
        ]
        return PaddedTrajectories(torch.cat(padded), torch.cat([p.lengths for p in parts]))


def batch_inputs(batch: EpisodeBatch, columns: list[int]) -> PaddedTrajectories:
    """Constraint inputs (E, T, k) of an episode batch: obs then action columns."""
    e, t = batch.mask.shape
    acts = batch.actions.reshape(e, t, -1).astype(np.float64)
    rows = np.concatenate([batch.obs.reshape(e, t, -1).astype(np.float64), acts], axis=2)
    inputs = np.where(batch.mask[:, :, None], rows[:, :, columns], 0.0).astype(np.float32)
    return PaddedTrajectories(
        torch.from_numpy(inputs), torch.as_tensor(batch.lengths, dtype=torch.int64)
    )


def step_costs(
    constraint: Callable[[torch.Tensor], torch.Tensor], batch: PaddedTrajectories
) -> torch.Tensor:
    """c(x) at every step, (N, T); padding steps are evaluated but masked by the caller."""
    n, horizon, dim = batch.inputs.shape
    return constraint(batch.inputs.reshape(n * horizon, dim)).reshape(n, horizon)


def discounted_costs(
    constraint: Callable[[torch.Tensor], torch.Tensor],
    batch: PaddedTrajectories,
    gamma: float,
    points: torch.Tensor | None = None,
) -> torch.Tensor:
    """Jc(tau_i) = sum_t gamma^t c(x_it) per trajectory, (N,), differentiable in c; with
    `points` ((N, T) weights), only sum_t points_it gamma^t c(x_it)."""
    weights = batch.discount_weights(gamma)
    if points is not None:
        weights = weights * points
    return (step_costs(constraint, batch) * weights).sum(dim=1)


def mixture_costs(
    constraint: Callable[[torch.Tensor], torch.Tensor],
    batch: PaddedTrajectories,
    gamma: float,
    points: torch.Tensor | None = None,
    cap: float | None = None,
) -> torch.Tensor:
    """The mixture's Jc as ICL's adjustment raises it: the value is each trajectory's whole
    discounted cost (clamped at `cap`); the gradient flows only through `points` ((N, T)
    weights; None: every step), and not at all once a trajectory's cost exceeds `cap`."""
    weighted = step_costs(constraint, batch) * batch.discount_weights(gamma)
    jc = weighted.sum(dim=1)
    if points is not None:
        some = (weighted * points).sum(dim=1)
        jc = some + (jc - some).detach()
    if cap is not None:
        jc = torch.clamp(jc, max=cap)
    return jc
