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


@pytest.mark.slow
def test_rank_then_learn_runs_and_learns_on_what_ranked(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """pipelines/rank-then-learn.toml end to end (about a minute on 2 cores): the learn step's
    inputs are the rank step's selection, and the summary reports both."""
    import json

    path = next(p for p in PIPELINES if p.name == "rank-then-learn.toml")
    code = run(["run", str(path), "--out-root", str(tmp_path)])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    ranking = json.loads(next(tmp_path.rglob("rank/ranking.json")).read_text())
    metrics = json.loads(next(tmp_path.rglob("learn/metrics.json")).read_text())
    assert ranking["selected"] and metrics["features"] == ranking["selected"]
    summary = next(tmp_path.rglob("summary/summary.md")).read_text()
    assert "Feature ranking `rank`" in summary and "Learned constraint `learn`" in summary
