"""The writer's per-batch work (checks, episode rows) against plain polars definitions of it."""

from __future__ import annotations

import itertools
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
from iclpipe.store import EpisodeColumn, Store, StoreBatch, write_store

EXTRA = [EpisodeColumn("track_id", "int64", "track id in the recording")]


def _expected_episodes(steps: pl.DataFrame, given: pl.DataFrame | None) -> pl.DataFrame:
    """Episode rows by their definition: group_by sums and lengths, the caller's values first."""
    agg = steps.group_by("episode", maintain_order=True).agg(
        pl.len().cast(pl.Int64).alias("length"),
        pl.col("reward").sum().alias("return_sum"),
        (pl.col("cost").sum() if "cost" in steps.columns else pl.lit(None, pl.Float64)).alias(
            "cost_sum"
        ),
    )
    g = given if given is not None else agg.select("episode")
    out = agg.join(g, on="episode", how="left", maintain_order="left")
    cols = out.columns
    return out.select(
        "episode",
        "length",
        pl.col("source") if "source" in cols else pl.lit("test").alias("source"),
        pl.col("split") if "split" in cols else pl.lit("train").alias("split"),
        pl.coalesce(
            pl.col("return").cast(pl.Float64) if "return" in cols else pl.lit(None, pl.Float64),
            "return_sum",
        ).alias("return"),
        pl.coalesce(
            pl.col("cost").cast(pl.Float64) if "cost" in cols else pl.lit(None, pl.Float64),
            "cost_sum",
        ).alias("cost"),
        pl.col("outcome") if "outcome" in cols else pl.lit(None, pl.String).alias("outcome"),
        pl.col("track_id").cast(pl.Int64),
    )


@settings(
    max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    seed=st.integers(0, 2**32 - 1),
    n_episodes=st.integers(1, 60),
    n_batches=st.integers(1, 4),
    with_cost=st.booleans(),
    given_return=st.booleans(),
    given_source=st.booleans(),
)
def test_episode_rows_match_their_definition(
    tmp_path_factory: pytest.TempPathFactory,
    seed: int,
    n_episodes: int,
    n_batches: int,
    with_cost: bool,
    given_return: bool,
    given_source: bool,
) -> None:
    rng = np.random.default_rng(seed)
    lengths = rng.integers(1, 8, size=n_episodes)
    steps = random_steps(rng, lengths, with_cost=with_cost)
    given = pl.DataFrame(
        {"episode": np.arange(n_episodes), "track_id": rng.integers(0, 1000, n_episodes)}
    )
    if given_return:
        # Known for some episodes only: the computed sum fills in the rest.
        known = rng.random(n_episodes) < 0.5
        given = given.with_columns(
            pl.Series("return", np.where(known, rng.normal(size=n_episodes), np.nan)).fill_nan(None)
        )
    if given_source:
        given = given.with_columns(pl.format("test/{}", pl.col("episode")).alias("source"))
    bounds = np.unique(
        np.concatenate([[0, n_episodes], rng.integers(0, n_episodes, n_batches - 1)])
    )
    batches = [
        StoreBatch(
            steps.filter(pl.col("episode").is_between(a, b - 1)),
            given.filter(pl.col("episode").is_between(a, b - 1)),
        )
        for a, b in itertools.pairwise(bounds)
    ]
    out = tmp_path_factory.mktemp("eps") / "store"
    write_store(
        out,
        iter(batches),
        features=ALL_DTYPE_FEATURES,
        provenance=PROVENANCE,
        episode_columns=EXTRA,
    )
    assert_frame_equal(Store(out).episodes(), _expected_episodes(steps, given))


def _write(tmp_path: Path, steps: pl.DataFrame, episodes: pl.DataFrame | None) -> None:
    write_store(
        tmp_path / "s",
        StoreBatch(steps, episodes),
        features=ALL_DTYPE_FEATURES,
        provenance=PROVENANCE,
        episode_columns=EXTRA if episodes is not None and "track_id" in episodes.columns else (),
    )


