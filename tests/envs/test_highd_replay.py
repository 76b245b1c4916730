"""HighD car-following env on a synthetic highD store: replay fidelity, dynamics, batching, errors."""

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

from iclpipe.envs import highd_replay
from iclpipe.envs.highd_replay import (
    ENV_ID,
    STATE_NAMES,
    HighDEnvParams,
    load_traffic,
    make_highd,
    make_highd_batched,
)
from iclpipe.envs.registry import get_spec, make, make_batched
from iclpipe.errors import IclpipeError
from iclpipe.store import Store

C = {n: i for i, n in enumerate(STATE_NAMES)}


def _recorded(store: Path, episodes: np.ndarray) -> list[pl.DataFrame]:
    steps = Store(store).steps(episodes=episodes.tolist()).sort("episode", "step")
    return [steps.filter(pl.col("episode") == int(e)) for e in episodes]


def test_replaying_the_recorded_actions_reproduces_speed_and_gap(highd_store: Path) -> None:
    venv = make_highd_batched(1, store=highd_store)
    egos = venv.core.tr.ego_episode  # type: ignore[attr-defined]
    assert egos.size == Store(highd_store).info.episodes  # synthetic tracks all cross the section
    venv = make_highd_batched(egos.size, store=highd_store, autoreset_mode="Disabled")
    recs = _recorded(highd_store, egos)
    lengths = np.array([r.height for r in recs])
    pad = lengths.max()

    def padded(col: str) -> np.ndarray:
        out = np.zeros((egos.size, pad))
        for i, r in enumerate(recs):
            out[i, : r.height] = r[col].fill_null(0.0).cast(pl.Float64).to_numpy()
        return out

    actions, speed, gap, has = (
        padded(c) for c in ("action_acceleration", "speed", "gap_front", "has_front")
    )
    # The env sees vehicles ahead up to its sensing range only.
    has = has * (gap <= highd_replay.SENSING_RANGE)
    obs, _ = venv.reset(options={"episode": egos.tolist()})
    worst_speed = worst_gap = 0.0
    compared_gaps = 0
    for k in range(pad):
        if k > 0:
            obs, _, term, trunc, _ = venv.step(actions[:, k - 1 : k])
            # No ego ends before its recorded track does (no collision, no early end).
            assert not np.any((term | trunc) & (k < lengths - 1))
        on = k < lengths
        np.testing.assert_array_equal(obs[on, C["has_front"]], has[on, k])
        worst_speed = max(
            worst_speed, float(np.max(np.abs(obs[on, C["speed"]] - speed[on, k]) / speed[on, k]))
        )
        g = on & (has[:, k] > 0)
        if g.any():
            compared_gaps += int(g.sum())
            worst_gap = max(
                worst_gap, float(np.max(np.abs(obs[g, C["gap_front"]] - gap[g, k]) / gap[g, k]))
            )
    assert compared_gaps > 1000
    assert worst_speed < 0.01 and worst_gap < 0.01, (worst_speed, worst_gap)


def test_first_observation_matches_the_store_columns(highd_store: Path) -> None:
    env = make_highd(store=highd_store)
    for e in env.core.tr.ego_episode[:10]:  # type: ignore[attr-defined]
        obs, _ = env.reset(options={"episode": int(e)})
        row = _recorded(highd_store, np.array([e]))[0].row(0, named=True)
        for name in ("x", "y", "speed", "acceleration", "lateral_velocity", "lane"):
            assert obs[C[name]] == pytest.approx(row[name], abs=1e-9), name
        if row["has_front"] and row["gap_front"] <= highd_replay.SENSING_RANGE:
            assert obs[C["gap_front"]] == pytest.approx(row["gap_front"], rel=0.005, abs=0.03)
            assert obs[C["front_speed"]] == pytest.approx(row["front_speed"], abs=0.02)
            assert obs[C["time_headway"]] == pytest.approx(row["time_headway"], abs=0.02)
        else:
            assert obs[C["gap_front"]] == highd_replay.GAP_ABSENT


