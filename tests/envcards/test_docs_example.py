"""The worked example of docs/guide/own-environment.md, run exactly as the page writes it:
its files are written from the page's fenced blocks and its commands run one by one."""

from __future__ import annotations

import json
import re
import shlex
from pathlib import Path

import polars as pl
import pytest

from iclpipe.cli.app import run

PAGE = Path(__file__).resolve().parents[2] / "docs" / "guide" / "own-environment.md"
BLOCK = re.compile(r'```\w+ title="([^"]+)"\n(.*?)```', re.DOTALL)


def blocks() -> dict[str, str]:
    return dict(BLOCK.findall(PAGE.read_text(encoding="utf-8")))


def test_page_has_the_example_files() -> None:
    found = blocks()
    assert {"line_env.py", "point-line.toml", "commands"} <= set(found)
    assert all(line.startswith("iclpipe ") for line in found["commands"].splitlines())


@pytest.mark.slow
def test_worked_example_runs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    found = blocks()
    for name in ("line_env.py", "point-line.toml"):
        (tmp_path / name).write_text(found[name], encoding="utf-8")
    monkeypatch.chdir(tmp_path)
    for line in found["commands"].splitlines():
        code = run(shlex.split(line)[1:])
        assert code == 0, (line, capsys.readouterr().err)
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["env"] == "mylab/PointLine-v0" and metrics["features"] == ["x"]
    grid = pl.read_parquet(tmp_path / "run" / "grid.parquet")
    assert grid.height == 41 and grid["true_cost"].sum() == 10
