"""A run killed with SIGKILL resumes; a second concurrent run is refused with a clear message."""

from __future__ import annotations

import json
import signal
import time

import pytest
from dagtools import cli_process, lineage

from iclpipe.cli.app import run as cli_run
from iclpipe.dag import runner
from iclpipe.dag.spec import Pipeline, load
from iclpipe.errors import IclpipeError

SLOW = """
[pipeline]
name = "slow"

[steps.first]
uses = "builtin.write-json"
with = {{ value = 4.0 }}

[steps.wait]
uses = "builtin.sleep"
with = {{ seconds = {seconds}, inputs = ["${{steps.first.out}}"] }}

[steps.last]
uses = "builtin.sum"
with = {{ inputs = ["${{steps.wait.out}}", "${{steps.first.out}}"] }}
"""


def _wait_for(predicate: object, timeout: float = 30.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():  # type: ignore[operator]
            return
        time.sleep(0.05)
    raise AssertionError("timed out waiting")


def _sleeping(p: Pipeline) -> bool:
    """The sleep step is inside its stage: its staging folder holds the stage's temp folder."""
    return any(p.out_root.glob(".wait.tmp-*/.wait.tmp-*/started.json"))


def test_kill_9_during_a_step_then_rerun(write, project):
    path = write(SLOW.format(seconds=3.0))
    p = load(path)
    child = cli_process("run", str(path), cwd=project)
    try:
        _wait_for(lambda: _sleeping(p))
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=30)
    finally:
        if child.poll() is None:
            child.kill()
    assert child.returncode == -signal.SIGKILL
    # The finished step is whole; the killed one left only a temporary folder.
    assert lineage(p.step("first").out)["step"] == "first"
    assert not p.step("wait").out.exists() and not p.step("last").out.exists()
    assert list(p.out_root.glob(".wait.tmp-*"))
    rows = {r.step: r.state for r in runner.status(p)}
    assert rows == {"first": "cached", "wait": "missing", "last": "missing"}
    first_before = (p.step("first").out / "lineage.json").stat().st_ino
    # The killed holder's lock went with it (flock), so this run starts at once.
    report = runner.run(load(path))
    assert report.cached == ["first"] and report.ran == ["wait", "last"]
    assert (p.step("first").out / "lineage.json").stat().st_ino == first_before
    assert not list(p.out_root.glob(".*.tmp-*")), "leftovers of the killed run remain"
    assert lineage(p.step("last").out)["result"] == {"value": 7.0}


def test_second_concurrent_run_gets_a_lock_message(write, project, capsys):
    path = write(SLOW.format(seconds=2.0))
    p = load(path)
    child = cli_process("run", str(path), cwd=project)
    try:
        _wait_for(lambda: _sleeping(p))
        with pytest.raises(IclpipeError) as info:
            runner.run(load(path))
        assert "pipeline 'slow' is already running" in info.value.what
        assert f"pid {child.pid}" in info.value.what
        assert "wait for that run to finish" in info.value.fix
        assert cli_run(["run", str(path)]) == 1
        assert "already running" in capsys.readouterr().err
        # status and --dry-run only read, so they work while the other run holds the lock.
        assert cli_run(["status", str(path), "--json"]) == 0
        assert json.loads(capsys.readouterr().out)["running"]["pid"] == child.pid
        _, err = child.communicate(timeout=60)
    finally:
        if child.poll() is None:
            child.kill()
    assert child.returncode == 0, err
    # The first run was not disturbed; after it, the lock is free again.
    assert all(r.state == "cached" for r in runner.status(load(path)))
    assert runner.lock_holder(load(path)) is None
    assert runner.run(load(path)).ran == []
