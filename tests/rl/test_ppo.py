"""PPO-penalty and PPO-Lagrangian: constrained gridworld vs the LP optimum, determinism."""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np
import pytest
import torch

from iclpipe.envs.registry import get_spec
from iclpipe.rl.lp import cmdp_for_env, solve_lp
from iclpipe.rl.policies import load_policy, save_policy
from iclpipe.rl.ppo import (
    EpochHooks,
    PPOParams,
    epoch_summary,
    evaluate,
    lagrangian_defaults,
    make_env,
    penalty_fast_defaults,
    progress_line,
    train_ppo,
)
from iclpipe.rl.updates import DIAGNOSTICS, UpdateStats

ENV = "iclpipe/GridworldA-v0"


def test_ppo_penalty_meets_the_constraint_near_the_lp_optimum() -> None:
    spec = get_spec(ENV)
    optimum = solve_lp(cmdp_for_env(ENV), spec.beta).value
    result = train_ppo(penalty_fast_defaults(ENV, seed=0))
    stats = evaluate(result.policy, ENV, episodes=500, seed=999)
    assert stats["mean_cost"] <= spec.beta, stats
    assert stats["mean_return"] >= 0.95 * optimum, stats


def test_unconstrained_ppo_crosses_the_unsafe_cells() -> None:
    result = train_ppo(PPOParams(env_id=ENV, algorithm="unconstrained", epochs=40, seed=0))
    stats = evaluate(result.policy, ENV, episodes=500, seed=999)
    assert stats["mean_return"] > 0.5
    assert stats["mean_cost"] > get_spec(ENV).beta, stats


def test_same_seed_same_result_and_safetensors_round_trip(tmp_path) -> None:
    params = penalty_fast_defaults(ENV, seed=3, epochs=3)
    a, b = train_ppo(params), train_ppo(params)
    assert a.history == b.history
    for (k, va), vb in zip(
        a.policy.state_dict().items(), b.policy.state_dict().values(), strict=True
    ):
        assert torch.equal(va, vb), k
    c = train_ppo(replace(params, seed=4))
    assert c.history != a.history
    save_policy(tmp_path / "policy.safetensors", a.policy, {"env_id": ENV})
    loaded, meta = load_policy(tmp_path / "policy.safetensors")
    assert meta == {"env_id": ENV}
    obs = np.array([[0, 0], [2, 1], [5, 5]])
    assert torch.equal(a.policy.dist(obs).probs, loaded.dist(obs).probs)


def test_lagrangian_multiplier_follows_the_episode_cost() -> None:
    # CartPoleMR with a tiny beta: the episode cost exceeds it, so lambda must grow.
    params = lagrangian_defaults(
        "iclpipe/CartPoleMR-v0", epochs=3, beta=1.0, episodes_per_epoch=8, update_epochs=2
    )
    result = train_ppo(params)
    lams = [h["multiplier"] for h in result.history]
    costs = [h["mean_cost"] for h in result.history]
    assert all(c > 1.0 for c in costs) and lams[0] > 0 and lams == sorted(lams)
    # A huge beta keeps it at zero.
    relaxed = train_ppo(replace(params, beta=1e6))
    assert all(h["multiplier"] == 0.0 for h in relaxed.history)


def test_gaussian_policy_on_halfcheetah() -> None:
    params = lagrangian_defaults(
        "iclpipe/HalfCheetahConstrained-v0",
        epochs=2,
        episodes_per_epoch=2,
        update_epochs=1,
        env_kwargs=(("horizon", 30),),
    )
    result = train_ppo(params)
    assert [h["steps"] for h in result.history] == [60.0, 60.0]
    act = result.policy.act_fn(torch.Generator().manual_seed(0), clip=True)
    a = act(np.zeros((4, 18)), np.zeros(4))
    assert a.shape == (4, 6) and np.all(np.abs(a) <= 1.0)


def test_sgd_projection_is_plain_gradient_steps() -> None:
    """feasibility_optimizer "sgd" (the IPCL code's CartPole PCRL) runs deterministically and
    differs from Adam; a bad name is refused."""
    with pytest.raises(ValueError, match="feasibility_optimizer"):
        PPOParams(env_id=ENV, feasibility_optimizer="rmsprop")  # type: ignore[arg-type]
    params = PPOParams(
        env_id=ENV, epochs=2, seed=0, feasibility_optimizer="sgd", feasibility_lr=1e-3
    )
    a = train_ppo(params)
    b = train_ppo(params)
    for pa, pb in zip(a.policy.parameters(), b.policy.parameters(), strict=True):
        assert torch.equal(pa, pb)
    adam = train_ppo(replace(params, feasibility_optimizer="adam"))
    assert any(
        not torch.equal(pa, pc)
        for pa, pc in zip(a.policy.parameters(), adam.policy.parameters(), strict=True)
    )


