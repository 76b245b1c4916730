"""Ingest an MCAP log into a trajectory store, guided by a TOML mapping.

The messages of the mapping's topic are read in log-time order (ties in file order), one
message per step; the mapped fields become feature columns, and the stream splits into
episodes by the mapping's rule. JSON (decoder in `mcap_json`), protobuf and ROS 2 (cdr +
ros2msg) messages are decoded. Files written by `iclpipe export mcap` carry their own mapping
and episode table, so they ingest without a mapping file.

Every failure names the file, topic, message index (within the topic, in log-time order), log
time and field; the store is written atomically, so a failure leaves nothing behind. The input
file is only ever opened for reading.
"""

from __future__ import annotations

import bisect
import math
import struct
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import polars as pl

from iclpipe.errors import IclpipeError
from iclpipe.ingest.mcap_export import EXPORT_METADATA, read_export_metadata
from iclpipe.ingest.mcap_fields import BadValue, FieldMiss, convert, describe, resolve, stamp_ns
from iclpipe.ingest.mcap_json import JsonDecoderFactory
from iclpipe.ingest.mcap_mapping import (
    TIME_UNITS,
    FieldPath,
    McapMapping,
    load_mapping,
    mapping_from_dict,
)
from iclpipe.provenance import file_records
from iclpipe.store import EpisodeColumn, StoreBatch, StoreInfo, write_store
from iclpipe.store.atomic import check_target, input_paths
from iclpipe.store.schema import POLARS_TYPES

MAGIC = b"\x89MCAP0\r\n"
BATCH_ROWS = 100_000
SUPPORTED = "json (no schema or jsonschema), protobuf (protobuf schema), cdr (ros2msg schema)"


def _read_errors() -> tuple[type[BaseException], ...]:
    """Exceptions the mcap reader and its decompressors raise on damaged bytes."""
    from mcap.exceptions import McapError

    errors: list[type[BaseException]] = [
        McapError,
        struct.error,
        OSError,
        ValueError,
        EOFError,
        KeyError,
        IndexError,
        RuntimeError,
    ]
    try:
        import zstandard

        errors.append(zstandard.ZstdError)
    except ImportError:  # pragma: no cover - zstandard ships with mcap's zstd support
        pass
    return tuple(errors)


@dataclass(frozen=True)
class McapIngestParams:
    file: str = field(metadata={"input": True})
    """The MCAP file to read (never modified)."""
    mapping: str | None = field(default=None, metadata={"input": True})
    """The TOML mapping; None only for files written by `iclpipe export mcap`."""

    def __post_init__(self) -> None:
        if not isinstance(self.file, str) or not self.file:
            raise IclpipeError(f"McapIngestParams.file is {self.file!r}", "pass the MCAP file path")
        if self.mapping is not None and (not isinstance(self.mapping, str) or not self.mapping):
            raise IclpipeError(
                f"McapIngestParams.mapping is {self.mapping!r}", "pass a TOML mapping path or None"
            )


class _Where:
    """Names a message in errors: file, topic, message index and log time."""

    def __init__(self, file: Path, topic: str) -> None:
        self.file = file
        self.topic = topic
        self.index = -1
        self.log_time = 0

    def __str__(self) -> str:
        return (
            f"{self.file}: topic {self.topic!r}, message {self.index} (log time {self.log_time} ns)"
        )


def _check_magic(path: Path) -> None:
    if not path.is_file():
        raise IclpipeError(f"MCAP file {path} does not exist", "check the path")
    size = path.stat().st_size
    with open(path, "rb") as f:
        head = f.read(len(MAGIC))
        if head != MAGIC:
            raise IclpipeError(
                f"{path} is not an MCAP file (it does not start with the MCAP magic bytes)",
                "pass an .mcap file (MCAP format version 0)",
            )
        f.seek(max(size - len(MAGIC), 0))
        tail = f.read(len(MAGIC))
    if size < 2 * len(MAGIC) or tail != MAGIC:
        raise IclpipeError(
            f"{path} is truncated: it does not end with the MCAP magic bytes",
            "re-copy or re-record the file; `mcap recover` (MCAP CLI) can salvage a truncated log",
        )


