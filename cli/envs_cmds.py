"""`iclpipe envs list [--wide] [--json]` (the built-in environments and their constraints) and
`iclpipe envs check CARD` (an env card against the environment it builds)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from iclpipe.cli.console import err, print_json
from iclpipe.cli.groups import envs_app


@envs_app.command("list")
def list_cmd(
    wide: Annotated[
        bool,
        typer.Option("--wide", help="Every column: also the state and action features, and notes."),
    ] = False,
    json_out: Annotated[
        bool, typer.Option("--json", help="Print one JSON object on stdout.")
    ] = False,
) -> None:
    """List every built-in environment with its true constraint, beta, delta and horizon
    (--wide: also its features, constraint inputs and notes). Your own environment: describe
    it with an env card and check it with `iclpipe envs check CARD`."""
    from rich.table import Table

    from iclpipe.envs.registry import list_specs

    specs = list_specs()
    if json_out:
        print_json({"environments": [s.to_json() for s in specs]})
        return
    # Narrow: the short names (--env takes them too), so that the table reads in 80 columns.
    table = Table(
        title="iclpipe environments" + ("" if wide else " (NAME = iclpipe/NAME-v0)"),
        show_lines=True,
    )
    columns = ["id" if wide else "name", "true constraint", "beta", "delta", "horizon"]
    if wide:
        columns[1:1] = ["state", "action", "inputs"]
    for col in columns:
        table.add_column(
            col,
            overflow="fold",
            no_wrap=col == "name",
            justify="right" if col == "horizon" else "left",
        )
    for s in specs:
        cells = [
            s.id if wide else s.id.removeprefix("iclpipe/").removesuffix("-v0"),
            s.constraint_description or "none (learned only)",
            f"{s.beta:g}",
            "-" if s.delta is None else f"{s.delta:g}",
            str(s.horizon),
        ]
        if wide:
            state = ", ".join(s.state_features)
            if len(s.state_features) > 8:
                state = ", ".join(s.state_features[:6]) + f", ... ({len(s.state_features)} in all)"
            cells[1:1] = [state, ", ".join(s.action_features), ", ".join(s.constraint_features)]
        table.add_row(*cells)
    err.print(table)
    if wide:
        for s in specs:
            for note in s.notes:
                err.print(f"[dim]{s.id}: {note}[/dim]")
    else:
        err.print("[dim]--wide: features, constraint inputs and notes; --json: everything[/dim]")


@envs_app.command("check")
def check_cmd(
    card: Annotated[Path, typer.Argument(help="Env card (TOML) of a Gymnasium environment.")],
    steps: Annotated[
        int, typer.Option("--steps", min=1, help="Random steps to take in the environment.")
    ] = 5,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the env and the actions.")] = 0,
    json_out: Annotated[
        bool, typer.Option("--json", help="Print the card's spec and the check on stdout.")
    ] = False,
) -> None:
    """Check an env card against its environment: build it, match the card's feature indices
    to the observation and action spaces, take a few random steps and evaluate the true cost
    on them (one value in [0, 1] per step). Prints the features with the ranges they took."""
    from rich.table import Table

    from iclpipe.envs.card import check_card, load_card

    loaded = load_card(card, register=False)
    report = check_card(loaded, steps=steps, seed=seed)
    spec = loaded.spec
    if json_out:
        print_json(
            {
                "card": str(card),
                "spec": spec.to_json(),
                "steps": report.steps,
                "features": [
                    {"name": n, "role": r, "unit": u, "index": i, "min": lo, "max": hi}
                    for n, r, u, i, lo, hi in report.rows
                ],
                "true_cost": None
                if report.cost is None
                else dict(zip(("min", "mean", "max"), report.cost, strict=True)),
            }
        )
        return
    table = Table(title=f"{spec.id}: {report.steps} random steps")
    for col in ("feature", "role", "unit", "index", "min", "max"):
        table.add_column(col, justify="right" if col in ("index", "min", "max") else "left")
    for name, role, unit, index, lo, hi in report.rows:
        table.add_row(name, role, unit, str(index), f"{lo:.4g}", f"{hi:.4g}")
    err.print(table)
    kind = (
        f"discrete ({spec.num_actions} actions)" if spec.action_kind == "discrete" else "continuous"
    )
    delta = "-" if spec.delta is None else f"{spec.delta:g}"
    err.print(
        f"actions {kind}; beta {spec.beta:g}, delta {delta}, horizon {spec.horizon}, "
        f"discount {spec.discount:g}"
    )
    if report.cost is None:
        err.print("true cost: none (learning reports NAD and satisfaction, no CMSE)")
    else:
        lo, mean, hi = report.cost
        err.print(
            f"true cost on {', '.join(spec.constraint_features)}: min {lo:g}, mean {mean:g}, "
            f"max {hi:g} over the steps"
        )
    if spec.grid is not None:
        shape = " x ".join(f"{a.name} {len(a)}" for a in spec.grid.axes)
        err.print(f"metric grid: {shape}")
    err.print(f"[green]{card}: ok[/green]")
