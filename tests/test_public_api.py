"""The public API of `iclpipe`: every exported name resolves, and importing the package is light."""

from __future__ import annotations

import ast
import importlib
import inspect
import json
import subprocess
import sys
from pathlib import Path

import pytest

import iclpipe

HEAVY = ("torch", "polars", "pyarrow", "gymnasium", "mujoco", "matplotlib", "scipy", "sklearn")
INIT = Path(iclpipe.__file__)
STUB = INIT.with_suffix(".pyi")
EXPORTS: dict[str, str] = vars(iclpipe)["_EXPORTS"]


def test_all_matches_the_export_table() -> None:
    assert len(iclpipe.__all__) == len(set(iclpipe.__all__))
    assert set(iclpipe.__all__) - {"__version__"} == set(EXPORTS)


@pytest.mark.parametrize("name", sorted(set(iclpipe.__all__) - {"__version__"}))
def test_every_exported_name_resolves(name: str) -> None:
    value = getattr(iclpipe, name)
    module_name, _, attr = EXPORTS[name].partition(":")
    assert value is getattr(importlib.import_module(module_name), attr)
    # The object is the real one, not a re-definition, and it is documented.
    assert getattr(value, "__name__", attr) == attr
    assert inspect.getdoc(value), f"iclpipe.{name} has no docstring"


def test_from_import_and_unknown_names() -> None:
    from iclpipe import LearnParams, Store, learn

    assert Store.__module__ == "iclpipe.store.reader"
    assert LearnParams.__module__ == learn.__module__ == "iclpipe.constraints.learn_stage"
    with pytest.raises(AttributeError, match="no attribute 'not_a_name'"):
        _ = iclpipe.not_a_name  # type: ignore[attr-defined]


def test_dir_lists_the_public_names() -> None:
    listed = dir(iclpipe)
    for name in iclpipe.__all__:
        assert name in listed


def test_stub_imports_the_same_names() -> None:
    """Type checkers and the API docs read `__init__.pyi`: it must import the same objects as the
    lazy table, under the same names, and list the same `__all__`."""
    tree = ast.parse(STUB.read_text(encoding="utf-8"))
    seen: dict[str, str] = {}
    stub_all: list[str] = []
    for node in tree.body:
        if isinstance(node, ast.ImportFrom):
            for alias in node.names:
                # `X as X` marks an explicit re-export.
                assert alias.asname == alias.name, f"{node.module}.{alias.name} is not re-exported"
                seen[alias.name] = f"{node.module}:{alias.name}"
        elif isinstance(node, ast.Assign) and ast.unparse(node.targets[0]) == "__all__":
            stub_all = ast.literal_eval(node.value)
    assert seen == EXPORTS
    assert stub_all == iclpipe.__all__


def test_init_imports_no_iclpipe_module() -> None:
    """`__init__.py` names its exports as strings only: a stage's code version (the pipeline's
    cache key) follows the imports of the .py files, and every stage imports `iclpipe`."""
    tree = ast.parse(INIT.read_text(encoding="utf-8"))
    imported = [
        node.module if isinstance(node, ast.ImportFrom) else a.name
        for node in ast.walk(tree)
        if isinstance(node, ast.Import | ast.ImportFrom)
        for a in node.names
    ]
    assert not [m for m in imported if m and m.split(".")[0] == "iclpipe"]


def test_import_iclpipe_loads_no_heavy_library() -> None:
    code = (
        "import json, sys, iclpipe; "
        f"print(json.dumps([m for m in {list(HEAVY)!r} if m in sys.modules]))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120
    )
    assert json.loads(out.stdout) == []


def test_load_constraint_and_the_wrapper_are_the_use_modules() -> None:
    """`iclpipe.load_constraint` returns the LearnedConstraint of iclpipe.constraints.use (the
    network loader stays internal), and `iclpipe.wrappers` is importable with its wrapper."""
    import gymnasium as gym

    import iclpipe.wrappers
    from iclpipe.constraints import use

    assert iclpipe.load_constraint is use.load_constraint
    assert inspect.signature(use.load_constraint).return_annotation in (
        "LearnedConstraint",
        use.LearnedConstraint,
    )
    assert issubclass(iclpipe.wrappers.LearnedCost, gym.Wrapper)
    assert inspect.getdoc(iclpipe.wrappers.LearnedCost)
