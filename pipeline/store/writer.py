"""Streaming, atomic writer of trajectory stores.

The writer takes one polars DataFrame or an iterator of batches (each a whole number of
episodes), checks each batch as it arrives (columns, dtypes, order, contiguity, finiteness),
streams it into rolling Parquet part files inside a temporary sibling folder, and publishes
the folder only after info.json, the last file, is written. A crash at any point leaves the
previous store (or none) in place.

Every file's size and sha256 are taken from the bytes as they are written and recorded in
info.json with a hash of the provenance, which readers check; Parquet pages also carry CRC32
checksums, which `store validate` verifies on every page it decodes.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.parquet as pq

from iclpipe.errors import IclpipeError
from iclpipe.provenance import code_version, utc_now
from iclpipe.store.atomic import atomic_dir, fsync_dir
from iclpipe.store.schema import (
    EPISODES_FILE,
    FLOAT_DTYPES,
    INFO_FILE,
    POLARS_TYPES,
    STANDARD_EPISODE_COLUMNS,
    STEPS_DIR,
    EpisodeColumn,
    Feature,
    FileRecord,
    StoreInfo,
    provenance_digest,
)

TARGET_PART_BYTES = 128 * 1024 * 1024
ROW_GROUP_ROWS = 128 * 1024
# A single huge frame is written in slices of this many rows, so memory stays bounded by the
# caller's frame rather than doubling it inside Arrow.
SLICE_ROWS = 1024 * 1024
STATS_COLUMNS = ("episode", "step")
"""Columns whose Parquet row groups carry min/max statistics (what readers filter on)."""
_checksums = True
"""Record sizes, sha256 and page CRCs; off only to measure what recording them costs."""


class _HashingFile:
    """A binary file that hashes every byte written to it, so a part file is hashed while
    pyarrow streams it out rather than read back afterwards."""

    def __init__(self, path: Path, hashing: bool) -> None:
        self._file = open(path, "wb")  # noqa: SIM115 - closed in close()
        self._hash = hashlib.sha256() if hashing else None

    def write(self, data: Any) -> int:
        if self._hash is not None:
            self._hash.update(data)
        return self._file.write(data)

    def tell(self) -> int:
        return self._file.tell()

    def flush(self) -> None:
        self._file.flush()

    def fileno(self) -> int:
        return self._file.fileno()

    @property
    def closed(self) -> bool:
        return self._file.closed

    def close(self) -> None:
        self._file.close()

    def finish(self, durable: bool) -> FileRecord | None:
        """Flush (and fsync when `durable`), close, and return the file's size and sha256."""
        self._file.flush()
        if durable:
            os.fsync(self._file.fileno())
        size = self._file.tell()
        self._file.close()
        return None if self._hash is None else FileRecord(size, self._hash.hexdigest())


@dataclass(frozen=True)
class StoreBatch:
    """Steps of one or more whole episodes, with their episode rows when the caller has them."""

    steps: pl.DataFrame
    """Columns: episode, step, t, every feature, reward/cost (if declared), terminated, truncated."""
    episodes: pl.DataFrame | None = None
    """One row per episode of `steps`: `episode` plus any standard or declared extra columns."""


def _check_columns(df: pl.DataFrame, expected: list[str], where: str) -> None:
    _check_names(df.columns, expected, where)


def _check_names(names: list[str], expected: list[str], where: str) -> None:
    have = set(names)
    missing = [c for c in expected if c not in have]
    extra = [c for c in names if c not in set(expected)]
    if missing or extra:
        parts = []
        if missing:
            parts.append(f"missing {', '.join(missing)}")
        if extra:
            parts.append(f"undeclared {', '.join(extra)}")
        raise IclpipeError(
            f"{where}: columns do not match the declared features ({'; '.join(parts)})",
            "declare every feature column (name, role, dtype, unit, description) and supply all of them",
        )


def _cast(df: pl.DataFrame, dtypes: Mapping[str, str], where: str) -> pl.DataFrame:
    # `df.schema` builds a new Schema on every access: take it once, not once per column.
    schema = df.schema
    if list(schema) == list(dtypes) and all(
        schema[n] == POLARS_TYPES[dt] for n, dt in dtypes.items()
    ):
        # Already in order and of the declared dtypes (the ingests build them so): a select
        # would only cost a pass of the expression engine per batch.
        return df
    exprs = []
    for name, dt in dtypes.items():
        target = POLARS_TYPES[dt]
        if schema[name] == target:
            exprs.append(pl.col(name))
        else:
            exprs.append(pl.col(name).cast(target, strict=True))
    try:
        return df.select(exprs)
    except pl.exceptions.PolarsError as e:
        raise IclpipeError(
            f"{where}: a column cannot be cast to its declared dtype ({e})",
            "fix the column's values or declare the dtype it really has",
        ) from None


