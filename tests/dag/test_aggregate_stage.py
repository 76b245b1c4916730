"""The aggregate stage: a matrix of metrics.json files -> mean ± std tables like the thesis's."""

from __future__ import annotations

import csv
import json
import statistics
from pathlib import Path

import pytest

from iclpipe.dag import runner
from iclpipe.dag.aggregate import AggregateParams, aggregate
from iclpipe.dag.spec import load
from iclpipe.errors import IclpipeError

# Three "methods" on two environments over three seeds: rows = env, columns = method.
STUDY = """
[pipeline]
name = "study"

[steps.gail]
uses = "builtin.write-json"
out = "../runs/gail/${matrix.env}/${matrix.seed}"
matrix = { env = ["Gridworld (A)", "Cartpole (MR)"], seed = [1, 2, 3] }
with = { value = 0.3, noise = 0.02, label = "GAIL" }

[steps.icrl]
uses = "builtin.write-json"
out = "../runs/icrl/${matrix.env}/${matrix.seed}"
matrix = { env = ["Gridworld (A)", "Cartpole (MR)"], seed = [4, 5, 6] }
with = { value = 0.1, noise = 0.02, label = "ICRL" }

[steps.icl]
uses = "builtin.write-json"
out = "../runs/icl/${matrix.env}/${matrix.seed}"
matrix = { env = ["Gridworld (A)", "Cartpole (MR)"], seed = [7, 8, 9] }
with = { value = 0.05, noise = 0.01, label = "ICL" }

[steps.table]
uses = "aggregate"
with = { runs = ["${steps.gail.out}", "${steps.icrl.out}", "${steps.icl.out}"], rows = "env", columns = "label", metrics = ["value"], better = "lower", title = "CMSE" }
"""


def test_table_from_a_matrix(write):
    p = load(write(STUDY))
    runner.run(p)
    out = p.step("table").out
    values: dict[tuple[str, str], list[float]] = {}
    for step in p.steps[:-1]:
        v = json.loads((step.out / "metrics.json").read_text())["value"]
        label = json.loads((step.out / "value.json").read_text())["label"]
        values.setdefault((str(step.matrix["env"]), label), []).append(v)
    table = json.loads((out / "table.json").read_text())
    assert table["rows"] == "env" and table["columns"] == "label"
    [t] = table["tables"]
    assert t["metric"] == "value" and t["columns"] == ["GAIL", "ICRL", "ICL"]
    assert [r["label"] for r in t["rows"]] == ["Gridworld (A)", "Cartpole (MR)"]
    for row in t["rows"]:
        for method, cell in row["cells"].items():
            sample = values[(row["label"], method)]
            assert cell["n"] == 3
            assert cell["mean"] == pytest.approx(statistics.fmean(sample))
            assert cell["std"] == pytest.approx(statistics.pstdev(sample))
    md = (out / "table.md").read_text()
    assert md.startswith("### CMSE — value\n")
    assert "| env | GAIL | ICRL | ICL |" in md
    assert md.count("**") == 4  # one best cell per row (ICL, by construction)
    # Each row bolds its lowest mean, formatted "mean ± std" with 2 decimals.
    for row in t["rows"]:
        best = min(row["cells"], key=lambda m: row["cells"][m]["mean"])
        c = row["cells"][best]
        assert f"**{c['mean']:.2f} ± {c['std']:.2f}**" in md
    rows = list(csv.DictReader((out / "table.csv").read_text().splitlines()))
    assert len(rows) == 6 and set(rows[0]) == {"env", "label", "metric", "mean", "std", "n"}


def _run_dir(root: Path, name: str, params: dict, metrics: dict) -> str:
    d = root / name
    d.mkdir(parents=True)
    (d / "params.json").write_text(json.dumps(params))
    (d / "metrics.json").write_text(json.dumps(metrics))
    return str(d)


def test_runs_outside_a_pipeline_metrics_as_columns_and_sample_std(tmp_path):
    runs = tuple(
        _run_dir(tmp_path, f"r{i}", {"env": env, "seed": i}, {"cmse": c, "nad": {"x": n}})
        for i, (env, c, n) in enumerate([("A", 1.0, 2.0), ("A", 3.0, 4.0), ("B", 5.0, 5.0)])
    )
    params = AggregateParams(
        runs=runs, rows="env", metrics=("cmse", "nad.x"), ddof=1, decimals=1, better="higher"
    )
    result = aggregate(params, tmp_path / "out")
    assert result == {"runs": 3, "rows": 2, "columns": 2}
    t = json.loads((tmp_path / "out" / "table.json").read_text())["tables"][0]
    a = t["rows"][0]["cells"]
    assert a["cmse"] == {"mean": 2.0, "std": pytest.approx(2**0.5), "n": 2}
    assert t["rows"][1]["cells"]["nad.x"] == {"mean": 5.0, "std": 0.0, "n": 1}
    md = (tmp_path / "out" / "table.md").read_text()
    # Columns are different metrics here, so the best is marked per column, not per row.
    assert "| A | 2.0 ± 1.4 | 3.0 ± 1.4 |" in md
    assert "| B | **5.0 ± 0.0** | **5.0 ± 0.0** |" in md


def test_list_and_default_params_label_columns(tmp_path):
    # Table 6.1: runs on the env's own input (features left None) against every feature.
    runs = tuple(
        _run_dir(tmp_path, f"r{i}", {"env": "Ant", "features": f, "seed": i}, {"nad": n})
        for i, (f, n) in enumerate([(None, 2.0), (None, 3.0), (["all"], 4.0), (["x", "v"], 1.0)])
    )
    aggregate(
        AggregateParams(runs=runs, rows="env", columns="features", metrics=("nad",)),
        tmp_path / "out",
    )
    t = json.loads((tmp_path / "out" / "table.json").read_text())["tables"][0]
    assert t["columns"] == ["default", "all", "x,v"]
    assert t["rows"][0]["cells"]["default"] == {"mean": 2.5, "std": 0.5, "n": 2}


def test_aggregate_refuses_what_it_cannot_read(tmp_path):
    runs = (_run_dir(tmp_path, "r", {"env": "A"}, {"cmse": 1.0, "flag": True}),)
    with pytest.raises(IclpipeError, match="no metric 'nad'"):
        aggregate(AggregateParams(runs=runs, metrics=("nad",)), tmp_path / "o1")
    with pytest.raises(IclpipeError, match="no variable 'method'"):
        aggregate(AggregateParams(runs=runs, rows="method"), tmp_path / "o2")
    with pytest.raises(IclpipeError, match="not a finite number"):
        aggregate(AggregateParams(runs=runs, metrics=("flag",)), tmp_path / "o3")
    with pytest.raises(ValueError, match="better must be"):
        AggregateParams(runs=runs, better="smaller")