def test_batched_lanes_agree_exactly_with_scalar_envs(highd_store: Path) -> None:
    n, seed = 3, 5
    venv = make_highd_batched(n, store=highd_store, seed=seed, recordings=[1, 2])
    envs = [make_highd(store=highd_store, seed=seed + i, recordings=[1, 2]) for i in range(n)]
    obs_b, _ = venv.reset()
    obs_s = [e.reset()[0] for e in envs]
    np.testing.assert_array_equal(obs_b, np.stack(obs_s))
    rng = np.random.default_rng(0)
    done = np.zeros(n, dtype=bool)
    resets = 0
    for _ in range(420):
        a = rng.normal(0.5, 2.0, size=(n, 1))
        obs_b, rew_b, term_b, trunc_b, _ = venv.step(a)
        for i, env in enumerate(envs):
            if done[i]:  # NEXT_STEP autoreset: this step resets the lane
                o, r, te, tr = env.reset()[0], 0.0, False, False
                resets += 1
            else:
                o, r, te, tr, _ = env.step(a[i])
            np.testing.assert_array_equal(obs_b[i], o)
            assert (rew_b[i], term_b[i], trunc_b[i]) == (r, te, tr)
            done[i] = te or tr
    assert resets >= 1


def test_disabled_lanes_stay_frozen_after_the_end(highd_store: Path) -> None:
    venv = make_highd_batched(2, store=highd_store, seed=1, autoreset_mode="Disabled", max_steps=5)
    venv.reset()
    for _ in range(5):
        obs, _, _, trunc, _ = venv.step(np.zeros((2, 1)))
    assert trunc.all() and np.all(obs[:, C["time_limit"]] == 1)
    obs2, rew, term, trunc2, _ = venv.step(np.ones((2, 1)))
    np.testing.assert_array_equal(obs2, obs)
    assert np.all(rew == 0) and trunc2.all() and not term.any()


def test_speeding_ends_in_collisions_or_at_the_section_end(highd_store: Path) -> None:
    egos = make_highd_batched(1, store=highd_store).core.tr.ego_episode  # type: ignore[attr-defined]
    venv = make_highd_batched(egos.size, store=highd_store, autoreset_mode="Disabled")
    obs, _ = venv.reset(options={"episode": egos.tolist()})
    x_end = venv.core.tr.x_end[venv.core.tr.ego_group]  # type: ignore[attr-defined]
    followed = obs[:, C["has_front"]] == 1
    ended = np.zeros(egos.size, dtype=bool)
    last = obs.copy()
    for _ in range(1000):
        obs, _, term, trunc, _ = venv.step(np.full((egos.size, 1), 5.0))
        last[~ended] = obs[~ended]
        assert not trunc.any()
        ended |= term
        if ended.all():
            break
    assert ended.all()
    collided = last[:, C["collision"]] == 1
    assert np.all(collided | (last[:, C["x"]] >= x_end))
    assert collided[followed].mean() > 0.5  # most egos that start behind a car run into it


def test_a_crash_forfeits_the_progress_not_made(highd_store: Path) -> None:
    egos = make_highd_batched(1, store=highd_store).core.tr.ego_episode  # type: ignore[attr-defined]
    venv = make_highd_batched(egos.size, store=highd_store, autoreset_mode="Disabled")
    obs, _ = venv.reset(options={"episode": egos.tolist()})
    tr = venv.core.tr  # type: ignore[attr-defined]
    x0, x_end = obs[:, C["x"]].copy(), tr.x_end[tr.ego_group]
    crashed = np.zeros(egos.size, dtype=bool)
    alive = np.ones(egos.size, dtype=bool)
    forfeits: list[float] = []
    for _ in range(1000):
        before = obs[:, C["x"]].copy()
        obs, rew, term, trunc, _ = venv.step(np.full((egos.size, 1), 5.0))
        now = alive & term & (obs[:, C["collision"]] == 1)
        span = x_end - x0
        progress = (obs[:, C["x"]] - before) / span
        remaining = (x_end - obs[:, C["x"]]) / span
        np.testing.assert_allclose(rew[now], progress[now] - remaining[now], rtol=1e-12)
        ok = alive & ~now & ~trunc
        np.testing.assert_allclose(rew[ok], progress[ok], rtol=1e-12, atol=1e-15)
        forfeits += remaining[now].tolist()
        crashed |= now
        alive &= ~(term | trunc)
        if not alive.any():
            break
    assert crashed.sum() >= 3 and min(forfeits) > 0.0