def _corrupt(path: Path, e: BaseException, doing: str) -> IclpipeError:
    return IclpipeError(
        f"{path} is corrupt or truncated ({doing}: {type(e).__name__}: {e})",
        "re-copy or re-record the file; `mcap doctor` (MCAP CLI) reports what is damaged",
    )


def _guard(path: Path, doing: str, fn: Callable[[], Any]) -> Any:
    try:
        return fn()
    except IclpipeError:
        raise
    except _read_errors() as e:
        raise _corrupt(path, e, doing) from None


def _guarded_iter(path: Path, doing: str, it: Iterator[Any]) -> Iterator[Any]:
    while True:
        try:
            item = next(it)
        except StopIteration:
            return
        except IclpipeError:
            raise
        except _read_errors() as e:
            raise _corrupt(path, e, doing) from None
        yield item


class _Reader:
    """The mcap reader plus topic checks and per-channel decoders."""

    def __init__(self, path: Path, stream: Any) -> None:
        from mcap.reader import make_reader
        from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoderFactory
        from mcap_ros2.decoder import DecoderFactory as Ros2DecoderFactory

        self.path = path
        self.reader = _guard(
            path, "reading the header", lambda: make_reader(stream, validate_crcs=True)
        )
        self.header = _guard(path, "reading the header", self.reader.get_header)
        self.summary = _guard(path, "reading the summary", self.reader.get_summary)
        self.factories = [JsonDecoderFactory(), ProtobufDecoderFactory(), Ros2DecoderFactory()]
        self.decoders: dict[int, Callable[[bytes], Any]] = {}

    def topics(self) -> dict[str, int]:
        """Message count per topic (from the summary, or by one pass when there is none)."""
        counts: dict[str, int] = {}
        summary = self.summary
        # A summary may leave out statistics or the repeated channels; then count by a pass.
        if summary is not None and summary.statistics is not None and summary.channels:
            per_channel = self.summary.statistics.channel_message_counts
            for cid, ch in self.summary.channels.items():
                counts[ch.topic] = counts.get(ch.topic, 0) + per_channel.get(cid, 0)
            return counts
        for _, ch, _ in self.messages(None):
            counts[ch.topic] = counts.get(ch.topic, 0) + 1
        return counts

    def require_topic(self, topic: str, key: str, where: str) -> None:
        counts = self.topics()
        if counts.get(topic, 0) == 0:
            listing = ", ".join(f"{t} ({n})" for t, n in sorted(counts.items())) or "none"
            state = "has no messages on" if topic in counts else "has no"
            raise IclpipeError(
                f"{where}: key `{key}` names topic {topic!r}, but {self.path} {state} topic "
                f"{topic!r}",
                f"use one of the file's topics (message counts): {listing}",
            )

    def messages(self, topics: list[str] | None) -> Iterator[Any]:
        it = self.reader.iter_messages(topics=topics, log_time_order=True)
        return _guarded_iter(self.path, "reading messages", it)

    def metadata(self) -> dict[str, dict[str, str]]:
        records = _guard(self.path, "reading metadata", lambda: list(self.reader.iter_metadata()))
        return {r.name: dict(r.metadata) for r in records}

    def decode(self, schema: Any, channel: Any, data: bytes, where: _Where) -> Any:
        decoder = self.decoders.get(channel.id)
        if decoder is None:
            enc = schema.encoding if schema is not None else "no schema"
            for factory in self.factories:
                try:
                    decoder = factory.decoder_for(channel.message_encoding, schema)
                except Exception as e:
                    name = schema.name if schema is not None else "-"
                    raise IclpipeError(
                        f"{where}: schema {name!r} ({enc}) cannot be loaded: {e}",
                        "fix the schema record of the channel (it must describe the messages)",
                    ) from None
                if decoder is not None:
                    break
            if decoder is None:
                raise IclpipeError(
                    f"{where}: no decoder for message encoding {channel.message_encoding!r} "
                    f"with schema encoding {enc!r}",
                    f"iclpipe decodes {SUPPORTED}",
                )
            self.decoders[channel.id] = decoder
        try:
            return decoder(data)
        except Exception as e:
            raise IclpipeError(
                f"{where}: the message cannot be decoded as {channel.message_encoding} "
                f"({type(e).__name__}: {e})",
                "the message bytes do not match the channel's encoding and schema; re-record or "
                "repair the file",
            ) from None


