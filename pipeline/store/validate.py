"""`iclpipe store validate`: a checklist of named rules over a whole store.

Each failure names the rule, the file, the column and the first offending episode/step, so a
user can find the problem without opening the Parquet files by hand.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.parquet as pq

from iclpipe.errors import IclpipeError
from iclpipe.store.reader import read_info
from iclpipe.store.schema import (
    ARROW_TYPES,
    EPISODES_FILE,
    FLOAT_DTYPES,
    INFO_FILE,
    StoreInfo,
)

RULES: dict[str, str] = {
    "info-present": "info.json exists",
    "info-json": "info.json is valid JSON",
    "info-schema": "info.json matches schemas/trajectory-store.v1.json",
    "format-version": "format_version is one this iclpipe reads",
    "files-present": "episodes.parquet and every listed part file exist",
    "parquet-readable": "every Parquet file opens and its data pages decode",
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


@dataclass(frozen=True)
class Failure:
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


def _open_parquet(path: Path, rel: str, failures: list[Failure]) -> pa.Table | None:
    if not path.is_file():
        failures.append(Failure("files-present", rel, "file is missing"))
        return None
    try:
        return pq.read_table(path)
    except (pa.ArrowException, OSError) as e:
        failures.append(Failure("parquet-readable", rel, f"cannot be read ({e})"))
        return None


def _check_schema(table: pa.Table, info: StoreInfo, rel: str, failures: list[Failure]) -> bool:
    expected = info.step_dtypes()
    names = table.schema.names
    ok = True
    for col in expected:
        if col not in names:
            failures.append(
                Failure("columns-required", rel, "declared column is missing", column=col)
            )
            ok = False
    for col in names:
        if col not in expected:
            failures.append(
                Failure("columns-required", rel, "column is not declared in info.json", column=col)
            )
            ok = False
    by_name = {f.name: f for f in info.features}
    for col, dt in expected.items():
        if col not in names:
            continue
        field = table.schema.field(col)
        if field.type != ARROW_TYPES[dt]:
            failures.append(
                Failure(
                    "columns-dtype", rel, f"dtype is {field.type}, info.json says {dt}", column=col
                )
            )
            ok = False
        feat = by_name.get(col)
        if feat is not None:
            meta = field.metadata or {}
            want = feat.arrow_field().metadata
            if {k: meta.get(k) for k in want} != dict(want):
                failures.append(
                    Failure(
                        "metadata-mirror", rel, "field metadata differs from info.json", column=col
                    )
                )
    return ok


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


def validate_store(path: str | Path) -> list[Failure]:
    """Run every rule; an empty list means the store is valid."""
    root = Path(path)
    failures: list[Failure] = []
    try:
        info = read_info(root)
    except IclpipeError as e:
        return [_info_failure(root, e)]
    episodes_tbl = _open_parquet(root / EPISODES_FILE, EPISODES_FILE, failures)
    lengths: dict[int, int] = {}
    n_steps = 0
    prev: tuple[int, int] | None = None
    for rel in info.parts:
        table = _open_parquet(root / rel, rel, failures)
        if table is None:
            prev = None
            continue
        if not _check_schema(table, info, rel, failures):
            prev = None
            continue
        df = pl.from_arrow(table)
        assert isinstance(df, pl.DataFrame)
        _check_values(df, info, rel, prev, failures)
        if df.height:
            counts = df.group_by("episode").len()
            for ep_id, n in counts.iter_rows():
                lengths[ep_id] = lengths.get(ep_id, 0) + n
            prev = (int(df["episode"][-1]), int(df["step"][-1]))
        n_steps += df.height
    if episodes_tbl is not None:
        ep_df = pl.from_arrow(episodes_tbl)
        assert isinstance(ep_df, pl.DataFrame)
        if "episode" not in ep_df.columns or "length" not in ep_df.columns:
            failures.append(
                Failure("columns-required", EPISODES_FILE, "needs columns episode and length")
            )
        else:
            declared = dict(zip(ep_df["episode"].to_list(), ep_df["length"].to_list(), strict=True))
            for ep_id in sorted(set(declared) | set(lengths)):
                if declared.get(ep_id) != lengths.get(ep_id):
                    failures.append(
                        Failure(
                            "episodes-lengths",
                            EPISODES_FILE,
                            f"episodes.parquet says {declared.get(ep_id)} steps, the steps files hold "
                            f"{lengths.get(ep_id, 0)}",
                            "length",
                            int(ep_id),
                        )
                    )
                    break
            if ep_df.height != info.episodes:
                failures.append(
                    Failure(
                        "counts-match",
                        INFO_FILE,
                        f"info.json says {info.episodes} episodes, "
                        f"episodes.parquet has {ep_df.height}",
                        "episodes",
                    )
                )
    if (
        not any(f.rule in ("parquet-readable", "files-present") for f in failures)
        and n_steps != info.steps
    ):
        failures.append(
            Failure(
                "counts-match",
                INFO_FILE,
                f"info.json says {info.steps} steps, the files hold {n_steps}",
                "steps",
            )
        )
    return failures
