"""Integrity checks of a store's files against the sizes and hashes info.json records.

The writer records each file's size and sha256 and a hash of the provenance (`StoreInfo.files`,
`StoreInfo.provenance_sha256`). The fast check, which every reader runs when it opens a store,
compares sizes, reads every Parquet footer (with pyarrow, which raises on a damaged file where
other readers may abort the process), compares footer schemas and row counts with info.json
and episodes.parquet, hashes episodes.parquet (one row per episode, small) and the provenance,
and looks for files in steps/ that info.json does not list. The deep check hashes every part
file. A store written before checksums were recorded passes both with a warning.
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from iclpipe.errors import IclpipeError
from iclpipe.provenance import sha256_file
from iclpipe.store.schema import (
    ARROW_TYPES,
    EPISODES_FILE,
    INFO_FILE,
    STEPS_DIR,
    StoreInfo,
    provenance_digest,
)

READ_ERRORS: tuple[type[BaseException], ...] = (pa.ArrowException, OSError, ValueError)
"""What pyarrow raises on a missing, truncated or otherwise damaged Parquet file."""


def read_parquet(path: Path, columns: list[str] | None = None, where: Any = None) -> pa.Table:
    """A Parquet file (some columns, rows matching `where`) with every page checksum and
    string verified: polars takes strings from Arrow as they are, and invalid UTF-8 in a
    polars frame can abort the process later."""
    table = pq.read_table(path, columns=columns, filters=where, page_checksum_verification=True)
    check_strings(table)
    return table


def check_strings(table: pa.Table) -> None:
    """Raise pyarrow's ArrowInvalid when a string column holds invalid UTF-8."""
    for column in table.columns:
        if pa.types.is_string(column.type) or pa.types.is_large_string(column.type):
            column.validate(full=True)


def error_text(error: BaseException) -> str:
    """A library error as one short line (pyarrow's messages span lines and name C++ files)."""
    text = " ".join(str(error).split()) or type(error).__name__
    return text if len(text) <= 300 else text[:297] + "..."


@dataclass(frozen=True)
class Failure:
    """One broken rule: which file, what is wrong, and where in the data when known."""

    rule: str
    file: str
    message: str
    column: str | None = None
    episode: int | None = None
    step: int | None = None

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    def __str__(self) -> str:
        where = [self.file]
        if self.column is not None:
            where.append(f"column {self.column}")
        if self.episode is not None:
            where.append(f"episode {self.episode}")
        if self.step is not None:
            where.append(f"step {self.step}")
        return f"[{self.rule}] {', '.join(where)}: {self.message}"


@dataclass
class FastResult:
    """The fast check's failures and warnings, and what it learnt about each file."""

    failures: list[Failure]
    warnings: list[Failure]
    readable: set[str]
    """Files whose footer opened (relative paths): the ones worth decoding further."""
    schema_ok: set[str]
    """Part files whose footer schema matches info.json."""


def schema_failures(schema: pa.Schema, info: StoreInfo, rel: str) -> list[Failure]:
    """Columns, dtypes and field metadata of a part file's Arrow schema against info.json."""
    expected = info.step_dtypes()
    names = schema.names
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        return [
            Failure(
                "columns-required", rel, f"column(s) {', '.join(repeated)} appear more than once"
            )
        ]
    out: list[Failure] = []
    for col in expected:
        if col not in names:
            out.append(Failure("columns-required", rel, "declared column is missing", column=col))
    for col in names:
        if col not in expected:
            out.append(
                Failure("columns-required", rel, "column is not declared in info.json", column=col)
            )
    by_name = {f.name: f for f in info.features}
    for col, dt in expected.items():
        if col not in names:
            continue
        field = schema.field(col)
        if field.type != ARROW_TYPES[dt]:
            out.append(
                Failure(
                    "columns-dtype", rel, f"dtype is {field.type}, info.json says {dt}", column=col
                )
            )
        feat = by_name.get(col)
        if feat is not None:
            meta = field.metadata or {}
            want = feat.arrow_field().metadata
            if {k: meta.get(k) for k in want} != dict(want):
                out.append(
                    Failure(
                        "metadata-mirror", rel, "field metadata differs from info.json", column=col
                    )
                )
    return out


def _footer(path: Path) -> tuple[pq.FileMetaData, pa.Schema]:
    with pq.ParquetFile(path) as pf:
        return pf.metadata, pf.schema_arrow


