"""The one domain exception type.

Every user-facing failure (bad input file, bad parameter, corrupt store) raises
`IclpipeError` with two parts: what is wrong (with file/line/column or field) and what to do.
The CLI turns it into a two-part message and exit code 1.
"""

from __future__ import annotations

import errno


class IclpipeError(Exception):
    """A user-facing error: `what` is wrong, and `fix` says what to do about it."""

    def __init__(self, what: str, fix: str) -> None:
        super().__init__(f"{what}\n{fix}")
        self.what = what
        self.fix = fix

    def __reduce__(self) -> tuple[type[IclpipeError], tuple[str, str]]:
        # Errors cross process boundaries (ingest --jobs, the DAG's process pool): keep both parts.
        return (type(self), (self.what, self.fix))


def from_os_error(error: OSError, path: object = None) -> IclpipeError:
    """A two-part message for an operating-system error on a file (permission, space, ...).

    `path` names the file when the error carries none, or a better one (the output rather
    than its temporary sibling). Every place that maps OSError to a user-facing error uses
    this, so the messages read the same whatever the command.
    """
    where = path if path is not None else error.filename
    name = f"{where}" if where is not None else "a file"
    if isinstance(error, PermissionError):
        return IclpipeError(
            f"{name}: permission denied",
            "check who may read or write it (ls -l) and fix its permissions, or choose another "
            "path",
        )
    if error.errno == errno.ENOSPC:
        return IclpipeError(f"{name}: no space left on the device", "free some space and rerun")
    if error.errno == errno.EROFS:
        return IclpipeError(
            f"{name}: the file system is read-only", "choose an output path on a writable disk"
        )
    if isinstance(error, FileNotFoundError):
        return IclpipeError(f"{name}: no such file or folder", "check the path")
    return IclpipeError(
        f"{name}: {error.strerror or error}",
        "check the path and its permissions, then rerun",
    )
