"""`iclpipe store validate`: a checklist of named rules over a whole store.

Each failure names the rule, the file, the column and the first offending episode/step, so a
user can find the problem without opening the Parquet files by hand. The fast integrity check
that readers run (`iclpipe.store.integrity`) comes first; then every data page is decoded with
its checksum verified; `deep` also hashes every part file against info.json.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import polars as pl

from iclpipe.errors import IclpipeError
from iclpipe.store.integrity import (
    READ_ERRORS,
    Failure,
    deep_failures,
    error_text,
    fast_check,
    read_parquet,
)
from iclpipe.store.reader import read_info
from iclpipe.store.schema import EPISODES_FILE, FLOAT_DTYPES, INFO_FILE, StoreInfo

RULES: dict[str, str] = {
    "info-present": "info.json exists",
    "info-json": "info.json is valid JSON",
    "info-schema": "info.json matches schemas/trajectory-store.v1.json",
    "format-version": "format_version is one this iclpipe reads",
    "checksums-recorded": "info.json records file sizes and hashes (a warning when it does not)",
    "provenance-hash": "the provenance matches the sha256 recorded with it",
    "files-present": "episodes.parquet and every listed part file exist",
    "files-known": "steps/ holds only the part files info.json lists",
    "files-size": "every file has the size info.json records",
    "files-sha256": "every file's sha256 matches info.json (part files with --deep)",
    "parquet-readable": "every Parquet file opens and its data pages decode (page checksums verified)",
    "columns-required": "every declared column is present, and no undeclared one",
    "columns-dtype": "column dtypes match info.json",
    "metadata-mirror": "Arrow field metadata matches info.json",
    "steps-ordered": "(episode, step) is unique and increasing",
    "steps-contiguous": "steps run 0..length-1 within each episode",
    "episodes-lengths": "episode lengths match episodes.parquet",
    "counts-match": "episode and step counts match info.json",
    "values-not-null": "no null in non-nullable columns",
    "values-finite": "float columns hold no NaN or infinity",
}
_DECODE_ERRORS: tuple[type[BaseException], ...] = (
    *READ_ERRORS,
    pl.exceptions.PolarsError,
    pl.exceptions.PanicException,
)


@dataclass(frozen=True)
class Validation:
    """What `validate_report` found: failures make a store invalid, warnings do not."""

    failures: list[Failure]
    warnings: list[Failure]
    deep: bool
    skipped: frozenset[str] = frozenset()
    """Rules with nothing to check: the hash rules of a store that records no checksums."""

    @property
    def valid(self) -> bool:
        return not self.failures


def _info_failure(root: Path, err: IclpipeError) -> Failure:
    text = err.what
    if "is missing" in text or "does not exist" in text:
        rule = "info-present"
    elif "not valid JSON" in text:
        rule = "info-json"
    elif "format_version" in text:
        rule = "format-version"
    else:
        rule = "info-schema"
    return Failure(rule, str(root / INFO_FILE), text)


def _decode(path: Path, rel: str, failures: list[Failure]) -> pl.DataFrame | None:
    """Every data page of one file, page checksums verified; None (and a failure) if damaged."""
    try:
        df = pl.from_arrow(read_parquet(path))
    except _DECODE_ERRORS as e:
        failures.append(Failure("parquet-readable", rel, f"data cannot be read ({error_text(e)})"))
        return None
    assert isinstance(df, pl.DataFrame)
    return df


def _check_values(
    df: pl.DataFrame,
    info: StoreInfo,
    rel: str,
    prev: tuple[int, int] | None,
    failures: list[Failure],
) -> None:
    if df.height == 0:
        return
    ep = df["episode"].to_numpy()
    st = df["step"].to_numpy()
    nullable = info.nullable_columns()
    for col, dt in info.step_dtypes().items():
        s = df[col]
        if col not in nullable and s.null_count():
            i = int(np.flatnonzero(s.is_null().to_numpy())[0])
            failures.append(
                Failure(
                    "values-not-null",
                    rel,
                    f"{s.null_count()} null value(s)",
                    col,
                    int(ep[i]),
                    int(st[i]),
                )
            )
        if dt in FLOAT_DTYPES:
            bad = (~s.is_finite()).fill_null(False).to_numpy()
            if bad.any():
                i = int(np.flatnonzero(bad)[0])
                failures.append(
                    Failure(
                        "values-finite",
                        rel,
                        f"{int(bad.sum())} NaN/inf value(s)",
                        col,
                        int(ep[i]),
                        int(st[i]),
                    )
                )
    if df["episode"].null_count() or df["step"].null_count():
        return
    all_ep = ep if prev is None else np.concatenate([[prev[0]], ep])
    all_st = st if prev is None else np.concatenate([[prev[1]], st])
    offset = 0 if prev is None else 1
    same = all_ep[1:] == all_ep[:-1]
    backwards = (all_ep[1:] < all_ep[:-1]) | (same & (all_st[1:] <= all_st[:-1]))
    if backwards.any():
        i = int(np.flatnonzero(backwards)[0]) + 1 - offset
        failures.append(
            Failure(
                "steps-ordered",
                rel,
                "row repeats or precedes the one before it",
                "step",
                int(ep[i]),
                int(st[i]),
            )
        )
        return
    # Within an episode a step must be the previous one + 1; a new episode must start at 0.
    gap = np.where(same, all_st[1:] != all_st[:-1] + 1, all_st[1:] != 0)
    if prev is None and st[0] != 0:
        failures.append(
            Failure("steps-contiguous", rel, "first step is not 0", "step", int(ep[0]), int(st[0]))
        )
    elif gap.any():
        i = int(np.flatnonzero(gap)[0]) + 1 - offset
        failures.append(
            Failure(
                "steps-contiguous",
                rel,
                "step does not follow the previous one",
                "step",
                int(ep[i]),
                int(st[i]),
            )
        )


def validate_report(path: str | Path, *, deep: bool = False) -> Validation:
    """Run every rule; with `deep`, also hash every part file against info.json."""
    root = Path(path)
    try:
        info = read_info(root)
    except IclpipeError as e:
        return Validation([_info_failure(root, e)], [], deep)
    fast = fast_check(root, info)
    failures = list(fast.failures)
    if deep:
        failures.extend(deep_failures(root, info))
    lengths: dict[int, int] = {}
    all_decoded = True
    prev: tuple[int, int] | None = None
    for rel in info.parts:
        df = _decode(root / rel, rel, failures) if rel in fast.readable else None
        if df is None or rel not in fast.schema_ok:
            all_decoded = False
            prev = None
            continue
        _check_values(df, info, rel, prev, failures)
        if df.height:
            counts = df.group_by("episode").len()
            for ep_id, n in counts.iter_rows():
                lengths[ep_id] = lengths.get(ep_id, 0) + n
            prev = (int(df["episode"][-1]), int(df["step"][-1]))
    ep_df = None
    if EPISODES_FILE in fast.readable:
        ep_df = _decode(root / EPISODES_FILE, EPISODES_FILE, failures)
    # Per-episode lengths are compared only when every part was read: a part that could not
    # be is already a failure, and its episodes would all look short.
    if ep_df is not None and all_decoded:
        _check_lengths(ep_df, lengths, failures)
    skipped = set()
    if info.files is None:
        skipped |= {"files-size", "files-sha256"}
    if info.provenance_sha256 is None:
        skipped.add("provenance-hash")
    return Validation(failures, fast.warnings, deep, frozenset(skipped))


def _check_lengths(ep_df: pl.DataFrame, lengths: dict[int, int], failures: list[Failure]) -> None:
    if "episode" not in ep_df.columns or "length" not in ep_df.columns:
        failures.append(
            Failure("columns-required", EPISODES_FILE, "needs columns episode and length")
        )
        return
    declared = dict(zip(ep_df["episode"].to_list(), ep_df["length"].to_list(), strict=True))
    for ep_id in sorted(set(declared) | set(lengths), key=lambda e: (e is None, e or 0)):
        if declared.get(ep_id) != lengths.get(ep_id):
            failures.append(
                Failure(
                    "episodes-lengths",
                    EPISODES_FILE,
                    f"episodes.parquet says {declared.get(ep_id)} steps, the steps files hold "
                    f"{lengths.get(ep_id, 0)}",
                    "length",
                    None if ep_id is None else int(ep_id),
                )
            )
            return


def validate_store(path: str | Path, *, deep: bool = False) -> list[Failure]:
    """Run every rule; an empty list means the store is valid (warnings aside)."""
    return validate_report(path, deep=deep).failures
