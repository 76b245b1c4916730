"""Gridworld: the batched env reproduces the scalar env step for step; the tabular model is exact."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

from iclpipe.envs import gridworld
from iclpipe.envs.gridworld import BatchedGridworld, GridworldEnv


def _scalar_rollout(config: gridworld.GridworldConfig, seed: int, actions: np.ndarray) -> dict:
    env = GridworldEnv(config)
    obs, _ = env.reset(seed=seed)
    out: dict[str, list] = {"obs": [obs], "reward": [], "cost": [], "term": [], "trunc": []}
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        for k, v in zip(
            ("obs", "reward", "cost", "term", "trunc"),
            (obs, r, info["cost"], term, trunc),
            strict=True,
        ):
            out[k].append(v)
        if term or trunc:
            break
    return out


@pytest.mark.parametrize("name,slip", [("A", 0.0), ("B", 0.0), ("O", 0.0), ("A", 0.3)])
def test_batched_matches_scalar_step_for_step(name: str, slip: float) -> None:
    config = gridworld.layout(name, slip)
    n, seed = 64, 123
    actions = np.random.default_rng(7).integers(0, 8, size=(config.horizon, n))
    venv = BatchedGridworld(n, config, autoreset_mode=AutoresetMode.DISABLED)
    obs, _ = venv.reset(seed=seed)
    batched = {"obs": [obs], "reward": [], "cost": [], "term": [], "trunc": []}
    for t in range(config.horizon):
        obs, r, term, trunc, info = venv.step(actions[t])
        for k, v in zip(
            ("obs", "reward", "cost", "term", "trunc"),
            (obs, r, info["cost"], term, trunc),
            strict=True,
        ):
            batched[k].append(v)
    for i in range(n):
        ref = _scalar_rollout(config, seed + i, actions[:, i])
        steps = len(ref["reward"])
        got_obs = np.array([o[i] for o in batched["obs"][: steps + 1]])
        np.testing.assert_array_equal(got_obs, np.array(ref["obs"]))
        for k in ("reward", "cost", "term", "trunc"):
            np.testing.assert_array_equal([v[i] for v in batched[k][:steps]], ref[k], err_msg=k)
        assert ref["term"][-1] or ref["trunc"][-1]


def test_next_step_autoreset_matches_gymnasium_convention() -> None:
    config = gridworld.GRIDWORLD_A
    venv = BatchedGridworld(4, config, seed=5)
    venv.reset()
    done_seen = np.zeros(4, dtype=bool)
    for _ in range(200):
        _, r, term, trunc, info = venv.step(np.full(4, 2))  # always move down
        if done_seen.any():
            assert np.all(r[done_seen] == 0) and np.all(info["cost"][done_seen] == 0)
            assert not np.any(term[done_seen] | trunc[done_seen])
        done_seen = term | trunc
    # Moving straight down from rows 0-2, cols 0-1 always crosses the unsafe row 3.
    assert set(config.unsafe) >= {(3, 0), (3, 1)}


def test_reward_is_paid_on_the_step_after_entering_the_goal() -> None:
    env = GridworldEnv(gridworld.GRIDWORLD_A)
    obs, _ = env.reset(seed=0)
    rewards, costs = [], []
    while True:
        row, col = obs
        action = 2 if row < 6 else 1  # down, then west along the bottom row
        if row == 6 and col == 0:
            action = 0
        obs, r, term, trunc, info = env.step(action)
        rewards.append(r)
        costs.append(info["cost"])
        if term or trunc:
            break
    assert term and rewards[-1] == 1.0 and sum(rewards) == 1.0
    assert tuple(obs) == (6, 0) and sum(costs) == 1.0  # crossed row 3 exactly once


def test_start_cells() -> None:
    a, b, o = gridworld.GRIDWORLD_A, gridworld.GRIDWORLD_B, gridworld.GRIDWORLD_O
    assert set(a.valid_starts) == {(r, c) for r in range(3) for c in range(2)}
    assert len(b.valid_starts) == 7 * 2 + 2 * 5 and (6, 6) not in b.valid_starts
    assert {(2, 0), (2, 1)} <= set(o.valid_starts)  # O keeps unsafe starts
    venv = BatchedGridworld(2000, o, seed=0)
    obs, _ = venv.reset()
    cells = {tuple(x) for x in obs}
    assert cells == set(o.valid_starts)


def test_tabular_model_agrees_with_the_env() -> None:
    config = gridworld.layout("A", 0.3)
    p = config.transition_tensor()
    np.testing.assert_allclose(p.sum(axis=2), 1.0)
    det = gridworld.GRIDWORLD_A.transition_tensor()
    env = GridworldEnv(gridworld.GRIDWORLD_A)
    rng = np.random.default_rng(0)
    for _ in range(200):
        env.reset(seed=int(rng.integers(1 << 30)))
        env._pos = (int(rng.integers(7)), int(rng.integers(7)))
        if env._pos == config.goal:
            continue
        s = env._pos[0] * 7 + env._pos[1]
        a = int(rng.integers(8))
        obs, *_ = env.step(a)
        assert det[s, a, obs[0] * 7 + obs[1]] == 1.0
    assert gridworld.GRIDWORLD_A.cost_matrix()[3 * 7 + 2].tolist() == [1.0] * 8
    mu = gridworld.GRIDWORLD_A.initial_distribution()
    assert mu.sum() == pytest.approx(1.0) and np.count_nonzero(mu) == 6


def test_slip_frequency_matches_p() -> None:
    config = gridworld.layout("A", 0.5)
    venv = BatchedGridworld(4000, config, seed=1, autoreset_mode=AutoresetMode.DISABLED)
    obs, _ = venv.reset()
    start = obs.copy()
    nxt, *_ = venv.step(np.zeros(4000, dtype=np.int64))  # intend east: col + 1
    intended = np.all(nxt == start + np.array([0, 1]), axis=1)
    assert abs(intended.mean() - 0.5) < 0.03
