"""The TOML mapping that says how an MCAP log becomes a trajectory store.

A mapping names the topic whose messages are the steps (one message = one step), the message
fields that become features (dotted paths with array indices, e.g. `pose.position.x`,
`joints[2].velocity`), the optional reward/cost/termination fields, where the step time comes
from and how the stream splits into episodes. Every key is checked; an error names the key
(`features[2].dtype`) and says what values it takes. `datasets/mcap-example-mapping.toml`
documents every key.
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from iclpipe.errors import IclpipeError
from iclpipe.store.schema import POLARS_TYPES, ROLES, STANDARD_STEP_COLUMNS, Feature

TIME_SOURCES = ("log_time", "publish_time", "field")
TIME_UNITS: dict[str, int] = {"s": 1_000_000_000, "ms": 1_000_000, "us": 1_000, "ns": 1}
TIME_ORIGINS = ("episode", "keep")
SPLITS = ("file", "field", "topic", "gap")
EPISODE_IDS = ("sequential", "field")
NUMERIC_DTYPES = frozenset({"float32", "float64", "int32", "int64"})
# One dot-separated part of a field path: a key (any characters but `.[]`) then indices.
_PART = re.compile(r"^([^.\[\]]+)((?:\[-?\d+\])*)$")
_INDEX = re.compile(r"\[(-?\d+)\]")


@dataclass(frozen=True)
class FieldPath:
    """A parsed field path: keys and integer indices, applied left to right."""

    text: str
    steps: tuple[str | int, ...]

    @staticmethod
    def parse(text: str, where: str) -> FieldPath:
        if not isinstance(text, str) or not text.strip():
            raise IclpipeError(
                f"{where}: field path must be a non-empty string, got {text!r}",
                "write a dotted path such as `pose.position.x` or `joints[2]`",
            )
        steps: list[str | int] = []
        for part in text.split("."):
            m = _PART.match(part)
            if m is None:
                raise IclpipeError(
                    f"{where}: field path {text!r} is malformed at {part!r}",
                    "write keys separated by dots, each optionally followed by [index], "
                    "e.g. `pose.position.x` or `joints[2].velocity`",
                )
            steps.append(m.group(1))
            steps.extend(int(i) for i in _INDEX.findall(m.group(2)))
        return FieldPath(text, tuple(steps))


@dataclass(frozen=True)
class FeatureMapping:
    """One message field that becomes one feature column."""

    feature: Feature
    path: FieldPath
    scale: float | None = None
    """Multiplier applied to numeric values (unit conversion, e.g. 0.001 for mm -> m)."""


@dataclass(frozen=True)
class TimeMapping:
    source: str = "log_time"
    """`log_time`, `publish_time` (MCAP message times, ns) or `field` (a message field)."""
    path: FieldPath | None = None
    """For `field`: a number in `unit`, or a stamp with sec/nanosec (ROS 2) or seconds/nanos."""
    unit: str = "s"
    origin: str = "episode"
    """`episode`: t counts from the episode's first step; `keep`: t is the time as given."""


@dataclass(frozen=True)
class SplitMapping:
    by: str = "file"
    """`file` (one episode), `field` (value changes), `topic` (marker messages), `gap` (time)."""
    path: FieldPath | None = None
    topic: str | None = None
    gap_s: float | None = None
    ids: str = "sequential"
    """`sequential` numbers episodes 0, 1, ...; `field` uses the split field's integer value."""


@dataclass(frozen=True)
class McapMapping:
    topic: str
    features: tuple[FeatureMapping, ...]
    time: TimeMapping = field(default_factory=TimeMapping)
    split: SplitMapping = field(default_factory=SplitMapping)
    reward: FieldPath | None = None
    cost: FieldPath | None = None
    terminated: FieldPath | None = None
    truncated: FieldPath | None = None

    def store_features(self) -> list[Feature]:
        return [f.feature for f in self.features]

    def to_json(self) -> dict[str, Any]:
        """The mapping as plain data in the TOML layout (for provenance and embedding)."""
        out: dict[str, Any] = {"topic": self.topic}
        time: dict[str, Any] = {"source": self.time.source, "origin": self.time.origin}
        if self.time.path is not None:
            time["field"] = self.time.path.text
            time["unit"] = self.time.unit
        out["time"] = time
        split: dict[str, Any] = {"split": self.split.by, "ids": self.split.ids}
        if self.split.path is not None:
            split["field"] = self.split.path.text
        if self.split.topic is not None:
            split["topic"] = self.split.topic
        if self.split.gap_s is not None:
            split["gap"] = self.split.gap_s
        out["episodes"] = split
        columns = {
            name: p.text
            for name, p in (
                ("reward", self.reward),
                ("cost", self.cost),
                ("terminated", self.terminated),
                ("truncated", self.truncated),
            )
            if p is not None
        }
        if columns:
            out["columns"] = columns
        feats = []
        for fm in self.features:
            f = fm.feature
            entry: dict[str, Any] = {
                "name": f.name,
                "field": fm.path.text,
                "role": f.role,
                "dtype": f.dtype,
                "unit": f.unit,
                "description": f.description,
                "nullable": f.nullable,
            }
            if fm.scale is not None:
                entry["scale"] = fm.scale
            feats.append(entry)
        out["features"] = feats
        return out


