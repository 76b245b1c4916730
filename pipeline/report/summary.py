"""The `report` stage: one Markdown summary over the outputs of other steps.

It recognises what each input is by the files in it: a trajectory store (info.json), a feature
ranking (ranking.json), a learning run (metrics.json + figures/), or an aggregate table
(table.md). The summary lists each with its key numbers and every figure's absolute path, so
the end of a pipeline run shows a results table and where the figures are.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from iclpipe.errors import IclpipeError
from iclpipe.store.atomic import atomic_dir


@dataclass(frozen=True)
class ReportParams:
    """Parameters of the `report` stage."""

    inputs: tuple[str, ...] = field(metadata={"input": True})
    """Outputs of other steps (stores, rankings, run directories, aggregate tables)."""
    title: str = "iclpipe results"

    def __post_init__(self) -> None:
        if not self.inputs:
            raise IclpipeError(
                "report has no inputs", "list the step outputs to summarize under `inputs`"
            )


def _fmt(value: Any) -> str:
    if value is None:
        return "n/a"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def _store_section(path: Path) -> list[str]:
    info = json.loads((path / "info.json").read_text(encoding="utf-8"))
    prov = info["provenance"]
    features = ", ".join(f["name"] for f in info["features"])
    return [
        f"### Store `{path.name}`",
        "",
        f"{info['episodes']:,} episodes, {info['steps']:,} steps from `{prov['source_kind']}`; features: {features}",
        "",
    ]


def _ranking_section(path: Path) -> list[str]:
    rank = json.loads((path / "ranking.json").read_text(encoding="utf-8"))
    lines = [
        f"### Feature ranking `{path.name}` ({rank['method']}, {rank['n_expert']:,} expert vs {rank['n_nominal']:,} nominal rows)",
        "",
        "| rank | feature | statistic | p-value | score |",
        "|---|---|---|---|---|",
    ]
    for row in rank["ranking"][:15]:
        lines.append(
            f"| {row['rank']} | {row['feature']} | {_fmt(row.get('statistic'))} | {_fmt(row.get('p_value'))} | {_fmt(row.get('score'))} |"
        )
    lines += ["", f"selected: {', '.join(rank['selected']) or '(none)'}", ""]
    return lines


def _run_section(path: Path) -> list[str]:
    from iclpipe.metrics.recovery import verdict_text

    m = json.loads((path / "metrics.json").read_text(encoding="utf-8"))
    # One metric a row, the trivial constraints' CMSE beside the learned one's: narrow enough
    # for an 80-column terminal.
    rows = (
        ("CMSE", "cmse"),
        ("CMSE of the all-zero constraint", "cmse_zero"),
        ("CMSE of the all-one constraint", "cmse_one"),
        ("CMSE skill", "cmse_skill"),
        ("IoU with the true unsafe set", "iou"),
        ("verdict", "verdict"),
        ("NAD", "nad"),
        ("satisfaction (learned constraint)", "satisfaction"),
        ("satisfaction (true constraint)", "true_satisfaction"),
        ("expert satisfaction", "expert_satisfaction"),
        ("iterations", "iterations"),
        ("wall seconds", "wall_seconds"),
    )
    lines = [
        f"### Learned constraint `{path.name}` ({m.get('method')} on {m.get('env')}, seed {m.get('seed')}, beta {_fmt(m.get('beta'))})",
        "",
        "| metric | value |",
        "|---|---|",
        *(f"| {label} | {_fmt(m.get(key))} |" for label, key in rows if key in m),
        "",
        f"Verdict: {verdict_text(m)}.",
        "",
    ]
    return lines


def summarize(inputs: list[Path], title: str) -> tuple[str, list[str]]:
    """The Markdown summary and the absolute paths of every figure found in the inputs."""
    lines = [f"# {title}", ""]
    figures: list[str] = []
    for path in inputs:
        if not path.exists():
            raise IclpipeError(
                f"report input {path} does not exist", "list outputs of steps that ran"
            )
        if path.is_dir() and (path / "info.json").is_file():
            lines += _store_section(path)
        elif path.is_dir() and (path / "ranking.json").is_file():
            lines += _ranking_section(path)
        elif path.is_dir() and (path / "metrics.json").is_file():
            lines += _run_section(path)
        elif path.is_dir() and (path / "table.md").is_file():
            lines += [(path / "table.md").read_text(encoding="utf-8"), ""]
        else:
            lines += [f"### `{path.name}`", "", "(no summary for this kind of output)", ""]
        if path.is_dir():
            figures += sorted(str(p.resolve()) for p in path.rglob("*.png"))
    if figures:
        lines += ["### Figures", ""] + [f"- {f}" for f in figures] + [""]
    return "\n".join(lines), figures


def report(params: ReportParams, out: Path, *, force: bool = False) -> dict[str, Any]:
    """Write `out/summary.md` and `out/summary.json` (figure paths) over the inputs."""
    text, figures = summarize([Path(p) for p in params.inputs], params.title)
    with atomic_dir(out, replace=force, kind="summary", inputs=params.inputs) as tmp:
        (tmp / "summary.md").write_text(text, encoding="utf-8")
        (tmp / "summary.json").write_text(
            json.dumps(
                {"title": params.title, "inputs": list(params.inputs), "figures": figures}, indent=2
            )
            + "\n",
            encoding="utf-8",
        )
    return {"figures": len(figures)}
