"""Constraint learning on the driving envs: expert preparation, boundary readers, bad input,
and tiny end-to-end runs of `learn` on synthetic highD/exiD stores."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from iclpipe.cli.app import run
from iclpipe.constraints.driving import (
    fill_absent,
    implied_time_gap,
    lane_change_quadrants,
    lane_change_sides,
    prepare_driving_expert,
    time_gap_ceiling,
    usable_episodes,
)
from iclpipe.constraints.learn_stage import LearnParams, learn
from iclpipe.demos.driving import DrivingRolloutsParams, driving_rollouts
from iclpipe.demos.synthetic_exid import ExiDSynthParams, synth_exid
from iclpipe.demos.synthetic_highd import HighDSynthParams, synth_highd
from iclpipe.envs.highway import GAP_ABSENT, THW_ABSENT
from iclpipe.envs.registry import get_spec, make_batched
from iclpipe.errors import IclpipeError
from iclpipe.ingest.exid import ExiDIngestParams, ingest_exid
from iclpipe.ingest.highd import HighDIngestParams, ingest_highd
from iclpipe.store import Store, StoreBatch, write_store

HIGHD = "iclpipe/HighDCarFollowing-v0"
EXID = "iclpipe/ExiDLaneChange-v0"
TINY = {
    "iterations": 1,
    "rl_epochs": 2,
    "adjust_outer": 2,
    "adjust_inner": 2,
    "episodes_per_epoch": 4,
    "eval_episodes": 4,
    "mixture_trajectories": 4,
    "flow_epochs": 1,
}


@pytest.fixture(scope="module")
def highd_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("drv_highd")
    synth_highd(HighDSynthParams(recordings=1, vehicles=12, seed=5, flow=2.0), root / "raw")
    ingest_highd(HighDIngestParams(data_dir=str(root / "raw")), root / "store")
    return root / "store"


@pytest.fixture(scope="module")
def exid_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("drv_exid")
    synth_exid(ExiDSynthParams(recordings=1, vehicles=20, seed=7), root / "raw")
    ingest_exid(ExiDIngestParams(data_dir=str(root / "raw" / "data")), root / "store")
    return root / "store"


def test_expert_fills_absent_values_as_the_env_observes_them(highd_store: Path) -> None:
    spec = get_spec(HIGHD)
    features = ("speed", "gap_front", "time_headway", "relative_speed", "time_to_collision")
    kwargs, steps = prepare_driving_expert(spec, highd_store, features)
    assert dict(kwargs) == {"store": str(highd_store)}
    assert steps.null_count().sum_horizontal().item() == 0
    egos = usable_episodes(spec, highd_store)
    assert sorted(steps["episode"].unique().to_list()) == sorted(egos.tolist())
    raw = Store(highd_store).steps(columns=["episode", "step", "has_front"])
    joined = steps.join(raw, on=["episode", "step"])
    absent = joined.filter(~pl.col("has_front"))
    assert absent.height > 0
    assert (absent["gap_front"] == GAP_ABSENT).all()
    assert (absent["time_headway"] == THW_ABSENT).all()
    assert (absent["relative_speed"] == 0.0).all()
    # The env's own step-0 observation of each ego: same "none ahead" values where nothing is ahead.
    names = list(spec.state_features)
    venv = make_batched(HIGHD, len(egos), seed=0, autoreset_mode="Disabled", store=str(highd_store))
    obs, _ = venv.reset(options={"episode": [int(e) for e in egos]})
    first = steps.filter(pl.col("step") == 0).sort("episode")
    order = np.argsort(egos)
    for name in ("gap_front", "time_headway", "relative_speed", "time_to_collision"):
        env_values = obs[order, names.index(name)]
        no_front = obs[order, names.index("has_front")] == 0
        assert np.array_equal(env_values[no_front], first[name].to_numpy()[no_front])
    # Where a vehicle is ahead, the env's gap matches the recorded one (rounding of the files).
    has = obs[order, names.index("has_front")] == 1
    np.testing.assert_allclose(
        obs[order, names.index("gap_front")][has],
        first["gap_front"].to_numpy()[has],
        rtol=0.02,
        atol=0.2,
    )


def test_fill_absent_exid_gaps() -> None:
    frame = pl.DataFrame(
        {"lead_gap": [None, 12.0], "rear_gap": [3.0, None]},
        schema={"lead_gap": pl.Float64, "rear_gap": pl.Float64},
    )
    out = fill_absent("exid", frame)
    assert out["lead_gap"].to_list() == [GAP_ABSENT, 12.0]
    assert out["rear_gap"].to_list() == [3.0, GAP_ABSENT]


def test_fill_absent_treats_vehicles_beyond_the_sensing_range_as_none() -> None:
    frame = pl.DataFrame(
        {
            "speed": [20.0, 25.0, 30.0],
            "lateral_velocity": [0.0, 0.0, 0.0],
            "gap_front": [50.0, 250.0, None],
            "has_front": [True, True, False],
            "front_speed": [18.0, 26.0, None],
            "relative_speed": [-2.0, 1.0, None],
            "time_headway": [2.5, 10.0, None],
            "time_to_collision": [25.0, None, None],
        }
    )
    out = fill_absent("highd", frame)
    assert out["gap_front"].to_list() == [50.0, GAP_ABSENT, GAP_ABSENT]
    assert out["has_front"].to_list() == [True, False, False]
    assert out["front_speed"].to_list() == [18.0, 25.0, 30.0]
    assert out["relative_speed"].to_list() == [-2.0, 0.0, 0.0]
    assert out["time_headway"].to_list() == [2.5, THW_ABSENT, THW_ABSENT]
    assert out["time_to_collision"].to_list() == [25.0, 100.0, 100.0]


def test_time_gap_ceiling_is_the_highest_boundary_the_expert_affords() -> None:
    # Two experts at 20 m/s, 10 steps each. Expert 0 keeps 1.5 s except a 0.8 s dip at step 0
    # (discount weight 1) and a 1.1 s dip at step 9 (weight 0.99^9); expert 1 keeps 2 s.
    thw = [0.8] + [1.5] * 8 + [1.1] + [2.0] * 10
    frame = pl.DataFrame(
        {
            "episode": [0] * 10 + [1] * 10,
            "step": list(range(10)) * 2,
            "speed": [20.0] * 20,
            "gap_front": [20.0 * t for t in thw],
        }
    )
    # Forbidding thw < tau costs the experts (on average) 0.5 for the 0.8 s step alone.
    assert time_gap_ceiling(frame, (20.0,), 0.4, 0.99)["20"] == pytest.approx(0.8)
    # With beta 0.6 the first dip fits, the second (0.5 + 0.5 * 0.99^9 = 0.957) does not.
    assert time_gap_ceiling(frame, (20.0,), 0.6, 0.99)["20"] == pytest.approx(1.1)
    # No expert step near 30 m/s has a vehicle ahead: no ceiling to read.
    assert time_gap_ceiling(frame, (30.0,), 0.6, 0.99)["30"] is None
    # Steps without a vehicle ahead (the "none ahead" gap value) never count.
    absent = frame.with_columns(pl.lit(GAP_ABSENT).alias("gap_front"))
    assert time_gap_ceiling(absent, (20.0,), 0.6, 0.99)["20"] is None


def test_lane_change_sides_compare_the_expert_with_its_mirror() -> None:
    frame = pl.DataFrame(
        {
            "target_lane_distance": [3.0, 4.0, -5.0, -1.0, 3.0],
            "action_lateral_velocity": [-1.0, -2.0, 1.5, 1.0, 0.1],
        }
    )
    sides = lane_change_sides(lambda p: (p[:, 0] * p[:, 1] > 0).astype(float), frame)
    assert sides["left"] == {"n": 2, "towards": 0.0, "away": 1.0}
    assert sides["right"] == {"n": 1, "towards": 0.0, "away": 1.0}
    none = lane_change_sides(lambda p: np.zeros(len(p)), frame.head(2))
    assert none["right"] == {"n": 0, "towards": None, "away": None}


def test_implied_time_gap_reads_a_known_boundary() -> None:
    def cost(p: np.ndarray) -> np.ndarray:  # forbidden below a 1.5 s time gap
        return 1.0 / (1.0 + np.exp(np.clip((p[:, 1] - 1.5 * p[:, 0]) / 0.5, -50, 50)))

    rows = implied_time_gap(cost, (20.0, 30.0), 200.0)
    assert [r["time_gap"] for r in rows] == pytest.approx([1.5, 1.5], abs=0.01)
    assert implied_time_gap(lambda p: np.zeros(len(p)), (20.0,), 100.0)[0]["time_gap"] is None
    assert implied_time_gap(lambda p: np.ones(len(p)), (20.0,), 100.0)[0]["time_gap"] is None


def test_quadrants_of_a_known_lane_change_constraint() -> None:
    q = lane_change_quadrants(lambda p: (p[:, 0] * p[:, 1] > 0).astype(float))
    assert q["away_top_right"] == q["away_bottom_left"] == 1.0
    assert q["towards_bottom_right"] == q["towards_top_left"] == 0.0


def test_learn_highd_writes_time_gap_and_figures(highd_store: Path, tmp_path: Path) -> None:
    m = learn(
        LearnParams(expert=str(highd_store), env="HighDCarFollowing", **TINY), tmp_path / "run"
    )
    assert m["beta"] == 0.1 and m["features"] == ["speed", "gap_front"]
    assert set(m["implied_time_gap"]) == {"20", "30"}
    assert set(m["time_gap_ceiling"]) == set(m["cost_at_zero_gap"]) == {"20", "30"}
    saved = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert saved["implied_time_gap"] == m["implied_time_gap"]
    params = json.loads((tmp_path / "run" / "params.json").read_text())
    assert params["resolved"]["env_kwargs"] == [["store", str(highd_store)]]
    for name in ("constraint", "accruals", "costs", "history"):
        assert (tmp_path / "run" / "figures" / f"{name}.png").stat().st_size > 1000
    # No true constraint: the learned cost on a box over the expert's range, true_cost null.
    assert m["verdict"] == "no true constraint" and m["true_satisfaction"] is None
    grid = pl.read_parquet(tmp_path / "run" / "grid.parquet")
    assert grid.columns == ["speed", "gap_front", "cost", "true_cost"] and grid.height == 2500
    assert grid["true_cost"].null_count() == grid.height


def test_learn_exid_reports_quadrants(exid_store: Path, tmp_path: Path) -> None:
    m = learn(LearnParams(expert=str(exid_store), env="ExiDLaneChange", **TINY), tmp_path / "run")
    assert m["beta"] == 5.0
    assert m["features"] == ["target_lane_distance", "action_lateral_velocity"]
    q = m["quadrant_costs"]
    assert all(0.0 <= q[k] <= 1.0 for k in ("away_top_right", "towards_top_left"))
    assert set(m["lane_change_sides"]) == {"left", "right"}
    assert (tmp_path / "run" / "figures" / "constraint.png").is_file()


def test_ipcl_on_highd_with_delta(highd_store: Path, tmp_path: Path) -> None:
    m = learn(
        LearnParams(
            expert=str(highd_store), env="HighDCarFollowing", method="ipcl", delta=0.5, **TINY
        ),
        tmp_path / "run",
    )
    assert m["method"] == "ipcl" and m["delta"] == 0.5


def test_exid_store_to_highd_env_is_a_clear_error(
    exid_store: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = run(
        [
            "learn",
            "--env",
            "HighDCarFollowing",
            "--expert",
            str(exid_store),
            "--out",
            str(tmp_path / "run"),
        ]
    )
    assert code == 1
    err = capsys.readouterr().err
    assert "exid" in err and "highD store" in err
    assert not (tmp_path / "run").exists()


def _no_usable_ego(src: Path, out: Path) -> None:
    """A highD store whose tracks all start mid-section with few steps (none is an ego)."""
    store = Store(src)
    steps = store.steps().filter(pl.col("step") >= pl.col("step").max().over("episode") - 5)
    steps = steps.with_columns(
        (pl.col("step") - pl.col("step").min().over("episode")).alias("step")
    )
    episodes = store.episodes().drop("length", strict=False)
    write_store(
        out,
        iter([StoreBatch(steps, episodes)]),
        features=store.features,
        provenance={"source_kind": "highd", "inputs": [], "parameters": {}},
        episode_columns=store.info.episode_columns,
    )


def test_no_usable_ego_track_is_a_clear_error(
    highd_store: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    _no_usable_ego(highd_store, tmp_path / "bad")
    code = run(
        [
            "learn",
            "--env",
            "HighDCarFollowing",
            "--expert",
            str(tmp_path / "bad"),
            "--out",
            str(tmp_path / "run"),
        ]
    )
    assert code == 1
    assert "no usable ego track" in capsys.readouterr().err
    with pytest.raises(IclpipeError, match="no usable ego"):
        usable_episodes(get_spec(HIGHD), tmp_path / "bad")


def test_replay_store_reproduces_the_recorded_speed(highd_store: Path, tmp_path: Path) -> None:
    info = driving_rollouts(
        DrivingRolloutsParams(store=str(highd_store), policy="replay", episodes=3, seed=1),
        tmp_path / "replay",
    )
    replay = Store(tmp_path / "replay")
    assert info.episodes == 3
    chosen = replay.info.provenance["parameters"]["training"]["episodes"]
    rec = Store(highd_store).steps(columns=["episode", "step", "speed"])
    for i, ep in enumerate(chosen):
        got = replay.steps(columns=["episode", "speed"]).filter(pl.col("episode") == i)["speed"]
        want = rec.filter(pl.col("episode") == ep).sort("step")["speed"]
        n = min(len(got), len(want))
        assert n > 20
        np.testing.assert_allclose(got.to_numpy()[:n], want.to_numpy()[:n], rtol=0.01)
    assert replay.info.provenance["source_kind"] == "rollouts"
    assert "collision" in replay.feature_names()
    nominal = driving_rollouts(
        DrivingRolloutsParams(store=str(highd_store), policy="random", episodes=2),
        tmp_path / "nominal",
    )
    assert nominal.episodes == 2


def test_unconstrained_nominal_records_executed_actions(highd_store: Path, tmp_path: Path) -> None:
    info = driving_rollouts(
        DrivingRolloutsParams(
            store=str(highd_store), policy="unconstrained", episodes=3, rl_epochs=1
        ),
        tmp_path / "nom",
    )
    training = info.provenance["parameters"]["training"]
    assert training["trainer"] == "ppo-unconstrained" and training["activation"] == "tanh"
    a = Store(tmp_path / "nom").steps(columns=["action_acceleration"])["action_acceleration"]
    assert a.min() >= -5.0 and a.max() <= 5.0


def test_feature_selection_with_icl_on_highd(highd_store: Path, tmp_path: Path) -> None:
    """KS2ST with ICL on the HighD env: the rounds train ICL in the env built from the store
    the expert was replayed in, and drive the nominal store's egos."""
    from iclpipe.features.selection import FeatureSelectionParams, select_features

    expert, nominal = tmp_path / "replay", tmp_path / "random"
    driving_rollouts(
        DrivingRolloutsParams(store=str(highd_store), policy="replay", episodes=3, seed=1), expert
    )
    driving_rollouts(
        DrivingRolloutsParams(store=str(highd_store), policy="random", episodes=3, seed=1), nominal
    )
    params = dict(
        expert=str(expert),
        nominal=str(nominal),
        with_icl=True,
        env="HighDCarFollowing",
        features=("speed", "gap_front", "has_front", "action_acceleration"),
        max_features=2,
        icl_iterations=1,
        icl_rl_epochs=1,
        icl_mixture_trajectories=2,
        full_order=True,
    )
    res = select_features(FeatureSelectionParams(**params))  # type: ignore[arg-type]
    ranked = [e["feature"] for e in res["ranking"]]
    assert len(ranked) == 2 and res["details"]["features"][ranked[1]]["round"] == 2
    again = select_features(FeatureSelectionParams(**params, env_store=str(highd_store)))  # type: ignore[arg-type]
    assert again["ranking"] == res["ranking"]  # the default env store is the replay's source
    # An expert store that does not name its source needs --env-store.
    bare = tmp_path / "bare"
    src = Store(expert)
    write_store(
        bare,
        StoreBatch(src.steps(), src.episodes()),
        features=list(src.info.features),
        provenance={"source_kind": "rollouts", "inputs": [], "parameters": {}},
    )
    with pytest.raises(IclpipeError, match="--env-store"):
        select_features(FeatureSelectionParams(**{**params, "expert": str(bare)}))  # type: ignore[arg-type]
