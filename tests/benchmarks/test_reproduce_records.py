"""benchmarks/reproduce_thesis.py keeps each finished run as a committed record and rebuilds
its table from records alone (a fresh machine has no --work folder)."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path
from types import ModuleType

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _module() -> ModuleType:
    spec = importlib.util.spec_from_file_location(
        "reproduce_thesis", ROOT / "benchmarks" / "reproduce_thesis.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["reproduce_thesis"] = module
    spec.loader.exec_module(module)
    return module


def _fake_run(work: Path, cell: str, seed: int, cmse: float) -> None:
    out = work / "runs" / cell / f"seed{seed}"
    out.mkdir(parents=True)
    metrics = {"cmse": cmse, "nad": 0.5, "satisfaction": 1.0, "seed": seed, "wall_seconds": 9.0}
    files = {"metrics.json": metrics, "params.json": {"given": {"seed": seed}},
             "history.json": [{"iteration": 0, "cmse": cmse}],
             "lineage.json": {"code_version": "0.1.0+gtest"}}
    for name, value in files.items():
        (out / name).write_text(json.dumps(value))
    (out.parent / f"seed{seed}.cpu.json").write_text(json.dumps({"cpu_seconds": 7.5}))


def test_records_survive_the_work_folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    rt = _module()
    work, records = tmp_path / "work", tmp_path / "records"
    _fake_run(work, "icl-gridworld-a", 1, 0.07)
    _fake_run(work, "icl-gridworld-a", 3, 0.09)
    out1 = tmp_path / "table1.md"
    assert rt.main(["--cells", "icl-gridworld-a", "--seeds", "3", "--work", str(work),
                    "--records", str(records), "--report-only", "--out", str(out1)]) == 0
    record = json.loads((records / "icl-gridworld-a" / "seed3.json").read_text())
    assert record["metrics"]["cmse"] == 0.09 and record["cpu_seconds"] == 7.5
    assert record["history"] == [{"iteration": 0, "cmse": 0.09}]
    assert record["lineage"]["code_version"] == "0.1.0+gtest"

    # A fresh machine: no work folder; the records alone give the same row, and nothing runs.
    import pipeline.constraints.learn_stage as learn_stage

    def no_learning(*args: object, **kwargs: object) -> None:
        raise AssertionError("a recorded run was run again")

    monkeypatch.setattr(learn_stage, "learn", no_learning)
    out2 = tmp_path / "table2.md"
    assert rt.main(["--cells", "icl-gridworld-a", "--seeds", "3", "--work",
                    str(tmp_path / "new"), "--records", str(records), "--report-only",
                    "--out", str(out2)]) == 0
    row1 = [ln for ln in out1.read_text().splitlines() if "| icl-gridworld-a |" in ln]
    row2 = [ln for ln in out2.read_text().splitlines() if "| icl-gridworld-a |" in ln]
    assert row1 == row2 and len(row1) == 1
    assert "0.080 ± 0.010 [0.08]" in row1[0] and "7.500 ± 0.000 s" in row1[0]
    assert "2 (seeds 1,3)" in row1[0]
    assert "--report-only" in out2.read_text()

    out3 = tmp_path / "table3.md"
    assert rt.main(["--cells", "icl-gridworld-a", "--first-seed", "3", "--seeds", "1", "--work",
                    str(tmp_path / "new"), "--records", str(records), "--out", str(out3)]) == 0
    assert "0.090 ± 0.000 [0.08]" in out3.read_text()
