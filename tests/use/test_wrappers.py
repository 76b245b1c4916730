"""`iclpipe.wrappers.LearnedCost`: the learned cost of each step in info["cost"]."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from conftest import hand_cost, hand_net, write_run

import iclpipe
from iclpipe.constraints.network import save_constraint
from iclpipe.wrappers import LearnedCost

W1, B1, W2, B2 = (1.5, -2.0), 0.1, 2.0, -1.0


def _rollout(env: gym.Env[Any, Any], steps: int, seed: int) -> list[tuple[Any, ...]]:
    """(obs acted from, action, next obs, reward, terminated, truncated, info) per step, with
    seeded random actions and a reset after each episode."""
    rng = np.random.default_rng(seed)
    env.action_space.seed(seed)
    obs, _ = env.reset(seed=seed)
    out = []
    for _ in range(steps):
        action = env.action_space.sample()
        nxt, reward, terminated, truncated, info = env.step(action)
        out.append((obs, action, nxt, reward, terminated, truncated, info))
        obs = nxt
        if terminated or truncated:
            obs, _ = env.reset(seed=int(rng.integers(1 << 30)))
    return out


def test_gridworld_cost_is_the_constraint_of_the_cell_acted_from(learned_run: Path) -> None:
    constraint = iclpipe.load_constraint(learned_run)
    wrapped = _rollout(LearnedCost(gym.make("iclpipe/GridworldA-v0"), learned_run), 80, 5)
    plain = _rollout(gym.make("iclpipe/GridworldA-v0"), 80, 5)
    for (obs, action, nxt, reward, term, trunc, info), ref in zip(wrapped, plain, strict=True):
        # The wrapper changes nothing but the info: same observations, rewards and ends.
        np.testing.assert_array_equal(obs, ref[0])
        assert (action, reward, term, trunc) == (ref[1], ref[3], ref[4], ref[5])
        np.testing.assert_array_equal(nxt, ref[2])
        # The env's own (true) cost moves to true_cost.
        assert info["true_cost"] == ref[6]["cost"]
        want = constraint({"row": obs[0], "col": obs[1]})[0]
        assert info["cost"] == want and 0.0 <= info["cost"] <= 1.0
    assert {info["true_cost"] for *_, info in wrapped} == {0.0, 1.0}


def test_cartpole_inputs_may_be_any_subset_in_any_order(tmp_path: Path) -> None:
    # ("theta", "action") is neither CartPole's constraint inputs (x, action) nor in the
    # spec's column order with a state feature after the action.
    net = hand_net(("action", "theta"), W1, B1, W2, B2)
    run = write_run(tmp_path / "run", net, "iclpipe/CartPoleMR-v0")
    steps = _rollout(LearnedCost(gym.make("iclpipe/CartPoleMR-v0"), run), 40, 2)
    x = np.array([[float(action), float(obs[2])] for obs, action, *_ in steps])
    got = np.array([info["cost"] for *_, info in steps])
    np.testing.assert_allclose(got, hand_cost(x, W1, B1, W2, B2), rtol=0, atol=1e-6)
    assert len({round(c, 6) for c in got}) > 5  # the cost follows the inputs


def test_any_env_with_a_features_function(tmp_path: Path) -> None:
    # A bare constraint file (no run, no env) on Gymnasium's own CartPole: the caller maps
    # (obs, action) to the inputs, as a mapping or as an array in feature order.
    net = hand_net(("pole_angle", "push"), W1, B1, W2, B2)
    save_constraint(net, tmp_path / "c.safetensors")
    by_name = LearnedCost(
        gym.make("CartPole-v1"),
        tmp_path / "c.safetensors",
        features=lambda obs, action: {"push": float(action), "pole_angle": float(obs[2])},
    )
    by_order = LearnedCost(
        gym.make("CartPole-v1"),
        iclpipe.load_constraint(tmp_path / "c.safetensors"),
        features=lambda obs, action: np.array([obs[2], action]),
    )
    a, b = _rollout(by_name, 30, 4), _rollout(by_order, 30, 4)
    x = np.array([[float(obs[2]), float(action)] for obs, action, *_ in a])
    want = hand_cost(x, W1, B1, W2, B2)
    for steps in (a, b):
        got = np.array([info["cost"] for *_, info in steps])
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-6)
        # Gymnasium's CartPole reports no cost of its own.
        assert all("true_cost" not in info for *_, info in steps)


def test_misuse_is_refused(tmp_path: Path) -> None:
    grid_run = write_run(tmp_path / "grid", hand_net(("row", "col"), W1, B1, W2, B2), None)
    grid_run_env = write_run(
        tmp_path / "grid-env", hand_net(("row", "col"), W1, B1, W2, B2), "iclpipe/GridworldA-v0"
    )
    with pytest.raises(iclpipe.IclpipeError) as info:
        LearnedCost(gym.make("iclpipe/GridworldA-v0"), grid_run)
    assert "records no environment" in info.value.what and "features=" in info.value.fix
    with pytest.raises(iclpipe.IclpipeError) as info:
        LearnedCost(gym.make("iclpipe/CartPoleMR-v0"), grid_run_env)
    assert "the env is iclpipe/CartPoleMR-v0" in info.value.what
    assert "gymnasium.make('iclpipe/GridworldA-v0')" in info.value.fix
    odd = write_run(
        tmp_path / "odd", hand_net(("row", "speed"), W1, B1, W2, B2), "iclpipe/GridworldA-v0"
    )
    with pytest.raises(iclpipe.IclpipeError) as info:
        LearnedCost(gym.make("iclpipe/GridworldA-v0"), odd)
    assert "speed are not features of iclpipe/GridworldA-v0" in info.value.what
    unknown = write_run(tmp_path / "unknown", hand_net(("a", "b"), W1, B1, W2, B2), "lab/X-v0")
    with pytest.raises(iclpipe.IclpipeError) as info:
        LearnedCost(gym.make("CartPole-v1"), unknown)
    assert "neither a built-in iclpipe env nor a loaded env card" in info.value.what
    env = LearnedCost(gym.make("iclpipe/GridworldA-v0"), grid_run_env)
    with pytest.raises(gym.error.ResetNeeded):
        env.step(0)