def _field_value(msg: Any, path: FieldPath, where: _Where, what: str) -> Any:
    try:
        return resolve(msg, path)
    except FieldMiss as e:
        raise IclpipeError(
            f"{where}: field {path.text!r} ({what}): {e.detail}",
            "fix the field path in the mapping"
            if e.unknown
            else "map a field every message carries, or declare the feature nullable",
        ) from None


def _time_value(
    msg: Any, log_time: int, publish_time: int, mapping: McapMapping, where: _Where
) -> int | float:
    """Integer nanoseconds where the source is exact, otherwise float seconds."""
    tm = mapping.time
    if tm.source == "log_time":
        return log_time
    if tm.source == "publish_time":
        return publish_time
    assert tm.path is not None
    value = _field_value(msg, tm.path, where, "time.field")
    ns = stamp_ns(value)
    if ns is not None:
        return ns
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise IclpipeError(
            f"{where}: field {tm.path.text!r} (time.field) is {describe(value)}, not a time",
            "name a numeric time field (time.unit gives its unit) or a sec/nanosec stamp",
        )
    factor = TIME_UNITS[tm.unit]
    if isinstance(value, int):
        return value * factor
    if not math.isfinite(value):
        raise IclpipeError(f"{where}: field {tm.path.text!r} (time.field) is {value}", "fix it")
    return value if factor == 1_000_000_000 else value * factor / 1e9


def _seconds(v: int | float) -> float:
    return v / 1e9 if isinstance(v, int) else v


def _delta(v: int | float, v0: int | float) -> float:
    if isinstance(v, int) and isinstance(v0, int):
        return (v - v0) / 1e9
    return _seconds(v) - _seconds(v0)


class _Rows:
    """Column lists of the steps read so far, flushed as batches of whole episodes."""

    def __init__(self, mapping: McapMapping) -> None:
        self.mapping = mapping
        self.names = ["episode", "step", "t", *(f.feature.name for f in mapping.features)]
        if mapping.reward is not None:
            self.names.append("reward")
        if mapping.cost is not None:
            self.names.append("cost")
        self.names += ["terminated", "truncated"]
        self.cols: dict[str, list[Any]] = {n: [] for n in self.names}
        self.episodes: list[int] = []
        self.keys: list[Any] = []

    def __len__(self) -> int:
        return len(self.cols["episode"])

    def take(self, dtypes: dict[str, str]) -> pl.DataFrame:
        df = pl.DataFrame(
            [
                pl.Series(n, self.cols[n], dtype=POLARS_TYPES[dtypes[n]], strict=True)
                for n in self.names
            ]
        )
        self.cols = {n: [] for n in self.names}
        return df


def _split_key(
    msg: Any,
    log_time: int,
    t_raw: int | float,
    state: dict[str, Any],
    mapping: McapMapping,
    markers: list[int],
    where: _Where,
) -> Any:
    sp = mapping.split
    if sp.by == "file":
        return 0
    if sp.by == "topic":
        return bisect.bisect_right(markers, log_time)
    if sp.by == "gap":
        prev = state.get("prev_t")
        state["prev_t"] = t_raw
        assert sp.gap_s is not None
        if prev is not None and _delta(t_raw, prev) > sp.gap_s:
            state["gap_episode"] = state.get("gap_episode", 0) + 1
        return state.get("gap_episode", 0)
    assert sp.path is not None
    value = _field_value(msg, sp.path, where, "episodes.field")
    if isinstance(value, float) or not isinstance(value, int | str | bool):
        raise IclpipeError(
            f"{where}: field {sp.path.text!r} (episodes.field) is {describe(value)}",
            "split on an integer, string or bool field (an episode id or name)",
        )
    if sp.ids == "field" and (isinstance(value, bool) or not isinstance(value, int)):
        raise IclpipeError(
            f"{where}: field {sp.path.text!r} (episodes.field) is {describe(value)}, not an "
            'integer, but episodes.ids = "field"',
            'use episodes.ids = "sequential" for non-integer episode keys',
        )
    return value


