"""ICL / IPCL / PCRL losses: hand-computed values and gradients vs finite differences."""

from __future__ import annotations

import math

import pytest
import torch
from torch.autograd import gradcheck

from iclpipe.constraints.losses import (
    expert_hinge,
    gaussian_log_prob,
    gaussian_rsample,
    gumbel_softmax,
    icl_adjustment_loss,
    icl_lagrangian_loss,
    ipcl_adjustment_loss,
    pcrl_feasibility_loss,
    relaxed_log_prob,
    smooth_indicator,
    smooth_indicator_grad,
    update_multiplier,
)

f64 = torch.float64


def t(*values: float) -> torch.Tensor:
    return torch.tensor(values, dtype=f64)


def test_icl_loss_hand_computed() -> None:
    jc_mix, w = t(2.0, 4.0), t(0.25, 0.75)
    jc_e = t(0.5, 1.5, 3.0)  # beta 1: per-trajectory hinge mean(0, 0.5, 2) = 5/6
    loss = icl_adjustment_loss(jc_mix, w, jc_e, beta=1.0, penalty=15.0)
    assert float(loss) == pytest.approx(-3.5 + 15 * 5 / 6)
    # On the mean: relu(5/3 - 1) = 2/3.
    loss_mean = icl_adjustment_loss(jc_mix, w, jc_e, beta=1.0, hinge="mean")
    assert float(loss_mean) == pytest.approx(-3.5 + 15 * 2 / 3)
    assert float(expert_hinge(t(0.1, 0.2), 1.0, "mean")) == 0.0
    with pytest.raises(ValueError):
        icl_adjustment_loss(jc_mix, t(1.0), jc_e, 1.0)
    with pytest.raises(ValueError):
        expert_hinge(jc_e, 1.0, "max")  # type: ignore[arg-type]


def test_icl_lagrangian_and_multiplier() -> None:
    loss = icl_lagrangian_loss(t(2.0, 4.0), t(0.5, 0.5), t(1.0, 3.0), beta=1.0, multiplier=2.0)
    assert float(loss) == pytest.approx(-3.0 + 2.0 * (2.0 - 1.0))
    assert update_multiplier(2.0, jc_expert_mean=2.0, beta=1.0, lr=0.5) == 2.5
    assert update_multiplier(0.1, jc_expert_mean=0.0, beta=1.0, lr=0.5) == 0.0
    with pytest.raises(ValueError):
        icl_lagrangian_loss(t(1.0), t(1.0), t(1.0), 1.0, multiplier=-1.0)


def test_icl_gradients_match_finite_differences() -> None:
    jc_mix = torch.tensor([0.7, 2.3, 1.1], dtype=f64, requires_grad=True)
    w = torch.tensor([0.2, 0.5, 0.3], dtype=f64, requires_grad=True)
    # Expert costs away from the hinge kink at beta = 1.
    jc_e = torch.tensor([0.4, 1.6, 2.5, 0.2], dtype=f64, requires_grad=True)
    for hinge in ("per_trajectory", "mean"):
        assert gradcheck(
            lambda a, b, c, h=hinge: icl_adjustment_loss(a, b, c, 1.0, 15.0, h), (jc_mix, w, jc_e)
        )
    assert gradcheck(lambda a, b, c: icl_lagrangian_loss(a, b, c, 1.0, 3.0), (jc_mix, w, jc_e))
    # d/dJc_mix = -w; d/dJc_E_j = 15/4 for the violating expert trajectories only.
    icl_adjustment_loss(jc_mix, w, jc_e, 1.0).backward()
    assert jc_mix.grad is not None and jc_e.grad is not None
    assert torch.allclose(jc_mix.grad, -w.detach())
    assert torch.allclose(jc_e.grad, t(0.0, 15 / 4, 15 / 4, 0.0))


def test_smooth_indicator_values_and_lemma5_gradient() -> None:
    assert float(smooth_indicator(t(1.0), 1.0)) == 0.5
    assert float(smooth_indicator(t(-100.0), 1.0)) == pytest.approx(1.0, abs=1e-5)
    assert float(smooth_indicator(t(100.0), 1.0)) == pytest.approx(0.0, abs=1e-5)
    # t = 0.3, eps 0.1: 0.5 - 0.5 * 0.3 / sqrt(0.19)
    assert float(smooth_indicator(t(1.3), 1.0)) == pytest.approx(0.5 - 0.15 / math.sqrt(0.19))
    jc = torch.tensor([-0.5, 0.9, 1.0, 1.4, 3.0], dtype=f64, requires_grad=True)
    assert gradcheck(lambda x: smooth_indicator(x, 1.0, 0.1), (jc,))
    smooth_indicator(jc, 1.0, 0.1).sum().backward()
    assert jc.grad is not None
    assert torch.allclose(jc.grad, smooth_indicator_grad(jc.detach(), 1.0, 0.1))
    with pytest.raises(ValueError):
        smooth_indicator(jc, 1.0, 0.0)


