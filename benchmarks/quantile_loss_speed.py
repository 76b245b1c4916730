"""Cost of UAICRL's forward-step update: its quantile Huber loss and its optimizer step.

    nice -n 10 python benchmarks/quantile_loss_speed.py --repeats 3

The reference spells the QR-DQN loss out over every (atom, target) pair of a minibatch, a
(B, N, M) tensor (B 64, N = M 100 atoms, Table B.8) differentiated by autograd; it is what
`quantile_huber_loss` computed before the prefix-sum form. Both run in one process,
alternating, on the same inputs. Two measurements, CPU seconds (process time: the machine may
be shared), best of --repeats:

- the loss alone, forward and backward, per minibatch;
- one pass of `DistributionalPPO._update` (policy, value and cost-critic minibatch steps of
  a HalfCheetah-sized learner, the part that dominates a UAICRL run) over --samples samples:
  the reference with the pairwise loss and the step it had before, a for-loop Adam and
  `clip_grad_norm_` per group; the current one with the prefix-sum loss and the main PPO's
  fused `JointStep`.

Reported: both times, the ratio reference / current, and the largest differences of loss and
gradient between the two forms (rounding only: float32 pairs against float64 prefix sums).
"""

from __future__ import annotations

import argparse
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from unittest import mock

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]

from iclpipe.constraints.baselines import distributional  # noqa: E402
from iclpipe.constraints.baselines.losses import (  # noqa: E402
    quantile_huber_loss,
    quantile_levels,
)

LossFn = Callable[[torch.Tensor, torch.Tensor, float], torch.Tensor]


class LoopStep:
    """The distributional PPO's earlier optimizer step: for-loop Adam, clipping per group."""

    def __init__(
        self, groups: list[tuple[list[torch.nn.Parameter], float]], max_norm: float
    ) -> None:
        self.groups = [params for params, _ in groups]
        self.opt = torch.optim.Adam([{"params": ps, "lr": lr} for ps, lr in groups])
        self.max_norm = max_norm

    def __call__(self, loss: torch.Tensor) -> None:
        self.opt.zero_grad()
        loss.backward()
        for params in self.groups:
            torch.nn.utils.clip_grad_norm_(params, self.max_norm)
        self.opt.step()


def pairwise_quantile_huber(
    pred: torch.Tensor, target: torch.Tensor, kappa: float = 1.0
) -> torch.Tensor:
    """The loss over the (B, N, M) pairs, as the fused Huber kernel computes it."""
    taus = quantile_levels(pred.shape[1]).to(pred.dtype)[None, :, None]
    p3 = pred[:, :, None].expand(-1, -1, target.shape[1])
    t3 = target.detach().to(pred.dtype)[:, None, :].expand_as(p3)
    if kappa == 0:
        elementwise = (t3 - p3).abs()
    else:
        elementwise = torch.nn.functional.huber_loss(p3, t3, reduction="none", delta=kappa) / kappa
    with torch.no_grad():
        weight = torch.where(t3 < p3, 1.0 - taus, taus)
    return (weight * elementwise).mean(dim=2).sum(dim=1).mean()


def _loss_seconds(fn: LossFn, pred: torch.Tensor, target: torch.Tensor, calls: int) -> float:
    t0 = time.process_time()
    for _ in range(calls):
        p = pred.clone().requires_grad_()
        fn(p, target, 1.0).backward()
    return (time.process_time() - t0) / calls


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--calls", type=int, default=200, help="loss calls per timing")
    ap.add_argument("--samples", type=int, default=6400, help="samples per update pass")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    gen = torch.Generator().manual_seed(0)
    # Atoms and targets on the scale of a discounted cost-to-go (tens), with spread.
    pred = torch.randn(64, 100, generator=gen) * 5 + 20
    target = torch.randn(64, 100, generator=gen) * 5 + 20

    p_ref, p_cur = pred.clone().requires_grad_(), pred.clone().requires_grad_()
    l_ref, l_cur = pairwise_quantile_huber(p_ref, target), quantile_huber_loss(p_cur, target)
    (g_ref,), (g_cur,) = torch.autograd.grad(l_ref, p_ref), torch.autograd.grad(l_cur, p_cur)
    loss_diff = abs(l_ref.item() - l_cur.item())
    grad_diff = float((g_ref - g_cur).abs().max())

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        learner = distributional.DistributionalPPO(
            distributional.DistributionalParams(
                env_id="iclpipe/HalfCheetahConstrained-v0",
                delta=0.5,
                beta=1.0,
                episodes_per_epoch=1,
                update_epochs=1,
            )
        )
    n = args.samples
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(n, learner.critic.obs_dim)).astype(np.float32)
    actions = rng.normal(size=(n, 6)).astype(np.float32)
    with torch.no_grad():
        logp = learner.policy.log_prob(obs, actions)
    adv = torch.from_numpy(rng.normal(size=n).astype(np.float32))
    target_v = torch.from_numpy(rng.normal(size=n).astype(np.float32))
    target_atoms = torch.from_numpy(rng.normal(20.0, 5.0, size=(n, 100)).astype(np.float32))

    loss_t: dict[str, list[float]] = {"reference": [], "current": []}
    update_t: dict[str, list[float]] = {"reference": [], "current": []}
    fns: dict[str, LossFn] = {"reference": pairwise_quantile_huber, "current": quantile_huber_loss}
    groups = [
        (list(learner.policy.parameters()), learner.p.lr),
        ([*learner.value.parameters(), *learner.critic.parameters()], learner.p.value_lr),
    ]
    steps: dict[str, Callable[[torch.Tensor], None]] = {
        "current": learner.step,
        "reference": LoopStep(groups, learner.p.max_grad_norm),
    }
    for _ in range(args.repeats):
        for name, fn in fns.items():
            loss_t[name].append(_loss_seconds(fn, pred, target, args.calls))
            learner.step = steps[name]
            with mock.patch.object(distributional, "quantile_huber_loss", fn):
                t0 = time.process_time()
                learner._update(obs, actions, logp, adv, target_v, target_atoms)
                update_t[name].append(time.process_time() - t0)
    learner.close()
    minibatches = -(-n // learner.p.minibatch_size)
    lr, lc = min(loss_t["reference"]) * 1e3, min(loss_t["current"]) * 1e3
    ur, uc = (min(update_t[k]) * 1e3 / minibatches for k in ("reference", "current"))
    print(
        f"quantile Huber loss, 64 x 100 atoms vs 100 targets, forward + backward "
        f"(best of {args.repeats}, CPU ms per minibatch): reference {lr:.2f}, current {lc:.2f}, "
        f"ratio {lr / lc:.2f}"
    )
    print(
        f"distributional PPO update, {n} samples in {minibatches} minibatches "
        f"(CPU ms per minibatch): reference {ur:.2f}, current {uc:.2f}, ratio {ur / uc:.2f}"
    )
    print(
        f"largest |loss difference| {loss_diff:.2e} (loss {l_ref.item():.4f}), "
        f"largest |gradient difference| {grad_diff:.2e}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
