"""The Typer application and its command groups; command modules attach to these.

Help conventions for every command: each option's help shows its default (`show_default` in
the root context, which every command's context inherits), and a flag shows no type column (it
takes no value: Typer's rich help would print `<bool>` there, for --help too).
"""

from __future__ import annotations

from typing import Any

import typer
from typer.core import TyperOption

# Typer has no setting for a flag's type column and builds each command's --help option
# itself, so its one display method is wrapped here, once, for every option of every command.
_display_type_rich = TyperOption.display_type_rich


def _flag_without_type(self: TyperOption, ctx: Any) -> str | None:
    if self.is_flag and self.metavar is None:
        return None
    return _display_type_rich(self, ctx)


TyperOption.display_type_rich = _flag_without_type  # type: ignore[method-assign]

app = typer.Typer(
    name="iclpipe",
    context_settings={"show_default": True},
    help="Learn behavioural constraints from demonstrations: ingest trajectories, rank "
    "features, learn constraints, run cached pipelines.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
    rich_markup_mode="rich",
)
ingest_app = typer.Typer(
    help="Convert highD/exiD recordings, simulated rollouts, MCAP logs or Minari datasets into a "
    "trajectory store.",
    no_args_is_help=True,
)
store_app = typer.Typer(help="Inspect and validate trajectory stores.", no_args_is_help=True)
synth_app = typer.Typer(
    help="Write synthetic recordings in the exact highD/exiD file formats (for tests and demos).",
    no_args_is_help=True,
)
export_app = typer.Typer(
    help="Export trajectory stores and learned constraints to other formats.", no_args_is_help=True
)
envs_app = typer.Typer(
    help="List the built-in environments and check env cards of your own.", no_args_is_help=True
)

app.add_typer(ingest_app, name="ingest")
app.add_typer(store_app, name="store")
app.add_typer(synth_app, name="synth")
app.add_typer(export_app, name="export")
app.add_typer(envs_app, name="envs")
