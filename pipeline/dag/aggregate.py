"""The `aggregate` stage: a matrix of runs' metrics.json files -> mean ± std tables.

Like the thesis tables (e.g. Table 4.2: rows are environments, columns are methods, a cell is
the mean ± std over 5 seeds), the rows and columns are matrix variables (or params) of the runs
and every variable not named is averaged over. A run's variables come from the lineage.json
the runner wrote next to it (its matrix values and params), or from a params.json in the run
folder for runs made outside a pipeline. Writes table.md, table.csv and table.json.
"""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from iclpipe.errors import IclpipeError
from iclpipe.store.atomic import atomic_dir


@dataclass(frozen=True)
class AggregateParams:
    runs: tuple[str, ...] = field(metadata={"input": True})
    """Run folders (usually ``${steps.NAME.out}`` of a matrix step)."""
    rows: str = ""
    """Variable whose values label the rows (e.g. "env"); empty: one row, "all"."""
    columns: str = ""
    """Variable whose values label the columns (e.g. "method"); empty: one column per metric."""
    metrics: tuple[str, ...] = ()
    """Keys in metrics.json ("a.b" reaches nested keys); empty: every numeric top-level key."""
    metrics_file: str = "metrics.json"
    decimals: int = 2
    ddof: int = 0
    """Delta degrees of freedom of the std (0: population std, as numpy's default)."""
    better: str = ""
    """"lower" or "higher": bold the best cell of each row (of each column when the columns
    are metrics); empty: bold nothing."""
    title: str = ""

    def __post_init__(self) -> None:
        if not self.runs:
            raise ValueError("runs must name at least one run folder, got none")
        if self.better not in ("", "lower", "higher"):
            raise ValueError(f"better must be '', 'lower' or 'higher', got {self.better!r}")
        if not 0 <= self.decimals <= 12:
            raise ValueError(f"decimals must be in [0, 12], got {self.decimals}")
        if self.ddof not in (0, 1):
            raise ValueError(f"ddof must be 0 or 1, got {self.ddof}")
        if self.rows and self.rows == self.columns:
            raise ValueError(f"rows and columns must differ, both are {self.rows!r}")


@dataclass(frozen=True)
class Cell:
    mean: float
    std: float
    n: int


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as e:
        raise IclpipeError(
            f"{path}: cannot read ({type(e).__name__}: {e})",
            "rerun the step that writes it",
        ) from None


def _variables(run: Path) -> dict[str, Any]:
    lineage = run / "lineage.json"
    if lineage.is_file():
        data = _read_json(lineage)
        return {**data.get("params", {}), **data.get("matrix", {})}
    params = run / "params.json"
    if params.is_file():
        data = _read_json(params)
        return dict(data) if isinstance(data, dict) else {}
    raise IclpipeError(
        f"{run}: no lineage.json or params.json to tell which variables this run has",
        "aggregate outputs of pipeline steps, or runs with a params.json",
    )


def _metric(metrics: Any, key: str, where: Path) -> float:
    value = metrics
    for part in key.split("."):
        if not isinstance(value, dict) or part not in value:
            raise IclpipeError(
                f"{where}: no metric {key!r}",
                f"use one of: {', '.join(_numeric_keys(metrics)) or '(none)'}",
            )
        value = value[part]
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise IclpipeError(
            f"{where}: metric {key!r} is {value!r}, not a finite number",
            "aggregate numeric metrics only",
        )
    return float(value)


def _numeric_keys(metrics: Any) -> list[str]:
    if not isinstance(metrics, dict):
        return []
    return [k for k, v in metrics.items() if isinstance(v, int | float) and not isinstance(v, bool)]


def _label(variables: dict[str, Any], name: str, run: Path) -> str:
    if not name:
        return "all"
    if name not in variables:
        raise IclpipeError(
            f"{run}: the run has no variable {name!r}",
            f"use one of its matrix variables or params: {', '.join(sorted(variables))}",
        )
    value = variables[name]
    if isinstance(value, bool):
        return "true" if value else "false"
    if value is None:  # a param left to its default (e.g. learn's features: the env's own)
        return "default"
    if isinstance(value, list | tuple):
        return ",".join(str(v) for v in value)
    return str(value)


def _cell(values: list[float], ddof: int) -> Cell:
    n = len(values)
    mean = sum(values) / n
    if n - ddof <= 0:
        return Cell(mean, 0.0, n)
    var = sum((v - mean) ** 2 for v in values) / (n - ddof)
    return Cell(mean, math.sqrt(var), n)


