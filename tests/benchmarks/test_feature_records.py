"""benchmarks/reproduce_features.py: the committed feature-selection records are whole, the page
docs/feature-selection.md is rebuilt from them byte for byte, and every order and position in
its tables is the one a record holds."""

from __future__ import annotations

import importlib.util
import json
import re
import shutil
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

from iclpipe import schemas
from iclpipe.features import selection

ROOT = Path(__file__).resolve().parents[2]
RECORDS = ROOT / "benchmarks" / "results" / "features"
PAGE = ROOT / "docs" / "feature-selection.md"


def _module() -> ModuleType:
    spec = importlib.util.spec_from_file_location(
        "reproduce_features", ROOT / "benchmarks" / "reproduce_features.py"
    )
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["reproduce_features"] = module
    spec.loader.exec_module(module)
    return module


def _records() -> list[dict[str, Any]]:
    recs: list[dict[str, Any]] = _module().load_records(RECORDS)
    return recs


def test_records_are_whole() -> None:
    rf = _module()
    recs = _records()
    assert recs, "no committed feature records"
    for path in RECORDS.glob("*/*/*/seed*.json"):
        rec = json.loads(path.read_text())
        # The path names the record.
        assert path == rf.record_path(
            RECORDS, rec["profile"], rec["table"], rec["method"], rec["seed"]
        )
        assert not schemas.errors(selection.SCHEMA_FILE, rec["ranking"])
        assert rec["ranking"]["method"] == rec["params"]["method"]
        assert rec["params"]["with_icl"] == (rec["method"] == "ks2st+icl")
        for role in ("expert", "nominal"):
            store = rec["stores"][role]
            assert re.fullmatch(r"[0-9a-f]{64}", store["info_sha256"])
            assert store["steps"] >= 1
        assert rec["stores"]["expert"]["seed"] != rec["stores"]["nominal"]["seed"]
        if rec["method"] in rf.MI:
            sk = rec["skfeature"]
            assert sorted(sk["order"]) == sorted(rf.order(rec))
        else:
            assert rec["skfeature"] is None
        assert rec["cpu_seconds"] >= 0 and rec["code_version"] and rec["command"]


def test_page_is_rebuilt_from_the_records_byte_for_byte(tmp_path: Path) -> None:
    rf = _module()
    out = tmp_path / "page.md"
    assert rf.main(["--report-only", "--out", str(out), "--records", str(RECORDS)]) == 0
    assert out.read_bytes() == PAGE.read_bytes(), (
        "docs/feature-selection.md is stale: run python benchmarks/reproduce_features.py "
        "--report-only"
    )


def test_every_order_and_position_on_the_page_is_a_records() -> None:
    """Read the page's tables back and look each cell up in the records (independently of
    the code that wrote them)."""
    rf = _module()
    recs = _records()
    by_key = {(r["profile"], r["table"], r["method"], r["seed"]): r for r in recs}
    labels = {"KS2ST": "ks2st", "KS2ST with ICL": "ks2st+icl"}
    table = profile = None
    seeds: list[int] = []
    checked = 0
    for line in PAGE.read_text().splitlines():
        if m := re.match(r"## Table (6\.\d+)", line):
            table = m.group(1)
        elif m := re.match(r"\*\*Profile `([\w-]+)`", line):
            profile = m.group(1)
        elif line.startswith("| Method | Thesis |"):
            seeds = [int(s) for s in re.findall(r"Ours, seed (\d+)", line)]
        elif line.startswith("| Seed |"):
            seeds = []
        elif table in ("6.4", "6.5", "6.6") and line.startswith("| ") and seeds:
            cells = [c.strip() for c in line.strip("|").split("|")]
            if cells[0] in ("Method",) or set(cells[0]) <= {"-"}:
                continue
            method = labels.get(cells[0], cells[0].lower())
            for seed, cell in zip(seeds, cells[2 : 2 + len(seeds)], strict=True):
                rec = by_key.get((profile, table, method, seed))
                assert (cell == "not run") == (rec is None), (table, method, seed)
                if rec is not None:
                    assert cell == ", ".join(rf.order(rec)), (table, method, seed)
                    checked += 1
        elif table in rf.THESIS_POSITIONS and re.match(r"\| \d+ \|", line):
            cells = [c.strip() for c in line.strip("|").split("|")]
            seed, spec = int(cells[0]), rf.TABLES[table]
            heads = [(m, f) for m in spec.methods for f in spec.tracked]
            for (method, feature), cell in zip(heads, cells[1:], strict=True):
                rec = by_key.get((profile, table, method, seed))
                if rec is None:
                    assert cell == "not run"
                    continue
                names = rf.order(rec)
                want = f"#{names.index(feature) + 1}" if feature in names else None
                assert cell == (want or f"after #{len(names)}"), (table, method, seed)
                checked += 1
    assert checked >= len([r for r in recs if r["table"] != "6.11"]) // 2


def test_a_finished_record_is_not_computed_again(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    rf = _module()
    rec = _records()[0]
    src = rf.record_path(RECORDS, rec["profile"], rec["table"], rec["method"], rec["seed"])
    records = tmp_path / "records"
    dst = rf.record_path(records, rec["profile"], rec["table"], rec["method"], rec["seed"])
    dst.parent.mkdir(parents=True)
    shutil.copy(src, dst)

    def no_work(*args: object, **kwargs: object) -> None:
        raise AssertionError("a recorded ranking was computed again")

    monkeypatch.setattr(rf, "stores", no_work)
    monkeypatch.setattr(rf, "compute_record", no_work)
    out = tmp_path / "page.md"
    argv = [
        "--tables",
        rec["table"],
        "--seeds",
        str(rec["seed"]),
        "--profile",
        rec["profile"],
        "--methods",
        rec["method"],
        "--records",
        str(records),
        "--work",
        str(tmp_path / "work"),
        "--out",
        str(out),
    ]
    assert rf.main(argv) == 0
    assert dst.read_bytes() == src.read_bytes()
    assert ", ".join(rf.order(rec)) in out.read_text() or rec["table"] in rf.THESIS_POSITIONS
