"""Content hashes, the code version and provenance records shared by every stage."""

from __future__ import annotations

import datetime as _dt
import hashlib
import os
import platform
import subprocess
from collections.abc import Collection, Iterable
from functools import lru_cache
from pathlib import Path
from typing import Any

from iclpipe import __version__

_CHUNK = 1 << 20


def sha256_file(path: str | Path) -> str:
    """Hex sha256 of a file's bytes, read in 1 MiB chunks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(_CHUNK):
            h.update(chunk)
    return h.hexdigest()


def sha256_tree(path: str | Path, *, exclude: Collection[str] = ()) -> str:
    """Content hash of a file or a directory tree.

    A directory's hash covers every regular file's relative path and content hash (sorted), so
    renaming a file changes it while touching an mtime does not. `exclude` names relative
    paths (posix) left out, e.g. the runner's own ``lineage.json`` inside a step's output.
    """
    root = Path(path)
    if root.is_file():
        return sha256_file(root)
    h = hashlib.sha256()
    for file in sorted(p for p in root.rglob("*") if p.is_file()):
        rel = file.relative_to(root).as_posix()
        if rel in exclude:
            continue
        h.update(rel.encode())
        h.update(b"\0")
        h.update(sha256_file(file).encode())
        h.update(b"\n")
    return h.hexdigest()


def file_record(path: str | Path) -> dict[str, Any]:
    """A provenance entry for one input file: path, size in bytes and sha256."""
    p = Path(path)
    return {"path": str(p), "size": p.stat().st_size, "sha256": sha256_file(p)}


def file_records(paths: Iterable[str | Path]) -> list[dict[str, Any]]:
    return [file_record(p) for p in paths]


@lru_cache(maxsize=1)
def code_version() -> str:
    """Package version plus the git commit of the source tree when it is a checkout."""
    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(
            ["git", "-C", str(here), "describe", "--always", "--dirty", "--abbrev=12"],
            capture_output=True,
            text=True,
            timeout=5,
            check=False,
        )
        rev = out.stdout.strip()
    except (OSError, subprocess.SubprocessError):
        rev = ""
    return f"{__version__}+g{rev}" if rev else __version__


def utc_now() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")


def host_info() -> dict[str, str]:
    return {"host": platform.node(), "python": platform.python_version(), "pid": str(os.getpid())}