def _first_bad_row(df: pl.DataFrame, mask: np.ndarray) -> str:
    idx = int(np.flatnonzero(mask)[0])
    return f"episode {df['episode'][idx]}, step {df['step'][idx]}"


@dataclass(frozen=True)
class _Runs:
    """Where each episode of a checked batch starts: what the episode rows are computed from."""

    ids: np.ndarray
    starts: np.ndarray
    lengths: np.ndarray


def _check_batch(df: pl.DataFrame, info: StoreInfo, last_episode: int | None, where: str) -> _Runs:
    """Order, contiguity, nulls and finiteness of a batch; returns its episodes' runs.

    In numpy on the batch's own buffers: the rows are already ordered by episode, so each
    check is a pass over one column, without the expression engine's per-batch dispatch.
    """
    if df.height == 0:
        empty = np.empty(0, dtype=np.int64)
        return _Runs(empty, empty, empty)
    if df["episode"].null_count() or df["step"].null_count():
        raise IclpipeError(
            f"{where}: episode or step is null", "give every row an episode and step"
        )
    ep = df["episode"].to_numpy()
    st = df["step"].to_numpy()
    if last_episode is not None and ep[0] <= last_episode:
        raise IclpipeError(
            f"{where}: episode {ep[0]} does not follow episode {last_episode} of the previous batch",
            "yield episodes in increasing id order, each episode whole in one batch",
        )
    back = ep[1:] < ep[:-1]
    if back.any():
        raise IclpipeError(
            f"{where}: rows are not ordered by episode (first at {_first_bad_row(df, np.concatenate([[False], back]))})",
            "sort the rows by (episode, step)",
        )
    new_episode = np.empty(len(ep), dtype=bool)
    new_episode[0] = True
    np.not_equal(ep[1:], ep[:-1], out=new_episode[1:])
    # Steps count 0, 1, ... within each episode: 0 where an episode starts, else one more than
    # the row before. The first row failing this is the first row whose step differs from its
    # index within the episode (every row before it is right).
    bad = np.empty(len(st), dtype=bool)
    bad[0] = st[0] != 0
    np.not_equal(st[1:], st[:-1] + 1, out=bad[1:])
    bad[new_episode] = st[new_episode] != 0
    if bad.any():
        raise IclpipeError(
            f"{where}: steps are not contiguous from 0 within each episode "
            f"(first at {_first_bad_row(df, bad)}); each episode must be whole in one batch",
            "sort by (episode, step), number steps 0..length-1 and keep each episode in one batch",
        )
    nullable = info.nullable_columns()
    for name, dt in info.step_dtypes().items():
        col = df[name]
        nulls = col.null_count()
        if nulls and name not in nullable:
            _bad_values(df, name, nulls, "null", where)
        # NaN and inf propagate through a sum (nulls are skipped): a finite sum, one pass without
        # copies, proves the column finite; only a sum that is not (or overflowed) is counted.
        if dt in FLOAT_DTYPES and not math.isfinite(col.sum()):
            nonfinite = int((~col.is_finite()).sum())
            if nonfinite:
                _bad_values(df, name, nonfinite, "nonfinite", where)
    starts = np.flatnonzero(new_episode)
    return _Runs(ep[starts], starts, np.diff(np.append(starts, len(ep))))


def _bad_values(df: pl.DataFrame, name: str, n: int, kind: str, where: str) -> None:
    col = df[name]
    mask = (
        col.is_null().to_numpy()
        if kind == "null"
        else (~col.is_finite()).fill_null(False).to_numpy()
    )
    what = "null" if kind == "null" else "NaN or infinite"
    raise IclpipeError(
        f"{where}: column {name!r} has {n} {what} value(s) (first at {_first_bad_row(df, mask)})",
        "declare the feature nullable (null = absent) or fix the values; NaN and inf are never stored",
    )


