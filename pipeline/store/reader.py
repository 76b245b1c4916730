"""Lazy reader of trajectory stores (polars `scan_parquet` with episode filters pushed down)."""

from __future__ import annotations

import json
from collections.abc import Iterator, Sequence
from pathlib import Path

import polars as pl

from iclpipe import schemas
from iclpipe.errors import IclpipeError
from iclpipe.store.atomic import is_temporary
from iclpipe.store.schema import (
    EPISODES_FILE,
    FORMAT,
    FORMAT_VERSION,
    INFO_FILE,
    SCHEMA_FILE,
    Feature,
    StoreInfo,
)


def read_info(path: str | Path) -> StoreInfo:
    """Parse and schema-check a store's info.json, with a two-part error when it is unusable."""
    root = Path(path)
    if not root.exists():
        raise IclpipeError(
            f"store {root} does not exist", "check the path, or create it with `iclpipe ingest`"
        )
    if is_temporary(root):
        raise IclpipeError(
            f"{root} is an unfinished temporary folder of a store writer, not a store",
            "use the store's real path; this folder is removed by the next write",
        )
    info_path = root / INFO_FILE
    if not info_path.is_file():
        raise IclpipeError(
            f"{info_path} is missing: {root} is not a complete trajectory store",
            "re-create the store with `iclpipe ingest` (a store is published only once complete)",
        )
    try:
        obj = json.loads(info_path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise IclpipeError(
            f"{info_path} is not valid JSON ({e})",
            "the store is corrupt; re-create it with `iclpipe ingest`",
        ) from None
    if (
        isinstance(obj, dict)
        and obj.get("format") == FORMAT
        and obj.get("format_version") != FORMAT_VERSION
    ):
        raise IclpipeError(
            f"{info_path}: format_version {obj.get('format_version')!r} is not known to this iclpipe "
            f"(it reads version {FORMAT_VERSION})",
            "use an iclpipe release that reads that version, or re-create the store",
        )
    problems = schemas.errors(SCHEMA_FILE, obj)
    if problems:
        raise IclpipeError(
            f"{info_path} does not match the store schema: {problems[0]}"
            + (f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""),
            "the store is corrupt or was written by another tool; re-create it with `iclpipe ingest`",
        )
    return StoreInfo.from_json(obj)


class Store:
    """A finished trajectory store opened for reading."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.info = read_info(self.path)

    @property
    def features(self) -> list[Feature]:
        return self.info.features

    def feature_names(self, roles: tuple[str, ...] = ("state", "action", "context")) -> list[str]:
        return self.info.feature_names(roles)

    def part_paths(self) -> list[Path]:
        return [self.path / p for p in self.info.parts]

    def scan_steps(
        self, episodes: Sequence[int] | None = None, columns: Sequence[str] | None = None
    ) -> pl.LazyFrame:
        """Lazy steps table; an episode filter is pushed down to the Parquet row groups."""
        # glob=False: store paths are literal (a pipeline step's folder may hold `[`, `*`).
        lf = pl.scan_parquet([str(p) for p in self.part_paths()], glob=False)
        if episodes is not None:
            lf = lf.filter(pl.col("episode").is_in(list(episodes)))
        if columns is not None:
            self._check_columns(columns)
            lf = lf.select(list(columns))
        return lf

    def steps(
        self, episodes: Sequence[int] | None = None, columns: Sequence[str] | None = None
    ) -> pl.DataFrame:
        return self.scan_steps(episodes, columns).collect()

    def scan_episodes(self) -> pl.LazyFrame:
        return pl.scan_parquet(str(self.path / EPISODES_FILE), glob=False)

    def episodes(self) -> pl.DataFrame:
        return self.scan_episodes().collect()

    def iter_episodes(self, columns: Sequence[str] | None = None) -> Iterator[pl.DataFrame]:
        """Each episode's steps in order, reading one part file at a time."""
        carry: pl.DataFrame | None = None
        cols = None if columns is None else list(dict.fromkeys(["episode", *columns]))
        for part in self.part_paths():
            df = pl.read_parquet(part, columns=cols, glob=False)
            if carry is not None:
                df = pl.concat([carry, df])
            if df.height == 0:
                continue
            last = df["episode"][-1]
            done, carry = df.filter(pl.col("episode") != last), df.filter(pl.col("episode") == last)
            yield from done.partition_by("episode", maintain_order=True)
        if carry is not None and carry.height:
            yield carry

    def _check_columns(self, columns: Sequence[str]) -> None:
        have = set(self.info.step_columns())
        missing = [c for c in columns if c not in have]
        if missing:
            raise IclpipeError(
                f"store {self.path} has no column(s) {', '.join(missing)}",
                f"use columns of this store: {', '.join(self.info.step_columns())}",
            )

    def require_features(self, names: Sequence[str]) -> None:
        """Error listing what the store has when any of `names` is not one of its features."""
        have = self.feature_names()
        missing = [n for n in names if n not in have]
        if missing:
            raise IclpipeError(
                f"store {self.path} lacks feature(s) {', '.join(missing)}",
                f"it has: {', '.join(have)}",
            )
