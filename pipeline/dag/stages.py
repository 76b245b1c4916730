"""The stage registry: stage name -> function, params dataclass and code version.

Stages are registered by import path ("module:function") and imported only when a pipeline
uses them, so an optional stage whose dependencies are missing breaks only the pipelines that
name it. A pipeline file can name registered stages only, never a Python path: that is what
keeps a pipeline file from running arbitrary code.

The code version of a stage is the sha256 of its module's code plus the code of every
`iclpipe.*` module it imports, transitively (found with `ast`, without importing them), so
editing a helper module invalidates the cache of the stages built on it. Code means the parsed
syntax tree with docstrings removed, re-dumped: editing prose (a docstring or a comment) keeps
every cached step.
"""

from __future__ import annotations

import ast
import dataclasses
import difflib
import hashlib
import importlib
import importlib.util
import inspect
import json
import tomllib
import typing
from collections.abc import Callable
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import iclpipe
from iclpipe.errors import IclpipeError

StageFn = Callable[..., Any]


@dataclass(frozen=True)
class StageEntry:
    """A registered stage: where to import it from and what it needs."""

    target: str
    """``package.module:function``; the function is `stage(params, out, *, force=False)`."""
    cpus: int = 1
    """Default CPU cores a step of this stage needs (a step's `cpus` overrides it)."""
    summary: str = ""

    def __post_init__(self) -> None:
        module, sep, fn = self.target.partition(":")
        if not sep or not module or not fn:
            raise ValueError(f"stage target must be 'module:function', got {self.target!r}")
        if self.cpus < 1:
            raise ValueError(f"cpus must be >= 1, got {self.cpus}")


# The stages other parts of iclpipe provide. Import paths are resolved lazily (see module doc).
REGISTRY: dict[str, StageEntry] = {
    "aggregate": StageEntry(
        "iclpipe.dag.aggregate:aggregate", summary="mean ± std table over a matrix of runs"
    ),
    "synth-highd": StageEntry(
        "iclpipe.demos.synthetic_highd:synth_highd", summary="synthetic highD-format recordings"
    ),
    "synth-exid": StageEntry(
        "iclpipe.demos.synthetic_exid:synth_exid", summary="synthetic exiD-format recordings"
    ),
    "ingest-highd": StageEntry(
        "iclpipe.ingest.highd:ingest_highd", summary="highD recordings -> trajectory store"
    ),
    "ingest-exid": StageEntry(
        "iclpipe.ingest.exid:ingest_exid", summary="exiD recordings -> trajectory store"
    ),
    "ingest-mcap": StageEntry(
        "iclpipe.ingest.mcap_ingest:ingest_mcap", summary="MCAP robot log -> trajectory store"
    ),
    "export-mcap": StageEntry(
        "iclpipe.ingest.mcap_export:export_mcap", summary="trajectory store -> MCAP file"
    ),
    "ingest-rollouts": StageEntry(
        "iclpipe.demos.rollouts:ingest_rollouts", summary="policy rollouts -> trajectory store"
    ),
    "select-features": StageEntry(
        "iclpipe.features.selection:select_features", summary="rank constraint features"
    ),
    "learn": StageEntry(
        "iclpipe.constraints.learn_stage:learn", summary="learn a constraint -> run directory"
    ),
    "report": StageEntry(
        "iclpipe.report.summary:report",
        summary="Markdown summary and figure list over step outputs",
    ),
    # Small stages for tests and examples of the runner itself.
    "builtin.write-json": StageEntry(
        "iclpipe.dag.builtin:write_json", summary="write a value (and metrics.json) from params"
    ),
    "builtin.sum": StageEntry(
        "iclpipe.dag.builtin:sum_values", summary="sum the values of other steps' outputs"
    ),
    "builtin.sleep": StageEntry(
        "iclpipe.dag.builtin:sleep", summary="sleep, then write a marker (for kill/lock tests)"
    ),
}


