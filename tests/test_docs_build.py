"""The documentation site builds with `mkdocs build --strict`, and its CLI reference is complete."""

from __future__ import annotations

import importlib.util
import os
import re
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parent.parent
CLI_PAGE = ROOT / "docs" / "reference" / "cli.md"
NEEDED = ("mkdocs", "material", "mkdocstrings", "mkdocstrings_handlers.python")


def _missing() -> list[str]:
    out = []
    for name in NEEDED:
        try:
            found = importlib.util.find_spec(name) is not None
        except ModuleNotFoundError:
            found = False
        if not found:
            out.append(name)
    return out


def test_mkdocs_build_strict(tmp_path: Path) -> None:
    missing = _missing()
    if missing:
        pytest.skip(
            f"mkdocs is not installed ({', '.join(missing)} missing): pip install -e '.[docs]'"
        )
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    proc = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
    )
    assert proc.returncode == 0, f"mkdocs build --strict failed:\n{proc.stdout}\n{proc.stderr}"
    assert (tmp_path / "site" / "index.html").is_file()
    api = (tmp_path / "site" / "reference" / "api" / "index.html").read_text(encoding="utf-8")
    import iclpipe

    for name in iclpipe.__all__:
        if name != "__version__":
            assert f'id="iclpipe.{name}"' in api, f"the API page does not document iclpipe.{name}"


def _commands(cmd: Any, path: tuple[str, ...] = ()) -> Iterator[tuple[tuple[str, ...], Any]]:
    subs = getattr(cmd, "commands", None)
    if subs:
        for name, sub in sorted(subs.items()):
            yield from _commands(sub, (*path, name))
    else:
        yield path, cmd


def test_cli_reference_lists_every_command_and_option() -> None:
    """docs/reference/cli.md is written by hand from `--help`: it must name every command and
    every option of the Typer app, so a new option cannot go undocumented."""
    import typer

    from iclpipe.cli.app import app

    text = CLI_PAGE.read_text(encoding="utf-8")
    sections = re.split(r"^## ", text, flags=re.MULTILINE)
    by_heading = {s.splitlines()[0].strip().strip("`"): s for s in sections[1:]}
    problems = []
    for path, cmd in _commands(typer.main.get_command(app)):
        heading = " ".join(("iclpipe", *path))
        section = by_heading.get(heading)
        if section is None:
            problems.append(f"no section `## {heading}`")
            continue
        for param in cmd.params:
            for opt in param.opts:
                if opt.startswith("-") and opt != "--help" and f"`{opt}" not in section:
                    problems.append(f"{heading}: option {opt} not documented")
    assert not problems, "\n".join(problems)
