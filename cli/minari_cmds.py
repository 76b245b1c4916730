"""`iclpipe ingest minari` and `iclpipe export minari`."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from iclpipe.cli.console import err, print_json
from iclpipe.cli.groups import export_app, ingest_app

JsonOut = Annotated[bool, typer.Option("--json", help="Print one JSON object on stdout.")]


@ingest_app.command("minari")
def ingest_minari_cmd(
    dataset: Annotated[
        str,
        typer.Argument(
            help="A local Minari dataset id (under MINARI_DATASETS_PATH or ~/.minari/datasets) "
            "or the path of a dataset folder (never modified)."
        ),
    ],
    out: Annotated[Path, typer.Option("--out", help="Trajectory store folder to write.")],
    mapping: Annotated[
        Path | None,
        typer.Option(
            "--mapping",
            help="TOML mapping: name, role, index, unit and description of each observation "
            "and action component, and dt (default: obs_i / action_i features, dt 1 s).",
        ),
    ] = None,
    force: Annotated[
        bool, typer.Option("--force", help="Replace the output if it exists.")
    ] = False,
    json_out: JsonOut = False,
) -> None:
    """Convert a local Minari dataset into a trajectory store (needs 'iclpipe\\[minari]')."""
    from iclpipe.ingest.minari_io import MinariIngestParams, ingest_minari

    params = MinariIngestParams(dataset, None if mapping is None else str(mapping))
    info = ingest_minari(params, out, force=force)
    summary = {
        "store": str(out),
        "episodes": info.episodes,
        "steps": info.steps,
        "features": [f.name for f in info.features],
    }
    if json_out:
        print_json(summary)
    else:
        err.print(
            f"wrote {out}: {info.episodes:,} episode(s), {info.steps:,} step(s), "
            f"{len(info.features)} feature(s)"
        )


@export_app.command("minari")
def export_minari_cmd(
    store: Annotated[Path, typer.Argument(help="Trajectory store folder to export.")],
    dataset_id: Annotated[
        str,
        typer.Option("--dataset-id", help="Id of the new dataset, (namespace/)name-vN."),
    ],
    out_root: Annotated[
        Path | None,
        typer.Option(
            "--out-root",
            help="Minari datasets root to write under (default: MINARI_DATASETS_PATH, else "
            "~/.minari/datasets).",
        ),
    ] = None,
    force: Annotated[
        bool,
        typer.Option("--force", help="Replace the dataset if it is one iclpipe exported."),
    ] = False,
    json_out: JsonOut = False,
) -> None:
    """Write a store as a Minari dataset, with Minari's own writer (needs 'iclpipe\\[minari]')."""
    from iclpipe.ingest.minari_io import MinariExportParams, export_minari

    params = MinariExportParams(str(store), dataset_id, None if out_root is None else str(out_root))
    summary = export_minari(params, force=force)
    if json_out:
        print_json(summary)
    else:
        cut = summary["episodes_cut"]
        err.print(
            f"wrote Minari dataset {summary['dataset_id']} at {summary['path']}: "
            f"{summary['episodes']:,} episode(s), {summary['steps']:,} step(s)"
            + (
                f" ({cut} episode(s) without a final observation lost their last step)"
                if cut
                else ""
            )
        )