def test_each_epoch_logs_the_update_diagnostics() -> None:
    seen: list[dict[str, float]] = []
    for params in (
        PPOParams(env_id=ENV, epochs=2, seed=0, episodes_per_epoch=5, minibatches=3),
        lagrangian_defaults(
            "iclpipe/CartPoleMR-v0", epochs=2, episodes_per_epoch=4, update_epochs=2
        ),
    ):
        result = train_ppo(params, hooks=EpochHooks(on_record=seen.append))
        for h in result.history:
            assert set(DIAGNOSTICS) <= set(h), h
            assert h["approx_kl"] >= 0.0 and 0.0 <= h["clip_fraction"] <= 1.0
            assert h["entropy"] > 0.0 and h["explained_variance"] <= 1.0
            assert len(progress_line(h)) <= 80
    assert [r["epoch"] for r in seen] == [0.0, 1.0, 0.0, 1.0]
    # A categorical policy's entropy is at most log(number of actions).
    n_actions = get_spec(ENV).num_actions
    assert n_actions is not None
    assert all(r["entropy"] <= math.log(n_actions) + 1e-6 for r in seen[:2])


def test_update_stats_by_hand() -> None:
    # ratios 1 and 2: KL terms (1 - 1) - 0 = 0 and (2 - 1) - ln 2; clip 0.2 clips the second.
    stats = UpdateStats(0.2)
    stats.add(torch.tensor([0.0, math.log(2.0)]), torch.tensor([1.0, 3.0]))
    got = stats.summary()
    assert got["approx_kl"] == pytest.approx((1.0 - math.log(2.0)) / 2, rel=1e-6)
    assert got["clip_fraction"] == 0.5 and got["entropy"] == 2.0
    assert all(math.isnan(v) for v in UpdateStats(0.2).summary().values())


def test_progress_line_fits_80_columns() -> None:
    record = {
        "epoch": 4999.0,
        "mean_return": -1234.5678,
        "mean_cost": 9876.54321,
        "approx_kl": 1.234e-7,
        "clip_fraction": 1.0,
        "entropy": -12.3456,
        "explained_variance": -12.5,
        "multiplier": 123.45678,
    }
    line = progress_line(record)
    assert line == (
        "epoch 5000 ret -1235 cost 9877 kl 1.2e-07 clip 1.00 ent -12.3 ev -12.50 lam 123"
    )
    assert len(line) <= 80, line
    assert "ev nan" in progress_line({**record, "explained_variance": float("nan")})


def test_trainer_takes_a_built_env_or_a_factory() -> None:
    params = PPOParams(env_id=ENV, epochs=2, seed=1, episodes_per_epoch=4, minibatches=2)
    by_id = train_ppo(params)
    venv = make_env(params)
    built = train_ppo(params, env=venv)
    venv.reset(seed=0)  # a passed env is left open for its owner
    venv.close()
    made: list[object] = []

    def factory() -> Any:
        made.append(make_env(params))
        return made[-1]

    from_factory = train_ppo(params, env=factory)
    assert len(made) == 1
    assert by_id.history == built.history == from_factory.history
    for a, b in zip(by_id.policy.parameters(), from_factory.policy.parameters(), strict=True):
        assert torch.equal(a, b)


def test_epoch_summary_prefixes_keys_and_turns_nan_into_none() -> None:
    record = {
        "epoch": 4.0,
        "mean_cost": 0.25,
        "mean_return": 12.0,
        "approx_kl": float("nan"),
        "clip_fraction": 0.125,
        "entropy": 0.5,
        "explained_variance": 0.75,
        "multiplier": 2.0,
        "steps": 100.0,
    }
    assert epoch_summary(record) == {
        "rl_final_mean_cost": 0.25,
        "rl_final_mean_return": 12.0,
        "rl_final_approx_kl": None,
        "rl_final_clip_fraction": 0.125,
        "rl_final_entropy": 0.5,
        "rl_final_explained_variance": 0.75,
        "rl_final_multiplier": 2.0,
    }
    # A learner whose records lack a diagnostic (a tabular forward step) gets what it has.
    assert epoch_summary({"mean_cost": 1.0, "mean_return": 2.0}) == {
        "rl_final_mean_cost": 1.0,
        "rl_final_mean_return": 2.0,
    }