def register(name: str, target: str, *, cpus: int = 1, summary: str = "") -> None:
    """Add (or replace) a stage, e.g. from a plugin or a test."""
    REGISTRY[name] = StageEntry(target, cpus=cpus, summary=summary)
    resolve.cache_clear()


@dataclass(frozen=True)
class Stage:
    """A resolved stage, ready to type-check params against and to run."""

    name: str
    fn: StageFn
    params_type: type
    module: str
    cpus: int

    @property
    def fields(self) -> dict[str, dataclasses.Field[Any]]:
        return {f.name: f for f in dataclasses.fields(self.params_type)}

    @property
    def input_fields(self) -> tuple[str, ...]:
        """Names of the params that are input paths (`field(metadata={"input": True})`)."""
        return tuple(
            f.name for f in dataclasses.fields(self.params_type) if f.metadata.get("input")
        )

    @property
    def hints(self) -> dict[str, Any]:
        return _type_hints(self.params_type)

    @property
    def code_version(self) -> str:
        return module_code_version(self.module)


@cache
def _type_hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def known_stages() -> list[str]:
    return sorted(REGISTRY)


@cache
def resolve(name: str) -> Stage:
    """Import the stage registered as `name` and check it follows the stage convention."""
    entry = REGISTRY.get(name)
    if entry is None:
        close = difflib.get_close_matches(name, REGISTRY, n=3)
        hint = f"did you mean {', '.join(close)}? " if close else ""
        raise IclpipeError(
            f"unknown stage {name!r}",
            f"{hint}use one of the registered stages: {', '.join(known_stages())}",
        )
    return load_entry(name, entry)


@cache
def load_entry(name: str, entry: StageEntry) -> Stage:
    """Import the stage `entry` (workers use this: a stage registered at run time in the
    driver is not in a fresh worker's REGISTRY, but its target travels with the task)."""
    module_name, _, fn_name = entry.target.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as e:
        raise IclpipeError(
            f"stage {name!r} is registered as {entry.target} but {module_name} cannot be "
            f"imported ({type(e).__name__}: {e})",
            "install the optional dependencies of that stage, or use an iclpipe version that "
            "provides it",
        ) from e
    fn = getattr(module, fn_name, None)
    if not callable(fn):
        raise IclpipeError(
            f"stage {name!r}: {module_name} has no function {fn_name}",
            "fix the stage's entry in pipeline/dag/stages.py REGISTRY",
        )
    return Stage(name, fn, _params_type(name, fn), module_name, entry.cpus)


def _params_type(name: str, fn: StageFn) -> type:
    """The params dataclass of a stage function: the annotation of its first parameter."""
    params = list(inspect.signature(fn).parameters.values())
    if len(params) < 2:
        raise IclpipeError(
            f"stage {name!r}: {fn.__qualname__} must take (params, out, *, force=False)",
            "fix the stage function's signature",
        )
    try:
        hints = typing.get_type_hints(fn)
    except (NameError, TypeError) as e:
        raise IclpipeError(
            f"stage {name!r}: cannot read the type hints of {fn.__qualname__} ({e})",
            "annotate its first parameter with the params dataclass",
        ) from e
    cls = hints.get(params[0].name)
    if not (isinstance(cls, type) and dataclasses.is_dataclass(cls)):
        raise IclpipeError(
            f"stage {name!r}: the first parameter of {fn.__qualname__} is not annotated with a "
            "params dataclass",
            "annotate it with the stage's frozen params dataclass",
        )
    return cls


# --- code versions ------------------------------------------------------------------------

_PKG_ROOT = Path(iclpipe.__file__).resolve().parent


def _module_file(module: str) -> Path | None:
    """Source file of a `iclpipe.*` module or package, found without importing it."""
    parts = module.split(".")
    if parts[0] != "iclpipe":
        return None
    base = _PKG_ROOT.joinpath(*parts[1:])
    for candidate in (base.with_suffix(".py"), base / "__init__.py"):
        if candidate.is_file():
            return candidate
    return None


