"""`iclpipe export constraint`: a run's learned constraint as a file for other runtimes."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from iclpipe.cli.console import err, print_json
from iclpipe.cli.groups import export_app

Force = Annotated[
    bool,
    typer.Option("--force", help="Replace the output if it is a constraint iclpipe exported."),
]
JsonOut = Annotated[bool, typer.Option("--json", help="Print one JSON object on stdout.")]


@export_app.command("constraint")
def export_constraint_cmd(
    run: Annotated[
        Path, typer.Argument(help="Run directory of `iclpipe learn` (or its constraint file).")
    ],
    out: Annotated[Path, typer.Option("--out", help="File to write (e.g. constraint.onnx).")],
    fmt: Annotated[
        str,
        typer.Option(
            "--format",
            help="onnx: one float32 input [N] per feature, named by it; output cost [N].",
        ),
    ] = "onnx",
    force: Force = False,
    json_out: JsonOut = False,
) -> None:
    """Write a learned constraint as an ONNX model, checked against the torch network with
    onnxruntime on the run's metric grid (needs `pip install 'iclpipe\\[onnx]'`)."""
    from iclpipe.constraints.export import ConstraintExportParams, export_constraint

    summary = export_constraint(ConstraintExportParams(str(run), fmt), out, force=force)
    if json_out:
        print_json(summary)
    else:
        err.print(
            f"wrote {summary['file']}: inputs {', '.join(summary['inputs'])} (float32 [N]) -> "
            f"{summary['output']} [N]; onnxruntime matches torch on {summary['checked_on']} "
            f"(max abs difference {summary['max_abs_diff']:.2g})"
        )
