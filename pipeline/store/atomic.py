"""Atomic replacement of output folders and files.

Every output (a store, a run directory, a pipeline step's output) is built in a temporary
sibling named ``.NAME.tmp-PID-TOKEN`` and moved into place only when complete. The leading dot
and the ``.tmp-`` infix mean a half-built folder is never mistaken for a finished one, and the
PID lets a later writer remove leftovers of a writer that was killed.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import os
import secrets
import shutil
from collections.abc import Iterator
from pathlib import Path

from iclpipe.errors import IclpipeError

_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def _libc_renameat2() -> ctypes._NamedFuncPointer | None:
    name = ctypes.util.find_library("c")
    if not name:
        return None
    try:
        libc = ctypes.CDLL(name, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return None
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    fn.restype = ctypes.c_int
    return fn


_renameat2 = _libc_renameat2()


def exchange(a: Path, b: Path) -> bool:
    """Atomically swap two existing paths (Linux renameat2 RENAME_EXCHANGE).

    Returns False where the platform or file system does not support it; the caller then falls
    back to two renames.
    """
    if _renameat2 is None:
        return False
    rc = _renameat2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE)
    return rc == 0


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def temp_sibling(target: Path, kind: str = "tmp") -> Path:
    return target.parent / f".{target.name}.{kind}-{os.getpid()}-{secrets.token_hex(4)}"


def is_temporary(path: Path) -> bool:
    return path.name.startswith(".") and (".tmp-" in path.name or ".old-" in path.name)


def remove_stale(target: Path) -> None:
    """Remove temporary siblings of `target` left behind by writers that no longer run."""
    if not target.parent.exists():
        return
    for kind in ("tmp", "old"):
        for leftover in target.parent.glob(f".{target.name}.{kind}-*"):
            try:
                pid = int(leftover.name.rsplit("-", 2)[-2])
            except (ValueError, IndexError):
                continue
            if not _pid_alive(pid):
                shutil.rmtree(leftover, ignore_errors=True)


def fsync_dir(path: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def publish_dir(tmp: Path, target: Path, *, replace: bool) -> None:
    """Move the finished folder `tmp` to `target`.

    With `replace`, an existing `target` is swapped out atomically where the OS allows it, so a
    reader sees either the old complete folder or the new one; the old one is then deleted.
    """
    if target.exists() or target.is_symlink():
        if not replace:
            raise IclpipeError(
                f"{target} already exists",
                "pass --force to replace it, or choose another output path",
            )
        if exchange(tmp, target):
            fsync_dir(target.parent)
            shutil.rmtree(tmp, ignore_errors=True)
            return
        old = temp_sibling(target, "old")
        os.rename(target, old)
        os.rename(tmp, target)
        fsync_dir(target.parent)
        shutil.rmtree(old, ignore_errors=True)
        return
    os.rename(tmp, target)
    fsync_dir(target.parent)


@contextlib.contextmanager
def atomic_dir(target: str | Path, *, replace: bool = False) -> Iterator[Path]:
    """Yield a temporary folder that becomes `target` when the block finishes without error.

    On any exception (or a kill) the temporary folder is removed (or left for `remove_stale`),
    and an existing `target` is untouched.
    """
    target = Path(target).absolute()
    if (target.exists() or target.is_symlink()) and not replace:
        raise IclpipeError(
            f"{target} already exists",
            "pass --force to replace it, or choose another output path",
        )
    target.parent.mkdir(parents=True, exist_ok=True)
    remove_stale(target)
    tmp = temp_sibling(target)
    tmp.mkdir()
    try:
        yield tmp
        publish_dir(tmp, target, replace=replace)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def write_text_atomic(path: str | Path, text: str) -> None:
    """Write a small text file so that readers see the old or the new content, never a mix."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_sibling(path)
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
