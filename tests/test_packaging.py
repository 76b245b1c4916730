"""One import name: the folders install as `iclpipe` only, the bare names are banned in the
code, nothing edits `sys.path`, and the wheel carries what the commands read."""

from __future__ import annotations

import ast
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BARE = ("pipeline", "cli", "schemas")


def test_bare_names_are_banned_by_ruff() -> None:
    config = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    lint = config["tool"]["ruff"]["lint"]
    assert "TID" in lint["extend-select"]
    assert set(BARE) <= set(lint["flake8-tidy-imports"]["banned-api"])


def test_no_code_imports_a_bare_name_or_edits_sys_path() -> None:
    found = []
    for folder in ("pipeline", "cli", "schemas", "benchmarks", "tests"):
        for path in (ROOT / folder).rglob("*.py"):
            tree = ast.parse(path.read_text(encoding="utf-8"))
            for node in ast.walk(tree):
                names = []
                if isinstance(node, ast.Import):
                    names = [a.name for a in node.names]
                elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
                    names = [node.module]
                for name in names:
                    if name.split(".")[0] in BARE:
                        found.append(f"{path.relative_to(ROOT)}:{node.lineno}: import {name}")
                if (
                    isinstance(node, ast.Call)
                    and isinstance(node.func, ast.Attribute)
                    and node.func.attr in ("insert", "append")
                    and ast.unparse(node.func.value) == "sys.path"
                    and path.name != "test_packaging.py"
                    and "envs/card.py" not in str(path)
                ):
                    found.append(f"{path.relative_to(ROOT)}:{node.lineno}: sys.path edit")
    assert found == []


@pytest.mark.slow
def test_the_wheel_is_one_package_with_its_data(tmp_path: Path) -> None:
    subprocess.run(
        [
            *(sys.executable, "-m", "pip", "wheel", "-q", "."),
            *("--no-deps", "--no-build-isolation", "-w", str(tmp_path)),
        ],
        cwd=ROOT,
        check=True,
    )
    (wheel,) = tmp_path.glob("iclpipe-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    top = next(n for n in names if n.endswith(".dist-info/top_level.txt"))
    assert zipfile.ZipFile(wheel).read(top).decode().split() == ["iclpipe"]
    assert {n.split("/")[0] for n in names if not n.split("/")[0].endswith(".dist-info")} == {
        "iclpipe"
    }
    cards = {Path(n).name for n in names if n.startswith("iclpipe/envs/cards/")}
    assert cards == {p.name for p in (ROOT / "pipeline" / "envs" / "cards").glob("*.toml")}
    for needed in (
        "iclpipe/pipelines/quickstart.toml",
        "iclpipe/schemas/env-card.v1.json",
        "iclpipe/schemas/trajectory-store.v1.json",
        "iclpipe/demos/rollouts.py",
    ):
        assert needed in names