def _append_values(
    c: dict[str, list[Any]],
    msg: Any,
    features: Sequence[tuple[str, FieldPath, str, float | None, bool]],
    columns: Sequence[tuple[str, FieldPath | None, str]],
    present: dict[str, int],
    where: _Where,
) -> None:
    """Append one message's feature and standard-column values to the column lists."""
    for name, path, dtype, scale, nullable in features:
        try:
            value = resolve(msg, path)
        except FieldMiss as e:
            if e.unknown or not nullable:
                raise IclpipeError(
                    f"{where}: field {path.text!r} (feature {name}): {e.detail}",
                    "fix the field path in the mapping"
                    if e.unknown
                    else "map a field every message carries, or declare the feature nullable",
                ) from None
            c[name].append(None)
            if not e.missing:
                present[name] += 1
            continue
        try:
            c[name].append(convert(value, dtype, scale))
        except BadValue as e:
            raise IclpipeError(
                f"{where}: field {path.text!r} (feature {name}, {dtype}) {e}",
                "fix the feature's dtype or field path in the mapping",
            ) from None
        present[name] += 1
    for name, col_path, dtype in columns:
        if col_path is None:
            # Unmapped flags: not terminal; truncation is set at the episode's last step.
            c[name].append(False)
            continue
        value = _field_value(msg, col_path, where, f"columns.{name}")
        try:
            c[name].append(convert(value, dtype, None))
        except BadValue as e:
            raise IclpipeError(
                f"{where}: field {col_path.text!r} (columns.{name}) {e}", "fix the mapping"
            ) from None


def _batches(
    rd: _Reader, mapping: McapMapping, dtypes: dict[str, str], exported: dict[str, Any] | None
) -> Iterator[StoreBatch]:
    where = _Where(rd.path, mapping.topic)
    markers: list[int] = []
    if mapping.split.by == "topic":
        assert mapping.split.topic is not None
        markers = sorted(m.log_time for _, _, m in rd.messages([mapping.split.topic]))
    rows = _Rows(mapping)
    # Messages in which each feature's key exists (a value or null), to catch misspelled paths.
    present = {f.feature.name: 0 for f in mapping.features}
    seen_keys: set[Any] = set()
    state: dict[str, Any] = {}
    cur_key: Any = None
    started = False
    episode = 0
    n_messages = 0
    t0: int | float = 0
    step = 0
    source_prefix = f"mcap/{rd.path.name}/{mapping.topic}"
    keep_origin = mapping.time.origin == "keep"
    features = [
        (fm.feature.name, fm.path, fm.feature.dtype, fm.scale, fm.feature.nullable)
        for fm in mapping.features
    ]
    columns: list[tuple[str, FieldPath | None, str]] = [
        (name, getattr(mapping, name), "float64" if name in ("reward", "cost") else "bool")
        for name in ("reward", "cost", "terminated", "truncated")
        if getattr(mapping, name) is not None or name in ("terminated", "truncated")
    ]

    def finish_episode() -> None:
        if step and mapping.truncated is None:
            rows.cols["truncated"][-1] = not rows.cols["terminated"][-1]

    def flush() -> StoreBatch:
        ids = rows.episodes
        if exported is not None and exported["episodes"] is not None:
            given = pl.DataFrame({"episode": ids}, schema={"episode": pl.Int64}).join(
                exported["episodes"], on="episode", how="left", maintain_order="left"
            )
        else:
            given = pl.DataFrame(
                {"episode": ids, "source": [f"{source_prefix}/{k}" for k in rows.keys]},
                schema={"episode": pl.Int64, "source": pl.String},
            )
        rows.episodes, rows.keys = [], []
        return StoreBatch(rows.take(dtypes), given)

    for i, (schema, channel, message) in enumerate(rd.messages([mapping.topic])):
        where.index, where.log_time = i, message.log_time
        msg = rd.decode(schema, channel, message.data, where)
        t_raw = _time_value(msg, message.log_time, message.publish_time, mapping, where)
        key = _split_key(msg, message.log_time, t_raw, state, mapping, markers, where)
        n_messages = i + 1
        if not started or key != cur_key:
            if key in seen_keys:
                raise IclpipeError(
                    f"{where}: episode key {describe(key)} appears again after other episodes",
                    "episodes must be contiguous in log time; fix episodes.field or the file",
                )
            finish_episode()
            if len(rows) >= BATCH_ROWS:
                yield flush()
            new_id = key if mapping.split.ids == "field" else (episode + 1 if started else 0)
            if started and new_id <= episode:
                raise IclpipeError(
                    f"{where}: episode id {new_id} follows episode {episode}",
                    'episode ids from a field must increase in log time; use episodes.ids = "sequential"',
                )
            seen_keys.add(key)
            cur_key, episode, step, t0, started = key, new_id, 0, t_raw, True
            rows.episodes.append(episode)
            rows.keys.append(key)
        c = rows.cols
        c["episode"].append(episode)
        c["step"].append(step)
        c["t"].append(_delta(t_raw, t0) if not keep_origin else _seconds(t_raw))
        _append_values(c, msg, features, columns, present, where)
        step += 1
    if not started:
        raise IclpipeError(f"{rd.path}: topic {mapping.topic!r} has no messages", "check the topic")
    finish_episode()
    for name, n in present.items():
        if n == 0:
            fm = next(f for f in mapping.features if f.feature.name == name)
            raise IclpipeError(
                f"{rd.path}: field {fm.path.text!r} (feature {name}) is missing from all "
                f"{n_messages} messages on topic {mapping.topic!r}",
                "check the field path: no message has this key, even as null",
            )
    yield flush()