def test_observations_lie_in_the_bounded_observation_space(highd_store: Path) -> None:
    venv = make_highd_batched(8, store=highd_store, seed=3)
    env = make_highd(store=highd_store, seed=3)
    assert env.observation_space == venv.single_observation_space
    assert venv.observation_space.shape == (8, len(STATE_NAMES))
    assert_random_actions_stay_in_bounds(venv, steps=600, limit=6.0, seed=1)


def test_vehicles_beyond_the_sensing_range_read_as_none_ahead(highd_store: Path) -> None:
    store = Store(highd_store)
    steps = store.steps(columns=["episode", "step", "gap_front"])
    far = steps.filter(pl.col("gap_front") > highd_replay.SENSING_RANGE).filter(pl.col("step") == 0)
    near = steps.filter(pl.col("gap_front") <= highd_replay.SENSING_RANGE).filter(
        pl.col("step") == 0
    )
    env = make_highd(store=highd_store)
    usable = set(env.core.tr.ego_episode.tolist())  # type: ignore[attr-defined]
    checked = 0
    for frame, expect_front in ((far, False), (near, True)):
        for e in [int(e) for e in frame["episode"] if int(e) in usable][:5]:
            obs, _ = env.reset(options={"episode": e})
            assert bool(obs[C["has_front"]]) == expect_front
            assert obs[C["gap_front"]] <= highd_replay.SENSING_RANGE
            if not expect_front:
                assert obs[C["gap_front"]] == highd_replay.GAP_ABSENT
                assert obs[C["time_headway"]] == highd_replay.THW_ABSENT
            checked += 1
    assert checked >= 2


def test_braking_stops_without_reversing(highd_store: Path) -> None:
    env = make_highd(store=highd_store, seed=2, max_steps=300)
    env.reset()
    speeds, stopped = [], []
    while True:
        obs, _, term, trunc, _ = env.step([-5.0])
        speeds.append(obs[C["speed"]])
        stopped.append(obs[C["stopped"]])
        if term or trunc:
            break
    assert min(speeds) >= 0.0 and stopped[-1] == 1 and speeds[-1] == pytest.approx(0.0, abs=0.05)
    # A stopped ego is run into by the replayed (non-reacting) traffic or waits to the limit.
    assert term == bool(obs[C["collision"]])


def test_reaching_the_section_end_pays_about_one(highd_store: Path) -> None:
    env = make_highd(store=highd_store)
    ego = int(env.core.tr.ego_episode[0])  # type: ignore[attr-defined]
    rec = _recorded(highd_store, np.array([ego]))[0]
    env.reset(options={"episode": ego})
    total, k = 0.0, 0
    while True:
        a = rec["action_acceleration"][k] if k < rec.height else 0.0
        obs, r, term, trunc, _ = env.step([a])
        total += r
        k += 1
        if term or trunc:
            break
    assert term and not trunc and obs[C["collision"]] == 0 and obs[C["near_goal"]] == 1
    assert 1.0 <= total < 1.01


def test_time_limit_truncates(highd_store: Path) -> None:
    env = make_highd(store=highd_store, seed=0, max_steps=7)
    env.reset()
    for k in range(7):
        obs, _, term, trunc, _ = env.step([0.0])
        assert trunc == (k == 6) and not term
    assert obs[C["time_limit"]] == 1
    with pytest.raises(RuntimeError):
        env.step([0.0])


