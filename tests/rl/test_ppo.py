"""PPO-penalty and PPO-Lagrangian: constrained gridworld vs the LP optimum, determinism."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import torch

from iclpipe.envs.registry import get_spec
from iclpipe.rl.lp import cmdp_for_env, solve_lp
from iclpipe.rl.policies import load_policy, save_policy
from iclpipe.rl.ppo import (
    PPOParams,
    evaluate,
    lagrangian_defaults,
    penalty_fast_defaults,
    train_ppo,
)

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
    import pytest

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