def fast_check(root: Path, info: StoreInfo) -> FastResult:
    """Sizes, footers, footer schemas and row counts, episodes.parquet's hash and lengths, the
    provenance hash and unknown files in steps/; reads no data pages of the part files."""
    failures: list[Failure] = []
    warnings: list[Failure] = []
    readable: set[str] = set()
    schema_ok: set[str] = set()
    records = info.files
    listed = [EPISODES_FILE, *info.parts]
    if records is None or info.provenance_sha256 is None:
        warnings.append(
            Failure(
                "checksums-recorded",
                INFO_FILE,
                "no checksums recorded (the store predates them): file sizes, hashes and the "
                "provenance are not checked; re-create the store to add them",
            )
        )
    if records is not None:
        for rel in listed:
            if rel not in records:
                failures.append(
                    Failure("files-size", rel, "info.json lists the file but records no checksum")
                )
        for rel in records:
            if rel not in listed:
                failures.append(
                    Failure(
                        "files-known",
                        INFO_FILE,
                        f"records a checksum of {rel}, a file it does not list in parts",
                    )
                )
    if info.provenance_sha256 is not None and provenance_digest(info.provenance) != (
        info.provenance_sha256
    ):
        failures.append(
            Failure(
                "provenance-hash",
                INFO_FILE,
                "provenance differs from the one the store was written with "
                "(its sha256 does not match provenance_sha256)",
            )
        )
    if not info.parts:
        failures.append(Failure("files-present", INFO_FILE, "lists no part files"))
    listed_parts = set(info.parts)
    try:
        in_steps = sorted(e.name for e in os.scandir(root / STEPS_DIR))
    except OSError:
        in_steps = []
        failures.append(Failure("files-present", STEPS_DIR, "folder is missing or unreadable"))
    for name in in_steps:
        rel = f"{STEPS_DIR}/{name}"
        if rel not in listed_parts:
            failures.append(Failure("files-known", rel, "file is not listed in info.json"))
    part_rows = 0
    all_parts_read = True
    episode_rows: int | None = None
    for rel in listed:
        path = root / rel
        try:
            size = path.stat().st_size if path.is_file() else None
        except OSError:
            size = None
        if size is None:
            failures.append(Failure("files-present", rel, "file is missing"))
            all_parts_read = all_parts_read and rel == EPISODES_FILE
            continue
        rec = None if records is None else records.get(rel)
        if rec is not None and size != rec.size:
            failures.append(
                Failure(
                    "files-size",
                    rel,
                    f"file is {size} bytes, info.json records {rec.size} "
                    "(truncated, extended or replaced)",
                )
            )
        try:
            meta, schema = _footer(path)
        except READ_ERRORS as e:
            failures.append(
                Failure("parquet-readable", rel, f"footer cannot be read ({error_text(e)})")
            )
            all_parts_read = all_parts_read and rel == EPISODES_FILE
            continue
        readable.add(rel)
        if rel == EPISODES_FILE:
            episode_rows = meta.num_rows
            if rec is not None and size == rec.size and sha256_file(path) != rec.sha256:
                failures.append(hash_failure(rel))
            want = set(info.episode_dtypes())
            missing = sorted(want - set(schema.names))
            extra = sorted(set(schema.names) - want)
            if missing or extra:
                failures.append(
                    Failure(
                        "columns-required",
                        rel,
                        "columns differ from info.json's episode columns ("
                        + "; ".join(
                            part
                            for part in (
                                f"missing {', '.join(missing)}" if missing else "",
                                f"undeclared {', '.join(extra)}" if extra else "",
                            )
                            if part
                        )
                        + ")",
                    )
                )
            continue
        part_rows += meta.num_rows
        bad = schema_failures(schema, info, rel)
        failures.extend(bad)
        if not any(f.rule in ("columns-required", "columns-dtype") for f in bad):
            schema_ok.add(rel)
    if all_parts_read and part_rows != info.steps:
        failures.append(
            Failure(
                "counts-match",
                INFO_FILE,
                f"info.json says {info.steps} steps, the part files' footers hold {part_rows}",
                "steps",
            )
        )
    if episode_rows is not None:
        if episode_rows != info.episodes:
            failures.append(
                Failure(
                    "counts-match",
                    INFO_FILE,
                    f"info.json says {info.episodes} episodes, episodes.parquet has {episode_rows}",
                    "episodes",
                )
            )
        if not any(f.file == EPISODES_FILE for f in failures):
            failures.extend(_lengths_failures(root, info))
    return FastResult(failures, warnings, readable, schema_ok)


def hash_failure(rel: str) -> Failure:
    """The failure of a file whose bytes no longer hash to the sha256 info.json records."""
    return Failure(
        "files-sha256",
        rel,
        "sha256 differs from the one info.json records (its bytes changed after it was written)",
    )


def _lengths_failures(root: Path, info: StoreInfo) -> list[Failure]:
    try:
        table = read_parquet(root / EPISODES_FILE, ["length"])
    except READ_ERRORS as e:
        return [
            Failure(
                "parquet-readable", EPISODES_FILE, f"cannot be read ({error_text(e)})", "length"
            )
        ]
    col = table.column("length")
    total = pc.sum(col).as_py() or 0
    if col.null_count or total != info.steps:
        return [
            Failure(
                "episodes-lengths",
                EPISODES_FILE,
                f"episode lengths sum to {total}"
                + (f" with {col.null_count} null(s)" if col.null_count else "")
                + f", info.json says {info.steps} steps",
                "length",
            )
        ]
    return []


def deep_failures(root: Path, info: StoreInfo) -> list[Failure]:
    """sha256 of every part file against info.json (files of the recorded size only: a size
    that differs is already a failure of the fast check)."""
    out: list[Failure] = []
    for rel in info.parts:
        rec = None if info.files is None else info.files.get(rel)
        path = root / rel
        if rec is None or not path.is_file():
            continue
        try:
            if path.stat().st_size != rec.size:
                continue
            digest = sha256_file(path)
        except OSError as e:
            out.append(Failure("files-present", rel, f"cannot be read ({e.strerror or e})"))
            continue
        if digest != rec.sha256:
            out.append(hash_failure(rel))
    return out


def damaged_store_error(root: Path, failures: list[Failure]) -> IclpipeError:
    """The two-part error a reader raises for a store that fails the fast check."""
    first = failures[0]
    more = f" (and {len(failures) - 1} more problem(s))" if len(failures) > 1 else ""
    return IclpipeError(
        f"store {root} is damaged: {first.file}: {first.message}{more}",
        f"run `iclpipe store validate --deep {root}` to list every damaged file, then re-create "
        "the store with `iclpipe ingest` (or restore it from a copy)",
    )


def check_store(root: Path, info: StoreInfo) -> None:
    """Raise `damaged_store_error` when the store fails the fast check.

    Field metadata that differs from info.json is left to `store validate`: it changes no value
    a reader gets (info.json is canonical), and tools that rewrite Parquet often drop it.
    """
    failures = [f for f in fast_check(root, info).failures if f.rule != "metadata-mirror"]
    if failures:
        raise damaged_store_error(root, failures)
