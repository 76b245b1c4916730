"""Export a trajectory store as an MCAP file that standard MCAP viewers open.

One JSON channel (`/iclpipe/steps` by default) carries one message per step; its schema is a
JSON Schema (encoding `jsonschema`) describing the step message: episode, step, t, every
feature, reward/cost when the store has them, terminated and truncated.

Time layout: MCAP log times are integer nanoseconds on one axis, while every episode's `t`
starts near 0. Episodes are therefore laid back to back: episode k's step with time t is logged
at `start_ns[k] + round((t - t_min[k]) * 1e9)`, and the next episode starts `gap_s` after the
previous episode's last step (the first at 0). The exact `t` travels in each message, so nothing
is lost to rounding. A metadata record `iclpipe.export` holds the layout per episode, the
store's features, episode table and provenance, and the ingest mapping that restores the store,
so `iclpipe ingest mcap FILE.mcap --out STORE` needs no mapping file for exported files.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from iclpipe.errors import IclpipeError
from iclpipe.provenance import code_version, sha256_file
from iclpipe.store.atomic import (
    check_export_target,
    check_inputs,
    input_paths,
    remove_path,
    remove_stale,
    temp_sibling,
)
from iclpipe.store.schema import POLARS_TYPES, STANDARD_EPISODE_COLUMNS, StoreInfo

EXPORT_METADATA = "iclpipe.export"
MCAP_MAGIC = b"\x89MCAP0\r\n"
EXPORT_FORMAT = "iclpipe.mcap-export/1"
STEP_SCHEMA_NAME = "iclpipe.Step"
DEFAULT_TOPIC = "/iclpipe/steps"
COMPRESSIONS = ("zstd", "lz4", "none")
_NS = 1_000_000_000
_MAX_NS = 2**63 - 1
_JSON_TYPES = {
    "float32": "number",
    "float64": "number",
    "int32": "integer",
    "int64": "integer",
    "bool": "boolean",
    "string": "string",
}


@dataclass(frozen=True)
class McapExportParams:
    store: str = field(metadata={"input": True})
    """The trajectory store folder to export."""
    topic: str = DEFAULT_TOPIC
    """Topic of the step channel."""
    gap_s: float = 1.0
    """Seconds of log time between one episode's last step and the next episode's first."""
    compression: str = "zstd"
    """Chunk compression: zstd, lz4 or none."""

    def __post_init__(self) -> None:
        if not self.store:
            raise IclpipeError("McapExportParams.store is empty", "pass the store folder")
        if not self.topic:
            raise IclpipeError("McapExportParams.topic is empty", f"use e.g. {DEFAULT_TOPIC}")
        if not (isinstance(self.gap_s, int | float) and 0 <= self.gap_s < 1e9):
            raise IclpipeError(
                f"McapExportParams.gap_s is {self.gap_s!r}", "use a number of seconds >= 0"
            )
        if self.compression not in COMPRESSIONS:
            raise IclpipeError(
                f"McapExportParams.compression is {self.compression!r}",
                f"use one of {', '.join(COMPRESSIONS)}",
            )


def step_json_schema(info: StoreInfo) -> dict[str, Any]:
    """JSON Schema (2020-12) of one exported step message."""
    props: dict[str, Any] = {
        "episode": {"type": "integer", "description": "episode id"},
        "step": {"type": "integer", "description": "step index within the episode, from 0"},
        "t": {"type": "number", "description": "time since the episode start [s]"},
    }
    for f in info.features:
        kind = _JSON_TYPES[f.dtype]
        props[f.name] = {
            "type": [kind, "null"] if f.nullable else kind,
            "description": f"{f.description} [{f.unit or '-'}] ({f.role}, {f.dtype}"
            + (", null = absent)" if f.nullable else ")"),
        }
    if info.has_reward:
        props["reward"] = {"type": "number", "description": "reward received after the action"}
    if info.has_cost:
        props["cost"] = {"type": "number", "description": "true constraint cost of the step"}
    props["terminated"] = {"type": "boolean", "description": "episode ended in a terminal state"}
    props["truncated"] = {"type": "boolean", "description": "episode was cut here"}
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": STEP_SCHEMA_NAME,
        "description": "One step of an iclpipe trajectory store",
        "type": "object",
        "properties": props,
        "required": list(props),
        "additionalProperties": False,
    }


def export_mapping(info: StoreInfo, topic: str) -> dict[str, Any]:
    """The ingest mapping (TOML layout, as data) that turns an export back into the store."""
    for f in info.features:
        if f.name != f.name.strip() or any(c in f.name for c in ".[]"):
            raise IclpipeError(
                f"feature name {f.name!r} cannot be a field of the exported JSON message "
                "(it has '.', '[', ']' or outer spaces, which field paths reserve)",
                "rename the feature (lower snake case) before exporting",
            )
    columns = {"terminated": "terminated", "truncated": "truncated"}
    if info.has_reward:
        columns["reward"] = "reward"
    if info.has_cost:
        columns["cost"] = "cost"
    return {
        "topic": topic,
        "time": {"source": "field", "field": "t", "unit": "s", "origin": "keep"},
        "episodes": {"split": "field", "field": "episode", "ids": "field"},
        "columns": columns,
        "features": [
            {
                "name": f.name,
                "field": f.name,
                "role": f.role,
                "dtype": f.dtype,
                "unit": f.unit,
                "description": f.description,
                "nullable": f.nullable,
            }
            for f in info.features
        ],
    }


def _episode_log_times(t: np.ndarray, start_ns: int, episode: int) -> tuple[np.ndarray, float]:
    if not np.isfinite(t).all():
        # The writer stores only finite t: NaN (or null, read as NaN) is damage, and would
        # become a negative log time that the MCAP writer cannot pack.
        raise IclpipeError(
            f"episode {episode}: t holds NaN, infinity or null, which a store never holds",
            "the store is damaged: run `iclpipe store validate --deep STORE` to find the file, "
            "then re-create the store",
        )
    t_min = float(t.min())
    span = (t - t_min) * 1e9
    if float(span.max()) + start_ns > _MAX_NS:
        raise IclpipeError(
            f"episode {episode}: its time span does not fit MCAP's nanosecond log-time axis",
            "check the store's t column (seconds since the episode start)",
        )
    return start_ns + np.rint(span).astype(np.int64), t_min


def _compression(name: str) -> Any:
    from mcap.writer import CompressionType

    return {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}[
        name
    ]


def _write(params: McapExportParams, store: Any, stream: Any) -> tuple[int, int]:
    from mcap.writer import LIBRARY_IDENTIFIER, Writer

    info: StoreInfo = store.info
    writer = Writer(stream, compression=_compression(params.compression))
    writer.start(profile="", library=f"iclpipe/{code_version()} {LIBRARY_IDENTIFIER}")
    schema_id = writer.register_schema(
        STEP_SCHEMA_NAME, "jsonschema", json.dumps(step_json_schema(info), indent=1).encode()
    )
    channel_id = writer.register_channel(params.topic, "json", schema_id)
    columns = info.step_columns()
    gap_ns = round(params.gap_s * _NS)
    start_ns = 0
    layout: list[dict[str, Any]] = []
    n_steps = 0
    for df in store.iter_episodes(columns):
        episode = int(df["episode"][0])
        log_times, t_min = _episode_log_times(df["t"].to_numpy(), start_ns, episode)
        lines = df.select(columns).write_ndjson().encode().splitlines()
        steps = df["step"].to_list()
        for line, log_time, step in zip(lines, log_times.tolist(), steps, strict=True):
            writer.add_message(channel_id, log_time, line, log_time, sequence=step % 2**32)
        layout.append({"episode": episode, "start_ns": start_ns, "t_min": t_min})
        start_ns = int(log_times.max()) + gap_ns
        n_steps += df.height
    episodes = store.episodes().drop("length")
    writer.add_metadata(
        EXPORT_METADATA,
        {
            "format": EXPORT_FORMAT,
            "layout": "log_time = start_ns + round((t - t_min) * 1e9) per episode; episodes back "
            f"to back, {params.gap_s} s apart; t is exact in each message",
            "episode_layout": json.dumps(layout),
            "mapping": json.dumps(export_mapping(info, params.topic)),
            "features": json.dumps([f.to_json() for f in info.features]),
            "episode_columns": json.dumps([c.to_json() for c in info.episode_columns]),
            "episodes": episodes.write_ndjson(),
            "provenance": json.dumps(info.provenance, sort_keys=True, default=str),
        },
    )
    writer.finish()
    return len(layout), n_steps


def export_mcap(params: McapExportParams, out: Path, *, force: bool = False) -> dict[str, Any]:
    """Write the store `params.store` as the MCAP file `out` (atomically) and summarise it."""
    from iclpipe.store import Store

    target = Path(out).absolute()
    if target.is_dir() and not target.is_symlink():
        raise IclpipeError(f"{target} is a folder", "give the path of the .mcap file to write")
    check_inputs(target, input_paths(params))
    check_export_target(target, force, is_export, "an MCAP file")
    store = Store(params.store)
    target.parent.mkdir(parents=True, exist_ok=True)
    remove_stale(target)
    tmp = temp_sibling(target)
    try:
        with open(tmp, "wb") as f:
            n_episodes, n_steps = _write(params, store, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, target)
    except BaseException:
        remove_path(tmp)
        raise
    return {
        "file": str(target),
        "store": str(params.store),
        "topic": params.topic,
        "episodes": n_episodes,
        "steps": n_steps,
        "bytes": target.stat().st_size,
        "sha256": sha256_file(target),
    }


def is_export(path: Path) -> bool:
    """Whether `path` is an MCAP file that `export_mcap` wrote (it has EXPORT_METADATA)."""
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as f:
            if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
                return False
            f.seek(0)
            return any(m.name == EXPORT_METADATA for m in make_reader(f).iter_metadata())
    except Exception:
        # Whatever the mcap reader raises on a damaged file, the answer is "not ours".
        return False


def read_export_metadata(metadata: dict[str, str], where: str) -> dict[str, Any]:
    """Parse an `iclpipe.export` metadata record; an IclpipeError when it is malformed."""
    if metadata.get("format") != EXPORT_FORMAT:
        raise IclpipeError(
            f"{where}: metadata {EXPORT_METADATA!r} has format {metadata.get('format')!r}",
            f"this iclpipe reads {EXPORT_FORMAT}; pass --mapping to ingest the file by a mapping",
        )
    try:
        episode_columns = json.loads(metadata["episode_columns"])
        dtypes = {n: c.dtype for n, c in STANDARD_EPISODE_COLUMNS.items() if n != "length"}
        dtypes.update({c["name"]: c["dtype"] for c in episode_columns})
        episodes = pl.read_ndjson(
            metadata["episodes"].encode(),
            schema={n: POLARS_TYPES[d] for n, d in dtypes.items()},
        )
        return {
            "mapping": json.loads(metadata["mapping"]),
            "features": json.loads(metadata["features"]),
            "episode_columns": episode_columns,
            "episodes": episodes,
            "provenance": json.loads(metadata["provenance"]),
        }
    except (KeyError, TypeError, ValueError, pl.exceptions.PolarsError) as e:
        raise IclpipeError(
            f"{where}: metadata {EXPORT_METADATA!r} is malformed ({e})",
            "re-export the store, or pass --mapping to ingest the file by a mapping",
        ) from None