@pytest.mark.parametrize(
    ("episodes", "message"),
    [
        (pl.DataFrame({"track_id": list(range(20))}), "no 'episode' column"),
        (
            pl.DataFrame({"episode": list(range(19)), "track_id": list(range(19))}),
            "other episodes than the steps",
        ),
        (
            pl.DataFrame({"episode": [*range(19), 25], "track_id": list(range(20))}),
            "other episodes than the steps",
        ),
        (
            pl.DataFrame(
                {"episode": [None, *range(1, 20)], "track_id": list(range(20))},
                schema={"episode": pl.Int64, "track_id": pl.Int64},
            ),
            "other episodes",
        ),
        (
            pl.DataFrame(
                {"episode": list(range(20)), "length": [1] * 20, "track_id": list(range(20))}
            ),
            "'length' differs",
        ),
    ],
)
def test_bad_episode_rows_are_rejected(
    tmp_path: Path, small_steps: pl.DataFrame, episodes: pl.DataFrame, message: str
) -> None:
    with pytest.raises(IclpipeError, match=message):
        _write(tmp_path, small_steps, episodes)
    assert not (tmp_path / "s").exists()


def test_given_lengths_and_other_integer_ids_are_accepted(
    tmp_path: Path, small_steps: pl.DataFrame
) -> None:
    lengths = small_steps.group_by("episode", maintain_order=True).len()["len"]
    eps = pl.DataFrame(
        {
            "episode": pl.Series(range(20), dtype=pl.Int32),
            "length": lengths,
            "track_id": list(range(20)),
        }
    )
    _write(tmp_path, small_steps, eps)
    assert Store(tmp_path / "s").episodes()["length"].to_list() == lengths.to_list()


def test_nullable_float_columns_take_nulls_but_not_nan(
    tmp_path: Path, small_steps: pl.DataFrame
) -> None:
    # gap_front is nullable and holds nulls: a NaN among them is still found (nulls are not NaN).
    assert small_steps["gap_front"].null_count() > 0
    _write(tmp_path, small_steps, None)
    row = int(small_steps["gap_front"].is_not_null().arg_true()[3])
    bad = small_steps.with_columns(small_steps["gap_front"].scatter(row, float("inf")))
    with pytest.raises(
        IclpipeError,
        match=r"'gap_front' has 1 NaN or infinite value\(s\) \(first at episode \d+, step \d+\)",
    ):
        write_store(tmp_path / "t", bad, features=ALL_DTYPE_FEATURES, provenance=PROVENANCE)
    # A null where the feature is not nullable names the first such row.
    nulls = small_steps.with_columns(small_steps["pos_x"].scatter([row, row + 1], None))
    ep, st = small_steps["episode"][row], small_steps["step"][row]
    with pytest.raises(
        IclpipeError,
        match=f"'pos_x' has 2 null value\\(s\\) \\(first at episode {ep}, step {st}\\)",
    ):
        write_store(tmp_path / "u", nulls, features=ALL_DTYPE_FEATURES, provenance=PROVENANCE)


def test_steps_must_restart_at_zero_in_each_episode(
    tmp_path: Path, small_steps: pl.DataFrame
) -> None:
    # Episode 1 starting at step 1 (its rows still increase by one) is not contiguous from 0.
    bad = small_steps.with_columns(
        pl.when(pl.col("episode") == 1)
        .then(pl.col("step") + 1)
        .otherwise(pl.col("step"))
        .alias("step")
    )
    with pytest.raises(
        IclpipeError,
        match="not contiguous from 0 within each episode \\(first at episode 1, step 1\\)",
    ):
        write_store(tmp_path / "s", bad, features=ALL_DTYPE_FEATURES, provenance=PROVENANCE)


def test_huge_finite_values_are_not_mistaken_for_inf(
    tmp_path: Path, small_steps: pl.DataFrame
) -> None:
    # Their sum overflows to inf, which sends the check to count value by value: none is bad.
    huge = small_steps.with_columns(pl.lit(1.7e308).alias("pos_x"))
    write_store(tmp_path / "s", huge, features=ALL_DTYPE_FEATURES, provenance=PROVENANCE)
    assert Store(tmp_path / "s").steps()["pos_x"].max() == 1.7e308


def test_row_groups_carry_episode_statistics_for_the_filter(
    tmp_path: Path, small_steps: pl.DataFrame
) -> None:
    # The reader pushes episode filters down to the row groups, which needs their min/max.
    batches = [small_steps.filter(pl.col("episode") // 5 == k) for k in range(4)]
    info = write_store(
        tmp_path / "s", iter(batches), features=ALL_DTYPE_FEATURES, provenance=PROVENANCE
    )
    meta = pq.ParquetFile(tmp_path / "s" / info.parts[0]).metadata
    assert meta.num_row_groups == 4
    names = [meta.schema.column(i).name for i in range(meta.num_columns)]
    for g in range(meta.num_row_groups):
        stats = meta.row_group(g).column(names.index("episode")).statistics
        assert stats is not None and (stats.min, stats.max) == (5 * g, 5 * g + 4)