def _bad(where: str, key: str, problem: str, fix: str) -> IclpipeError:
    return IclpipeError(f"{where}: key `{key}` {problem}", fix)


def _table(obj: Mapping[str, Any], key: str, where: str) -> Mapping[str, Any]:
    value = obj.get(key, {})
    if not isinstance(value, Mapping):
        raise _bad(
            where, key, f"must be a table, got {type(value).__name__}", f"write it as [{key}]"
        )
    return value


def _no_unknown(obj: Mapping[str, Any], allowed: tuple[str, ...], prefix: str, where: str) -> None:
    for key in obj:
        if key not in allowed:
            raise _bad(
                where,
                f"{prefix}{key}",
                "is not a mapping key",
                f"use only: {', '.join(prefix + a for a in allowed)}",
            )


def _str(
    obj: Mapping[str, Any], key: str, full: str, where: str, default: str | None = None
) -> str:
    value = obj.get(key, default)
    if not isinstance(value, str) or not value:
        raise _bad(where, full, f"must be a non-empty string, got {value!r}", f"set `{full}`")
    return value


def _choice(
    obj: Mapping[str, Any], key: str, full: str, choices: tuple[str, ...], default: str, where: str
) -> str:
    value = obj.get(key, default)
    if value not in choices:
        raise _bad(where, full, f"is {value!r}", f"use one of: {', '.join(choices)}")
    return str(value)


def _path(obj: Mapping[str, Any], key: str, full: str, where: str) -> FieldPath | None:
    if key not in obj:
        return None
    return FieldPath.parse(obj[key], f"{where}: key `{full}`")


def _feature(obj: Any, i: int, where: str) -> FeatureMapping:
    prefix = f"features[{i}]."
    if not isinstance(obj, Mapping):
        raise _bad(where, f"features[{i}]", "must be a table", "write each feature as [[features]]")
    allowed = ("name", "field", "role", "dtype", "unit", "description", "nullable", "scale")
    _no_unknown(obj, allowed, prefix, where)
    for key in ("name", "field", "role", "dtype", "unit", "description"):
        if key not in obj:
            raise _bad(
                where, prefix + key, "is missing", f"every feature needs {', '.join(allowed[:6])}"
            )
    name = _str(obj, "name", prefix + "name", where)
    if name != name.strip() or any(c in name for c in ".[]"):
        raise _bad(where, prefix + "name", f"is {name!r}", "use lower snake case, e.g. `ego_speed`")
    if name in STANDARD_STEP_COLUMNS:
        raise _bad(
            where,
            prefix + "name",
            f"is {name!r}, a standard step column",
            "map reward/cost/terminated/truncated under [columns]; rename the feature otherwise",
        )
    role = _choice(obj, "role", prefix + "role", ROLES, "", where)
    dtype = _choice(obj, "dtype", prefix + "dtype", tuple(POLARS_TYPES), "", where)
    unit = obj["unit"]
    if not isinstance(unit, str):
        raise _bad(
            where, prefix + "unit", f"must be a string, got {unit!r}", 'use "" for ids and flags'
        )
    description = obj["description"]
    if not isinstance(description, str) or not description.strip():
        raise _bad(where, prefix + "description", "is empty", "say in one line what the value is")
    nullable = obj.get("nullable", False)
    if not isinstance(nullable, bool):
        raise _bad(where, prefix + "nullable", f"must be true or false, got {nullable!r}", "fix it")
    scale = obj.get("scale")
    if scale is not None:
        if (
            isinstance(scale, bool)
            or not isinstance(scale, int | float)
            or not math.isfinite(scale)
        ):
            raise _bad(where, prefix + "scale", f"must be a finite number, got {scale!r}", "fix it")
        if dtype not in NUMERIC_DTYPES:
            raise _bad(where, prefix + "scale", f"is set on a {dtype} feature", "drop it")
        if dtype in ("int32", "int64") and float(scale) != int(scale):
            raise _bad(
                where, prefix + "scale", "must be a whole number on an integer feature", "fix it"
            )
        scale = float(scale)
    feature = Feature(name, role, dtype, unit, description.strip(), nullable)  # type: ignore[arg-type]
    path = FieldPath.parse(obj["field"], f"{where}: key `{prefix}field`")
    return FeatureMapping(feature, path, scale)


