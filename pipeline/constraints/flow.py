"""A small RealNVP normalizing flow over the expert's constraint inputs (thesis 4.1.3).

ICL weighs policies and trajectories by the fraction of their (s, a) points whose flow NLL
exceeds the expert's mean NLL + 1 std, so the mixture weights depend on this flow's exact
density shape. It is therefore written here to the structure of the thesis code rather than
taken from a flow library: `n_blocks` (5) blocks of ActNorm + an invertible linear map (Glow's
1x1 convolution, which on a feature vector is a dim x dim matrix) + an affine coupling layer
whose scale net has two tanh hidden layers of 64 and whose translation net has two ReLU
hidden layers of 64. Inputs are min-max scaled to [-1, 1] with the expert's range; trained by
maximum likelihood for 20 epochs, minibatch 64, Adam 5e-4.

Choices the thesis leaves open, made here: ActNorm is initialized from the expert data
(Glow's data-dependent init, on all of it rather than one batch so the result does not
depend on batch order); the last layer of both coupling nets starts at zero so every block
starts as identity; coupling masks alternate between the even and odd input dimensions.
With one input dimension, a coupling layer whose mask hides that dimension conditions on
nothing and learns a constant affine map, so 1-D inputs (MuJoCo x) still work.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
import torch
from torch import nn

from iclpipe.constraints.network import init_linear_
from iclpipe.rl.threads import single_threaded


class ActNorm(nn.Module):
    """y = (x + bias) * exp(log_scale), per dimension; log|det| = sum(log_scale)."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.bias = nn.Parameter(torch.zeros(dim))
        self.log_scale = nn.Parameter(torch.zeros(dim))

    def initialize(self, x: torch.Tensor) -> None:
        """Zero mean, unit variance on x; std floored so constant (e.g. discrete) data stays
        finite."""
        with torch.no_grad():
            self.bias.copy_(-x.mean(dim=0))
            self.log_scale.copy_(-torch.log(x.std(dim=0, correction=0).clamp_min(1e-2)))

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        y = (x + self.bias) * torch.exp(self.log_scale)
        return y, self.log_scale.sum().expand(x.shape[0])

    def inverse(self, y: torch.Tensor) -> torch.Tensor:
        return y * torch.exp(-self.log_scale) - self.bias


class InvertibleLinear(nn.Module):
    """y = x W^T with W initialized to a random rotation; log|det| = log|det W|."""

    def __init__(self, dim: int, generator: torch.Generator | None = None) -> None:
        super().__init__()
        q, _ = torch.linalg.qr(torch.randn(dim, dim, generator=generator, dtype=torch.float64))
        self.weight = nn.Parameter(q.to(torch.float32))

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        logdet = torch.linalg.slogdet(self.weight)[1]
        return x @ self.weight.T, logdet.expand(x.shape[0])

    def inverse(self, y: torch.Tensor) -> torch.Tensor:
        return torch.linalg.solve(self.weight, y.T).T


def _mlp(dim: int, hidden: int, activation: type[nn.Module]) -> nn.Sequential:
    return nn.Sequential(
        nn.Linear(dim, hidden),
        activation(),
        nn.Linear(hidden, hidden),
        activation(),
        nn.Linear(hidden, dim),
    )


