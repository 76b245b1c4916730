"""Progress of long steps, reported to whoever listens: silent unless a caller installs a
reporter (the CLI's bars or plain lines, `iclpipe.cli.console.progress_reporter`).

Library code opens a task and advances it; it never prints:

    with progress.task("ICL iterations", total=10, unit="iterations") as t:
        for i in range(10):
            ...
            t.advance(info="cmse 0.08")

The reporter lives in a context variable, so a caller's choice holds for the code it calls and
no further (threads started without the context report nothing).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from itertools import count
from typing import Protocol


class Reporter(Protocol):
    """What a listener gets: a task's start, each update, its end."""

    def start(self, key: int, description: str, total: float | None, unit: str) -> None: ...

    def update(self, key: int, completed: float, info: str) -> None: ...

    def finish(self, key: int) -> None: ...


_REPORTER: ContextVar[Reporter | None] = ContextVar("iclpipe_progress", default=None)
_KEYS = count()


@contextmanager
def reporting(reporter: Reporter | None) -> Iterator[None]:
    """Send the progress of the code run inside to `reporter` (None: to nobody)."""
    token = _REPORTER.set(reporter)
    try:
        yield
    finally:
        _REPORTER.reset(token)


class Task:
    """One task's counter; every call is a no-op when nobody listens."""

    def __init__(self, reporter: Reporter | None, key: int) -> None:
        self._reporter = reporter
        self._key = key
        self.completed = 0.0

    def advance(self, n: float = 1, info: str = "") -> None:
        self.set(self.completed + n, info)

    def set(self, completed: float, info: str = "") -> None:
        self.completed = completed
        if self._reporter is not None:
            self._reporter.update(self._key, completed, info)


@contextmanager
def task(description: str, total: float | None = None, unit: str = "") -> Iterator[Task]:
    """A task of `total` units (None: unknown), reported from start to finish."""
    reporter = _REPORTER.get()
    key = next(_KEYS)
    if reporter is not None:
        reporter.start(key, description, total, unit)
    try:
        yield Task(reporter, key)
    finally:
        if reporter is not None:
            reporter.finish(key)