def mapping_from_dict(obj: Mapping[str, Any], where: str) -> McapMapping:
    """Validate plain mapping data (parsed TOML or an embedded export mapping)."""
    _no_unknown(obj, ("topic", "time", "episodes", "columns", "features"), "", where)
    topic = _str(obj, "topic", "topic", where)

    t = _table(obj, "time", where)
    _no_unknown(t, ("source", "field", "unit", "origin"), "time.", where)
    source = _choice(t, "source", "time.source", TIME_SOURCES, "log_time", where)
    time_path = _path(t, "field", "time.field", where)
    if source == "field" and time_path is None:
        raise _bad(
            where, "time.field", "is missing", 'name the time field when time.source = "field"'
        )
    if source != "field" and (time_path is not None or "unit" in t):
        raise _bad(
            where,
            "time.field",
            f"is set but time.source is {source!r}",
            'set time.source = "field"',
        )
    unit = _choice(t, "unit", "time.unit", tuple(TIME_UNITS), "s", where)
    origin = _choice(t, "origin", "time.origin", TIME_ORIGINS, "episode", where)
    time = TimeMapping(source, time_path, unit, origin)

    e = _table(obj, "episodes", where)
    _no_unknown(e, ("split", "field", "topic", "gap", "ids"), "episodes.", where)
    by = _choice(e, "split", "episodes.split", SPLITS, "file", where)
    split_path = _path(e, "field", "episodes.field", where)
    split_topic = e.get("topic")
    gap = e.get("gap")
    needs = {"field": "field", "topic": "topic", "gap": "gap"}
    for mode, key in needs.items():
        present = key in e
        if by == mode and not present:
            raise _bad(
                where, f"episodes.{key}", "is missing", f'set it when episodes.split = "{mode}"'
            )
        if by != mode and present:
            raise _bad(where, f"episodes.{key}", f"is set but episodes.split is {by!r}", "drop it")
    if split_topic is not None:
        split_topic = _str(e, "topic", "episodes.topic", where)
        if split_topic == topic:
            raise _bad(where, "episodes.topic", "is the step topic", "name a separate marker topic")
    if gap is not None and (
        isinstance(gap, bool)
        or not isinstance(gap, int | float)
        or not math.isfinite(gap)
        or gap <= 0
    ):
        raise _bad(
            where, "episodes.gap", f"must be a positive number of seconds, got {gap!r}", "fix it"
        )
    ids = _choice(e, "ids", "episodes.ids", EPISODE_IDS, "sequential", where)
    if ids == "field" and by != "field":
        raise _bad(
            where, "episodes.ids", 'is "field" but episodes are not split by a field', "drop it"
        )
    split = SplitMapping(by, split_path, split_topic, None if gap is None else float(gap), ids)

    c = _table(obj, "columns", where)
    _no_unknown(c, ("reward", "cost", "terminated", "truncated"), "columns.", where)
    columns = {
        k: _path(c, k, f"columns.{k}", where) for k in ("reward", "cost", "terminated", "truncated")
    }

    raw = obj.get("features")
    if not isinstance(raw, list) or not raw:
        raise _bad(where, "features", "is missing or empty", "add at least one [[features]] table")
    features = tuple(_feature(f, i, where) for i, f in enumerate(raw))
    names = [f.feature.name for f in features]
    for i, n in enumerate(names):
        if n in names[:i]:
            raise _bad(
                where, f"features[{i}].name", f"repeats {n!r}", "give each feature a unique name"
            )
    return McapMapping(topic, features, time, split, **columns)


def load_mapping(path: str | Path) -> McapMapping:
    """Read and validate a TOML mapping file."""
    p = Path(path)
    try:
        text = p.read_bytes().decode("utf-8")
    except FileNotFoundError:
        raise IclpipeError(f"mapping file {p} does not exist", "check the --mapping path") from None
    except (OSError, UnicodeDecodeError) as e:
        raise IclpipeError(
            f"mapping file {p} cannot be read: {e}", "pass a UTF-8 TOML file"
        ) from None
    try:
        obj = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise IclpipeError(
            f"mapping file {p} is not valid TOML: {e}", "fix the TOML syntax"
        ) from None
    return mapping_from_dict(obj, f"mapping {p}")
