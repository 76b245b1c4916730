"""CartPole: batched == scalar step for step, and scalar == Gymnasium CartPole-v1 dynamics."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium.envs.classic_control.cartpole import CartPoleEnv as GymCartPole
from gymnasium.vector import AutoresetMode

from iclpipe.envs import cartpole
from iclpipe.envs.cartpole import BatchedCartPole, CartPoleEnv


@pytest.mark.parametrize(
    "config",
    [cartpole.CARTPOLE_MR, cartpole.CARTPOLE_MID, cartpole.CARTPOLE_IPCL, cartpole.CARTPOLE_BOGUS],
    ids=lambda c: c.name,
)
def test_batched_matches_scalar_step_for_step(config: cartpole.CartPoleConfig) -> None:
    n, seed = 48, 11
    actions = np.random.default_rng(3).integers(0, 2, size=(config.horizon, n))
    venv = BatchedCartPole(n, config, autoreset_mode=AutoresetMode.DISABLED)
    obs0, _ = venv.reset(seed=seed)
    frames = []
    for t in range(config.horizon):
        frames.append(venv.step(actions[t]))
    for i in range(n):
        env = CartPoleEnv(config)
        obs, _ = env.reset(seed=seed + i)
        np.testing.assert_array_equal(obs, obs0[i])
        for t in range(config.horizon):
            obs, r, term, trunc, info = env.step(actions[t, i])
            b_obs, b_r, b_term, b_trunc, b_info = frames[t]
            np.testing.assert_array_equal(obs, b_obs[i])
            assert (r, term, trunc, info["cost"]) == (
                b_r[i],
                b_term[i],
                b_trunc[i],
                b_info["cost"][i],
            )
            if term or trunc:
                break


def test_dynamics_identical_to_gymnasium_cartpole_v1() -> None:
    rng = np.random.default_rng(0)
    for _ in range(20):
        state = rng.uniform(-0.05, 0.05, size=4)
        ours, ref = CartPoleEnv(cartpole.CARTPOLE_MR), GymCartPole()
        ours.reset(seed=0)
        ref.reset(seed=0)
        ours.set_state(state)
        ref.state = state.copy()
        for _ in range(200):
            a = int(rng.integers(2))
            o1, r1, t1, _, _ = ours.step(a)
            o2, r2, t2, _, _ = ref.step(a)
            np.testing.assert_array_equal(ours.state, ref.state)
            np.testing.assert_array_equal(o1, o2)
            assert (r1, t1) == (r2, t2)
            if t1:
                break
    # The batched env from the same states also matches, all lanes at once.
    states = rng.uniform(-0.05, 0.05, size=(16, 4))
    venv = BatchedCartPole(16, cartpole.CARTPOLE_MR, autoreset_mode=AutoresetMode.DISABLED)
    venv.reset(seed=0)
    venv.set_state(states)
    refs = [GymCartPole() for _ in range(16)]
    for env, s in zip(refs, states, strict=True):
        env.reset(seed=0)
        env.state = s.copy()
    alive = np.ones(16, dtype=bool)
    for _ in range(60):
        acts = rng.integers(0, 2, size=16)
        venv.step(acts)
        for i in np.flatnonzero(alive):
            _, _, term, _, _ = refs[i].step(int(acts[i]))
            np.testing.assert_array_equal(venv.state[i], refs[i].state)
            alive[i] = not term


def test_start_regions_and_costs() -> None:
    venv = BatchedCartPole(3000, cartpole.CARTPOLE_MID, seed=0)
    obs, _ = venv.reset()
    x = obs[:, 0]
    assert np.all((np.abs(x) >= 1.15 - 1e-6) & (np.abs(x) <= 2.4 + 1e-6))
    assert 0.4 < (x > 0).mean() < 0.6
    feats = np.array([[1.5, 1], [1.5, 0], [-1.5, 0], [-1.5, 1], [0.0, 0]])
    assert cartpole.cartpole_cost(feats, "mid").tolist() == [1, 0, 1, 0, 0]
    assert cartpole.cartpole_cost(feats, "ipcl").tolist() == [1, 1, 1, 1, 0]
    assert cartpole.cartpole_cost(np.array([[0.2, 0], [0.21, 1]]), "mr").tolist() == [1, 0]
    bogus = BatchedCartPole(500, cartpole.CARTPOLE_BOGUS, seed=0)
    obs, _ = bogus.reset()
    diff = obs[:, 4] - obs[:, 0]
    assert 0.005 < diff.std() < 0.02 and np.all(np.abs(obs[:, 0]) <= 2.0)
