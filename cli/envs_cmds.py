"""`iclpipe envs list [--json]`: the registered environments and their constraints."""

from __future__ import annotations

from typing import Annotated

import typer

from iclpipe.cli.console import err, print_json
from iclpipe.cli.groups import envs_app


@envs_app.command("list")
def list_cmd(
    json_out: Annotated[
        bool, typer.Option("--json", help="Print one JSON object on stdout.")
    ] = False,
) -> None:
    """List every environment id with its state/action features, true constraint, beta, delta."""
    from rich.table import Table

    from iclpipe.envs.registry import list_specs

    specs = list_specs()
    if json_out:
        print_json({"environments": [s.to_json() for s in specs]})
        return
    table = Table(title="iclpipe environments", show_lines=True)
    for col in ("id", "state", "action", "true constraint", "beta", "delta", "horizon"):
        table.add_column(col, overflow="fold")
    for s in specs:
        state = ", ".join(s.state_features)
        if len(s.state_features) > 8:
            state = ", ".join(s.state_features[:6]) + f", ... ({len(s.state_features)} in all)"
        table.add_row(
            s.id,
            state,
            ", ".join(s.action_features),
            s.constraint_description or "none (learned only)",
            f"{s.beta:g}",
            "-" if s.delta is None else f"{s.delta:g}",
            str(s.horizon),
        )
    err.print(table)
    for s in specs:
        for note in s.notes:
            err.print(f"[dim]{s.id}: {note}[/dim]")