def _episode_rows(
    steps: pl.DataFrame,
    runs: _Runs,
    given: pl.DataFrame | None,
    info: StoreInfo,
    source_kind: str,
    where: str,
) -> pl.DataFrame:
    """The batch's episodes.parquet rows: the caller's columns, lengths and sums from the steps.

    Lengths come from the runs `_check_batch` found; only reward and cost sums, where the store
    has them, take a polars group_by (its summation order is what stores have always held).
    """
    n = runs.ids.size
    computed: dict[str, pl.Series] = {"length": pl.Series("length", runs.lengths, pl.Int64)}
    sums = [c for c, has in (("reward", info.has_reward), ("cost", info.has_cost)) if has]
    if sums:
        agg = steps.group_by("episode", maintain_order=True).agg(pl.col(c).sum() for c in sums)
        for c in sums:
            name = "return" if c == "reward" else "cost"
            computed[name] = agg[c].cast(pl.Float64).alias(name)
    if given is None:
        given = pl.DataFrame({"episode": runs.ids})
    if "episode" not in given.columns:
        raise IclpipeError(f"{where}: the episodes frame has no 'episode' column", "add it")
    if given.schema["episode"] != pl.Int64:
        given = given.with_columns(pl.col("episode").cast(pl.Int64))
    given_ids = given["episode"].to_numpy()
    if (
        given.height != n
        or given["episode"].null_count()
        or not np.array_equal(given_ids, runs.ids)
    ):
        raise IclpipeError(
            f"{where}: the episodes frame lists other episodes than the steps "
            f"({given.height} rows vs {n} episodes in the steps)",
            "give exactly one episode row per episode in the batch, in the same order",
        )
    if "length" in given.columns and not given["length"].cast(pl.Int64).equals(computed["length"]):
        raise IclpipeError(
            f"{where}: an episode's 'length' differs from its number of step rows",
            "drop the length column (it is computed) or fix it",
        )
    have = set(given.columns)
    cols = {name: given.get_column(name) for name in given.columns}
    cols["length"] = computed["length"]
    for name, value in (("source", source_kind), ("split", "train"), ("outcome", None)):
        if name not in have:
            cols[name] = _repeat(name, value, pl.String, n)
    for name in ("return", "cost"):
        own = cols[name].cast(pl.Float64) if name in have else None
        sum_ = computed.get(name)
        if own is None:
            cols[name] = sum_ if sum_ is not None else _repeat(name, None, pl.Float64, n)
        elif sum_ is not None:
            # Computed sums fill in where the caller did not know the value.
            cols[name] = pl.select(pl.coalesce(own, sum_)).to_series().alias(name)
        else:
            cols[name] = own
    dtypes = info.episode_dtypes()
    _check_names(list(cols), list(dtypes), f"{where} (episodes)")
    # Built in the declared order from its columns: no frame operations per batch.
    return _cast(pl.DataFrame([cols[name] for name in dtypes]), dtypes, f"{where} (episodes)")


def _repeat(name: str, value: Any, dtype: pl.DataType | type[pl.DataType], n: int) -> pl.Series:
    return pl.Series(name, [value], dtype=dtype).new_from_index(0, n)


class _PartWriter:
    """Rolling Parquet part files of about TARGET_PART_BYTES each."""

    def __init__(self, folder: Path, schema: pa.Schema, target_bytes: int, durable: bool) -> None:
        self.folder = folder
        self.schema = schema
        self.target_bytes = target_bytes
        self.durable = durable
        self.parts: list[str] = []
        self.records: dict[str, FileRecord] = {}
        self._file: _HashingFile | None = None
        self._writer: pq.ParquetWriter | None = None

    def _open(self) -> None:
        rel = f"{STEPS_DIR}/part-{len(self.parts):05d}.parquet"
        self.parts.append(rel)
        self._file = _HashingFile(self.folder / rel, _checksums)
        # Dictionary encoding pays off for ids, flags and lanes but not for float features, which
        # are nearly all distinct: trying it per row group costs several times the whole write.
        dictionary = [f.name for f in self.schema if not pa.types.is_floating(f.type)]
        # Row-group statistics serve the reader's episode filter (pushed down to the row groups);
        # features span every row group alike, where min/max per column skip nothing, and
        # computing them was a fifth of the write's CPU time on a highD ingest.
        stats = [n for n in STATS_COLUMNS if n in self.schema.names]
        self._writer = pq.ParquetWriter(
            self._file,
            self.schema,
            compression="snappy",
            use_dictionary=dictionary,
            write_statistics=stats,
            write_page_checksum=_checksums,
        )

    def _close(self) -> None:
        if self._writer is not None:
            assert self._file is not None
            self._writer.close()
            record = self._file.finish(self.durable)
            if record is not None:
                self.records[self.parts[-1]] = record
            self._writer = None
            self._file = None

    def write(self, table: pa.Table) -> None:
        if self._writer is None:
            self._open()
        assert self._writer is not None and self._file is not None
        self._writer.write_table(table, row_group_size=ROW_GROUP_ROWS)
        if self._file.tell() >= self.target_bytes:
            self._close()

    def close(self) -> None:
        self._close()


