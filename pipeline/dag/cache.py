"""Cache keys and lineage records of pipeline steps.

A step's key is the sha256 of sorted-key JSON over: the stage name, the stage's code version,
its params (input paths relative to the project folder, so a moved project keeps its cache),
the content hash of every input (`sha256_tree`: file contents and relative paths, never
mtimes), the pipeline schema version and the cache format. A step whose output carries a
`lineage.json` with the same key is finished; lineage is written only after the stage
succeeded, as the last thing before the output is moved into place.

The runner's own `lineage.json` inside an upstream output is left out of that output's content
hash: it holds times and hosts, and leaving it out means a rerun that reproduces an output
byte for byte does not invalidate the steps below it.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from iclpipe.dag import params as P
from iclpipe.dag.spec import SCHEMA_VERSION, Step
from iclpipe.dag.stages import resolve
from iclpipe.errors import IclpipeError
from iclpipe.provenance import sha256_file, sha256_tree
from iclpipe.store.atomic import LINEAGE_FILE, LINEAGE_FORMAT

CACHE_FORMAT = 1
LINEAGE = LINEAGE_FILE


def lineage_path(out: Path) -> Path:
    """`out/lineage.json` for a folder output, `out.lineage.json` beside a file output."""
    if out.is_file():
        return out.with_name(out.name + ".lineage.json")
    return out / LINEAGE


def content_hash(path: Path) -> str:
    if path.is_dir():
        return sha256_tree(path, exclude=(LINEAGE,))
    return sha256_file(path)


@dataclass(frozen=True)
class KeyParts:
    """Everything a cache key covers, kept in lineage so a stale step can say why."""

    stage: str
    code_version: str
    params: dict[str, Any]
    inputs: dict[str, list[str]]
    """Input param -> content hashes of its paths, in order."""
    schema_version: int = SCHEMA_VERSION
    cache_format: int = CACHE_FORMAT

    @property
    def key(self) -> str:
        text = json.dumps(asdict(self), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()


def _portable(path: str, project: Path) -> str:
    p = Path(path)
    return p.relative_to(project).as_posix() if p.is_relative_to(project) else p.as_posix()


def key_parts(step: Step, project: Path) -> KeyParts:
    """Hash the step's inputs now (they must exist) and assemble its key parts."""
    stage = resolve(step.uses)
    params = dict(step.params)
    inputs: dict[str, list[str]] = {}
    for name in step.inputs:
        paths = P.path_values(params[name])
        hashes = []
        for p in paths:
            if not Path(p).exists():
                raise IclpipeError(
                    f"step {step.id!r}: input with.{name} = {p} does not exist",
                    "restore the file, or rerun the step that produces it",
                )
            hashes.append(content_hash(Path(p)))
        inputs[name] = hashes
        params[name] = _map(params[name], lambda s: _portable(s, project))
    return KeyParts(step.uses, stage.code_version, params, inputs)


def _map(value: Any, fn: Any) -> Any:
    if isinstance(value, list):
        return [_map(v, fn) for v in value]
    return None if value is None else fn(value)


def read_lineage(out: Path) -> dict[str, Any] | None:
    """The lineage of a finished output, or None (no output, or a run that did not finish)."""
    if not out.exists():
        return None
    path = lineage_path(out)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(data, dict) or data.get("format") != LINEAGE_FORMAT:
        return None
    if data.get("complete") is False:
        # The placeholder written before a file output is replaced: not finished.
        return None
    return data


def is_finished(out: Path, key: str) -> bool:
    lineage = read_lineage(out)
    return lineage is not None and lineage.get("key") == key


def stale_reasons(lineage: dict[str, Any], parts: KeyParts) -> list[str]:
    """Why a finished output no longer matches: one line per changed part of the key."""
    old = lineage.get("key_parts")
    if not isinstance(old, dict):
        return ["the output's lineage predates this iclpipe version"]
    reasons = []
    if old.get("stage") != parts.stage:
        reasons.append(f"stage changed from {old.get('stage')!r} to {parts.stage!r}")
    if old.get("code_version") != parts.code_version:
        reasons.append(f"code of stage {parts.stage!r} changed")
    old_params = old.get("params", {})
    for name in sorted(set(old_params) | set(parts.params)):
        if old_params.get(name) != parts.params.get(name):
            reasons.append(
                f"param {name} changed: {_short(old_params.get(name))} -> "
                f"{_short(parts.params.get(name))}"
            )
    old_inputs = old.get("inputs", {})
    for name in sorted(set(old_inputs) | set(parts.inputs)):
        before, now = old_inputs.get(name), parts.inputs.get(name)
        if before != now and old_params.get(name) == parts.params.get(name):
            reasons.append(f"content of input {name} changed")
    if old.get("schema_version") != parts.schema_version or (
        old.get("cache_format") != parts.cache_format
    ):
        reasons.append("pipeline format version changed")
    return reasons or ["cache key changed"]


def _short(value: Any) -> str:
    text = json.dumps(value)
    return text if len(text) <= 40 else text[:37] + "..."


def summarize_result(result: Any) -> Any:
    """What a stage returned, as small JSON for lineage (a dict as is, a dataclass's scalars)."""
    if result is None:
        return None
    if isinstance(result, dict):
        return json.loads(json.dumps(result, default=str))
    if hasattr(result, "__dataclass_fields__"):
        fields = {k: v for k, v in vars(result).items() if isinstance(v, str | int | float | bool)}
        return {"type": type(result).__name__, **fields}
    return str(result)
