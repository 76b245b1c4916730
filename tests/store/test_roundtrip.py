from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import polars as pl
import pyarrow.parquet as pq
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from polars.testing import assert_frame_equal
from store_data import ALL_DTYPE_FEATURES, PROVENANCE, random_steps

from iclpipe.errors import IclpipeError
from iclpipe.store import EpisodeColumn, Store, StoreBatch, validate_store, write_store


@settings(
    max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    n_episodes=st.integers(1, 10_000),
    max_len=st.integers(1, 6),
    seed=st.integers(0, 2**32 - 1),
    n_batches=st.integers(1, 4),
    with_cost=st.booleans(),
)
def test_round_trip_identical(
    tmp_path_factory: pytest.TempPathFactory,
    n_episodes: int,
    max_len: int,
    seed: int,
    n_batches: int,
    with_cost: bool,
) -> None:
    rng = np.random.default_rng(seed)
    lengths = rng.integers(1, max_len + 1, size=n_episodes)
    steps = random_steps(rng, lengths, with_cost=with_cost)
    # Split into batches at episode boundaries, as a streaming ingest would.
    cuts = (
        np.sort(
            rng.choice(
                np.arange(1, n_episodes), size=min(n_batches - 1, n_episodes - 1), replace=False
            )
        )
        if n_episodes > 1
        else []
    )
    bounds = [0, *[int(c) for c in cuts], n_episodes]
    batches = [
        steps.filter(pl.col("episode").is_between(a, b - 1)) for a, b in itertools.pairwise(bounds)
    ]
    out = tmp_path_factory.mktemp("rt") / "store"
    info = write_store(out, iter(batches), features=ALL_DTYPE_FEATURES, provenance=PROVENANCE)
    assert info.episodes == n_episodes and info.steps == steps.height
    store = Store(out)
    assert_frame_equal(store.steps(), steps, check_dtypes=True)
    eps = store.episodes()
    assert eps["length"].to_list() == lengths.tolist()
    np.testing.assert_allclose(
        eps["return"].to_numpy(),
        steps.group_by("episode", maintain_order=True)
        .agg(pl.col("reward").sum())["reward"]
        .to_numpy(),
    )
    assert validate_store(out) == []


def test_metadata_survives_round_trip(tmp_path: Path, small_steps: pl.DataFrame) -> None:
    write_store(tmp_path / "s", small_steps, features=ALL_DTYPE_FEATURES, provenance=PROVENANCE)
    info = json.loads((tmp_path / "s" / "info.json").read_text())
    by_name = {f["name"]: f for f in info["features"]}
    for f in ALL_DTYPE_FEATURES:
        assert by_name[f.name] == f.to_json()
    schema = pq.read_schema(tmp_path / "s" / info["parts"][0])
    for f in ALL_DTYPE_FEATURES:
        meta = schema.field(f.name).metadata
        assert meta[b"role"].decode() == f.role
        assert meta[b"unit"].decode() == f.unit
        assert meta[b"description"].decode() == f.description
        assert meta[b"nullable"] == (b"true" if f.nullable else b"false")
    # Store() rebuilds the same features from info.json.
    assert Store(tmp_path / "s").features == ALL_DTYPE_FEATURES


def test_episode_filter_and_columns(tmp_path: Path, small_steps: pl.DataFrame) -> None:
    write_store(tmp_path / "s", small_steps, features=ALL_DTYPE_FEATURES, provenance=PROVENANCE)
    store = Store(tmp_path / "s")
    got = store.steps(episodes=[3, 7], columns=["episode", "step", "pos_x"])
    want = small_steps.filter(pl.col("episode").is_in([3, 7])).select("episode", "step", "pos_x")
    assert_frame_equal(got, want)
    with pytest.raises(IclpipeError, match="no column"):
        store.steps(columns=["nope"])
    eps = list(store.iter_episodes())
    assert len(eps) == 20 and all(e["episode"].n_unique() == 1 for e in eps)


