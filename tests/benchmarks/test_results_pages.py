"""docs/driving.md and docs/speed.md are rebuilt from their committed records alone
(benchmarks/results/driving: one record a learning run; benchmarks/results/speed)."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

ROOT = Path(__file__).resolve().parents[2]


def _module() -> ModuleType:
    spec = importlib.util.spec_from_file_location(
        "driving_constraints", ROOT / "benchmarks" / "driving_constraints.py"
    )
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["driving_constraints"] = module
    spec.loader.exec_module(module)
    return module


def test_the_page_is_the_records() -> None:
    dc = _module()
    records = dc.load_records(dc.RECORDS)
    assert records, "no committed driving records"
    assert dc.render(records) == (ROOT / "docs" / "driving.md").read_text(encoding="utf-8")


def _highd(seed: int, gaps: dict[str, float | None], passed: bool) -> dict[str, Any]:
    return {
        "case": "highd-icl-platoons",
        "seed": seed,
        "settings": {
            "time_gap": 1.5,
            "traffic": "platoons",
            "lane_changes": True,
            "budget": {"iterations": 6, "rl_epochs": 30, "adjust_outer": 20, "adjust_inner": 20},
            "expert_episodes": 60,
            "data_seed": 3,
            "flow_epochs": 5,
        },
        "metrics": {
            "beta": 0.1,
            "implied_time_gap": gaps,
            "boundary_gap": {},
            "time_gap_ceiling": {"20": 1.65, "30": 1.2},
            "cost_at_zero_gap": {},
            "satisfaction": 0.5,
            "expert_satisfaction": 0.9,
        },
        "passed": passed,
        "cpu_seconds": 400.0,
        "wall_seconds": 500.0,
        "code_version": "0.1.0+gtest",
        "machine": "test machine",
        "command": f"python benchmarks/driving_constraints.py --skip exid --seed {seed}",
    }


def test_record_round_trip_and_cells(tmp_path: Path) -> None:
    dc = _module()
    metrics = {
        **_highd(1, {"20": 1.62, "30": 1.95}, False)["metrics"],
        "bench_cpu_seconds": 1.5,
        "bench_seconds": 2.0,
        "not_kept": 3,
    }
    settings = _highd(1, {}, False)["settings"]
    path = dc.write_record(
        tmp_path, "highd-icl-platoons", 1, metrics, dc.HIGHD_KEYS, settings, False
    )
    rec = json.loads(path.read_text())
    assert path == tmp_path / "highd-icl-platoons" / "seed1.json"
    assert "not_kept" not in rec["metrics"] and rec["cpu_seconds"] == 1.5
    assert rec["command"].startswith("python benchmarks/driving_constraints.py")
    rec["command"] = _highd(1, {}, False)["command"]
    path.write_text(json.dumps(rec))
    page = dc.render([*dc.load_records(tmp_path), _highd(2, {"20": None, "30": 1.5}, False)])
    # +8.0% is within 20% (bold); +30.0% is not; no boundary is a failure.
    assert "**1.620 s, +8.0%** [1.650 s]" in page
    assert "1.950 s, +30.0% (fail) [1.200 s]" in page
    assert "no boundary (fail) [1.650 s]" in page
    assert "0 of 2 learning seeds put both boundaries within 20% of T" in page
    assert "--skip exid --seed S" in page
    assert "- code 0.1.0+gtest: test machine" in page


def test_the_speed_page_is_the_records() -> None:
    spec = importlib.util.spec_from_file_location(
        "ingest_highd", ROOT / "benchmarks" / "ingest_highd.py"
    )
    assert spec is not None and spec.loader is not None
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    records = bench.load_records(bench.RECORDS)
    assert records, "no committed speed records"
    assert bench.render(records) == (ROOT / "docs" / "speed.md").read_text(encoding="utf-8")
