"""Corrupt stores are rejected with the rule that failed."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import polars as pl
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from store_data import ALL_DTYPE_FEATURES, PROVENANCE

from iclpipe.cli.app import run
from iclpipe.store import Store, validate_store, write_store


@pytest.fixture
def store(tmp_path: Path, small_steps: pl.DataFrame) -> Path:
    write_store(tmp_path / "s", small_steps, features=ALL_DTYPE_FEATURES, provenance=PROVENANCE)
    return tmp_path / "s"


def _part(store: Path) -> Path:
    return store / json.loads((store / "info.json").read_text())["parts"][0]


def _rewrite_part(store: Path, fn) -> None:  # type: ignore[no-untyped-def]
    part = _part(store)
    table = pq.read_table(part)
    pq.write_table(fn(table), part)


def _rules(store: Path) -> set[str]:
    return {f.rule for f in validate_store(store)}


def test_valid_store_passes(store: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert validate_store(store) == []
    assert run(["store", "validate", str(store)]) == 0


def test_truncated_parquet(store: Path, capsys: pytest.CaptureFixture[str]) -> None:
    part = _part(store)
    data = part.read_bytes()
    part.write_bytes(data[: len(data) // 2])
    assert "parquet-readable" in _rules(store)
    assert run(["store", "validate", str(store)]) == 1
    assert "parquet-readable" in capsys.readouterr().err


def test_info_missing(store: Path) -> None:
    (store / "info.json").unlink()
    assert _rules(store) == {"info-present"}


def test_info_not_json(store: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (store / "info.json").write_text("{not json")
    assert _rules(store) == {"info-json"}
    assert run(["store", "info", str(store)]) == 1
    err = capsys.readouterr().err
    assert "not valid JSON" in err and "what to do" in err


def test_unknown_format_version(store: Path) -> None:
    obj = json.loads((store / "info.json").read_text())
    obj["format_version"] = 7
    (store / "info.json").write_text(json.dumps(obj))
    assert _rules(store) == {"format-version"}


def test_column_missing(store: Path) -> None:
    _rewrite_part(store, lambda t: t.drop_columns(["pos_x"]))
    failures = validate_store(store)
    assert any(f.rule == "columns-required" and f.column == "pos_x" for f in failures)


def test_wrong_dtype(store: Path) -> None:
    def cast(t: pa.Table) -> pa.Table:
        i = t.schema.get_field_index("lane")
        return t.set_column(i, pa.field("lane", pa.float64()), t.column("lane").cast(pa.float64()))

    _rewrite_part(store, cast)
    failures = validate_store(store)
    assert any(f.rule == "columns-dtype" and f.column == "lane" for f in failures)


def test_duplicated_episode_step(store: Path) -> None:
    def dup(t: pa.Table) -> pa.Table:
        df = pl.from_arrow(t)
        assert isinstance(df, pl.DataFrame)
        df = pl.concat([df.slice(0, 3), df.slice(2, 1), df.slice(3)])
        return df.to_arrow().cast(t.schema)

    _rewrite_part(store, dup)
    failures = validate_store(store)
    ordered = [f for f in failures if f.rule == "steps-ordered"]
    assert ordered and ordered[0].episode == 0 and ordered[0].step == 2


def test_nan_where_not_allowed(store: Path) -> None:
    def nan(t: pa.Table) -> pa.Table:
        df = pl.from_arrow(t)
        assert isinstance(df, pl.DataFrame)
        df = df.with_columns(
            pos_x=pl.when((pl.col("episode") == 4) & (pl.col("step") == 1))
            .then(float("nan"))
            .otherwise(pl.col("pos_x"))
        )
        return df.to_arrow().cast(t.schema)

    _rewrite_part(store, nan)
    failures = [f for f in validate_store(store) if f.rule == "values-finite"]
    assert (
        failures
        and failures[0].column == "pos_x"
        and failures[0].episode == 4
        and failures[0].step == 1
    )


def test_null_where_not_allowed(store: Path) -> None:
    def null(t: pa.Table) -> pa.Table:
        df = pl.from_arrow(t)
        assert isinstance(df, pl.DataFrame)
        df = df.with_columns(
            lane=pl.when(pl.col("episode") == 2).then(None).otherwise(pl.col("lane"))
        )
        return df.to_arrow().cast(t.schema)

    _rewrite_part(store, null)
    failures = [f for f in validate_store(store) if f.rule == "values-not-null"]
    assert (
        failures
        and failures[0].column == "lane"
        and failures[0].episode == 2
        and failures[0].step == 0
    )


def test_episode_lengths_mismatch(store: Path) -> None:
    eps = pl.read_parquet(store / "episodes.parquet").with_columns(length=pl.col("length") + 1)
    eps.write_parquet(store / "episodes.parquet")
    assert "episodes-lengths" in _rules(store)


def test_missing_part_file(store: Path) -> None:
    _part(store).unlink()
    assert "files-present" in _rules(store)


def test_validate_json_output(store: Path, capsys: pytest.CaptureFixture[str]) -> None:
    shutil.copy(store / "info.json", store / "info.bak")
    (store / "info.json").unlink()
    assert run(["store", "validate", str(store), "--json"]) == 1
    out = json.loads(capsys.readouterr().out)
    assert out["valid"] is False and out["failures"][0]["rule"] == "info-present"
    assert Store is not None