def test_rolls_over_into_parts(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    steps = random_steps(rng, np.full(200, 50))
    batches = [steps.filter(pl.col("episode") // 20 == i) for i in range(10)]
    info = write_store(
        tmp_path / "s",
        iter(batches),
        features=ALL_DTYPE_FEATURES,
        provenance=PROVENANCE,
        target_part_bytes=20_000,
    )
    assert len(info.parts) > 1
    assert_frame_equal(Store(tmp_path / "s").steps(), steps)
    assert validate_store(tmp_path / "s") == []


def test_episode_extra_columns(tmp_path: Path, small_steps: pl.DataFrame) -> None:
    eps = pl.DataFrame(
        {
            "episode": list(range(20)),
            "source": [f"test/{i}" for i in range(20)],
            "track_id": list(range(100, 120)),
        }
    )
    write_store(
        tmp_path / "s",
        StoreBatch(small_steps, eps),
        features=ALL_DTYPE_FEATURES,
        provenance=PROVENANCE,
        episode_columns=[EpisodeColumn("track_id", "int64", "track id in the recording")],
    )
    got = Store(tmp_path / "s").episodes()
    assert got["track_id"].to_list() == list(range(100, 120))
    assert got["source"][5] == "test/5"


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda df: df.drop("pos_x"), "missing pos_x"),
        (lambda df: df.with_columns(extra=pl.lit(1)), "undeclared extra"),
        (
            lambda df: df.with_columns(
                pos_x=pl.when(pl.col("step") == 2).then(float("nan")).otherwise(pl.col("pos_x"))
            ),
            "NaN or infinite",
        ),
        (
            lambda df: df.with_columns(
                lane=pl.when(pl.col("step") == 1).then(None).otherwise(pl.col("lane"))
            ),
            "null",
        ),
        (
            lambda df: df.with_columns(
                step=pl.when(pl.col("step") == 1).then(5).otherwise(pl.col("step"))
            ),
            "not contiguous",
        ),
        (lambda df: df.reverse(), "not ordered"),
        (lambda df: df.with_columns(pos_x=pl.lit("a")), "cannot be cast"),
    ],
)
def test_writer_rejects_bad_frames(
    tmp_path: Path, small_steps: pl.DataFrame, mutate, message: str
) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(IclpipeError, match=message):
        write_store(
            tmp_path / "s", mutate(small_steps), features=ALL_DTYPE_FEATURES, provenance=PROVENANCE
        )
    assert not (tmp_path / "s").exists()
    assert list(tmp_path.iterdir()) == []


def test_refuses_overwrite_without_force(tmp_path: Path, small_steps: pl.DataFrame) -> None:
    write_store(tmp_path / "s", small_steps, features=ALL_DTYPE_FEATURES, provenance=PROVENANCE)
    with pytest.raises(IclpipeError, match="already exists"):
        write_store(tmp_path / "s", small_steps, features=ALL_DTYPE_FEATURES, provenance=PROVENANCE)
    half = small_steps.filter(pl.col("episode") < 5)
    write_store(
        tmp_path / "s", half, features=ALL_DTYPE_FEATURES, provenance=PROVENANCE, force=True
    )
    assert Store(tmp_path / "s").info.episodes == 5


def test_empty_input_is_an_error(tmp_path: Path) -> None:
    with pytest.raises(IclpipeError, match="nothing to write"):
        write_store(tmp_path / "s", iter([]), features=ALL_DTYPE_FEATURES, provenance=PROVENANCE)
    assert not (tmp_path / "s").exists()


def test_paths_with_glob_characters(tmp_path: Path, small_steps: pl.DataFrame) -> None:
    # Pipeline step folders are named like `learn[env=A,seed=1]`: paths are never globs.
    out = tmp_path / "expert[env=A,seed=1]*" / "store"
    write_store(out, small_steps, features=ALL_DTYPE_FEATURES, provenance=PROVENANCE)
    store = Store(out)
    assert_frame_equal(store.steps(), small_steps)
    assert store.episodes().height == 20
    assert len(list(store.iter_episodes())) == 20
    assert validate_store(out) == []