def write_store(
    path: str | Path,
    data: pl.DataFrame | StoreBatch | Iterable[pl.DataFrame | StoreBatch],
    *,
    features: Sequence[Feature],
    provenance: Mapping[str, Any],
    has_reward: bool | None = None,
    has_cost: bool | None = None,
    episode_columns: Sequence[EpisodeColumn] = (),
    force: bool = False,
    durable: bool = True,
    target_part_bytes: int = TARGET_PART_BYTES,
    on_batch: Callable[[int, int], None] | None = None,
) -> StoreInfo:
    """Write a trajectory store at `path` and return its info.

    `data` is one frame of steps or an iterator of batches in increasing episode order.
    `provenance` needs `source_kind`, `inputs` (file records) and `parameters`; the code version
    and creation time are added here. `has_reward`/`has_cost` default to whether the first batch
    has those columns. `on_batch(episodes, steps)` reports progress after each batch.
    """
    names = [f.name for f in features]
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise IclpipeError(
            f"feature names repeat: {', '.join(dup)}", "give each feature a unique name"
        )
    for key in ("source_kind", "inputs", "parameters"):
        if key not in provenance:
            raise IclpipeError(
                f"provenance lacks {key!r}", "pass source_kind, inputs and parameters"
            )
    reserved = set(STANDARD_EPISODE_COLUMNS)
    for c in episode_columns:
        if c.name in reserved:
            raise IclpipeError(f"episode column {c.name!r} is reserved", "rename it")

    if isinstance(data, pl.DataFrame | StoreBatch):
        batches: Iterable[pl.DataFrame | StoreBatch] = [data]
    else:
        batches = data
    prov = dict(provenance)
    prov.setdefault("code_version", code_version())
    prov.setdefault("created", utc_now())
    target = Path(path)
    with atomic_dir(target, replace=force, kind="store") as tmp:
        (tmp / STEPS_DIR).mkdir()
        info: StoreInfo | None = None
        parts: _PartWriter | None = None
        episode_frames: list[pl.DataFrame] = []
        last_episode: int | None = None
        n_steps = 0
        n_episodes = 0
        for i, item in enumerate(batches):
            batch = item if isinstance(item, StoreBatch) else StoreBatch(item)
            where = f"batch {i}"
            steps = batch.steps
            if info is None:
                info = StoreInfo(
                    features=list(features),
                    provenance=prov,
                    has_reward=("reward" in steps.columns) if has_reward is None else has_reward,
                    has_cost=("cost" in steps.columns) if has_cost is None else has_cost,
                    episode_columns=list(episode_columns),
                )
                parts = _PartWriter(tmp, info.arrow_schema(), target_part_bytes, durable)
            assert parts is not None
            if steps.height == 0:
                continue
            _check_columns(steps, info.step_columns(), where)
            steps = _cast(steps, info.step_dtypes(), where)
            runs = _check_batch(steps, info, last_episode, where)
            episode_frames.append(
                _episode_rows(steps, runs, batch.episodes, info, str(prov["source_kind"]), where)
            )
            schema = parts.schema
            for offset in range(0, steps.height, SLICE_ROWS):
                table = steps.slice(offset, SLICE_ROWS).to_arrow()
                parts.write(table.cast(schema) if table.schema != schema else table)
            last_episode = int(steps["episode"][-1])
            n_steps += steps.height
            n_episodes += episode_frames[-1].height
            if on_batch is not None:
                on_batch(n_episodes, n_steps)
            # Let this batch go before asking a streaming producer for the next one, so a
            # stream holds one batch at a time rather than two.
            del item, batch, steps, table
        if info is None:
            raise IclpipeError(
                "there is nothing to write: the input yielded no batches",
                "check that the input holds at least one episode",
            )
        assert parts is not None
        parts.close()
        if n_steps == 0:
            raise IclpipeError(
                "there is nothing to write: the input holds no steps",
                "check that the input holds at least one episode with at least one step",
            )
        episodes = pl.concat(episode_frames, how="vertical")
        sink = _HashingFile(tmp / EPISODES_FILE, _checksums)
        try:
            pq.write_table(
                episodes.to_arrow(), sink, compression="snappy", write_page_checksum=_checksums
            )
        finally:
            record = sink.finish(durable)
        info.parts = parts.parts
        info.episodes = n_episodes
        info.steps = n_steps
        if record is not None:
            info.files = {EPISODES_FILE: record, **parts.records}
            # Hashed as info.json will hold it (JSON types, string keys), which readers re-hash.
            info.provenance_sha256 = provenance_digest(json.loads(json.dumps(info.provenance)))
        _write_info(tmp / INFO_FILE, info)
        fsync_dir(tmp / STEPS_DIR)
        fsync_dir(tmp)
    return info


def _write_info(path: Path, info: StoreInfo) -> None:
    with open(path, "w", encoding="utf-8") as f:
        f.write(info.dumps())
        f.flush()
        os.fsync(f.fileno())