def _imports(module: str, source: str, is_package: bool) -> set[str]:
    """`iclpipe.*` modules that `source` imports, including `from pkg import submodule`."""
    found: set[str] = set()
    package = module if is_package else module.rpartition(".")[0]
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                anchor = package.split(".")
                anchor = anchor[: len(anchor) - (node.level - 1)]
                base = ".".join([*anchor, node.module] if node.module else anchor)
            else:
                base = node.module or ""
            found.add(base)
            # `from iclpipe.store import writer` imports a submodule, not only a name.
            found.update(f"{base}.{a.name}" for a in node.names)
    return {m for m in found if m.split(".")[0] == "iclpipe" and _module_file(m) is not None}


def module_sources(module: str) -> dict[str, bytes]:
    """Source bytes of `module` and of every `iclpipe.*` module it imports, transitively."""
    seen: dict[str, bytes] = {}
    todo = [module]
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        path = _module_file(name)
        if path is None:
            # A stage outside the pipeline package (a plugin): hash its own file only.
            spec = importlib.util.find_spec(name)
            if spec is None or spec.origin is None:
                raise IclpipeError(f"cannot find the source of {name}", "check the stage registry")
            seen[name] = Path(spec.origin).read_bytes()
            continue
        data = path.read_bytes()
        seen[name] = data
        todo.extend(_imports(name, data.decode("utf-8"), path.name == "__init__.py"))
        if name == _REGISTRY:
            cards = _bundled_cards()
            seen.update(cards)
            todo.extend(_card_modules(cards))
    return seen


_REGISTRY = "iclpipe.envs.registry"
_CARD = "card:"
"""Key prefix of a bundled env card among a stage's sources (data, hashed as parsed)."""


def _bundled_cards() -> dict[str, bytes]:
    """The env cards the registry reads (`iclpipe/envs/cards/*.toml`), each as canonical JSON
    of its parsed TOML: the built-in environments are data there, not code."""
    return {
        f"{_CARD}{path.name}": json.dumps(
            tomllib.loads(path.read_text(encoding="utf-8")), sort_keys=True
        ).encode()
        for path in sorted((_PKG_ROOT / "envs" / "cards").glob("*.toml"))
    }


def _card_modules(cards: dict[str, bytes]) -> list[str]:
    """The modules the bundled cards name (`entry`, `vector_entry`, `true_cost.function`),
    which the registry imports by name at run time."""
    found = []
    for data in cards.values():
        card = json.loads(data)
        refs = [
            card.get("entry"),
            card.get("vector_entry"),
            card.get("true_cost", {}).get("function"),
        ]
        found += [r.partition(":")[0] for r in refs if r and ":" in r]
    return [m for m in found if _module_file(m) is not None]


def code_text(source: str) -> bytes:
    """The code of a module without its prose: the dumped AST, bare string statements removed.

    Comments never reach the AST. A bare string statement does nothing when run: it is a
    docstring (of a module, class or function) or an attribute docstring, so only edits that
    change behaviour change the dump.
    """
    tree = ast.parse(source)
    for node in ast.walk(tree):
        for field in ("body", "orelse", "finalbody"):
            stmts = getattr(node, field, None)
            if not isinstance(stmts, list) or not stmts:
                continue
            kept = [
                st
                for st in stmts
                if not (
                    isinstance(st, ast.Expr)
                    and isinstance(st.value, ast.Constant)
                    and isinstance(st.value.value, str)
                )
            ]
            setattr(node, field, kept or [ast.Pass()])
    return ast.dump(tree, annotate_fields=False, include_attributes=False).encode()


@cache
def module_code_version(module: str) -> str:
    """sha256 over the code (prose removed) of `module` and its transitive `iclpipe.*` imports."""
    h = hashlib.sha256()
    for name, data in sorted(module_sources(module).items()):
        code = data if name.startswith(_CARD) else code_text(data.decode("utf-8"))
        h.update(name.encode() + b"\0" + hashlib.sha256(code).digest())
    return h.hexdigest()[:16]
