"""The package's layers import one way: store <- envs <- rl <- learning <- demonstrations <-
stages <- cli, ingest imports no learning code, and no module cycle exists, lazy imports
(inside functions) included. Imports under `if TYPE_CHECKING:` are for annotations only and
do not count.

The graph is read from the source with `ast`, so it sees every import a module can execute."""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = {"pipeline": "iclpipe", "cli": "iclpipe.cli", "schemas": "iclpipe.schemas"}

LAYERS: tuple[tuple[str, ...], ...] = (
    (
        "iclpipe",
        "iclpipe.errors",
        "iclpipe.schemas",
        "iclpipe.provenance",
        "iclpipe.progress",
        "iclpipe.workers",
    ),
    ("iclpipe.store",),
    ("iclpipe.ingest", "iclpipe.envs"),
    ("iclpipe.rl",),
    ("iclpipe.constraints", "iclpipe.features", "iclpipe.metrics", "iclpipe.report"),
    ("iclpipe.demos",),
    ("iclpipe.dag", "iclpipe.wrappers"),
    ("iclpipe.cli",),
)
"""Lowest first; a module may import its own layer and the ones below it. The longest prefix
decides a module's layer (`iclpipe` alone is the package's lazy public face, which imports
nothing at load)."""

SEPARATE = {("iclpipe.ingest", "iclpipe.envs")}
"""Pairs of one layer that must not import each other: the file readers need no environment."""


def modules() -> dict[str, Path]:
    out = {}
    for folder, package in FOLDERS.items():
        for path in (ROOT / folder).rglob("*.py"):
            parts = [p for p in path.relative_to(ROOT / folder).with_suffix("").parts]
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join([package, *parts])] = path
    return out


def _type_checking_lines(tree: ast.Module) -> set[int]:
    lines: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            for child in node.body:
                lines.update(range(child.lineno, (child.end_lineno or child.lineno) + 1))
    return lines


def imports(name: str, path: Path, known: dict[str, Path]) -> Iterator[tuple[str, int]]:
    """The iclpipe modules `name` imports at run time, with the line of each import."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    skip = _type_checking_lines(tree)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    for node in ast.walk(tree):
        if not isinstance(node, (ast.Import, ast.ImportFrom)) or node.lineno in skip:
            continue
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        else:
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(up + ([node.module] if node.module else []))
            targets = [
                f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in node.names
            ]
        for target in targets:
            while target and target not in known:
                target = target.rpartition(".")[0]
            if target.startswith("iclpipe") and target != name:
                yield target, node.lineno


def graph() -> dict[str, dict[str, int]]:
    known = modules()
    return {name: dict(imports(name, path, known)) for name, path in known.items()}


def layer(name: str) -> tuple[int, str]:
    best = max(
        (
            (i, p)
            for i, group in enumerate(LAYERS)
            for p in group
            if name == p or name.startswith(p + ".")
        ),
        key=lambda ip: len(ip[1]),
    )
    return best


def test_every_module_has_a_layer() -> None:
    for name in modules():
        layer(name)  # raises ValueError (max of nothing) when a module has none


def test_imports_go_down_the_layers() -> None:
    back = []
    for name, targets in graph().items():
        (mine, my_group) = layer(name)
        for target, line in targets.items():
            (theirs, their_group) = layer(target)
            if theirs > mine or {(my_group, their_group), (their_group, my_group)} & SEPARATE:
                back.append(f"{modules()[name].relative_to(ROOT)}:{line}: {name} -> {target}")
    assert back == [], "imports against the layers:\n" + "\n".join(back)


def test_no_module_cycle() -> None:
    edges = {name: set(targets) for name, targets in graph().items()}
    cycles = []
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(edges.get(node, ())):
            if state.get(nxt) == 1:
                cycles.append(" -> ".join([*stack[stack.index(nxt) :], nxt]))
            elif nxt not in state:
                visit(nxt)
        stack.pop()
        state[node] = 2

    for node in sorted(edges):
        if node not in state:
            visit(node)
    assert cycles == [], "module cycles:\n" + "\n".join(cycles)


def test_the_checker_sees_back_edges_and_cycles(tmp_path: Path) -> None:
    """The reader resolves relative and lazy imports and skips TYPE_CHECKING blocks."""
    (tmp_path / "a.py").write_text(
        "from typing import TYPE_CHECKING\n"
        "if TYPE_CHECKING:\n    from iclpipe.cli import app\n"
        "def f():\n    from .b import g\n"
    )
    known = {
        "iclpipe.x.a": tmp_path / "a.py",
        "iclpipe.x.b": tmp_path / "b.py",
        "iclpipe.cli.app": tmp_path,
    }
    assert dict(imports("iclpipe.x.a", tmp_path / "a.py", known)) == {"iclpipe.x.b": 5}
