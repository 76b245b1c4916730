"""Small trajectory stores for the feature-selection tests."""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np
import polars as pl

from iclpipe.store import Feature, write_store

PROVENANCE = {"source_kind": "test", "inputs": [], "parameters": {}}

MakeStore = Callable[..., Path]


def steps_frame(
    columns: Mapping[str, np.ndarray | pl.Series], episode_length: int = 25
) -> pl.DataFrame:
    n = len(next(iter(columns.values())))
    episode = np.arange(n) // episode_length
    step = np.arange(n) % episode_length
    last = (step == episode_length - 1) | (np.arange(n) == n - 1)
    return pl.DataFrame(
        {
            "episode": episode.astype(np.int64),
            "step": step.astype(np.int64),
            "t": step * 0.1,
            **{k: v for k, v in columns.items()},
            "terminated": np.zeros(n, dtype=bool),
            "truncated": last,
        }
    )


def feature(
    name: str, dtype: str = "float64", role: str = "state", nullable: bool = False
) -> Feature:
    return Feature(name, role, dtype, "1", f"test feature {name}", nullable=nullable)  # type: ignore[arg-type]


def store_maker(root: Path) -> MakeStore:
    def make(
        name: str, columns: Mapping[str, np.ndarray | pl.Series], features: list[Feature]
    ) -> Path:
        path = root / name
        write_store(path, steps_frame(columns), features=features, provenance=PROVENANCE)
        return path

    return make


def with_values(path: Path, column: str, values: Mapping[int, float]) -> Path:
    """Put values the writer refuses (NaN, inf) into a written store's column, as a store from
    another tool could hold them: the part file is rewritten and info.json drops the checksums
    (as stores from before checksums have none)."""
    part = next((path / "steps").glob("*.parquet"))
    df = pl.read_parquet(part)
    idx = list(values)
    series = df[column].scatter(idx, pl.Series([float(v) for v in values.values()]))
    df.with_columns(series.alias(column)).write_parquet(part)
    info = json.loads((path / "info.json").read_text())
    info.pop("files", None)
    info.pop("provenance_sha256", None)
    (path / "info.json").write_text(json.dumps(info))
    return path
