"""The bundled pipeline files load, type-check against their stages and plan (dry run)."""

from __future__ import annotations

from pathlib import Path

import pytest

from iclpipe.cli.app import run

PIPELINES = sorted((Path(__file__).resolve().parents[2] / "pipelines").glob("*.toml"))


@pytest.mark.parametrize("path", PIPELINES, ids=[p.name for p in PIPELINES])
def test_pipeline_plans(path: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = run(["run", str(path), "--dry-run", "--out-root", str(tmp_path)])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "would run" in captured.err


def test_quickstart_is_bundled() -> None:
    assert any(p.name == "quickstart.toml" for p in PIPELINES)