def test_ipcl_adjustment_loss_and_indicator_switch() -> None:
    jc_mix, w = t(0.0, 2.0), t(0.5, 0.5)
    p = smooth_indicator(t(0.0, 2.0), 1.0)
    # Expert far below beta: mean p ~ 1 > delta, the expert term is off.
    off = ipcl_adjustment_loss(jc_mix, w, t(-50.0, -50.0), beta=1.0, delta=0.7)
    assert float(off) == pytest.approx(float((w * p).sum()))
    # Expert above beta: mean p < delta, the term -alpha * mean p is on.
    jc_e = t(1.5, 3.0)
    on = ipcl_adjustment_loss(jc_mix, w, jc_e, beta=1.0, delta=0.7, alpha=15.0)
    pe = float(smooth_indicator(jc_e, 1.0).mean())
    assert float(on) == pytest.approx(float((w * p).sum()) - 15.0 * pe)
    a = torch.tensor([0.3, 1.7], dtype=f64, requires_grad=True)
    e = torch.tensor([1.5, 3.0], dtype=f64, requires_grad=True)
    assert gradcheck(lambda x, y: ipcl_adjustment_loss(x, w, y, 1.0, 0.7), (a, e))


def test_pcrl_feasibility_gradient_is_lemma4() -> None:
    n = 4
    log_probs = torch.tensor([-1.0, -2.0, -0.5, -3.0], dtype=f64, requires_grad=True)
    jc_hat = torch.tensor([0.2, 1.1, 1.9, 0.7], dtype=f64, requires_grad=True)
    beta, eps = 1.0, 0.1
    loss = pcrl_feasibility_loss(log_probs, jc_hat, jc_hat, beta, eps)
    loss.backward()
    jc0 = jc_hat.detach().clone()
    h = smooth_indicator(jc0, beta, eps)
    # Gradient of the loss = -(eq. 5.15 per-sample terms) / n: score term -h/n, pathwise
    # term -dh/dJc / n = 0.5 eps / (t^2 + eps)^1.5 / n.
    assert log_probs.grad is not None and jc_hat.grad is not None
    assert torch.allclose(log_probs.grad, -h / n)
    assert torch.allclose(jc_hat.grad, -smooth_indicator_grad(jc0, beta, eps) / n)
    assert gradcheck(
        lambda lp, jh: pcrl_feasibility_loss(lp, jc0, jh, beta, eps),
        (log_probs.detach().clone().requires_grad_(), jc0.clone().requires_grad_()),
    )


def test_gumbel_softmax_is_nearly_one_hot_and_seeded() -> None:
    logits = torch.tensor([[0.0, 1.0], [2.0, -1.0]] * 500, dtype=torch.float32, requires_grad=True)
    a = gumbel_softmax(logits, 0.01, torch.Generator().manual_seed(0))
    b = gumbel_softmax(logits, 0.01, torch.Generator().manual_seed(0))
    assert torch.equal(a, b)
    assert torch.allclose(a.sum(-1), torch.ones(1000))
    assert float((a.max(-1).values > 0.99).float().mean()) > 0.95
    # The argmax follows softmax(logits): P(action 1 | logits (0, 1)) = e / (1 + e).
    share = float(a.detach()[0::2, 1].round().mean())
    assert share == pytest.approx(math.e / (1 + math.e), abs=0.05)
    logp = relaxed_log_prob(logits, a)
    logp.sum().backward()
    assert logits.grad is not None and torch.isfinite(logits.grad).all()


def test_gaussian_rsample_is_differentiable() -> None:
    mean = torch.zeros(3, 2, dtype=f64, requires_grad=True)
    std = torch.full((3, 2), 0.5, dtype=f64, requires_grad=True)
    a = gaussian_rsample(mean, std, torch.Generator().manual_seed(1))
    a.sum().backward()
    assert mean.grad is not None and torch.allclose(mean.grad, torch.ones(3, 2, dtype=f64))
    dist = torch.distributions.Normal(mean.detach(), std.detach())
    assert torch.allclose(
        gaussian_log_prob(a.detach(), mean.detach(), std.detach()),
        dist.log_prob(a.detach()).sum(-1),
    )
