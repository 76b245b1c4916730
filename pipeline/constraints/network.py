"""The learned constraint: an MLP from constraint inputs to a cost in [0, 1].

Architecture as in the thesis (section 4.3.5, Table B.1): inputs -> 64 -> 64 -> 1, ReLU
hidden activations, sigmoid output, so a cost reads as "how unsafe" (0 safe, 1 unsafe).
Inputs are normalized by a fixed affine map x' = (x - shift) / scale that is part of the
module's buffers, so the normalization travels with the weights in the safetensors file and
a loaded constraint takes raw inputs. Weights are saved with safetensors (no pickle), with
the architecture and feature names in the file's string metadata.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load_file, save_file
from torch import nn

from iclpipe.errors import IclpipeError

FORMAT = "iclpipe.constraint"
FORMAT_VERSION = 1


def init_linear_(module: nn.Module, generator: torch.Generator | None) -> None:
    """PyTorch's default Linear init, U(-1/sqrt(fan_in), 1/sqrt(fan_in)) for weight and bias,
    drawn from `generator` so a seed fixes the initial network without global RNG state."""
    for layer in module.modules():
        if isinstance(layer, nn.Linear):
            bound = 1.0 / math.sqrt(layer.in_features)
            with torch.no_grad():
                nn.init.uniform_(layer.weight, -bound, bound, generator=generator)
                if layer.bias is not None:
                    nn.init.uniform_(layer.bias, -bound, bound, generator=generator)


class ConstraintNet(nn.Module):
    """c_phi(x) = sigmoid(MLP((x - shift) / scale)), x of shape (..., in_dim) -> (...)."""

    input_shift: torch.Tensor
    input_scale: torch.Tensor

    def __init__(
        self,
        in_dim: int,
        hidden: Sequence[int] = (64, 64),
        *,
        shift: Sequence[float] | np.ndarray | None = None,
        scale: Sequence[float] | np.ndarray | None = None,
        feature_names: Sequence[str] | None = None,
        generator: torch.Generator | None = None,
    ) -> None:
        super().__init__()
        if in_dim < 1:
            raise ValueError(f"in_dim must be >= 1, got {in_dim}")
        if any(h < 1 for h in hidden):
            raise ValueError(f"hidden sizes must be >= 1, got {list(hidden)}")
        self.in_dim = in_dim
        self.hidden = tuple(int(h) for h in hidden)
        names = (
            tuple(feature_names)
            if feature_names is not None
            else tuple(f"x{i}" for i in range(in_dim))
        )
        if len(names) != in_dim:
            raise ValueError(f"{len(names)} feature names for in_dim {in_dim}: {list(names)}")
        self.feature_names = names
        shift_t = (
            torch.zeros(in_dim)
            if shift is None
            else torch.as_tensor(np.asarray(shift, dtype=np.float32))
        )
        scale_t = (
            torch.ones(in_dim)
            if scale is None
            else torch.as_tensor(np.asarray(scale, dtype=np.float32))
        )
        if shift_t.shape != (in_dim,) or scale_t.shape != (in_dim,):
            raise ValueError(
                f"shift/scale must have shape ({in_dim},), got "
                f"{tuple(shift_t.shape)} and {tuple(scale_t.shape)}"
            )
        if not torch.all(scale_t > 0):
            raise ValueError(f"input scale must be positive, got {scale_t.tolist()}")
        self.register_buffer("input_shift", shift_t.clone())
        self.register_buffer("input_scale", scale_t.clone())
        sizes = [in_dim, *self.hidden, 1]
        layers: list[nn.Module] = []
        for k in range(len(sizes) - 1):
            layers.append(nn.Linear(sizes[k], sizes[k + 1]))
            if k < len(sizes) - 2:
                layers.append(nn.ReLU())
        self.mlp = nn.Sequential(*layers)
        self.reset_parameters(generator)

    @classmethod
    def for_bounds(
        cls, low: Sequence[float] | np.ndarray, high: Sequence[float] | np.ndarray, **kwargs: object
    ) -> ConstraintNet:
        """A net whose inputs in [low, high] map to [-1, 1] (constant columns map to 0)."""
        lo, hi = np.asarray(low, dtype=np.float64), np.asarray(high, dtype=np.float64)
        half = (hi - lo) / 2.0
        scale = np.where(half > 0, half, 1.0)
        return cls(len(lo), shift=(lo + hi) / 2.0, scale=scale, **kwargs)  # type: ignore[arg-type]

    def reset_parameters(self, generator: torch.Generator | None = None) -> None:
        init_linear_(self.mlp, generator)

    def start_at(self, value: float) -> None:
        """Shift the output layer's bias by logit(value): a freshly initialised net, whose
        pre-sigmoid output is near 0 everywhere, then starts near `value` instead of 0.5."""
        if not 0.0 < value < 1.0:
            raise ValueError(f"initial constraint value must lie in (0, 1), got {value}")
        last = [m for m in self.mlp.modules() if isinstance(m, nn.Linear)][-1]
        assert last.bias is not None
        with torch.no_grad():
            last.bias.add_(math.log(value / (1.0 - value)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        z = (x - self.input_shift) / self.input_scale
        return torch.sigmoid(self.mlp(z)).squeeze(-1)

    def numpy_fn(self) -> Callable[[np.ndarray], np.ndarray]:
        """The constraint as a numpy function (n, in_dim) -> (n,) float64, for the metrics."""

        def fn(x: np.ndarray) -> np.ndarray:
            arr = np.asarray(x, dtype=np.float32)
            if arr.ndim == 1:
                arr = arr[:, None]
            with torch.no_grad():
                return self(torch.from_numpy(np.ascontiguousarray(arr))).double().numpy()

        return fn

    def metadata(self) -> dict[str, str]:
        return {
            "format": FORMAT,
            "format_version": str(FORMAT_VERSION),
            "in_dim": str(self.in_dim),
            "hidden": json.dumps(list(self.hidden)),
            "feature_names": json.dumps(list(self.feature_names)),
        }


def save_constraint(
    net: ConstraintNet, path: Path, extra_metadata: dict[str, str] | None = None
) -> None:
    """Write the net (weights + input normalization + architecture) as one safetensors file."""
    meta = net.metadata()
    for key, value in (extra_metadata or {}).items():
        if key in meta:
            raise ValueError(f"metadata key {key!r} is reserved")
        meta[key] = value
    tensors = {k: v.detach().contiguous().cpu() for k, v in net.state_dict().items()}
    save_file(tensors, str(path), metadata=meta)


def read_metadata(path: Path) -> dict[str, str]:
    """The string metadata of a safetensors file (no tensors loaded)."""
    from safetensors import safe_open

    with safe_open(str(path), framework="pt") as handle:
        return dict(handle.metadata() or {})


def load_constraint(path: Path) -> ConstraintNet:
    """Load a net written by `save_constraint`; raw inputs in, costs out."""
    if not Path(path).is_file():
        raise IclpipeError(
            f"constraint file {path} does not exist",
            "pass the constraint.safetensors of a finished run",
        )
    meta = read_metadata(path)
    if meta.get("format") != FORMAT:
        raise IclpipeError(
            f"{path} is not an iclpipe constraint (format {meta.get('format')!r})",
            "pass a constraint.safetensors written by iclpipe learn",
        )
    if int(meta.get("format_version", "0")) > FORMAT_VERSION:
        raise IclpipeError(
            f"{path} has constraint format version {meta['format_version']}, newer than "
            f"{FORMAT_VERSION}",
            "upgrade iclpipe to read it",
        )
    net = ConstraintNet(
        int(meta["in_dim"]),
        json.loads(meta["hidden"]),
        feature_names=json.loads(meta["feature_names"]),
    )
    state = load_file(str(path))
    missing, unexpected = net.load_state_dict(state, strict=False)
    if missing or unexpected:
        raise IclpipeError(
            f"{path}: tensors missing {missing}, unexpected {unexpected}",
            "the file is damaged or from another tool; relearn the constraint",
        )
    return net
