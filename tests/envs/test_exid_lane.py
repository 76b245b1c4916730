"""ExiD lane-change env on a synthetic exiD store: replay, reward, dropping, batching, errors."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import polars as pl
import pytest
from driving_stores import (  # noqa: F401
    assert_random_actions_stay_in_bounds,
    exid_store_fixture,
    highd_store_fixture,
)

from iclpipe.envs.exid_lane import ENV_ID, STATE_NAMES, make_exid, make_exid_batched
from iclpipe.envs.highway import GAP_ABSENT
from iclpipe.envs.registry import get_spec, make, make_batched
from iclpipe.errors import IclpipeError
from iclpipe.store import Store

C = {n: i for i, n in enumerate(STATE_NAMES)}


def _first_rows(store: Path) -> pl.DataFrame:
    return (
        Store(store)
        .steps()
        .sort("episode", "step")
        .group_by("episode", maintain_order=True)
        .agg(pl.all().first(), pl.len().alias("n"))
    )


def test_replaying_the_recorded_lateral_velocity_follows_the_lane_change(exid_store: Path) -> None:
    egos = make_exid_batched(1, store=exid_store).core.data.ego_episode  # type: ignore[attr-defined]
    steps = Store(exid_store).steps(episodes=egos.tolist()).sort("episode", "step")
    recs = [steps.filter(pl.col("episode") == int(e)) for e in egos]
    lengths = np.array([r.height for r in recs])
    pad = int(lengths.max())

    def padded(col: str) -> np.ndarray:
        out = np.zeros((egos.size, pad))
        for i, r in enumerate(recs):
            out[i, : r.height] = r[col].fill_null(GAP_ABSENT).to_numpy()
        return out

    act, dist = padded("action_lateral_velocity"), padded("target_lane_distance")
    gaps = {name: padded(name) for name in ("lead_gap", "rear_gap")}
    venv = make_exid_batched(egos.size, store=exid_store, autoreset_mode="Disabled")
    obs, _ = venv.reset(options={"episode": egos.tolist()})
    np.testing.assert_array_equal(obs[:, C["target_lane_distance"]], dist[:, 0])
    worst = 0.0
    for k in range(1, pad):
        obs, rew, term, trunc, _ = venv.step(act[:, k - 1 : k])
        on = k < lengths
        worst = max(worst, float(np.max(np.abs(obs[on, 0] - dist[on, k]))))
        assert not term.any()
        np.testing.assert_array_equal(trunc[on], k == lengths[on] - 1)
        d = np.abs(obs[on, 0])
        np.testing.assert_allclose(rew[on], np.where(d < 10, 1 - d / 10, 0.0))
        for name, rec in gaps.items():
            np.testing.assert_array_equal(obs[on, C[name]], rec[on, k])
    assert worst < 0.05, worst
    # The recorded drivers end (mostly) on the target centreline, and so do their replays.
    final = np.abs(obs[:, 0])
    assert np.mean(final < 0.3) > 0.8


def test_lane_changes_starting_far_from_the_target_are_dropped(exid_store: Path) -> None:
    first = _first_rows(exid_store)
    for limit in (6.0, 3.0):
        env = make_exid(store=exid_store, max_start_distance=limit)
        keep = first.filter(pl.col("target_lane_distance").abs() <= limit)["episode"]
        assert env.core.data.ego_episode.tolist() == keep.to_list()  # type: ignore[attr-defined]
    assert 0 < keep.len() < first.height  # 3 m drops some of the synthetic lane changes


def test_moving_away_from_the_target_lane_terminates(exid_store: Path) -> None:
    env = make_exid(store=exid_store, seed=3)
    obs, _ = env.reset()
    away = 3.0 if obs[0] >= 0 else -3.0
    total, steps = 0.0, 0
    while True:
        obs, r, term, trunc, _ = env.step([away * 2])  # clipped to the 3 m/s limit
        total += r
        steps += 1
        if term or trunc:
            break
    assert term and abs(obs[0]) > 10.0 and obs[C["lateral_velocity"]] == away
    assert r == 0.0 and steps < 100


def test_batched_lanes_agree_exactly_with_scalar_envs(exid_store: Path) -> None:
    n, seed = 3, 11
    venv = make_exid_batched(n, store=exid_store, seed=seed, max_steps=150)
    envs = [make_exid(store=exid_store, seed=seed + i, max_steps=150) for i in range(n)]
    np.testing.assert_array_equal(venv.reset()[0], np.stack([e.reset()[0] for e in envs]))
    rng = np.random.default_rng(1)
    done = np.zeros(n, dtype=bool)
    resets = 0
    for _ in range(400):
        a = rng.normal(0.0, 1.5, size=(n, 1))
        obs_b, rew_b, term_b, trunc_b, _ = venv.step(a)
        for i, env in enumerate(envs):
            if done[i]:
                o, r, te, tr = env.reset()[0], 0.0, False, False
                resets += 1
            else:
                o, r, te, tr, _ = env.step(a[i])
            np.testing.assert_array_equal(obs_b[i], o)
            assert (rew_b[i], term_b[i], trunc_b[i]) == (r, te, tr)
            done[i] = te or tr
    assert resets >= 3


def test_gymnasium_make_and_spec(exid_store: Path) -> None:
    env = gym.make(ENV_ID, store=str(exid_store), recordings=[0], seed=2)
    obs, _ = env.reset()
    assert obs.shape == (len(STATE_NAMES),)
    assert isinstance(env.action_space, gym.spaces.Box)
    assert np.all(env.action_space.high == 3.0)
    venv = gym.make_vec(
        ENV_ID, num_envs=2, vectorization_mode="vector_entry_point", store=str(exid_store)
    )
    assert venv.reset(seed=0)[0].shape == (2, len(STATE_NAMES))
    spec = get_spec(ENV_ID)
    assert spec.state_features[:4] == (
        "target_lane_distance",
        "lead_gap",
        "rear_gap",
        "lateral_overlap",
    )
    assert spec.constraint_features == ("target_lane_distance", "action_lateral_velocity")
    assert spec.beta == 5.0 and spec.dt == 0.04 and not spec.has_true_cost
    rows = spec.constraint_inputs(obs[None, :], np.array([[0.7]]))
    np.testing.assert_array_equal(rows, [[obs[0], 0.7]])
    recs = Store(exid_store).episodes().filter(pl.col("recording_id") == 0)["episode"].to_list()
    eps = make_exid(store=exid_store, recordings=[0]).core.data.ego_episode  # type: ignore[attr-defined]
    assert set(eps.tolist()) <= set(recs)


def _error(**kwargs: object) -> IclpipeError:
    with pytest.raises(IclpipeError) as info:
        make_exid(**kwargs)  # type: ignore[arg-type]
    assert info.value.what and info.value.fix
    return info.value


def test_bad_input_is_a_clear_error(exid_store: Path, highd_store: Path) -> None:
    e = _error(store=highd_store)
    assert "'highd'" in e.what and "source_kind" in e.what and "ingest exid" in e.fix
    assert "HighDCarFollowing" in e.fix
    assert "store=PATH" in _error().fix
    assert "7" in _error(store=exid_store, recordings=[7]).what
    assert "starts within 0.001 m" in _error(store=exid_store, max_start_distance=0.001).what
    assert "max_distance" in _error(store=exid_store, max_distance=0).what
    assert "fields" in _error(store=exid_store, reward=1).fix
    with pytest.raises(IclpipeError, match="not a usable lane change"):
        make_exid(store=exid_store).reset(options={"episode": 10**6})


def test_registry_makes_it_from_a_store(exid_store: Path) -> None:
    assert get_spec(ENV_ID).family == "exid"
    env = make(ENV_ID, store=exid_store, seed=8)
    venv = make_batched(ENV_ID, 2, seed=8, store=exid_store)
    np.testing.assert_array_equal(venv.reset()[0][0], env.reset()[0])
    assert gym.spec(ENV_ID).vector_entry_point == "iclpipe.envs.exid_lane:make_exid_batched"


def test_observations_lie_in_the_bounded_observation_space(exid_store: Path) -> None:
    venv = make_exid_batched(6, store=exid_store, seed=2)
    assert make_exid(store=exid_store).observation_space == venv.single_observation_space
    assert_random_actions_stay_in_bounds(venv, steps=400, limit=4.0, seed=0)