def _mapping_for(
    params: McapIngestParams, rd: _Reader
) -> tuple[McapMapping, dict[str, Any] | None]:
    if params.mapping is not None:
        return load_mapping(params.mapping), None
    meta = rd.metadata().get(EXPORT_METADATA)
    if meta is None:
        raise IclpipeError(
            f"{rd.path} was not written by `iclpipe export mcap`, and no mapping was given",
            "pass --mapping MAPPING.toml (see datasets/mcap-example-mapping.toml)",
        )
    where = f"{rd.path}: embedded mapping ({EXPORT_METADATA} metadata)"
    exported = read_export_metadata(meta, where)
    return mapping_from_dict(exported["mapping"], where), exported


def ingest_mcap(params: McapIngestParams, out: Path, *, force: bool = False) -> StoreInfo:
    """Convert `params.file` into a trajectory store at `out` by the mapping."""
    path = Path(params.file)
    check_target(out, replace=force, kind="store", inputs=input_paths(params))
    _check_magic(path)
    with open(path, "rb") as stream:
        rd = _Reader(path, stream)
        mapping, exported = _mapping_for(params, rd)
        where = f"mapping {params.mapping}" if params.mapping else f"{path}: embedded mapping"
        rd.require_topic(mapping.topic, "topic", where)
        if mapping.split.topic is not None:
            rd.require_topic(mapping.split.topic, "episodes.topic", where)
        features = mapping.store_features()
        episode_columns: list[EpisodeColumn] = []
        if exported is not None:
            episode_columns = [
                EpisodeColumn(c["name"], c["dtype"], c["description"])
                for c in exported["episode_columns"]
            ]
        probe = StoreInfo(
            features=features,
            provenance={},
            has_reward=mapping.reward is not None,
            has_cost=mapping.cost is not None,
        )
        inputs = [path] + ([Path(params.mapping)] if params.mapping else [])
        parameters: dict[str, Any] = {
            "file": str(path),
            "mapping_file": params.mapping,
            "mapping_source": "file" if params.mapping else "embedded",
            "mapping": mapping.to_json(),
            "mcap_profile": rd.header.profile,
            "mcap_library": rd.header.library,
        }
        if exported is not None:
            parameters["exported_from"] = exported["provenance"]
        return write_store(
            out,
            _batches(rd, mapping, probe.step_dtypes(), exported),
            features=features,
            provenance={
                "source_kind": "mcap",
                "inputs": file_records(inputs),
                "parameters": parameters,
            },
            has_reward=probe.has_reward,
            has_cost=probe.has_cost,
            episode_columns=episode_columns,
            force=force,
        )