def test_seeded_resets_repeat_and_recordings_filter_egos(highd_store: Path) -> None:
    a = [make_highd(store=highd_store, seed=9).reset()[0] for _ in range(2)]
    np.testing.assert_array_equal(a[0], a[1])
    env = make_highd(store=highd_store, recordings=2)
    eps = Store(highd_store).episodes()
    rec2 = set(eps.filter(pl.col("recording_id") == 2)["episode"].to_list())
    assert set(env.core.tr.ego_episode.tolist()) == rec2  # type: ignore[attr-defined]


def test_gymnasium_make_and_spec(highd_store: Path) -> None:
    env = gym.make(ENV_ID, store=str(highd_store), recordings=[1], seed=4)
    obs, _ = env.reset()
    assert obs.shape == (len(STATE_NAMES),) and env.action_space.shape == (1,)
    venv = gym.make_vec(
        ENV_ID, num_envs=2, vectorization_mode="vector_entry_point", store=str(highd_store)
    )
    assert venv.reset(seed=0)[0].shape == (2, len(STATE_NAMES))
    spec = get_spec(ENV_ID)
    assert spec.id == ENV_ID and spec.state_features == STATE_NAMES
    assert spec.action_features == ("action_acceleration",) and spec.beta == 0.1
    assert spec.constraint_features == ("speed", "gap_front") and not spec.has_true_cost
    assert spec.dt == 0.04 == load_traffic(HighDEnvParams(store=str(highd_store))).dt
    rows = spec.constraint_inputs(obs[None, :], np.array([[1.0]]))
    np.testing.assert_array_equal(rows, [[obs[C["speed"]], obs[C["gap_front"]]]])
    absent = {f.name for f in spec.features if f.absent_unless == "has_front"}
    assert {"gap_front", "front_speed", "time_headway"} <= absent


def _error(**kwargs: object) -> IclpipeError:
    with pytest.raises(IclpipeError) as info:
        make_highd(**kwargs)  # type: ignore[arg-type]
    assert info.value.what and info.value.fix
    return info.value


def test_bad_input_is_a_clear_error(highd_store: Path, exid_store: Path, tmp_path: Path) -> None:
    e = _error(store=exid_store)
    assert "'exid'" in e.what and "source_kind" in e.what and "ingest highd" in e.fix
    assert "ExiDLaneChange" in e.fix
    assert "store=PATH" in _error().fix
    assert "does not exist" in _error(store=tmp_path / "nope").what
    e = _error(store=highd_store, recordings=[1, 99])
    assert "99" in e.what and "1, 2" in e.fix
    e = _error(store=highd_store, recordings=[2], min_steps=10**6)
    assert "recording(s) 2 has no usable ego track" in e.what
    assert "no usable ego track" in _error(store=highd_store, classes=("bus",)).what
    assert "start_margin" in _error(store=highd_store, start_margin=-1.0).what
    assert "fields" in _error(store=highd_store, speed_limit=3).fix
    env = make_highd(store=highd_store, recordings=[1])
    other = Store(highd_store).episodes().filter(pl.col("recording_id") == 2)["episode"][0]
    with pytest.raises(IclpipeError, match="not a usable ego"):
        env.reset(options={"episode": int(other)})
    with pytest.raises(IclpipeError, match="source_kind"):
        gym.make(ENV_ID, store=str(exid_store))


def test_registry_makes_it_from_a_store(highd_store: Path) -> None:
    spec = get_spec(ENV_ID)
    assert spec.family == "highd" and spec.state_features == STATE_NAMES
    env = make(ENV_ID, store=highd_store, seed=3)
    venv = make_batched(ENV_ID, 2, seed=3, autoreset_mode="Disabled", store=highd_store)
    np.testing.assert_array_equal(venv.reset()[0][0], env.reset()[0])
    assert gym.spec(ENV_ID).entry_point == "iclpipe.envs.highd_replay:make_highd"
    with pytest.raises(IclpipeError, match="none was given"):
        make(ENV_ID)
