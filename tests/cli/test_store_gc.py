"""`iclpipe store gc`: leftovers of killed writes are listed, and removed unless still in use."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from iclpipe.cli.app import run
from iclpipe.store import Feature, Store, write_store


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def _store(path: Path) -> Path:
    df = pl.DataFrame(
        {
            "episode": np.repeat([0, 1], 3),
            "step": np.tile(np.arange(3), 2),
            "t": np.tile(np.arange(3) * 0.1, 2),
            "x": np.arange(6, dtype=np.float64),
            "terminated": [False, False, True] * 2,
            "truncated": [False] * 6,
        }
    )
    feats = [Feature("x", "state", "float64", "m", "position")]
    write_store(
        path, df, features=feats, provenance={"source_kind": "test", "inputs": [], "parameters": {}}
    )
    return path


@pytest.fixture
def folder(tmp_path: Path) -> Path:
    """A folder with a store, a killed write of it, a moved-aside old copy, a temp file of a
    killed export and a temporary folder of a writer that still runs (this process)."""
    root = tmp_path / "data"
    root.mkdir()
    _store(root / "s")
    dead = _dead_pid()
    killed = root / f".s.tmp-{dead}-0a1b2c3d"
    (killed / "steps").mkdir(parents=True)
    (killed / "steps" / "part-00000.parquet").write_bytes(b"x" * 100)
    (root / f".s.old-{dead}-deadbeef").mkdir()
    (root / f".x.mcap.tmp-{dead}-01234567").write_bytes(b"y" * 10)
    (root / f".other.tmp-{os.getpid()}-89abcdef").mkdir()
    (root / ".hidden").mkdir()
    return root


def _names(path: Path) -> set[str]:
    return {p.name for p in path.iterdir()}


def test_dry_run_lists_only(folder: Path, capsys: pytest.CaptureFixture[str]) -> None:
    before = _names(folder)
    assert run(["store", "gc", str(folder), "--dry-run", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    stale = sorted(Path(e["path"]).name for e in out["leftovers"] if not e["writer_running"])
    running = [Path(e["path"]).name for e in out["leftovers"] if e["writer_running"]]
    assert len(stale) == 3 and all(not e["removed"] for e in out["leftovers"])
    assert running == [f".other.tmp-{os.getpid()}-89abcdef"]
    assert _names(folder) == before


def test_gc_removes_stale_keeps_running(folder: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert run(["store", "gc", str(folder)]) == 0
    err = capsys.readouterr().err
    assert "removed 3 leftover(s)" in err and f"writer {os.getpid()} is running" in err
    assert _names(folder) == {"s", ".hidden", f".other.tmp-{os.getpid()}-89abcdef"}
    assert Store(folder / "s").steps().height == 6
    assert run(["store", "gc", str(folder)]) == 0
    assert "removed 0 leftover(s)" in capsys.readouterr().err


def test_gc_of_a_store_path_cleans_its_siblings(
    folder: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert run(["store", "gc", str(folder / "s"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    removed = sorted(Path(e["path"]).name.split("-")[0] for e in out["leftovers"] if e["removed"])
    assert removed == [".s.old", ".s.tmp"]
    assert all(Path(e["output"]).name == "s" for e in out["leftovers"])
    assert not any(n.startswith(".s.") for n in _names(folder))
    assert any(n.startswith(".x.mcap.tmp-") for n in _names(folder))


def test_gc_missing_path(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert run(["store", "gc", str(tmp_path / "nope")]) == 1
    err = capsys.readouterr().err
    assert "does not exist" in err and "what to do:" in err
