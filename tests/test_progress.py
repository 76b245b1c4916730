"""`iclpipe.progress`: silent by default, every task reported to an installed reporter, and the
CLI's two reporters (bars on a terminal, plain lines otherwise)."""

from __future__ import annotations

import io
from typing import Any

from rich.console import Console

from iclpipe import progress
from iclpipe.cli.console import BarReporter, LineReporter, progress_reporter
from iclpipe.rl.ppo import PPOParams, train_ppo


class Recorder:
    def __init__(self) -> None:
        self.events: list[tuple[Any, ...]] = []

    def start(self, key: int, description: str, total: float | None, unit: str) -> None:
        self.events.append(("start", key, description, total, unit))

    def update(self, key: int, completed: float, info: str) -> None:
        self.events.append(("update", key, completed, info))

    def finish(self, key: int) -> None:
        self.events.append(("finish", key))


def test_silent_without_a_reporter() -> None:
    with progress.task("nothing", 3, "things") as t:
        t.advance()
        t.advance(2, info="done")
    assert t.completed == 3


def test_tasks_nest_and_the_reporter_is_scoped() -> None:
    rec = Recorder()
    with progress.reporting(rec), progress.task("outer", 2, "iterations") as outer:
        with progress.task("inner", None, "epochs") as inner:
            inner.advance(info="a")
        outer.advance(info="b")
    with progress.task("after", 1, "x") as t:  # nobody listens any more
        t.advance()
    kinds = [e[0] for e in rec.events]
    assert kinds == ["start", "start", "update", "finish", "update", "finish"]
    (_, outer_key, *_), (_, inner_key, _, total, unit) = rec.events[0], rec.events[1]
    assert (total, unit) == (None, "epochs") and rec.events[3] == ("finish", inner_key)
    assert rec.events[4] == ("update", outer_key, 1.0, "b")


def test_ppo_reports_every_epoch_with_its_diagnostics() -> None:
    rec = Recorder()
    params = PPOParams(
        env_id="iclpipe/CartPoleMR-v0", epochs=3, seed=0, episodes_per_epoch=4, minibatches=2
    )
    with progress.reporting(rec):
        train_ppo(params)
    assert rec.events[0][2:] == ("PPO (penalty)", 3, "epochs")
    updates = [e for e in rec.events if e[0] == "update"]
    assert [u[2] for u in updates] == [1.0, 2.0, 3.0]
    for word in ("return", "cost", "kl", "clip", "entropy", "ev", "λ"):
        assert word in updates[-1][3]


def test_line_reporter_throttles_and_shows_the_outermost_end() -> None:
    out = io.StringIO()
    lines = LineReporter(Console(file=out, width=200), interval=3600.0)
    with progress.reporting(lines), progress.task("learn", 2, "iterations") as outer:
        with progress.task("PPO", 5, "epochs") as inner:
            for _ in range(5):
                inner.advance(info="return 1")
        outer.advance(2, info="cmse 0.1")
    text = out.getvalue().splitlines()
    assert len(text) == 1 and text[0].startswith("learn: 2/2 iterations (")
    assert text[0].endswith("; cmse 0.1")
    every = LineReporter(Console(file=io.StringIO(), width=200), interval=0.0)
    with progress.reporting(every), progress.task("t", 3, "u") as t:
        for _ in range(3):
            t.advance()
    assert len(every.console.file.getvalue().splitlines()) == 4  # type: ignore[attr-defined]


def test_bar_reporter_removes_finished_inner_bars() -> None:
    bars = BarReporter(Console(file=io.StringIO(), force_terminal=True, width=120))
    with progress.reporting(bars), progress.task("learn", 2, "iterations") as outer:
        for _ in range(2):
            with progress.task("PPO", 3, "epochs") as inner:
                inner.advance(3)
                assert len(bars.bars.tasks) == 2
            assert len(bars.bars.tasks) == 1
            outer.advance()
    assert not bars.tasks and bars.bars.tasks[0].completed == 2
    assert bars.bars.live.is_started is False


def test_quiet_means_no_reporter() -> None:
    assert progress_reporter(quiet=True) is None
    assert isinstance(progress_reporter(quiet=False), LineReporter)  # stderr is not a terminal
