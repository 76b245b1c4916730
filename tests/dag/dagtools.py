"""Helpers shared by the pipeline-runner tests."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

from iclpipe.dag.spec import Pipeline


def read_value(out: Path) -> Any:
    return json.loads((out / "value.json").read_text())["value"]


def lineage(out: Path) -> dict[str, Any]:
    data: dict[str, Any] = json.loads((out / "lineage.json").read_text())
    return data


def fingerprint(pipeline: Pipeline) -> dict[str, tuple[int, int]]:
    """Step id -> (inode, mtime) of its lineage.json: both change whenever the step reruns."""
    out = {}
    for s in pipeline.steps:
        st = (s.out / "lineage.json").stat()
        out[s.id] = (st.st_ino, st.st_mtime_ns)
    return out


def changed(before: dict[str, tuple[int, int]], after: dict[str, tuple[int, int]]) -> set[str]:
    return {k for k in after if before.get(k) != after[k]}


def outputs(pipeline: Pipeline) -> dict[str, dict[str, bytes]]:
    """Step id -> {relative file: bytes} of its output, without lineage.json."""
    result = {}
    for s in pipeline.steps:
        files = sorted(p for p in s.out.rglob("*") if p.is_file() and p.name != "lineage.json")
        result[s.id] = {p.relative_to(s.out).as_posix(): p.read_bytes() for p in files}
    return result


def cli_process(*args: str, cwd: Path) -> subprocess.Popen[str]:
    """`iclpipe ARGS` in a child process (for kill -9 and lock tests)."""
    return subprocess.Popen(
        [sys.executable, "-c", "from iclpipe.cli.app import main; main()", *args],
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
