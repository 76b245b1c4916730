from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from iclpipe import __version__
from iclpipe.cli.app import run
from iclpipe.store import Feature, write_store


@pytest.fixture
def store(tmp_path: Path) -> Path:
    import polars as pl

    n = 12
    df = pl.DataFrame(
        {
            "episode": np.repeat([0, 1, 2], 4),
            "step": np.tile(np.arange(4), 3),
            "t": np.tile(np.arange(4) * 0.04, 3),
            "speed": np.linspace(10, 20, n),
            "action_acceleration": np.zeros(n),
            "terminated": [False] * n,
            "truncated": [False, False, False, True] * 3,
        }
    )
    feats = [
        Feature("speed", "state", "float64", "m/s", "longitudinal speed"),
        Feature("action_acceleration", "action", "float64", "m/s^2", "next step's acceleration"),
    ]
    write_store(
        tmp_path / "s",
        df,
        features=feats,
        provenance={"source_kind": "test", "inputs": [], "parameters": {"k": 1}},
    )
    return tmp_path / "s"


def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    assert run(["--version"]) == 0
    assert __version__ in capsys.readouterr().out


def test_help_lists_groups(capsys: pytest.CaptureFixture[str]) -> None:
    assert run(["--help"]) == 0
    out = capsys.readouterr().out
    for group in ("ingest", "store", "select-features", "learn", "run"):
        assert group in out


def test_usage_error_exits_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert run(["store", "no-such-command"]) == 2
    assert run(["store", "head"]) == 2


def test_store_info_json(store: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert run(["store", "info", str(store), "--json"]) == 0
    obj = json.loads(capsys.readouterr().out)
    assert obj["format"] == "iclpipe.trajectories" and obj["format_version"] == 1
    assert obj["episodes"] == 3 and obj["steps"] == 12
    assert obj["features"][0] == {
        "name": "speed",
        "role": "state",
        "dtype": "float64",
        "unit": "m/s",
        "description": "longitudinal speed",
        "nullable": False,
    }
    assert obj["provenance"]["parameters"] == {"k": 1}


def test_store_info_human(store: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert run(["store", "info", str(store)]) == 0
    err = capsys.readouterr().err
    assert "speed" in err and "episodes 3" in err


def test_store_head(store: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert run(["store", "head", str(store), "-n", "2", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert len(rows) == 2 and rows[1]["step"] == 1


def test_missing_store_two_part_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert run(["store", "info", str(tmp_path / "nope")]) == 1
    err = capsys.readouterr().err
    assert "error:" in err and "what to do:" in err and "Traceback" not in err


def test_console_script_exit_codes(tmp_path: Path) -> None:
    exe = Path(sys.executable).with_name("iclpipe")
    proc = subprocess.run(
        [str(exe), "store", "info", str(tmp_path / "nope")], capture_output=True, text=True
    )
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    proc = subprocess.run([str(exe), "store", "info"], capture_output=True, text=True)
    assert proc.returncode == 2


def test_a_data_library_panic_is_a_two_part_error(
    store: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """polars raises pyo3's PanicException (a BaseException) on a broken invariant: exit 1 with
    the fix, no traceback."""

    class PanicException(BaseException):
        pass

    def panic(*args: object, **kwargs: object) -> None:
        raise PanicException("called `Option::unwrap()` on a `None` value")

    import iclpipe.cli.store_cmds as store_cmds

    monkeypatch.setattr(store_cmds, "store_summary", panic)
    assert run(["store", "info", str(store)]) == 1
    err = capsys.readouterr().err
    assert "a data library failed" in err and "store validate --deep" in err
    assert "Traceback" not in err
