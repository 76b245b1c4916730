"""Running observation normalisation (`PPOParams.obs_norm`): the moments against numpy, and
the networks' input map following every observation collected."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from iclpipe.rl.policies import RunningMoments, obs_scaling
from iclpipe.rl.ppo import EpochHooks, PPOParams, train_ppo

ENV = "iclpipe/CartPoleMR-v0"


@settings(max_examples=40, deadline=None)
@given(
    sizes=st.lists(st.integers(0, 30), min_size=1, max_size=6),
    seed=st.integers(0, 2**31 - 1),
)
def test_moments_equal_numpy_over_all_rows(sizes: list[int], seed: int) -> None:
    rng = np.random.default_rng(seed)
    batches = [rng.normal(3.0, 2.0, size=(n, 3)) for n in sizes]
    moments = RunningMoments(3)
    for b in batches:
        moments.update(b)
    rows = np.concatenate(batches)
    assert moments.count == len(rows)
    if len(rows):
        np.testing.assert_allclose(moments.mean, rows.mean(axis=0), rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(
            moments.std, np.maximum(rows.std(axis=0), 1e-8), rtol=1e-9, atol=1e-12
        )


def test_constant_input_stays_finite() -> None:
    moments = RunningMoments(2)
    moments.update(np.ones((5, 2)))
    assert np.all(moments.std == 1e-8) and np.all(moments.mean == 1.0)


def _run(obs_norm: bool) -> tuple[object, list[np.ndarray]]:
    seen: list[np.ndarray] = []

    def on_epoch(epoch: int, batch: object, policy: object) -> None:
        seen.append(batch.obs[batch.mask])  # type: ignore[attr-defined]

    params = PPOParams(
        ENV, epochs=3, seed=0, episodes_per_epoch=4, minibatches=2, obs_norm=obs_norm
    )
    result = train_ppo(params, hooks=EpochHooks(on_epoch=on_epoch))
    return result, seen


def test_networks_follow_every_collected_observation() -> None:
    result, seen = _run(obs_norm=True)
    rows = np.concatenate(seen).astype(np.float64)
    policy, value = result.policy, result.value  # type: ignore[attr-defined]
    for net in (policy, value):
        np.testing.assert_allclose(net.obs_shift.numpy(), rows.mean(axis=0), rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(net.obs_scale.numpy(), rows.std(axis=0), rtol=1e-5, atol=1e-6)
    # The saved policy carries its map.
    assert "obs_shift" in policy.state_dict() and "obs_scale" in policy.state_dict()


def test_off_keeps_the_spaces_map() -> None:
    result, _ = _run(obs_norm=False)
    from iclpipe.envs.registry import make_batched

    venv = make_batched(ENV, 1)
    shift, scale = obs_scaling(venv.single_observation_space)
    venv.close()
    policy = result.policy  # type: ignore[attr-defined]
    np.testing.assert_array_equal(policy.obs_shift.numpy(), shift.astype(np.float32))
    np.testing.assert_array_equal(policy.obs_scale.numpy(), scale.astype(np.float32))
