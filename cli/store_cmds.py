"""`iclpipe store info|head|validate|gc`."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer
from rich.markup import escape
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
        "files": None
        if info.files is None
        else {rel: rec.to_json() for rel, rec in info.files.items()},
        "provenance": info.provenance,
        "provenance_sha256": info.provenance_sha256,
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


def _table_text(df: Any, rows: int, whole_strings: bool = False) -> str:
    """A polars frame as its table, with every given column and no width limit (strings cut
    at polars' default length unless whole_strings)."""
    import polars as pl

    with pl.Config(
        tbl_cols=-1,
        tbl_rows=rows,
        tbl_width_chars=60_000,
        tbl_hide_dataframe_shape=True,
        fmt_str_lengths=10_000 if whole_strings else None,
    ):
        return str(df)


def _leading_columns(df: Any, rows: int, width: int) -> list[str]:
    """The longest run of leading columns whose table fits `width` characters (at least one)."""
    keep: list[str] = []
    for name in df.columns:
        trial = [*keep, name]
        text = _table_text(df.select(trial), rows)
        if keep and max(len(line) for line in text.splitlines()) > width:
            break
        keep = trial
    return keep


@store_app.command("head")
def head_cmd(
    store: StorePath,
    n: Annotated[int, typer.Option("-n", "--rows", min=1, help="Number of rows.")] = 10,
    episodes: Annotated[
        bool, typer.Option("--episodes", help="Show episodes.parquet rows.")
    ] = False,
    wide: Annotated[
        bool,
        typer.Option(
            "--wide", help="Show every column, however wide (default: those that fit the terminal)."
        ),
    ] = False,
    json_out: Annotated[bool, typer.Option("--json", help="Print rows as JSON on stdout.")] = False,
) -> None:
    """Show the first rows of the steps (or episodes) table.

    The table keeps to the terminal's width: the leading columns that fit are shown and the
    others named below it; --wide shows them all, --json prints every column's values.
    """
    from iclpipe.store import Store

    df = Store(store).head(n, episodes=episodes)
    if json_out:
        print_json(df.to_dicts())
        return
    shown = df.columns if wide else _leading_columns(df, n, err.width)
    text = _table_text(df.select(shown), n, whole_strings=wide)
    err.print(text, markup=False, highlight=False, soft_wrap=True)
    summary = f"{df.height} row(s), {len(shown)} of {df.width} column(s)"
    hidden = [c for c in df.columns if c not in shown]
    if hidden:
        summary += f"; not shown: {', '.join(hidden)} (--wide shows every column)"
    err.print(summary, markup=False, highlight=False)


@store_app.command("validate")
def validate_cmd(
    store: StorePath,
    deep: Annotated[
        bool,
        typer.Option(
            "--deep", help="Also hash every part file against the sha256 info.json records."
        ),
    ] = False,
    json_out: Annotated[
        bool, typer.Option("--json", help="Print failures as JSON on stdout.")
    ] = False,
) -> None:
    """Check a store against every rule; exit 0 when valid, 1 when not.

    Sizes, Parquet footers, episodes.parquet's and the provenance's hashes are always checked
    (what every command runs when it opens a store), then every data page is decoded with its
    checksum verified; --deep also hashes every part file.
    """
    from iclpipe.store import RULES, validate_report

    report = validate_report(store, deep=deep)
    failures = report.failures
    if json_out:
        print_json(
            {
                "store": str(store),
                "valid": report.valid,
                "deep": deep,
                "failures": [f.to_json() for f in failures],
                "warnings": [w.to_json() for w in report.warnings],
                "skipped": sorted(report.skipped),
            }
        )
    else:
        failed = {f.rule for f in failures}
        warned = {w.rule for w in report.warnings}
        for rule, text in RULES.items():
            if rule in failed:
                mark = "[red]FAIL[/red]"
            elif rule in warned:
                mark = "[yellow]warn[/yellow]"
            elif rule in report.skipped:
                mark = "[dim]skip[/dim]"
            else:
                mark = "[green]ok[/green]  "
            err.print(f"{mark} {rule:18s} {text}")
        for w in report.warnings:
            err.print(f"[yellow]{escape(str(w))}[/yellow]", highlight=False)
        for f in failures:
            err.print(f"[red]{escape(str(f))}[/red]", highlight=False)
        if not deep and not failures:
            err.print("part files were not hashed; `--deep` hashes them too")
        if failures:
            files = sorted({f.file for f in failures})
            err.print(
                f"[bold red]invalid:[/bold red] {len(failures)} failure(s) in "
                f"{escape(', '.join(files))}; re-create the store with `iclpipe ingest` or "
                "restore the named files from a copy"
            )
        else:
            err.print("[bold green]valid[/bold green]")
    if failures:
        raise typer.Exit(1)


@store_app.command("gc")
def gc_cmd(
    path: Annotated[
        Path,
        typer.Argument(help="A folder of outputs (or a store); its leftovers and its own."),
    ],
    dry_run: Annotated[
        bool, typer.Option("--dry-run", help="List the leftovers without removing them.")
    ] = False,
    json_out: Annotated[
        bool, typer.Option("--json", help="Print the leftovers as JSON on stdout.")
    ] = False,
) -> None:
    """Remove leftovers of failed or killed writes (.NAME.tmp-PID-TOKEN, .NAME.old-PID-TOKEN).

    Only leftovers whose writer PID no longer runs are removed; those of a running writer are
    listed and kept.
    """
    from iclpipe.store.gc import collect, find_leftovers

    found = find_leftovers(path)
    removed = collect(path, dry_run=dry_run)
    gone = {f.path for f in removed}
    if json_out:
        print_json(
            {
                "path": str(path),
                "dry_run": dry_run,
                "leftovers": [
                    {
                        "path": str(f.path),
                        "output": str(f.target),
                        "pid": f.pid,
                        "writer_running": f.running,
                        "bytes": f.size,
                        "removed": f.path in gone and not dry_run,
                    }
                    for f in found
                ],
            }
        )
        return
    verb = "would remove" if dry_run else "removed"
    for f in found:
        if f.running:
            state = f"kept: writer {f.pid} is running"
        elif f.path in gone:
            state = verb
        else:
            state = "could not be removed"
        err.print(f"{escape(str(f.path))}  {f.size:,} bytes  ({state})", highlight=False)
    total = sum(f.size for f in removed)
    err.print(f"{verb} {len(removed)} leftover(s), {total:,} bytes", highlight=False)
