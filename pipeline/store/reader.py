"""Reader of trajectory stores: checked on opening, damaged files fail as two-part errors.

Opening a store runs the fast integrity check (`iclpipe.store.integrity`). Every read of data
(`steps`, `episodes`, `iter_episodes` and the lazy `scan_steps`/`scan_episodes`) first hashes
each file it touches against the sha256 info.json records, once per `Store`, so a changed byte
is an error naming the file rather than a wrong value; `head` reads a few rows with Parquet page
checksums verified instead. Files without a recorded hash (stores from before checksums) are
read by pyarrow, which raises on damage where polars can abort the process. Every read error
becomes an `IclpipeError`.
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Sequence
from pathlib import Path

import polars as pl
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from iclpipe import schemas
from iclpipe.errors import IclpipeError
from iclpipe.provenance import sha256_file
from iclpipe.store.atomic import is_temporary
from iclpipe.store.integrity import (
    READ_ERRORS,
    Failure,
    check_store,
    check_strings,
    damaged_store_error,
    error_text,
    hash_failure,
    read_parquet,
)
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
    """A finished trajectory store opened for reading (after the fast integrity check)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.info = read_info(self.path)
        check_store(self.path, self.info)
        self._intact: set[str] = set()
        """Files already hashed against their record by this reader."""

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
        """Lazy steps table, for queries that need pushdown (an episode filter reaches the
        Parquet row groups); every part file is hashed against its record first."""
        if columns is not None:
            self._check_columns(columns)
        if not all(self._hashed(rel) for rel in self.info.parts):
            return self.steps(episodes, columns).lazy()
        # glob=False: store paths are literal (a pipeline step's folder may hold `[`, `*`).
        lf = pl.scan_parquet([str(p) for p in self.part_paths()], glob=False)
        if episodes is not None:
            lf = lf.filter(pl.col("episode").is_in(list(episodes)))
        if columns is not None:
            lf = lf.select(list(columns))
        return lf

    def steps(
        self, episodes: Sequence[int] | None = None, columns: Sequence[str] | None = None
    ) -> pl.DataFrame:
        """The steps table (optionally some episodes and columns), each part file checked
        against its recorded sha256 before it is decoded."""
        cols = None
        if columns is not None:
            self._check_columns(columns)
            cols = list(dict.fromkeys(columns))
        frames = [self._read(rel, cols, episodes) for rel in self.info.parts]
        return frames[0] if len(frames) == 1 else pl.concat(frames)

    def scan_episodes(self) -> pl.LazyFrame:
        """Lazy episodes table, episodes.parquet hashed against its record first."""
        if not self._hashed(EPISODES_FILE):
            return self.episodes().lazy()
        return pl.scan_parquet(str(self.path / EPISODES_FILE), glob=False)

    def episodes(self) -> pl.DataFrame:
        """episodes.parquet, checked against its recorded sha256."""
        return self._read(EPISODES_FILE)

    def iter_episodes(self, columns: Sequence[str] | None = None) -> Iterator[pl.DataFrame]:
        """Each episode's steps in order, reading (and checking) one part file at a time."""
        carry: pl.DataFrame | None = None
        cols = None if columns is None else list(dict.fromkeys(["episode", *columns]))
        for rel in self.info.parts:
            df = self._read(rel, cols)
            if carry is not None:
                df = pl.concat([carry, df])
            if df.height == 0:
                continue
            last = df["episode"][-1]
            done, carry = df.filter(pl.col("episode") != last), df.filter(pl.col("episode") == last)
            yield from done.partition_by("episode", maintain_order=True)
        if carry is not None and carry.height:
            yield carry

    def head(self, n: int, *, episodes: bool = False) -> pl.DataFrame:
        """The first `n` rows of the steps (or episodes) table, reading no more than needed."""
        batches: list[pa.RecordBatch] = []
        schema: pa.Schema | None = None
        have = 0
        rels = [EPISODES_FILE] if episodes else self.info.parts
        table = pa.table({})
        for rel in rels:
            try:
                with pq.ParquetFile(self.path / rel, page_checksum_verification=True) as pf:
                    schema = schema or pf.schema_arrow
                    for batch in pf.iter_batches(batch_size=max(n - have, 1)):
                        batches.append(batch.slice(0, n - have))
                        have += batches[-1].num_rows
                        if have >= n:
                            break
                table = pa.Table.from_batches(batches, schema=schema)
                check_strings(table)
            except READ_ERRORS as e:
                raise self._damaged(rel, e) from None
            if have >= n:
                break
        return self._frame(rels[-1], table)

    def _hashed(self, rel: str) -> bool:
        """True when `rel` has a recorded sha256 and its bytes match it, False when nothing is
        recorded; a mismatch (or an unreadable file) raises the two-part damaged-store error."""
        if rel in self._intact:
            return True
        record = None if self.info.files is None else self.info.files.get(rel)
        if record is None:
            return False
        path = self.path / rel
        try:
            intact = path.stat().st_size == record.size and sha256_file(path) == record.sha256
        except OSError as e:
            raise self._damaged(rel, e) from None
        if not intact:
            raise damaged_store_error(self.path, [hash_failure(rel)])
        self._intact.add(rel)
        return True

    def _read(
        self,
        rel: str,
        columns: list[str] | None = None,
        episodes: Sequence[int] | None = None,
    ) -> pl.DataFrame:
        """One file as a frame, refused with a two-part error naming it when it is damaged.

        A file with a recorded sha256 is hashed first and then read by polars (fast, and safe
        on bytes known to be the writer's). A file without one is read by pyarrow.
        """
        path = self.path / rel
        if not self._hashed(rel):
            where = None
            if episodes is not None:
                where = pc.field("episode").isin(pa.array(list(episodes), pa.int64()))
            try:
                table = read_parquet(path, columns, where)
            except READ_ERRORS as e:
                raise self._damaged(rel, e) from None
            return self._frame(rel, table)
        try:
            lf = pl.scan_parquet(path, glob=False)
            if episodes is not None:
                lf = lf.filter(pl.col("episode").is_in(list(episodes)))
            if columns is not None:
                lf = lf.select(columns)
            return lf.collect()
        except (pl.exceptions.PolarsError, pl.exceptions.PanicException, OSError) as e:
            raise self._damaged(rel, e) from None

    def _frame(self, rel: str, table: pa.Table) -> pl.DataFrame:
        try:
            df = pl.from_arrow(table)
        except (pl.exceptions.PolarsError, pl.exceptions.PanicException) as e:
            raise self._damaged(rel, e) from None
        assert isinstance(df, pl.DataFrame)
        return df

    def _damaged(self, rel: str, error: BaseException) -> IclpipeError:
        return damaged_store_error(
            self.path, [Failure("parquet-readable", rel, f"cannot be read ({error_text(error)})")]
        )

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
