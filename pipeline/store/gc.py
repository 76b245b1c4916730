"""Leftovers of failed or killed writes: temporary siblings whose writer no longer runs.

Writers build every output in a sibling named ``.NAME.tmp-PID-TOKEN`` (and move a replaced one
aside as ``.NAME.old-PID-TOKEN``); a killed writer leaves it behind until the next write of
NAME. `find_leftovers` lists them in a folder, `collect` removes those whose PID is no longer
alive through `atomic.remove_stale`, the same code a writer runs before it writes.
"""

from __future__ import annotations

import contextlib
import os
import re
from dataclasses import dataclass
from pathlib import Path

from iclpipe.errors import IclpipeError
from iclpipe.store.atomic import is_temporary, pid_alive, remove_stale

_TAIL = re.compile(r"\.(tmp|old)-(\d+)-[0-9a-f]+$")


@dataclass(frozen=True)
class Leftover:
    """One temporary sibling: where it is, the output it belongs to and its writer."""

    path: Path
    target: Path
    pid: int
    running: bool
    """Whether the writer's PID is alive (then it may still be writing: never removed)."""
    size: int
    """Bytes of the files in it."""


def _size(path: Path) -> int:
    if path.is_symlink() or not path.is_dir():
        try:
            return path.lstat().st_size
        except OSError:
            return 0
    total = 0
    for folder, _, files in os.walk(path):
        for name in files:
            try:
                total += os.lstat(os.path.join(folder, name)).st_size
            except OSError:
                continue
    return total


def _leftover(path: Path) -> Leftover | None:
    if not is_temporary(path):
        return None
    m = _TAIL.search(path.name)
    if m is None or m.start() < 2:
        return None
    pid = int(m.group(2))
    return Leftover(path, path.parent / path.name[1 : m.start()], pid, pid_alive(pid), _size(path))


def find_leftovers(path: str | Path) -> list[Leftover]:
    """Temporary siblings inside the folder `path` and beside `path` itself, sorted by path."""
    root = Path(path).absolute()
    if not root.exists() and not root.is_symlink():
        raise IclpipeError(f"{root} does not exist", "give a folder that holds outputs or a store")
    candidates: set[Path] = set()
    if root.is_dir() and not root.is_symlink():
        try:
            candidates.update(Path(e.path) for e in os.scandir(root))
        except OSError as e:
            raise IclpipeError(
                f"{root} cannot be listed ({e.strerror or e})", "check its permissions"
            ) from None
    prefix = f".{root.name}."
    with contextlib.suppress(OSError):
        candidates.update(
            Path(e.path) for e in os.scandir(root.parent) if e.name.startswith(prefix)
        )
    found = (_leftover(p) for p in candidates)
    return sorted((f for f in found if f is not None), key=lambda f: str(f.path))


def collect(path: str | Path, *, dry_run: bool = False) -> list[Leftover]:
    """Remove the leftovers under `path` whose writer no longer runs; return what was (with
    `dry_run`: would be) removed. Leftovers of a running writer are kept."""
    stale = [f for f in find_leftovers(path) if not f.running]
    if dry_run:
        return stale
    for target in sorted({f.target for f in stale}):
        remove_stale(target)
    return [f for f in stale if not (f.path.exists() or f.path.is_symlink())]
