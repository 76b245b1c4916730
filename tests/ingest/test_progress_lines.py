"""`iclpipe ingest highd` reports its progress on stderr (a plain line where stderr is not a
terminal), and the global --quiet turns it off."""

from __future__ import annotations

from pathlib import Path

import pytest
from driving_data import highd_dir_fixture  # noqa: F401

from iclpipe.cli.app import run


def test_ingest_reports_recordings_and_rows(
    highd_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert run(["ingest", "highd", str(highd_dir), "--out", str(tmp_path / "a")]) == 0
    err = capsys.readouterr().err
    line = next(x for x in err.splitlines() if x.startswith("ingest highD: "))
    assert line.split(" (")[0] == "ingest highD: 2/2 recordings" and " rows" in line
    assert run(["--quiet", "ingest", "highd", str(highd_dir), "--out", str(tmp_path / "b")]) == 0
    assert "ingest highD: " not in capsys.readouterr().err
