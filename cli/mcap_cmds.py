"""`iclpipe ingest mcap` and `iclpipe export mcap`."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from iclpipe.cli.console import err, print_json
from iclpipe.cli.groups import export_app, ingest_app

Force = Annotated[bool, typer.Option("--force", help="Replace the output if it exists.")]
JsonOut = Annotated[bool, typer.Option("--json", help="Print one JSON object on stdout.")]


@ingest_app.command("mcap")
def ingest_mcap_cmd(
    file: Annotated[Path, typer.Argument(help="The MCAP file to read (never modified).")],
    out: Annotated[Path, typer.Option("--out", help="Trajectory store folder to write.")],
    mapping: Annotated[
        Path | None,
        typer.Option(
            "--mapping",
            help="TOML mapping: step topic, fields -> features, time, episode split "
            "(see datasets/mcap-example-mapping.toml). \\[default: the mapping that "
            "`iclpipe export mcap` records in its files; required for other files]",
        ),
    ] = None,
    force: Force = False,
    json_out: JsonOut = False,
) -> None:
    """Convert an MCAP log (JSON, protobuf or ROS 2 messages) into a trajectory store."""
    from iclpipe.ingest.mcap_ingest import McapIngestParams, ingest_mcap

    params = McapIngestParams(str(file), None if mapping is None else str(mapping))
    info = ingest_mcap(params, out, force=force)
    summary = {
        "store": str(out),
        "episodes": info.episodes,
        "steps": info.steps,
        "features": [f.name for f in info.features],
        "reward": info.has_reward,
        "cost": info.has_cost,
    }
    if json_out:
        print_json(summary)
    else:
        err.print(
            f"wrote {out}: {info.episodes:,} episode(s), {info.steps:,} step(s), "
            f"{len(info.features)} feature(s)"
        )


@export_app.command("mcap")
def export_mcap_cmd(
    store: Annotated[Path, typer.Argument(help="Trajectory store folder to export.")],
    out: Annotated[Path, typer.Option("--out", help="MCAP file to write.")],
    topic: Annotated[str, typer.Option("--topic", help="Topic of the step channel.")] = (
        "/iclpipe/steps"
    ),
    gap: Annotated[
        float, typer.Option("--gap", min=0.0, help="Seconds of log time between episodes.")
    ] = 1.0,
    compression: Annotated[
        str, typer.Option("--compression", help="Chunk compression: zstd, lz4 or none.")
    ] = "zstd",
    force: Force = False,
    json_out: JsonOut = False,
) -> None:
    """Write a store as an MCAP file (one JSON channel with a JSON Schema) for MCAP viewers."""
    from iclpipe.ingest.mcap_export import McapExportParams, export_mcap

    summary = export_mcap(McapExportParams(str(store), topic, gap, compression), out, force=force)
    if json_out:
        print_json(summary)
    else:
        err.print(
            f"wrote {summary['file']}: {summary['episodes']:,} episode(s), "
            f"{summary['steps']:,} message(s) on {summary['topic']}, {summary['bytes']:,} bytes"
        )
