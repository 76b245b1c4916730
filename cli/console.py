"""Shared console objects: rich output and progress on stderr, machine output on stdout."""

from __future__ import annotations

import json
import sys
import time
from typing import Any

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TaskID,
    TextColumn,
    TimeElapsedColumn,
)

# stderr for humans (tables, progress), stdout stays clean for --json output.
err = Console(stderr=True, highlight=False)
quiet = False
"""Set by the global --quiet: no progress bars or per-iteration lines."""


def print_json(obj: Any) -> None:
    """One JSON object on stdout."""
    sys.stdout.write(json.dumps(obj, indent=2, default=str) + "\n")
    sys.stdout.flush()


class BarReporter:
    """Progress as rich bars on a terminal: one a task, a finished inner task (a forward
    step's PPO epochs inside an ICL iteration) removed, an outermost one left on screen."""

    def __init__(self, console: Console) -> None:
        self.bars = Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(bar_width=24),
            MofNCompleteColumn(),
            TextColumn("{task.fields[unit]}"),
            TimeElapsedColumn(),
            TextColumn("{task.fields[info]}"),
            console=console,
        )
        self.tasks: dict[int, TaskID] = {}

    def start(self, key: int, description: str, total: float | None, unit: str) -> None:
        if not self.tasks:
            self.bars.start()
        self.tasks[key] = self.bars.add_task(description, total=total, unit=unit, info="")

    def update(self, key: int, completed: float, info: str) -> None:
        self.bars.update(self.tasks[key], completed=completed, info=info)

    def finish(self, key: int) -> None:
        task = self.tasks.pop(key)
        if self.tasks:
            self.bars.remove_task(task)
        else:
            self.bars.stop()


class LineReporter:
    """Progress as plain lines where stderr is not a terminal (logs, CI): a task's state at
    most every `interval` seconds, and an outermost task's last state when it ends."""

    def __init__(self, console: Console, interval: float = 10.0) -> None:
        self.console = console
        self.interval = interval
        self.tasks: dict[int, dict[str, Any]] = {}

    def start(self, key: int, description: str, total: float | None, unit: str) -> None:
        now = time.monotonic()
        self.tasks[key] = {
            "description": description,
            "total": total,
            "unit": unit,
            "completed": 0.0,
            "info": "",
            "started": now,
            "shown": now,
        }

    def update(self, key: int, completed: float, info: str) -> None:
        task = self.tasks[key]
        task.update(completed=completed, info=info)
        now = time.monotonic()
        if now - task["shown"] >= self.interval:
            task["shown"] = now
            self._line(task, now)

    def finish(self, key: int) -> None:
        task = self.tasks.pop(key)
        if not self.tasks:
            self._line(task, time.monotonic())

    def _line(self, task: dict[str, Any], now: float) -> None:
        total = "" if task["total"] is None else f"/{task['total']:,.0f}"
        info = f"; {task['info']}" if task["info"] else ""
        self.console.print(
            f"{task['description']}: {task['completed']:,.0f}{total} {task['unit']} "
            f"({now - task['started']:.0f} s){info}",
            soft_wrap=True,
            markup=False,
            highlight=False,
        )


def progress_reporter(quiet: bool) -> BarReporter | LineReporter | None:
    """The CLI's listener for `iclpipe.progress`: bars on a terminal, plain lines otherwise,
    nothing with --quiet."""
    if quiet:
        return None
    return BarReporter(err) if err.is_terminal else LineReporter(err)
