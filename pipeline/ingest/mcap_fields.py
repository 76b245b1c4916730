"""Reading mapped fields out of decoded MCAP messages and converting them to store values.

Decoded messages come in three shapes: dicts and lists (JSON), protobuf message objects and
ROS 2 dynamic message objects (attributes listed in `__slots__`). A field path walks any of
them. Two kinds of "not there" are kept apart because they mean different things:

- *absent*: the schema has the field but this message does not carry a value (JSON null or a
  key left out, a protobuf field with presence that is unset, an index past a variable-length
  array's end). A nullable feature stores null; any other feature is an error.
- *unknown*: a typed message (protobuf, ROS 2) has no field of that name. That is a mapping
  error at every message, nullable or not.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from iclpipe.ingest.mcap_mapping import FieldPath

FLOAT32_MAX = 3.4028234663852886e38
INT_RANGES = {"int32": (-(2**31), 2**31 - 1), "int64": (-(2**63), 2**63 - 1)}


class FieldMiss(Exception):
    """A field path does not lead to a value.

    `unknown`: a typed message has no such field. `missing`: a JSON object lacks the key (a
    feature whose key is missing from every message is a typo, not an absent value).
    """

    def __init__(self, detail: str, *, unknown: bool = False, missing: bool = False) -> None:
        super().__init__(detail)
        self.detail = detail
        self.unknown = unknown
        self.missing = missing


class BadValue(Exception):
    """A value exists but cannot be stored under the feature's dtype."""


def _typed_fields(obj: Any) -> tuple[str, ...] | None:
    """Field names of a protobuf or ROS 2 message object; None for anything else."""
    descriptor = getattr(obj, "DESCRIPTOR", None)
    if descriptor is not None and hasattr(obj, "HasField"):
        return tuple(descriptor.fields_by_name)
    slots = getattr(type(obj), "__slots__", None)
    if slots and hasattr(type(obj), "_type"):
        return tuple(slots)
    return None


def _get_key(obj: Any, key: str, so_far: str) -> Any:
    if isinstance(obj, Mapping):
        if key not in obj:
            raise FieldMiss(f"{so_far or 'the message'} has no key {key!r}", missing=True)
        return obj[key]
    names = _typed_fields(obj)
    if names is None:
        raise FieldMiss(f"{so_far or 'the message'} is a {type(obj).__name__}, not an object")
    if key not in names:
        kind = type(obj).__name__
        raise FieldMiss(
            f"message type {kind} ({so_far or 'the message'}) has no field {key!r}; "
            f"its fields are {', '.join(names)}",
            unknown=True,
        )
    descriptor = getattr(obj, "DESCRIPTOR", None)
    if descriptor is not None:
        fd = descriptor.fields_by_name[key]
        # Fields with explicit presence (sub-messages, proto3 `optional`, oneof members) can be
        # unset; reading them would return a default that was never sent.
        if fd.has_presence and not obj.HasField(key):
            raise FieldMiss(f"{so_far + '.' if so_far else ''}{key} is not set in this message")
    return getattr(obj, key)


def _is_array(obj: Any) -> bool:
    if isinstance(obj, str | Mapping):
        return False
    if isinstance(obj, Sequence | bytes | bytearray):
        return True
    # protobuf repeated containers are array-like without registering as Sequence.
    return hasattr(obj, "__len__") and hasattr(obj, "__getitem__") and _typed_fields(obj) is None


def _get_index(obj: Any, index: int, so_far: str) -> Any:
    if not _is_array(obj):
        raise FieldMiss(f"{so_far} is a {type(obj).__name__}, not an array")
    n = len(obj)
    if not -n <= index < n:
        raise FieldMiss(f"{so_far} has {n} element(s), index {index} is out of range")
    return obj[index]


def _prefix(path: FieldPath, n: int) -> str:
    """The text of the first `n` steps of a path (built only for error messages)."""
    out = ""
    for step in path.steps[:n]:
        out = f"{out}[{step}]" if isinstance(step, int) else (f"{out}.{step}" if out else step)
    return out


def resolve(message: Any, path: FieldPath) -> Any:
    """The value at `path` in a decoded message; FieldMiss when it is absent or unknown."""
    obj = message
    for i, step in enumerate(path.steps):
        # Fast path for JSON objects; everything else (and every miss) goes the careful way.
        if type(obj) is dict and type(step) is str and step in obj:
            obj = obj[step]
            continue
        if obj is None:
            raise FieldMiss(f"{_prefix(path, i)} is null")
        if isinstance(step, int):
            obj = _get_index(obj, step, _prefix(path, i))
        else:
            obj = _get_key(obj, step, _prefix(path, i))
    if obj is None:
        raise FieldMiss(f"{path.text} is null")
    return obj


def describe(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _is_scalar(value: Any) -> bool:
    return isinstance(value, bool | int | float | str)


def convert(value: Any, dtype: str, scale: float | None) -> Any:
    """A Python value of the store dtype; BadValue says why it cannot be one."""
    if type(value) is float and scale is None and dtype == "float64" and math.isfinite(value):
        return value  # the common case, checked first
    if not _is_scalar(value):
        kind = "an array" if _is_array(value) else "a message or object"
        raise BadValue(
            f"is {kind} ({describe(value)}), not a scalar; name a leaf field or an index"
        )
    if dtype in ("float32", "float64"):
        if isinstance(value, bool | str):
            raise BadValue(f"is {describe(value)}, not a number; declare dtype bool or string")
        out = float(value) if scale is None else float(value) * scale
        if not math.isfinite(out):
            raise BadValue(f"is {describe(value)}, not finite; NaN and inf are never stored")
        if dtype == "float32" and abs(out) > FLOAT32_MAX:
            raise BadValue(f"is {describe(value)}, beyond float32's range; declare dtype float64")
        return out
    if dtype in INT_RANGES:
        if isinstance(value, bool | str):
            raise BadValue(f"is {describe(value)}, not an integer")
        if isinstance(value, float):
            if not value.is_integer():
                raise BadValue(f"is {describe(value)}, not a whole number; declare a float dtype")
            value = int(value)
        out_i = value if scale is None else value * int(scale)
        lo, hi = INT_RANGES[dtype]
        if not lo <= out_i <= hi:
            raise BadValue(f"is {describe(value)}, beyond {dtype}'s range")
        return out_i
    if dtype == "bool":
        if not isinstance(value, bool):
            raise BadValue(f"is {describe(value)}, not true/false; declare a numeric dtype")
        return value
    if not isinstance(value, str):
        raise BadValue(f"is {describe(value)}, not a string; declare a numeric or bool dtype")
    return value


def stamp_ns(value: Any) -> int | None:
    """Nanoseconds of a ROS 2 Time (sec, nanosec) or protobuf Timestamp (seconds, nanos)."""
    for sec_key, ns_key in (("sec", "nanosec"), ("seconds", "nanos")):
        if isinstance(value, Mapping):
            if sec_key in value and ns_key in value:
                sec, ns = value[sec_key], value[ns_key]
            else:
                continue
        elif (
            _typed_fields(value) is not None and hasattr(value, sec_key) and hasattr(value, ns_key)
        ):
            sec, ns = getattr(value, sec_key), getattr(value, ns_key)
        else:
            continue
        if isinstance(sec, int) and isinstance(ns, int) and not isinstance(sec, bool):
            return sec * 1_000_000_000 + ns
    return None