def aggregate(params: AggregateParams, out: Path, *, force: bool = False) -> dict[str, Any]:
    """Collect the runs' metrics into mean ± std tables (Markdown, CSV and JSON)."""
    runs = [Path(r) for r in params.runs]
    metrics_of = [_read_json(r / params.metrics_file) for r in runs]
    names = list(params.metrics)
    if not names:
        names = [
            k
            for k in _numeric_keys(metrics_of[0])
            if all(k in _numeric_keys(m) for m in metrics_of)
        ]
        if not names:
            raise IclpipeError(
                f"the runs' {params.metrics_file} files share no numeric metric",
                "name the metrics to aggregate with `metrics = [...]`",
            )
    samples: dict[tuple[str, str, str], list[float]] = {}
    row_labels: list[str] = []
    col_labels: list[str] = []
    for run, metrics in zip(runs, metrics_of, strict=True):
        variables = _variables(run)
        row = _label(variables, params.rows, run)
        if row not in row_labels:
            row_labels.append(row)
        for name in names:
            col = _label(variables, params.columns, run) if params.columns else name
            if col not in col_labels:
                col_labels.append(col)
            value = _metric(metrics, name, run / params.metrics_file)
            samples.setdefault((name, row, col), []).append(value)
    tables = []
    for name in names if params.columns else [""]:
        table_rows = []
        for row in row_labels:
            cells: dict[str, Cell | None] = {}
            for col in col_labels:
                metric = name or col
                values = samples.get((metric, row, col))
                cells[col] = _cell(values, params.ddof) if values else None
            table_rows.append((row, cells))
        tables.append((name, table_rows))
    with atomic_dir(out, replace=force, kind="aggregate", inputs=params.runs) as tmp:
        (tmp / "table.md").write_text(_markdown(params, col_labels, tables), encoding="utf-8")
        (tmp / "table.csv").write_text(_csv(params, tables), encoding="utf-8")
        (tmp / "table.json").write_text(
            json.dumps(_json(params, names, col_labels, tables), indent=2) + "\n",
            encoding="utf-8",
        )
    return {"runs": len(runs), "rows": len(row_labels), "columns": len(col_labels)}


Tables = list[tuple[str, list[tuple[str, dict[str, Cell | None]]]]]


def _best(
    rows: list[tuple[str, dict[str, Cell | None]]], better: str, across: str
) -> set[tuple[str, str]]:
    """(row, column) of the best cells: per row when columns are methods (the thesis's
    bold), per column when columns are different metrics (comparing those is meaningless)."""
    if not better:
        return set()
    groups: dict[str, dict[tuple[str, str], float]] = {}
    for row, cells in rows:
        for col, cell in cells.items():
            if cell is not None:
                group = row if across == "row" else col
                groups.setdefault(group, {})[(row, col)] = cell.mean
    found: set[tuple[str, str]] = set()
    for members in groups.values():
        if len(members) < 2:
            continue
        target = min(members.values()) if better == "lower" else max(members.values())
        found.update(k for k, v in members.items() if v == target)
    return found


def _markdown(params: AggregateParams, cols: list[str], tables: Tables) -> str:
    lines: list[str] = []
    for name, rows in tables:
        best = _best(rows, params.better, "row" if params.columns else "column")
        heading = " — ".join(t for t in (params.title, name) if t)
        if heading:
            lines += [f"### {heading}", ""]
        lines.append("| " + " | ".join([params.rows or "", *cols]) + " |")
        lines.append("|" + "---|" * (len(cols) + 1))
        for row, cells in rows:
            shown = []
            for col in cols:
                cell = cells[col]
                if cell is None:
                    shown.append("–")
                    continue
                text = f"{cell.mean:.{params.decimals}f} ± {cell.std:.{params.decimals}f}"
                shown.append(f"**{text}**" if (row, col) in best else text)
            lines.append("| " + " | ".join([row, *shown]) + " |")
        lines.append("")
    return "\n".join(lines)


def _csv(params: AggregateParams, tables: Tables) -> str:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(
        [params.rows or "row", params.columns or "column", "metric", "mean", "std", "n"]
    )
    for name, rows in tables:
        for row, cells in rows:
            for col, cell in cells.items():
                if cell is not None:
                    writer.writerow(
                        [row, col, name or col, repr(cell.mean), repr(cell.std), cell.n]
                    )
    return buf.getvalue()


def _json(params: AggregateParams, names: list[str], cols: list[str], tables: Tables) -> Any:
    return {
        "title": params.title,
        "rows": params.rows,
        "columns": params.columns,
        "metrics": names,
        "ddof": params.ddof,
        "tables": [
            {
                "metric": name or None,
                "columns": cols,
                "rows": [
                    {
                        "label": row,
                        "cells": {
                            col: None if c is None else {"mean": c.mean, "std": c.std, "n": c.n}
                            for col, c in cells.items()
                        },
                    }
                    for row, cells in rows
                ],
            }
            for name, rows in tables
        ],
    }