class AffineCoupling(nn.Module):
    """Dimensions where mask = 1 pass through and condition the affine map of the others:
    y = x_m + (1 - m) * (x * exp(s(x_m)) + t(x_m)); log|det| = sum over (1 - m) of s."""

    mask: torch.Tensor

    def __init__(self, mask: torch.Tensor, hidden: int = 64) -> None:
        super().__init__()
        dim = int(mask.numel())
        self.register_buffer("mask", mask.to(torch.float32).clone())
        self.scale_net = _mlp(dim, hidden, nn.Tanh)
        self.translate_net = _mlp(dim, hidden, nn.ReLU)
        # A mask of all ones (every other block of a 1-D flow: MuJoCo's x) leaves nothing free:
        # the layer is the identity and its nets get zero gradient, which Adam turns into no
        # update. Skipping them gives the same numbers for less work (benchmarks/flow_speed.py).
        self.identity = bool(mask.all())

    def zero_last_layers(self) -> None:
        for net in (self.scale_net, self.translate_net):
            last = net[-1]
            assert isinstance(last, nn.Linear)
            with torch.no_grad():
                last.weight.zero_()
                last.bias.zero_()

    def _scale_shift(self, x_masked: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        free = 1.0 - self.mask
        return self.scale_net(x_masked) * free, self.translate_net(x_masked) * free

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if self.identity:
            return x, torch.zeros(x.shape[0], dtype=x.dtype, device=x.device)
        x_masked = x * self.mask
        s, t = self._scale_shift(x_masked)
        y = x_masked + (1.0 - self.mask) * (x * torch.exp(s) + t)
        return y, s.sum(dim=-1)

    def inverse(self, y: torch.Tensor) -> torch.Tensor:
        if self.identity:
            return y
        y_masked = y * self.mask
        s, t = self._scale_shift(y_masked)
        return y_masked + (1.0 - self.mask) * ((y - t) * torch.exp(-s))


class RealNVP(nn.Module):
    """x -> z through `n_blocks` x (ActNorm, InvertibleLinear, AffineCoupling); z ~ N(0, I)."""

    def __init__(
        self,
        dim: int,
        n_blocks: int = 5,
        hidden: int = 64,
        generator: torch.Generator | None = None,
    ) -> None:
        super().__init__()
        if dim < 1 or n_blocks < 1:
            raise ValueError(f"need dim >= 1 and n_blocks >= 1, got {dim}, {n_blocks}")
        self.dim = dim
        layers: list[nn.Module] = []
        for k in range(n_blocks):
            mask = ((torch.arange(dim) + k) % 2 == 0).to(torch.float32)
            coupling = AffineCoupling(mask, hidden)
            init_linear_(coupling, generator)
            coupling.zero_last_layers()
            layers += [ActNorm(dim), InvertibleLinear(dim, generator), coupling]
        self.layers = nn.ModuleList(layers)

    def initialize(self, x: torch.Tensor) -> None:
        """Data-dependent ActNorm init, layer by layer on x (the scaled training data)."""
        with torch.no_grad():
            h = x
            for layer in self.layers:
                if isinstance(layer, ActNorm):
                    layer.initialize(h)
                h, _ = layer(h)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """z = f(x) and log|det df/dx| per row."""
        logdet = torch.zeros(x.shape[0], dtype=x.dtype, device=x.device)
        h = x
        for layer in self.layers:
            h, ld = layer(h)
            logdet = logdet + ld
        return h, logdet

    def inverse(self, z: torch.Tensor) -> torch.Tensor:
        h = z
        for layer in reversed(self.layers):
            h = layer.inverse(h)  # type: ignore[operator]
        return h

    def log_prob(self, x: torch.Tensor) -> torch.Tensor:
        z, logdet = self(x)
        base = -0.5 * (z**2).sum(dim=-1) - 0.5 * self.dim * math.log(2.0 * math.pi)
        return base + logdet


class FlowDensity:
    """A trained flow together with the expert min-max scaling of its inputs.

    NLLs are those of the scaled inputs; the scaling's Jacobian is a constant, so it shifts
    every NLL (expert and agent alike) equally and leaves the mean + std threshold test
    unchanged.
    """

    def __init__(
        self, flow: RealNVP, low: np.ndarray, high: np.ndarray, losses: Sequence[float] = ()
    ) -> None:
        self.flow = flow
        self.low = np.asarray(low, dtype=np.float64)
        self.high = np.asarray(high, dtype=np.float64)
        self.losses = tuple(losses)
        """Mean training NLL per epoch."""

    def scale(self, x: np.ndarray) -> torch.Tensor:
        arr = np.asarray(x, dtype=np.float64)
        if arr.ndim == 1:
            arr = arr[:, None]
        if arr.shape[1] != len(self.low):
            raise ValueError(f"flow takes {len(self.low)} inputs, got shape {arr.shape}")
        span = self.high - self.low
        scaled = np.where(
            span > 0, 2.0 * (arr - self.low) / np.where(span > 0, span, 1.0) - 1.0, arr - self.low
        )
        return torch.from_numpy(scaled.astype(np.float32))

    def nll(self, x: np.ndarray, batch_size: int = 65536) -> np.ndarray:
        """-log p(x) per row of x (n, dim), float64."""
        scaled = self.scale(x)
        out = []
        with torch.no_grad():
            for start in range(0, scaled.shape[0], batch_size):
                out.append(-self.flow.log_prob(scaled[start : start + batch_size]))
        if not out:
            return np.zeros(0, dtype=np.float64)
        return torch.cat(out).double().numpy()


def fit_flow(
    points: np.ndarray,
    *,
    epochs: int = 20,
    batch_size: int = 64,
    lr: float = 5e-4,
    n_blocks: int = 5,
    hidden: int = 64,
    seed: int = 0,
    discrete: Sequence[bool] | None = None,
) -> FlowDensity:
    """Train a RealNVP by maximum likelihood on `points` (n, dim): the expert's inputs.

    `discrete` marks integer-valued dimensions (gridworld cells, discrete actions). A density
    on lattice points is degenerate, and a flow fitted to them directly spreads mass smoothly
    over the cells between visited ones; so those dimensions are dequantized: each batch adds
    uniform noise on (-0.5, 0.5), the flow models the cells as unit boxes, and a never-visited
    cell gets a low density even when its neighbours are dense. NLLs are evaluated at the
    integer values, the boxes' centres.
    """
    arr = np.asarray(points, dtype=np.float64)
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2 or arr.shape[0] < 2:
        raise ValueError(f"need at least 2 points of shape (n, dim), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError("flow training points contain NaN or infinite values")
    dims = arr.shape[1]
    mask = np.zeros(dims, dtype=bool) if discrete is None else np.asarray(discrete, dtype=bool)
    if mask.shape != (dims,):
        raise ValueError(f"discrete needs one flag per dimension ({dims}), got {mask.shape}")
    generator = torch.Generator().manual_seed(seed)
    flow = RealNVP(dims, n_blocks=n_blocks, hidden=hidden, generator=generator)
    margin = np.where(mask, 0.5, 0.0)
    density = FlowDensity(flow, arr.min(axis=0) - margin, arr.max(axis=0) + margin)
    data = density.scale(arr)
    # Noise of width one lattice step, in the scaled units of each dequantized dimension.
    span = density.high - density.low
    noise_scale = torch.from_numpy(
        np.where(mask, 2.0 / np.where(span > 0, span, 1.0), 0.0).astype(np.float32)
    )
    dequantize = bool(mask.any())

    def jitter(x: torch.Tensor) -> torch.Tensor:
        if not dequantize:
            return x
        u = torch.rand(x.shape, generator=generator) - 0.5
        return x + u * noise_scale

    with single_threaded():
        return _train(flow, density, data, jitter, epochs, batch_size, lr, generator)


def _train(
    flow: RealNVP,
    density: FlowDensity,
    data: torch.Tensor,
    jitter: Callable[[torch.Tensor], torch.Tensor],
    epochs: int,
    batch_size: int,
    lr: float,
    generator: torch.Generator,
) -> FlowDensity:
    flow.initialize(jitter(data))
    # fused: one kernel over all the flow's small parameter tensors, cheaper on CPU.
    optimizer = torch.optim.Adam(flow.parameters(), lr=lr, fused=True)
    losses = []
    n = data.shape[0]
    for _ in range(epochs):
        order = torch.randperm(n, generator=generator)
        total = 0.0
        for start in range(0, n, batch_size):
            batch = jitter(data[order[start : start + batch_size]])
            loss = -flow.log_prob(batch).mean()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            total += float(loss.detach()) * batch.shape[0]
        losses.append(total / n)
    flow.eval()
    density.losses = tuple(losses)
    return density
