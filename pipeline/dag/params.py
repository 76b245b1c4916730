"""Type-checking a step's `with` table against its stage's params dataclass.

Values come from TOML (str, int, float, bool, lists), so the conversions are few and strict:
an int is accepted where a float is declared, a list where a tuple is declared, a string where a
`Path` is declared; nothing else is guessed (no "3" -> 3, no 1 -> True).
"""

from __future__ import annotations

import dataclasses
import difflib
import types
import typing
from pathlib import PurePath
from typing import Any

from iclpipe.errors import IclpipeError


class Mismatch(Exception):
    """A value that does not fit a declared type; the message says what was expected."""


def type_name(hint: Any) -> str:
    if hint is type(None):
        return "None"
    if isinstance(hint, type) and not typing.get_args(hint):
        return hint.__name__
    return str(hint).replace("typing.", "")


def coerce(value: Any, hint: Any) -> Any:
    """`value` converted to `hint`, or `Mismatch`."""
    if hint is Any or hint is object:
        return value
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin is typing.Union or origin is types.UnionType:
        for option in args:
            try:
                return coerce(value, option)
            except Mismatch:
                continue
        raise Mismatch(f"expected {type_name(hint)}, got {_show(value)}")
    if origin is typing.Literal:
        if value in args and all(type(value) is type(a) for a in args if a == value):
            return value
        raise Mismatch(f"expected one of {list(args)}, got {_show(value)}")
    if origin in (list, tuple) or hint in (list, tuple):
        if not isinstance(value, list | tuple):
            raise Mismatch(f"expected a list ({type_name(hint)}), got {_show(value)}")
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(args) != len(value):
                raise Mismatch(f"expected {len(args)} items ({type_name(hint)}), got {len(value)}")
            items = [_item(v, a, i) for i, (v, a) in enumerate(zip(value, args, strict=True))]
        else:
            item_hint = args[0] if args else Any
            items = [_item(v, item_hint, i) for i, v in enumerate(value)]
        return tuple(items) if (origin or hint) is tuple else items
    if hint is type(None) or hint is None:
        if value is None:
            return None
        raise Mismatch(f"expected None, got {_show(value)}")
    if hint is bool:
        if isinstance(value, bool):
            return value
        raise Mismatch(f"expected a bool (true/false), got {_show(value)}")
    if hint is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise Mismatch(f"expected an int, got {_show(value)}")
    if hint is float:
        if isinstance(value, int | float) and not isinstance(value, bool):
            return float(value)
        raise Mismatch(f"expected a float, got {_show(value)}")
    if hint is str:
        if isinstance(value, str):
            return value
        raise Mismatch(f"expected a string, got {_show(value)}")
    if isinstance(hint, type) and issubclass(hint, PurePath):
        if isinstance(value, str | PurePath):
            return hint(value)
        raise Mismatch(f"expected a path string, got {_show(value)}")
    raise Mismatch(
        f"the stage declares type {type_name(hint)}, which a pipeline file cannot express"
    )


def _item(value: Any, hint: Any, index: int) -> Any:
    try:
        return coerce(value, hint)
    except Mismatch as e:
        raise Mismatch(f"item {index}: {e}") from None


def _show(value: Any) -> str:
    text = repr(value)
    if len(text) > 60:
        text = text[:57] + "..."
    return f"{text} ({type(value).__name__})"


def check_with(
    step: str, stage: str, params_type: type, hints: dict[str, Any], values: dict[str, Any]
) -> dict[str, Any]:
    """Convert `values` to the params' field types; refuse unknown and missing params."""
    fields = {f.name: f for f in dataclasses.fields(params_type)}
    converted: dict[str, Any] = {}
    for key, value in values.items():
        if key not in fields:
            close = difflib.get_close_matches(key, fields, n=1)
            hint = f"did you mean {close[0]!r}? " if close else ""
            raise IclpipeError(
                f"step {step!r}, key with.{key}: stage {stage!r} has no param {key!r}",
                f"{hint}params of {stage}: {', '.join(fields) or '(none)'}",
            )
        try:
            converted[key] = coerce(value, hints[key])
        except Mismatch as e:
            raise IclpipeError(
                f"step {step!r}, key with.{key}: {e}",
                f"give with.{key} a value of type {type_name(hints[key])}",
            ) from None
    missing = [
        name
        for name, f in fields.items()
        if name not in converted
        and f.init
        and f.default is dataclasses.MISSING
        and f.default_factory is dataclasses.MISSING
    ]
    if missing:
        raise IclpipeError(
            f"step {step!r}: stage {stage!r} needs param(s) {', '.join(missing)}",
            f"add them under the step's `with` table ({', '.join(f'{m} = ...' for m in missing)})",
        )
    return converted


def to_jsonable(value: Any) -> Any:
    """Params values as plain JSON (tuples -> lists, paths -> strings)."""
    if isinstance(value, PurePath):
        return str(value)
    if isinstance(value, list | tuple):
        return [to_jsonable(v) for v in value]
    if isinstance(value, dict):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    return value


def build(params_type: type, hints: dict[str, Any], values: dict[str, Any]) -> Any:
    """Instantiate the params dataclass from JSON values (as stored in a task or lineage)."""
    kwargs = {k: coerce(v, hints[k]) for k, v in values.items()}
    return params_type(**kwargs)


def path_values(value: Any) -> list[str]:
    """Every path in an input param's value (a path, a list of paths, or None)."""
    if value is None:
        return []
    if isinstance(value, str | PurePath):
        return [str(value)]
    if isinstance(value, list | tuple):
        return [p for v in value for p in path_values(v)]
    raise Mismatch(f"an input param must hold paths, got {_show(value)}")
