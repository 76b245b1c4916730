"""`iclpipe store info|head|validate`."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer
from rich.table import Table

from iclpipe.cli.console import err, print_json
from iclpipe.cli.groups import store_app

StorePath = Annotated[Path, typer.Argument(help="Path of the trajectory store folder.")]


def store_summary(path: Path) -> dict[str, Any]:
    from iclpipe.store import Store

    store = Store(path)
    info = store.info
    return {
        "path": str(path),
        "format": "iclpipe.trajectories",
        "format_version": 1,
        "episodes": info.episodes,
        "steps": info.steps,
        "features": [
            {
                "name": f.name,
                "role": f.role,
                "dtype": f.dtype,
                "unit": f.unit,
                "description": f.description,
                "nullable": f.nullable,
            }
            for f in info.features
        ],
        "columns": {"reward": info.has_reward, "cost": info.has_cost},
        "episode_columns": [c.to_json() for c in info.episode_columns],
        "parts": info.parts,
        "provenance": info.provenance,
    }


@store_app.command("info")
def info_cmd(
    store: StorePath,
    json_out: Annotated[
        bool, typer.Option("--json", help="Print one JSON object on stdout.")
    ] = False,
) -> None:
    """Show a store's episodes, steps, features and provenance."""
    summary = store_summary(store)
    if json_out:
        print_json(summary)
        return
    prov = summary["provenance"]
    err.print(f"[bold]{store}[/bold]  iclpipe.trajectories v1")
    err.print(
        f"episodes {summary['episodes']:,}   steps {summary['steps']:,}   parts {len(summary['parts'])}"
    )
    table = Table(title="features", show_lines=False)
    for col in ("name", "role", "dtype", "unit", "description"):
        table.add_column(col, overflow="fold")
    for f in summary["features"]:
        dtype = f["dtype"] + ("?" if f["nullable"] else "")
        table.add_row(f["name"], f["role"], dtype, f["unit"], f["description"])
    err.print(table)
    err.print(
        f"source {prov['source_kind']}, {len(prov['inputs'])} input file(s), "
        f"code {prov['code_version']}, created {prov['created']}"
    )
    for key, value in prov.get("parameters", {}).items():
        err.print(f"  {key} = {value}")


@store_app.command("head")
def head_cmd(
    store: StorePath,
    n: Annotated[int, typer.Option("-n", "--rows", min=1, help="Number of rows.")] = 10,
    episodes: Annotated[
        bool, typer.Option("--episodes", help="Show episodes.parquet rows.")
    ] = False,
    json_out: Annotated[bool, typer.Option("--json", help="Print rows as JSON on stdout.")] = False,
) -> None:
    """Show the first rows of the steps (or episodes) table."""
    import polars as pl

    from iclpipe.store import Store

    s = Store(store)
    df = (s.scan_episodes() if episodes else s.scan_steps()).head(n).collect()
    if json_out:
        print_json(df.to_dicts())
        return
    with pl.Config(tbl_cols=-1, tbl_width_chars=200, tbl_rows=n):
        err.print(str(df), markup=False, highlight=False)


@store_app.command("validate")
def validate_cmd(
    store: StorePath,
    json_out: Annotated[
        bool, typer.Option("--json", help="Print failures as JSON on stdout.")
    ] = False,
) -> None:
    """Check a store against every rule; exit 0 when valid, 1 when not."""
    from iclpipe.store import RULES, validate_store

    failures = validate_store(store)
    if json_out:
        print_json(
            {
                "store": str(store),
                "valid": not failures,
                "failures": [f.to_json() for f in failures],
            }
        )
    else:
        failed = {f.rule for f in failures}
        for rule, text in RULES.items():
            mark = "[red]FAIL[/red]" if rule in failed else "[green]ok[/green]  "
            err.print(f"{mark} {rule:18s} {text}")
        for f in failures:
            err.print(f"[red]{f}[/red]", markup=True, highlight=False)
        if failures:
            err.print(
                f"[bold red]invalid:[/bold red] {len(failures)} failure(s); "
                "re-create the store with `iclpipe ingest` or fix the named file"
            )
        else:
            err.print("[bold green]valid[/bold green]")
    if failures:
        raise typer.Exit(1)
