"""`iclpipe run` and `iclpipe status`: pipeline files as cached, resumable steps."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer
from rich.markup import escape

from iclpipe.cli.console import err, print_json
from iclpipe.cli.groups import app
from iclpipe.errors import IclpipeError

PipelineArg = Annotated[
    Path | None,
    typer.Argument(
        help="Pipeline file (TOML). \\[default: ./pipelines/quickstart.toml, else the bundled "
        "quickstart run in this folder]",
        show_default=False,
    ),
]
OutRoot = Annotated[
    Path | None,
    typer.Option(
        "--out-root",
        help="Write step outputs under DIR/<pipeline>/. \\[default: <project>/.iclpipe/<pipeline>/]",
    ),
]
Project = Annotated[
    Path | None,
    typer.Option(
        "--project",
        help="Project folder outputs must stay in. \\[default: the folder above pipelines/, or "
        "the pipeline file's folder]",
    ),
]
JsonOut = Annotated[bool, typer.Option("--json", help="Print one JSON object on stdout.")]
_STYLE = {"cached": "green", "stale": "yellow", "missing": "red"}


def _pipeline_file(path: Path | None, project: Path | None) -> tuple[Path, Path | None]:
    """The pipeline file to run and its project folder (None: derive it from the file).

    With no file: the project's own pipelines/quickstart.toml when this folder has one, else
    the quickstart bundled with the package, run with this folder as its project.
    """
    if path is not None:
        return path, project
    local = Path.cwd() / "pipelines" / "quickstart.toml"
    if local.is_file():
        return local, project
    from importlib import resources

    bundled = Path(str(resources.files("iclpipe.pipelines").joinpath("quickstart.toml")))
    if bundled.is_file():
        return bundled, project if project is not None else Path.cwd()
    raise IclpipeError(
        "no pipeline file given, no pipelines/quickstart.toml in this folder and none bundled",
        "pass a pipeline file: iclpipe run PIPELINE.toml",
    )


def _load(path: Path | None, project: Path | None, out_root: Path | None) -> Any:
    from iclpipe.dag.spec import load

    file, proj = _pipeline_file(path, project)
    return load(file, project=proj, out_root=out_root)


@app.command("run")
def run_cmd(
    pipeline: PipelineArg = None,
    executor: Annotated[
        str, typer.Option("--executor", help="Where steps run: local (process pool) or ray.")
    ] = "local",
    jobs: Annotated[
        int | None,
        typer.Option(
            "--jobs",
            "-j",
            min=1,
            help="Steps (CPU cores) at once. \\[default: 1 on local, the cluster's CPUs on ray]",
        ),
    ] = None,
    force: Annotated[
        list[str] | None,
        typer.Option(
            "--force",
            help="Rerun STEP (a name: all its matrix cells; or an id). Repeatable. "
            "\\[default: none; steps whose cache key matches are skipped]",
        ),
    ] = None,
    dry_run: Annotated[
        bool, typer.Option("--dry-run", help="Show what would run, run nothing.")
    ] = False,
    out_root: OutRoot = None,
    project: Project = None,
    json_out: JsonOut = False,
) -> None:
    """Run a pipeline file as cached, resumable steps (locally or on Ray).

    Steps whose stage code, params and input contents are unchanged are skipped; a killed run
    resumes from its finished steps.
    """
    from iclpipe.dag import runner

    plan = _load(pipeline, project, out_root)
    if dry_run:
        rows = runner.status(plan, force or ())
        todo = [r for r in rows if r.state != "cached"]
        if json_out:
            print_json(
                {
                    "pipeline": plan.name,
                    "dry_run": True,
                    "would_run": [r.step for r in todo],
                    "cached": [r.step for r in rows if r.state == "cached"],
                }
            )
            return
        err.print(f"[bold]{plan.name}[/bold]: {len(todo)} of {len(rows)} step(s) would run")
        for r in rows:
            verb = "cached" if r.state == "cached" else "run"
            why = f"  ({'; '.join(r.reasons)})" if r.reasons else ""
            err.print(f"  {verb:<6} {escape(r.step)}{escape(why)}")
        return
    total = len(plan.steps)
    counter = {"n": 0}

    def on_event(kind: str, step: Any, info: dict[str, Any]) -> None:
        if kind == "start":
            err.print(f"  [cyan]run[/cyan]     {escape(step.id)}")
            return
        counter["n"] += 1
        n = f"[{counter['n']}/{total}]"
        if kind == "cached":
            err.print(f"  [green]cached[/green]  {escape(step.id)}", highlight=False)
        elif kind == "done":
            err.print(
                f"  [green]done[/green]    {escape(step.id)}  {info.get('duration_s', 0):.1f} s  {n}"
            )
        elif kind == "failed":
            err.print(
                f"  [bold red]failed[/bold red]  {escape(step.id)}: {escape(str(info.get('what', '')))}"
            )
        elif kind == "blocked":
            err.print(f"  [red]skipped[/red] {escape(step.id)} (a step it needs failed)")

    if not json_out:
        err.print(f"[bold]{plan.name}[/bold]: {total} step(s), executor {executor}")
    report = runner.run(plan, executor=executor, jobs=jobs, force=force or (), on_event=on_event)
    if json_out:
        print_json(report.to_json())
        return
    if not report.ran:
        err.print(f"all {len(report.cached)} step(s) cached, nothing to run")
    else:
        err.print(f"ran {len(report.ran)} step(s), {len(report.cached)} cached")
    shown = list(report.outputs.items())
    for step_id, out in shown[:10]:
        err.print(f"  output {escape(step_id)}: {escape(out)}")
    if len(shown) > 10:
        err.print(f"  ... and {len(shown) - 10} more outputs (`iclpipe status` lists them all)")
    # A pipeline that ends in a `report` step shows its results table and figure paths here.
    for _, out in shown:
        summary = Path(out) / "summary.md"
        if summary.is_file():
            from rich.markdown import Markdown

            err.print(Markdown(summary.read_text(encoding="utf-8")))
            err.print(f"summary: {summary}")


@app.command("status")
def status_cmd(
    pipeline: PipelineArg = None,
    out_root: OutRoot = None,
    project: Project = None,
    stages: Annotated[
        bool, typer.Option("--stages", help="List the stages a pipeline can use, and exit.")
    ] = False,
    json_out: JsonOut = False,
) -> None:
    """Show each step of a pipeline: cached, stale (and why) or missing."""
    if stages:
        _list_stages(json_out)
        return
    from rich.table import Table

    from iclpipe.dag import runner

    plan = _load(pipeline, project, out_root)
    rows = runner.status(plan)
    holder = runner.lock_holder(plan)
    if json_out:
        print_json(
            {
                "pipeline": plan.name,
                "file": str(plan.file),
                "running": holder,
                "steps": [
                    {"step": r.step, "state": r.state, "reasons": list(r.reasons), "out": r.out}
                    for r in rows
                ],
            }
        )
        return
    table = Table(title=escape(f"{plan.name} ({plan.file})"))
    for col in ("step", "state", "why", "output"):
        table.add_column(col, overflow="fold")
    for r in rows:
        style = _STYLE[r.state]
        table.add_row(
            escape(r.step), f"[{style}]{r.state}[/{style}]", escape("; ".join(r.reasons)), r.out
        )
    err.print(table)
    counts = {s: sum(r.state == s for r in rows) for s in _STYLE}
    err.print(", ".join(f"{n} {s}" for s, n in counts.items()))
    if holder is not None:
        err.print(
            f"a run of this pipeline is in progress (pid {holder.get('pid', '?')} on "
            f"{holder.get('host', '?')}, started {holder.get('started', '?')})"
        )


def _list_stages(json_out: bool) -> None:
    from iclpipe.dag.stages import REGISTRY

    if json_out:
        print_json(
            {
                name: {"target": e.target, "cpus": e.cpus, "summary": e.summary}
                for name, e in sorted(REGISTRY.items())
            }
        )
        return
    for name, entry in sorted(REGISTRY.items()):
        err.print(f"  {name:<18} {entry.summary}  [dim]({entry.target})[/dim]")
