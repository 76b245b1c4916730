from __future__ import annotations

import json
from pathlib import Path

import polars as pl
import pytest

from iclpipe.errors import IclpipeError
from iclpipe.report.summary import ReportParams, report
from iclpipe.store import Feature, write_store


def test_summary_of_store_ranking_and_run(tmp_path: Path) -> None:
    df = pl.DataFrame(
        {
            "episode": [0, 0],
            "step": [0, 1],
            "t": [0.0, 1.0],
            "speed": [1.0, 2.0],
            "terminated": [False, True],
            "truncated": [False, False],
        }
    )
    write_store(
        tmp_path / "store",
        df,
        features=[Feature("speed", "state", "float64", "m/s", "speed")],
        provenance={"source_kind": "test", "inputs": [], "parameters": {}},
    )
    (tmp_path / "rank").mkdir()
    (tmp_path / "rank" / "ranking.json").write_text(
        json.dumps(
            {
                "method": "ks2st",
                "n_expert": 10,
                "n_nominal": 12,
                "selected": ["speed"],
                "ranking": [
                    {
                        "rank": 1,
                        "feature": "speed",
                        "score": None,
                        "statistic": 0.5,
                        "p_value": 0.001,
                    }
                ],
            }
        )
    )
    (tmp_path / "run" / "figures").mkdir(parents=True)
    (tmp_path / "run" / "metrics.json").write_text(
        json.dumps(
            {
                "method": "icl",
                "env": "e",
                "seed": 1,
                "beta": 0.99,
                "cmse": 0.05,
                "cmse_zero": 0.1,
                "cmse_one": 0.9,
                "cmse_skill": 0.5,
                "iou": 0.25,
                "verdict": "not recovered",
                "nad": 0.3,
                "satisfaction": 1.0,
                "true_satisfaction": 0.5,
            }
        )
    )
    (tmp_path / "run" / "figures" / "constraint.png").write_bytes(b"\x89PNG")
    out = tmp_path / "summary"
    result = report(
        ReportParams(
            inputs=(str(tmp_path / "store"), str(tmp_path / "rank"), str(tmp_path / "run")),
            title="T",
        ),
        out,
    )
    text = (out / "summary.md").read_text()
    assert result == {"figures": 1}
    assert "# T" in text and "1 episodes, 2 steps" in text
    assert "| 1 | speed | 0.5 | 0.001 | n/a |" in text
    for row in (
        "| CMSE | 0.05 |",
        "| CMSE of the all-zero constraint | 0.1 |",
        "| CMSE skill | 0.5 |",
        "| IoU with the true unsafe set | 0.25 |",
        "| verdict | not recovered |",
        "| satisfaction (true constraint) | 0.5 |",
    ):
        assert row in text, row
    assert (
        "Verdict: constraint NOT recovered: skill 0.50 over the best trivial constraint "
        "(CMSE 0.0500 vs 0.1000 for the all-zero constraint), IoU 0.25." in text
    )
    figures = json.loads((out / "summary.json").read_text())["figures"]
    assert figures == [str((tmp_path / "run" / "figures" / "constraint.png").resolve())]


def test_missing_input(tmp_path: Path) -> None:
    with pytest.raises(IclpipeError, match="does not exist"):
        report(ReportParams(inputs=(str(tmp_path / "nope"),)), tmp_path / "out")
    assert not (tmp_path / "out").exists()
