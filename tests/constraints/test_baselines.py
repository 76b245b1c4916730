"""Baselines (GAIL-Constraint, ICRL, UAICRL-style): losses on hand-computed cases, the PPO
hooks they use, and tiny end-to-end runs on GridworldA (seconds each)."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from iclpipe.constraints.baselines.gail import GailParams, learn_gail
from iclpipe.constraints.baselines.icrl import (
    IcrlParams,
    Samples,
    backward_update,
    learn_icrl,
)
from iclpipe.constraints.baselines.losses import (
    gail_discriminator_loss,
    gail_reward,
    icrl_backward_loss,
    icrl_importance_weights,
    quantile_huber_loss,
    quantile_levels,
    value_at_risk,
)
from iclpipe.constraints.baselines.uaicrl import NOTE_NO_FLOW, UaicrlParams, learn_uaicrl
from iclpipe.constraints.network import ConstraintNet
from iclpipe.envs.registry import make_batched
from iclpipe.errors import IclpipeError
from iclpipe.rl.buffers import collect_episodes
from iclpipe.rl.lp import cmdp_for_env, solve_lp
from iclpipe.rl.ppo import EpochHooks, PPOParams, train_ppo

ENV = "iclpipe/GridworldA-v0"
ICL_METRIC_KEYS = {
    "method",
    "env",
    "seed",
    "beta",
    "delta",
    "learning_beta",
    "beta_delta",
    "features",
    "cmse",
    "nad",
    "satisfaction",
    "expert_satisfaction",
    "mean_true_cost",
    "mean_return",
    "iterations",
    "wall_seconds",
}
T = torch.tensor


# --- losses -----------------------------------------------------------------------------------


def test_gail_discriminator_loss_is_binary_cross_entropy() -> None:
    assert float(gail_discriminator_loss(T([0.5]), T([0.5]))) == pytest.approx(2 * math.log(2))
    expected = -((math.log(0.8) + math.log(0.6)) / 2 + math.log(0.9))
    assert float(gail_discriminator_loss(T([0.8, 0.6]), T([0.1]))) == pytest.approx(expected)


def test_gail_reward_adds_log_one_minus_cost() -> None:
    r = gail_reward(
        T([1.0, 1.0, 0.0], dtype=torch.float64), T([0.0, 0.5, 1.0], dtype=torch.float64)
    )
    assert r[0] == pytest.approx(1.0) and r[1] == pytest.approx(1.0 - math.log(2))
    assert r[2] == pytest.approx(math.log(1e-6))  # floored, finite at c = 1


def test_icrl_importance_weights_and_kl_by_hand() -> None:
    iw = icrl_importance_weights(T([0.5, 0.75]), T([0.5, 0.5]))
    # zeta ratio [1, 0.5], mean 0.75 -> w = [4/3, 2/3].
    assert iw.weights.tolist() == pytest.approx([4 / 3, 2 / 3])
    assert iw.kl_old_new == pytest.approx(math.log(9 / 8) / 2, rel=1e-5)
    assert iw.kl_new_old == pytest.approx(
        (4 / 3 * math.log(4 / 3) + 2 / 3 * math.log(2 / 3)) / 2, rel=1e-5
    )
    same = icrl_importance_weights(T([0.2, 0.9]), T([0.2, 0.9]))
    assert same.weights.tolist() == pytest.approx([1.0, 1.0])
    assert same.kl_old_new == pytest.approx(0.0, abs=1e-6)
    assert same.kl_new_old == pytest.approx(0.0, abs=1e-6)


def test_icrl_backward_loss_by_hand_and_gradient_signs() -> None:
    w = T([4 / 3, 2 / 3])
    # One expert trajectory of 1 step, one agent trajectory of 2 steps:
    # ln 2 + (4/3 ln 0.5 + 2/3 ln 0.25) + 0.6 (0.5 + 1.25) = -5/3 ln 2 + 1.05
    loss = icrl_backward_loss(T([0.5]), T([0.5, 0.75]), w, 0.6, 1, 1)
    assert float(loss) == pytest.approx(-5 / 3 * math.log(2) + 1.05, rel=1e-5)
    # The same steps as two 1-step agent trajectories halve the agent's terms.
    loss = icrl_backward_loss(T([0.5]), T([0.5, 0.75]), w, 0.6, 1, 2)
    assert float(loss) == pytest.approx(-math.log(2) / 3 + 0.675, rel=1e-5)
    c_e = T([0.3], requires_grad=True)
    c_n = T([0.3, 0.6], requires_grad=True)
    icrl_backward_loss(c_e, c_n, T([1.0, 1.0]), 0.0, 1, 1).backward()
    assert c_e.grad is not None and c_n.grad is not None
    assert float(c_e.grad[0]) > 0  # descent lowers the expert's cost
    assert bool((c_n.grad < 0).all())  # and raises the agent's
    with pytest.raises(ValueError):
        icrl_backward_loss(T([0.5]), T([0.5, 0.5]), T([1.0]), 0.6, 1, 1)


def test_quantile_levels_and_huber_loss_by_hand() -> None:
    assert quantile_levels(4).tolist() == pytest.approx([0.125, 0.375, 0.625, 0.875])
    # One atom at 0, target 2: u = 2, tau 0.5 -> 0.5 * Huber(2) = 0.5 * 1.5.
    assert float(quantile_huber_loss(T([[0.0]]), T([[2.0]]))) == pytest.approx(0.75)
    assert float(quantile_huber_loss(T([[0.0]]), T([[2.0]]), kappa=0.0)) == pytest.approx(1.0)
    # Atoms [2, 2] above target 0: weights 1 - tau = [0.75, 0.25], Huber 1.5 each, summed.
    assert float(quantile_huber_loss(T([[2.0, 2.0]]), T([[0.0]]))) == pytest.approx(1.5)
    # Small errors are quadratic: u = 0.5 -> tau * 0.125 for one atom at tau 0.5.
    assert float(quantile_huber_loss(T([[0.0]]), T([[0.5]]))) == pytest.approx(0.0625)


def _pairwise_quantile_huber(
    pred: torch.Tensor, target: torch.Tensor, kappa: float
) -> torch.Tensor:
    """The loss spelt out over every (atom, target) pair, differentiated by autograd."""
    taus = quantile_levels(pred.shape[1]).to(torch.float64)[None, :, None]
    u = target.to(torch.float64)[:, None, :] - pred.to(torch.float64)[:, :, None]
    if kappa == 0:
        h = u.abs()
    else:
        h = torch.where(u.abs() <= kappa, 0.5 * u * u, kappa * (u.abs() - 0.5 * kappa)) / kappa
    weight = torch.where(u.detach() < 0, 1.0 - taus, taus)
    return (weight * h).mean(dim=2).sum(dim=1).mean()


@settings(max_examples=60, deadline=None)
@given(
    st.integers(1, 4),
    st.integers(1, 7),
    st.integers(1, 7),
    st.sampled_from([0.0, 0.5, 1.0, 2.0]),
    st.booleans(),
    st.integers(0, 10_000),
)
def test_quantile_huber_loss_and_gradient_match_the_pairwise_sum(
    rows: int, atoms: int, targets: int, kappa: float, ties: bool, seed: int
) -> None:
    gen = torch.Generator().manual_seed(seed)
    pred = torch.randn(rows, atoms, generator=gen) * 3
    target = torch.randn(rows, targets, generator=gen) * 3
    if ties:  # half-integers make exact ties at u = 0 and u = +-kappa
        pred, target = torch.round(pred * 2) / 2, torch.round(target * 2) / 2
    p64 = pred.to(torch.float64).requires_grad_()
    expected = _pairwise_quantile_huber(p64, target, kappa)
    (expected_grad,) = torch.autograd.grad(expected, p64)
    p32 = pred.clone().requires_grad_()
    got = quantile_huber_loss(p32, target, kappa)
    (got_grad,) = torch.autograd.grad(got, p32)
    assert got.dtype == torch.float32
    assert got.item() == pytest.approx(expected.item(), rel=1e-5, abs=1e-6)
    assert torch.allclose(got_grad.to(torch.float64), expected_grad, rtol=1e-5, atol=1e-7)


def test_quantile_loss_minimum_is_the_quantile() -> None:
    samples = torch.arange(11, dtype=torch.float32)[None, :]  # 0..10
    atoms = torch.linspace(-5, 15, 401)
    losses = [float(quantile_huber_loss(T([[a]]), samples, kappa=0.0)) for a in atoms.tolist()]
    assert atoms[int(np.argmin(losses))].item() == pytest.approx(5.0, abs=0.05)  # the median


def test_value_at_risk_interpolates_sorted_atoms() -> None:
    atoms = T([[3.0, 0.0, 2.0, 1.0]])  # unsorted on purpose; levels .125 .375 .625 .875
    assert float(value_at_risk(atoms, 0.5)) == pytest.approx(1.5)
    assert float(value_at_risk(atoms, 0.6)) == pytest.approx(1.9)
    assert float(value_at_risk(atoms, 0.1)) == pytest.approx(0.0)
    assert float(value_at_risk(atoms, 0.95)) == pytest.approx(3.0)
    with pytest.raises(ValueError):
        value_at_risk(atoms, 1.0)


def test_backward_update_moves_cost_and_stops_on_kl() -> None:
    net = ConstraintNet(1, (16, 16), generator=torch.Generator().manual_seed(0))
    opt = torch.optim.Adam(net.parameters(), lr=0.05)
    expert = Samples(torch.full((20, 1), -1.0), 2)
    nominal = Samples(torch.full((20, 1), 1.0), 2)
    probe = torch.tensor([[-1.0], [1.0]])
    before = net(probe).detach()
    info = backward_update(net, opt, expert, nominal, 5, 10.0, 2.5, 0.0)
    after = net(probe).detach()
    assert info["backward_steps"] == 5
    assert after[0] < before[0] and after[1] > before[1]
    # Identical agent samples keep every weight at 1 (KL 0); distinct ones move the weights
    # apart, and a tiny KL bound then stops after the first step.
    mixed = Samples(torch.cat([torch.full((10, 1), 1.0), torch.full((10, 1), 0.0)]), 2)
    info = backward_update(net, opt, expert, mixed, 5, 1e-12, 1e-12, 0.0)
    assert info["backward_steps"] == 1 and info["kl_new_old"] > 0


# --- the PPO hooks the baselines use ------------------------------------------------------------


def test_train_ppo_hooks_override_reward_and_run_after_each_epoch() -> None:
    seen: list[tuple[int, int]] = []
    params = PPOParams(
        ENV, algorithm="unconstrained", seed=0, epochs=2, episodes_per_epoch=3, minibatches=2
    )
    hooks = EpochHooks(
        reward_fn=lambda o, a, r: np.full(len(r), 2.0),
        on_epoch=lambda e, b, p: seen.append((e, b.num_episodes)),
    )
    result = train_ppo(params, hooks=hooks)
    assert seen == [(0, 3), (1, 3)]
    # Every step pays 2, so the discounted (gamma 1) return is twice the mean length > 0.
    assert all(h["mean_return"] == pytest.approx(2.0 * h["steps"] / 3) for h in result.history)


# --- tiny end-to-end runs ----------------------------------------------------------------------


@pytest.fixture(scope="module")
def expert_steps() -> pl.DataFrame:
    """20 episodes of the exact safe optimum (LP with beta 0) as a store-like steps table."""
    solution = solve_lp(cmdp_for_env(ENV), beta=0.0)
    venv = make_batched(ENV, 20, seed=0, autoreset_mode="Disabled")
    batch = collect_episodes(venv, solution.act_fn(np.random.default_rng(0)), 20, 50, seed=0)
    venv.close()
    e, t = np.nonzero(batch.mask)
    return pl.DataFrame(
        {
            "episode": e.astype(np.int64),
            "step": t.astype(np.int64),
            "row": batch.obs[e, t, 0].astype(np.int64),
            "col": batch.obs[e, t, 1].astype(np.int64),
            "action": batch.actions[e, t].astype(np.int64),
        }
    )


TINY: dict[str, Any] = {
    "iterations": 2,
    "rl_epochs": 2,
    "episodes_per_epoch": 4,
    "eval_episodes": 6,
}
GRID = np.array([[r, c] for r in range(7) for c in range(7)], dtype=float)


def _without_time(metrics: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in metrics.items() if k != "wall_seconds"}


def _check_result(result: Any, method: str) -> None:
    m = result.metrics
    assert set(m) >= ICL_METRIC_KEYS
    assert m["method"] == method and m["env"] == ENV and m["iterations"] == 2
    assert m["features"] == ["row", "col"]
    assert 0.0 <= m["cmse"] <= 1.0 and m["nad"] >= 0.0
    assert 0.0 <= m["satisfaction"] <= 1.0 and 0.0 <= m["expert_satisfaction"] <= 1.0
    assert [h["iteration"] for h in result.history] == [1, 2]
    values = result.constraint.numpy_fn()(GRID)
    assert values.shape == (49,) and np.all((values >= 0) & (values <= 1))


def test_gail_tiny_run_is_deterministic(expert_steps: pl.DataFrame) -> None:
    params = GailParams(ENV, seed=2, discriminator_steps=2, **TINY)
    a, b = learn_gail(params, expert_steps), learn_gail(params, expert_steps)
    _check_result(a, "gail-constraint")
    assert all("discriminator_loss" in h for h in a.history)
    assert _without_time(a.metrics) == _without_time(b.metrics)
    assert np.array_equal(a.constraint.numpy_fn()(GRID), b.constraint.numpy_fn()(GRID))


def test_icrl_tiny_run_is_deterministic(expert_steps: pl.DataFrame) -> None:
    params = IcrlParams(ENV, seed=2, **TINY)
    a, b = learn_icrl(params, expert_steps), learn_icrl(params, expert_steps)
    _check_result(a, "icrl")
    assert a.metrics["learning_beta"] == 0.0  # ICRL's budget
    assert all(1 <= h["backward_steps"] <= 5 and h["multiplier"] > 0 for h in a.history)
    assert _without_time(a.metrics) == _without_time(b.metrics)
    assert np.array_equal(a.constraint.numpy_fn()(GRID), b.constraint.numpy_fn()(GRID))
    fresh = learn_icrl(
        replace(params, backward_rollouts=3, iterations=1, likelihood="step"), expert_steps
    )
    assert fresh.metrics["iterations"] == 1


def test_uaicrl_tiny_run_is_deterministic(expert_steps: pl.DataFrame) -> None:
    params = UaicrlParams(ENV, seed=2, n_quantiles=8, hidden=(32, 32), **TINY)
    a, b = learn_uaicrl(params, expert_steps), learn_uaicrl(params, expert_steps)
    _check_result(a, "uaicrl")
    assert a.metrics["delta"] == 0.6 and a.metrics["beta"] == 0.99
    assert a.metrics["notes"] == [NOTE_NO_FLOW]
    assert all("rl_final_critic_var" in h for h in a.history)
    assert _without_time(a.metrics) == _without_time(b.metrics)
    assert np.array_equal(a.constraint.numpy_fn()(GRID), b.constraint.numpy_fn()(GRID))


def test_thesis_defaults_resolve() -> None:
    g = GailParams(ENV).resolved()
    assert (g.iterations, g.rl_epochs, g.episodes_per_epoch) == (10, 100, 40)
    i = IcrlParams(ENV).resolved()
    assert (i.iterations, i.rl_epochs, i.episodes_per_epoch, i.eval_every) == (200, 5, 40, 20)
    u = UaicrlParams(ENV).resolved()
    assert (u.iterations, u.rl_epochs, u.beta, u.delta, u.hidden) == (20, 4, 0.99, 0.6, (256, 256))
    ant = IcrlParams("iclpipe/AntConstrained-v0").resolved()
    assert (ant.iterations, ant.episodes_per_epoch, ant.rl_epochs) == (125, 8, 3)


@pytest.mark.parametrize(
    "make",
    [
        lambda: GailParams(ENV, discriminator_lr=0.0),
        lambda: GailParams(ENV, features=("nope",)),
        lambda: IcrlParams(ENV, forward_kl=-1.0),
        lambda: IcrlParams(ENV, regularization=-0.1),
        lambda: IcrlParams(ENV, likelihood="episode"),  # type: ignore[arg-type]
        lambda: UaicrlParams(ENV, delta=1.5),
        lambda: UaicrlParams("iclpipe/CartPoleMR-v0"),  # no delta to default to
    ],
)
def test_bad_params_raise(make: Any) -> None:
    with pytest.raises(IclpipeError):
        make()


# --- through the learn stage ---------------------------------------------------------------------


@pytest.mark.parametrize("method", ["gail-constraint", "icrl", "uaicrl"])
def test_learn_stage_writes_a_run_dir(
    tmp_path: Path, expert_steps: pl.DataFrame, method: str
) -> None:
    from iclpipe.constraints.learn_stage import BUILT_METHODS, LearnParams, learn
    from iclpipe.store import Feature, write_store

    assert method in BUILT_METHODS
    last = pl.col("step") == pl.col("step").max().over("episode")
    frame = expert_steps.with_columns(
        pl.col("step").cast(pl.Float64).alias("t"),
        last.alias("terminated"),
        pl.lit(False).alias("truncated"),
    )
    feats = [
        Feature("row", "state", "int64", "cell", "grid row"),
        Feature("col", "state", "int64", "cell", "grid column"),
        Feature("action", "action", "int64", "index", "move index"),
    ]
    store = tmp_path / "expert"
    write_store(
        store,
        frame,
        features=feats,
        provenance={"source_kind": "rollouts", "inputs": [], "parameters": {"env": ENV}},
    )
    out = tmp_path / "run"
    metrics = learn(
        LearnParams(
            expert=str(store),
            env="GridworldA",
            method=method,
            iterations=1,
            rl_epochs=1,
            adjust_inner=2,
            episodes_per_epoch=3,
            eval_episodes=4,
        ),
        out,
    )
    assert metrics["method"] == method and metrics["iterations"] == 1
    for name in (
        "params.json",
        "metrics.json",
        "history.json",
        "constraint.safetensors",
        "policy.safetensors",
        "lineage.json",
    ):
        assert (out / name).is_file(), name
    resolved = json.loads((out / "params.json").read_text())["resolved"]
    assert resolved["iterations"] == 1 and resolved["env_id"] == ENV


def test_a_baseline_on_every_feature_still_reports_nad(expert_steps: pl.DataFrame) -> None:
    """NAD is taken on the true constraint's inputs, picked out of a wider constraint's, as
    ICL does: (row, col, action) still gets the gridworld NAD, CMSE has no grid."""
    result = learn_gail(
        GailParams(ENV, seed=2, features=("row", "col", "action"), **TINY), expert_steps
    )
    assert result.metrics["nad"] is not None and result.metrics["cmse"] is None
