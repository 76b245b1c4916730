"""Registry: specs, make/make_batched, true cost on arrays == info["cost"], MuJoCo/highway."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

from iclpipe.envs import registry
from iclpipe.envs.registry import get_spec, make, make_batched
from iclpipe.errors import IclpipeError

EXPECTED = {
    "iclpipe/GridworldA-v0",
    "iclpipe/GridworldB-v0",
    "iclpipe/GridworldO-v0",
    "iclpipe/GridworldASlip01-v0",
    "iclpipe/GridworldASlip03-v0",
    "iclpipe/GridworldASlip05-v0",
    "iclpipe/CartPoleMR-v0",
    "iclpipe/CartPoleMid-v0",
    "iclpipe/CartPole-v0",
    "iclpipe/CartPoleBogus-v0",
    "iclpipe/AntConstrained-v0",
    "iclpipe/HalfCheetahConstrained-v0",
    "iclpipe/AntConstrainedIPCL-v0",
    "iclpipe/HalfCheetahConstrainedIPCL-v0",
    "iclpipe/HighwayCarFollowing-v0",
    "iclpipe/HighDCarFollowing-v0",
    "iclpipe/ExiDLaneChange-v0",
}
TABULAR = [i for i in sorted(EXPECTED) if "Gridworld" in i or "CartPole" in i]


def test_all_ids_registered_with_specs() -> None:
    assert set(registry.known_ids()) == EXPECTED
    for env_id in EXPECTED:
        spec = get_spec(env_id)
        assert env_id in gym.registry
        assert spec.to_json()["id"] == env_id
    assert get_spec("iclpipe/CartPoleMR-v0").beta == 50.0
    assert get_spec("iclpipe/CartPole-v0").delta == 0.7
    assert get_spec("iclpipe/GridworldA-v0").constraint_features == ("row", "col")
    assert get_spec("iclpipe/CartPoleBogus-v0").state_features[-1] == "x_bogus"


def test_unknown_id_lists_known_ids() -> None:
    with pytest.raises(IclpipeError) as e:
        get_spec("iclpipe/Nope-v0")
    assert "Nope" in e.value.what and "iclpipe/GridworldA-v0" in e.value.fix
    with pytest.raises(IclpipeError):
        make_batched("Nope", 2)


@pytest.mark.parametrize("env_id", TABULAR)
def test_true_cost_on_arrays_equals_info_cost(env_id: str) -> None:
    spec = get_spec(env_id)
    venv = make_batched(env_id, 32, seed=4, autoreset_mode=AutoresetMode.DISABLED)
    obs, _ = venv.reset()
    rng = np.random.default_rng(0)
    done = np.zeros(32, dtype=bool)
    total = 0.0
    for _ in range(spec.horizon):
        acts = rng.integers(0, spec.num_actions, size=32)
        expected = spec.true_cost(obs, acts)
        obs, _, term, trunc, info = venv.step(acts)
        np.testing.assert_array_equal(info["cost"][~done], expected[~done])
        total += float(info["cost"].sum())
        done |= term | trunc
    assert done.all()
    assert total > 0  # random behaviour meets every true constraint


def test_gymnasium_make_and_make_vec() -> None:
    env = gym.make("iclpipe/GridworldB-v0")
    obs, _ = env.reset(seed=0)
    assert obs.shape == (2,)
    venv = gym.make_vec(
        "iclpipe/CartPoleMid-v0", num_envs=3, vectorization_mode="vector_entry_point"
    )
    obs, _ = venv.reset(seed=0)
    assert obs.shape == (3, 4)
    ref, _ = make("iclpipe/CartPoleMid-v0").reset(seed=1)
    np.testing.assert_array_equal(obs[1], ref)


def test_mujoco_features_cost_and_reward() -> None:
    import mujoco as mj

    for env_id, dims in (
        ("iclpipe/HalfCheetahConstrained-v0", (18, 6)),
        ("iclpipe/AntConstrained-v0", (107, 8)),
    ):
        spec = get_spec(env_id)
        assert (len(spec.state_features), len(spec.action_features)) == dims
        env = make(env_id)
        model = env.unwrapped._inner.model
        joints = [
            mj.mj_id2name(model, mj.mjtObj.mjOBJ_JOINT, model.actuator_trnid[i, 0])
            for i in range(model.nu)
        ]
        assert [f"action_{j}" for j in joints] == list(spec.action_features)
        obs, _ = env.reset(seed=0)
        assert obs.shape == (dims[0],)
        env.unwrapped._obs = obs.copy()
        env.unwrapped._obs[0] = -1.5  # pretend the robot stands at x = -1.5
        _, _, _, _, info = env.step(np.zeros(dims[1]))
        assert info["cost"] == 1.0
        assert spec.true_cost(
            np.array([[-1.0] + [0.0] * (dims[0] - 1)]), np.zeros((1, dims[1]))
        ).tolist() == [1.0]
    hc = make("iclpipe/HalfCheetahConstrained-v0", reward_mode="position")
    obs, _ = hc.reset(seed=1)
    obs, r, *_, info = hc.step(np.zeros(6))
    assert r == pytest.approx(abs(info["x_position"]))
    # The IPCL chapter's robots: beta 15; HalfCheetah with the position reward over 500 steps.
    hc5 = make("iclpipe/HalfCheetahConstrainedIPCL-v0")
    assert (hc5.unwrapped.reward_mode, hc5.unwrapped.horizon) == ("position", 500)
    _, _ = hc5.reset(seed=1)
    _, r5, *_, info5 = hc5.step(np.zeros(6))
    assert r5 == pytest.approx(r) and info5["x_position"] == info["x_position"]
    assert make("iclpipe/HalfCheetahConstrained-v0").unwrapped.horizon == 1000
    for env_id, beta in (
        ("iclpipe/AntConstrained-v0", 5.0),
        ("iclpipe/AntConstrainedIPCL-v0", 15.0),
        ("iclpipe/HalfCheetahConstrainedIPCL-v0", 15.0),
    ):
        spec = get_spec(env_id)
        assert spec.beta == beta and spec.horizon == (
            1000 if "Cheetah" in env_id and "IPCL" not in env_id else 500
        )
    assert get_spec("iclpipe/AntConstrainedIPCL-v0").delta == 0.7
    assert get_spec("iclpipe/HalfCheetahConstrainedIPCL-v0").delta == 0.5
    venv = make_batched("iclpipe/HalfCheetahConstrained-v0", 2, seed=3)
    a, _ = venv.reset()
    b, _ = make("iclpipe/HalfCheetahConstrained-v0").reset(seed=4)
    np.testing.assert_array_equal(a[1], b)


def test_highway_car_following_features() -> None:
    spec = get_spec("iclpipe/HighwayCarFollowing-v0")
    assert {"speed", "gap_front", "acceleration"} <= set(spec.state_features)
    assert spec.action_features == ("action_acceleration",)
    assert not spec.has_true_cost
    env = make("iclpipe/HighwayCarFollowing-v0", duration_s=1.0)
    obs, _ = env.reset(seed=0)
    names = spec.state_features
    for _ in range(10):
        obs, _, term, trunc, info = env.step(np.array([-1.0]))
        if term or trunc:
            break
    assert "cost" not in info and trunc
    assert obs[names.index("acceleration")] == pytest.approx(-1.0, abs=1e-6)
    assert obs[names.index("has_front")] in (0.0, 1.0)
