"""Entry point of the `iclpipe` console script.

Command modules register themselves on the groups in `cli.groups`; this module imports them,
adds the global options and turns `IclpipeError`, an OSError on a named file (permission
denied, disk full) and a data library's panic into a two-part message with exit code 1 (usage
errors exit 2). Heavy libraries are imported inside commands so `--help` stays fast.
"""

from __future__ import annotations

import sys
import traceback
from typing import Annotated

import click
import typer
from rich.markup import escape

import iclpipe.cli.commands  # noqa: F401 - registers every command on the groups
from iclpipe import __version__, progress
from iclpipe.cli import console
from iclpipe.cli.console import err
from iclpipe.cli.groups import app
from iclpipe.errors import IclpipeError, from_os_error

_debug = False


def _version(value: bool) -> None:
    if value:
        from iclpipe.provenance import code_version

        typer.echo(f"iclpipe {code_version()}")
        raise typer.Exit()


@app.callback()
def _root(
    ctx: typer.Context,
    version: Annotated[
        bool,
        typer.Option(
            "--version", callback=_version, is_eager=True, help="Print the version and exit."
        ),
    ] = False,
    debug: Annotated[
        bool, typer.Option("--debug", help="Show Python tracebacks for errors.")
    ] = False,
    quiet: Annotated[
        bool,
        typer.Option(
            "--quiet",
            "-q",
            help="No progress on stderr (bars on a terminal, else a line every 10 s).",
        ),
    ] = False,
) -> None:
    """Learn behavioural constraints from demonstrations."""
    global _debug
    _debug = debug
    console.quiet = quiet
    ctx.with_resource(progress.reporting(console.progress_reporter(quiet)))


def run(argv: list[str] | None = None) -> int:
    """Run the CLI with `argv` (default: sys.argv[1:]) and return the exit code."""
    args = sys.argv[1:] if argv is None else argv
    try:
        rv = app(args=args, prog_name="iclpipe", standalone_mode=False)
    except IclpipeError as e:
        return _report(e, args)
    except OSError as e:
        # An input that cannot be read or an output that cannot be written (permissions, a
        # full or read-only disk) is the user's to fix: a two-part message, not a traceback.
        if e.filename is None:
            raise
        return _report(from_os_error(e), args)
    except (typer.Exit, click.exceptions.Exit) as e:
        return int(e.exit_code)
    except (typer.Abort, click.exceptions.Abort):
        err.print("[red]aborted[/red]")
        return 1
    except KeyboardInterrupt:
        err.print("[red]interrupted[/red]")
        return 130
    except Exception as e:
        # Typer vendors its own click; both click's and Typer's usage errors have show() and an
        # exit code (2 for usage), so match them by shape rather than by class.
        show = getattr(e, "show", None)
        code = getattr(e, "exit_code", None)
        if callable(show) and isinstance(code, int):
            show()
            return code
        raise
    except BaseException as e:
        # A Rust library (polars) that hits a broken invariant raises pyo3's PanicException,
        # a BaseException; the store reader refuses damaged files before that can happen, so
        # this is the last line for inputs no check covers.
        if type(e).__name__ != "PanicException":
            raise
        return _report(
            IclpipeError(
                f"a data library failed while reading the input ({' '.join(str(e).split())[:200]})",
                "if an input is a store, run `iclpipe store validate --deep STORE` and re-create "
                "it if damaged; otherwise rerun with --debug and report the traceback",
            ),
            args,
        )
    return int(rv) if isinstance(rv, int) else 0


def _report(e: IclpipeError, args: list[str]) -> int:
    if _debug or "--debug" in args:
        traceback.print_exc()
    err.print(f"[bold red]error:[/bold red] {escape(e.what)}", soft_wrap=True)
    err.print(f"[bold]what to do:[/bold] {escape(e.fix)}", soft_wrap=True)
    return 1


def main() -> None:
    sys.exit(run())


__all__ = ["__version__", "app", "main", "run"]
