"""Pipeline files: load a TOML file into a checked, expanded, topologically ordered plan.

Everything a run could trip over is refused here, before any step runs: TOML and schema
errors, unknown stages and params, params of the wrong type, unknown references, cycles,
inputs that neither exist nor come from a step, outputs outside the project folder, and
outputs whose replacement would destroy something: the project folder, the pipeline file, the
runner's state folder, another step's output or input, or a path iclpipe did not write.
The format is described in pipelines/README.md. Values are data: the only substitutions are
``${steps.NAME.out}`` (another step's output path) and ``${matrix.VAR}`` (a matrix value).
"""

from __future__ import annotations

import hashlib
import itertools
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from iclpipe import schemas
from iclpipe.dag import params as P
from iclpipe.dag.stages import Stage, resolve
from iclpipe.errors import IclpipeError
from iclpipe.store.atomic import describe, is_empty_dir, output_kinds

SCHEMA_FILE = "pipeline.v1.json"
SCHEMA_VERSION = 1
STATE_DIR = ".iclpipe"

Scalar = str | int | float | bool
_REF = re.compile(r"\$\$|\$\{([^}]*)\}")
_STEP_REF = re.compile(r"steps\.([A-Za-z][A-Za-z0-9_-]*)\.out")
_MATRIX_REF = re.compile(r"matrix\.([A-Za-z_][A-Za-z0-9_]*)")
_UNSAFE = re.compile(r"[^A-Za-z0-9._=,+\-\[\]]")


@dataclass(frozen=True)
class Step:
    """One runnable step: a stage with fully resolved params (one matrix combination)."""

    id: str
    """``name`` or ``name[var=value,...]`` for a matrix combination."""
    name: str
    uses: str
    coords: tuple[tuple[str, Scalar], ...]
    params: dict[str, Any] = field(compare=False)
    """Params as JSON values; input paths are absolute."""
    inputs: tuple[str, ...]
    """Names of the params that are input paths."""
    needs: tuple[str, ...]
    """Ids of the steps that must finish first."""
    out: Path
    cpus: int

    @property
    def matrix(self) -> dict[str, Scalar]:
        return dict(self.coords)


@dataclass(frozen=True)
class Pipeline:
    name: str
    file: Path
    project: Path
    """Outputs must stay inside this folder (or `out_root`)."""
    out_root: Path
    """Default outputs go to out_root/<step id>/."""
    steps: tuple[Step, ...]
    """In a topological order (file order among independent steps)."""

    @property
    def state_dir(self) -> Path:
        return self.project / STATE_DIR

    @property
    def lock_file(self) -> Path:
        return self.state_dir / f"{self.name}.lock"

    def step(self, step_id: str) -> Step:
        for s in self.steps:
            if s.id == step_id:
                return s
        raise KeyError(step_id)

    def select(self, pattern: str) -> list[Step]:
        """Steps named `pattern`: an exact id, or a step name meaning all its combinations."""
        found = [s for s in self.steps if pattern in (s.id, s.name)]
        if not found:
            raise IclpipeError(
                f"pipeline {self.name!r} has no step {pattern!r}",
                f"use a step name or id: {', '.join(sorted({s.name for s in self.steps}))}",
            )
        return found


def default_project(file: Path) -> Path:
    """A file in a `pipelines/` folder belongs to the folder above it; others to their folder."""
    folder = file.parent
    return folder.parent if folder.name == "pipelines" else folder


def load(
    file: str | Path, *, project: str | Path | None = None, out_root: str | Path | None = None
) -> Pipeline:
    """Read, validate and expand a pipeline file. `out_root` comes from the command line."""
    path = Path(file).absolute()
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise IclpipeError(f"pipeline file {path} does not exist", "check the path") from None
    except tomllib.TOMLDecodeError as e:
        raise IclpipeError(f"{path}: not valid TOML: {e}", "fix the TOML syntax there") from None
    problems = schemas.errors(SCHEMA_FILE, doc)
    if problems:
        raise IclpipeError(
            f"{path}: " + "; ".join(_describe(p) for p in problems[:5]),
            "fix the keys named above (pipelines/README.md describes the format)",
        )
    meta = doc.get("pipeline", {})
    name = meta.get("name", path.stem)
    if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}", name):
        raise IclpipeError(
            f"{path}: the pipeline name {name!r} (from the file name) is not a plain name",
            'set [pipeline] name = "..." using letters, digits, ".", "_" and "-"',
        )
    proj = (Path(project) if project is not None else default_project(path)).resolve()
    extra = Path(out_root).resolve() if out_root is not None else None
    root = extra / name if extra is not None else proj / STATE_DIR / name
    allowed = [proj] + ([extra] if extra is not None else [])
    steps = _Expander(path, doc["steps"], root, allowed).run()
    return Pipeline(name, path, proj, root, tuple(_toposort(path, steps)))


def _describe(problem: str) -> str:
    """'steps/learn/matrix/seed: msg' -> "step 'learn', key 'matrix.seed': msg"."""
    where, _, msg = problem.partition(": ")
    parts = where.split("/")
    if parts[0] == "steps" and len(parts) >= 2:
        key = ".".join(parts[2:])
        return f"step {parts[1]!r}" + (f", key {key!r}" if key else "") + f": {msg}"
    return f"key {'.'.join(parts)!r}: {msg}"


def _format_value(v: Scalar) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    return str(v)


def _step_id(name: str, coords: tuple[tuple[str, Scalar], ...]) -> str:
    if not coords:
        return name
    return f"{name}[{','.join(f'{k}={_format_value(v)}' for k, v in coords)}]"


def dir_name(step_id: str) -> str:
    safe = _UNSAFE.sub("_", step_id)
    if len(safe) <= 200:
        return safe
    return safe[:180] + "-" + hashlib.sha256(step_id.encode()).hexdigest()[:12]


@dataclass
class _Draft:
    """A step while it is being expanded (mutable; becomes a `Step`)."""

    id: str
    name: str
    table: dict[str, Any]
    stage: Stage
    coords: tuple[tuple[str, Scalar], ...]
    out: Path
    needs: set[str] = field(default_factory=set)
    used_vars: set[str] = field(default_factory=set)
    from_steps: set[str] = field(default_factory=set)
    """Values made by a ${steps.NAME.out} reference (the other strings are literal)."""
    literal_inputs: list[tuple[str, Path]] = field(default_factory=list)
    """(param, absolute path) of the input paths written literally in the file."""


class _Expander:
    def __init__(self, file: Path, tables: dict[str, Any], root: Path, allowed: list[Path]):
        self.file = file
        self.folder = file.parent
        self.tables = tables
        self.root = root
        self.allowed = allowed
        self.drafts: dict[str, list[_Draft]] = {}

    def fail(self, step: str, key: str, what: str, fix: str) -> IclpipeError:
        where = f"step {step!r}" + (f", key {key}" if key else "")
        return IclpipeError(f"{self.file}: {where}: {what}", fix)

    def run(self) -> list[Step]:
        for name, table in self.tables.items():
            self.drafts[name] = self._expand(name, table)
        outs: dict[Path, str] = {}
        for draft in self._all():
            for other_out, other in outs.items():
                if (
                    draft.out == other_out
                    or draft.out.is_relative_to(other_out)
                    or (other_out.is_relative_to(draft.out))
                ):
                    raise self.fail(
                        draft.id,
                        "out",
                        f"output {draft.out} overlaps the output of {other!r}",
                        "give each step its own output folder (use ${matrix.VAR} in out)",
                    )
            outs[draft.out] = draft.id
        steps = [self._finish(d) for d in self._all()]
        for draft in self._all():
            self._check_out(draft)
        return steps

    def _check_out(self, draft: _Draft) -> None:
        """Refuse an `out` whose replacement (every run replaces it) could destroy something.

        Default outputs (under the runner's own folder) pass the same checks.
        """
        out, project = draft.out, self.allowed[0]
        state = project / STATE_DIR
        fix = 'give the step an output folder of its own, e.g. out = "../runs/NAME"'
        if out == project or project.is_relative_to(out):
            what = "is" if out == project else "contains"
            raise self.fail(draft.id, "out", f"{out} {what} the project folder", fix)
        if self.file.resolve().is_relative_to(out):
            raise self.fail(draft.id, "out", f"{out} contains the pipeline file {self.file}", fix)
        if state.is_relative_to(out):
            raise self.fail(
                draft.id,
                "out",
                f"{out} contains the runner's state folder {state} (locks, logs, outputs)",
                fix,
            )
        for key, path in draft.literal_inputs:
            if path == out or path.is_relative_to(out):
                raise self.fail(
                    draft.id,
                    "out",
                    f"{out} {'is' if path == out else 'contains'} the step's own input {path} "
                    f"(with.{key}); every run of the step replaces it",
                    fix,
                )
        # A literal input inside another step's output is that step's product (a dependency);
        # an output inside a literal input would write into what another step reads.
        for other in self._all():
            for key, path in other.literal_inputs:
                if out.is_relative_to(path) and out != path:
                    raise self.fail(
                        draft.id,
                        "out",
                        f"{out} lies inside the input {path} of step {other.id!r} (with.{key})",
                        f"{fix}, outside every input",
                    )
        if (out.exists() or out.is_symlink()) and not (output_kinds(out) or is_empty_dir(out)):
            raise self.fail(
                draft.id,
                "out",
                f"{out} exists and holds {describe(out)}; a step replaces only outputs iclpipe "
                "wrote",
                "move or delete it yourself if it may go, or choose another `out`",
            )

    def _all(self) -> list[_Draft]:
        return [d for ds in self.drafts.values() for d in ds]

    def _expand(self, name: str, table: dict[str, Any]) -> list[_Draft]:
        try:
            stage = resolve(table["uses"])
        except IclpipeError as e:
            raise self.fail(name, "uses", e.what, e.fix) from None
        matrix: dict[str, list[Scalar]] = table.get("matrix", {})
        combos = [
            tuple(zip(matrix, values, strict=True))
            for values in itertools.product(*matrix.values())
        ]
        drafts = []
        for coords in combos:
            step_id = _step_id(name, coords)
            draft = _Draft(step_id, name, table, stage, coords, Path())
            draft.out = self._out(draft)
            drafts.append(draft)
        return drafts

    def _out(self, draft: _Draft) -> Path:
        if "out" not in draft.table:
            return self.root / dir_name(draft.id)
        text = self._substitute(draft, "out", draft.table["out"], allow_steps=False)
        out = (self.folder / str(text)).resolve()
        if not any(out.is_relative_to(a) for a in self.allowed):
            raise self.fail(
                draft.id,
                "out",
                f"{out} is outside the project folder {self.allowed[0]}",
                "write outputs inside the project folder, or pass --out-root DIR on the command "
                "line and leave out `out`",
            )
        return out

    # --- references ----------------------------------------------------------------------

    def _substitute(self, draft: _Draft, key: str, text: str, *, allow_steps: bool) -> Any:
        """Replace ${...} in `text`: a lone reference keeps its type (an int seed stays an
        int), a reference to a matrix step's outputs gives a list of strings."""
        coords = dict(draft.coords)
        refs = [m for m in _REF.finditer(text) if m.group(0) != "$$"]
        multi: list[str] | None = None
        pieces: list[Any] = []
        last = 0
        for m in _REF.finditer(text):
            pieces.append(text[last : m.start()])
            last = m.end()
            if m.group(0) == "$$":
                pieces.append("$")
                continue
            inner = m.group(1).strip()
            if mm := _MATRIX_REF.fullmatch(inner):
                var = mm.group(1)
                if var not in coords:
                    raise self.fail(
                        draft.id,
                        key,
                        f"${{{inner}}}: the step has no matrix variable {var!r}",
                        f"add {var} to the step's matrix, or remove the reference",
                    )
                draft.used_vars.add(var)
                pieces.append(coords[var])
            elif (sm := _STEP_REF.fullmatch(inner)) and allow_steps:
                paths, many = self._step_outputs(draft, key, sm.group(1))
                if not many:
                    pieces.append(paths[0])
                else:
                    if multi is not None:
                        raise self.fail(
                            draft.id,
                            key,
                            "two references to matrix steps in one string",
                            "use one reference per string (a list of strings for several)",
                        )
                    multi = paths
                    pieces.append(None)
            else:
                raise self.fail(
                    draft.id,
                    key,
                    f"unknown reference ${{{inner}}}",
                    "use ${steps.NAME.out} (in `with`) or ${matrix.VAR}; write $$ for a literal $",
                )
        pieces.append(text[last:])
        if len(refs) == 1 and multi is None and pieces[0] == "" and pieces[-1] == "":
            result: Any = pieces[1] if len(pieces) == 3 else "".join(map(_text, pieces))
        elif multi is None:
            result = "".join(map(_text, pieces))
        else:
            result = [
                "".join(_text(p) if p is not None else path for p in pieces) for path in multi
            ]
        if any(_STEP_REF.fullmatch(m.group(1).strip()) for m in refs if m.group(1) is not None):
            draft.from_steps.update(result if isinstance(result, list) else [str(result)])
        return result

    def _matching(self, draft: _Draft, name: str) -> list[_Draft]:
        """The combinations of step `name` that agree with `draft` on shared matrix vars."""
        coords = dict(draft.coords)
        # A variable that picks the upstream combinations counts as used.
        draft.used_vars.update(k for k, _ in self.drafts[name][0].coords if k in coords)
        return [d for d in self.drafts[name] if all(coords.get(k, v) == v for k, v in d.coords)]

    def _step_outputs(self, draft: _Draft, key: str, name: str) -> tuple[list[str], bool]:
        """Output paths of the matching combinations of step `name`, and whether they form a
        list (`name` has matrix variables this step lacks, however many values they have)."""
        if name not in self.tables:
            raise self.fail(
                draft.id,
                key,
                f"${{steps.{name}.out}} names no step",
                f"use one of the steps: {', '.join(self.tables)}",
            )
        if name == draft.name:
            raise self.fail(draft.id, key, "a step cannot use its own output", "remove it")
        found = self._matching(draft, name)
        draft.needs.update(d.id for d in found)
        own = {k for k, _ in draft.coords}
        many = any(k not in own for k, _ in self.drafts[name][0].coords)
        return [str(d.out) for d in found], many

    # --- params --------------------------------------------------------------------------

    def _finish(self, draft: _Draft) -> Step:
        stage, table = draft.stage, draft.table
        values: dict[str, Any] = {}
        for key, raw in table.get("with", {}).items():
            values[key] = self._resolve_value(draft, f"with.{key}", raw)
        for var, value in draft.coords:
            if var in stage.fields and var not in values:
                values[var] = value
                draft.used_vars.add(var)
        unused = [v for v, _ in draft.coords if v not in draft.used_vars]
        if unused:
            raise self.fail(
                draft.name,
                f"matrix.{unused[0]}",
                f"matrix variable {unused[0]!r} is not a param of stage {stage.name!r} and no "
                f"${{matrix.{unused[0]}}} uses it",
                "use it in `with` or `out`, or remove it from the matrix",
            )
        for need in table.get("needs", []):
            if need not in self.tables:
                raise self.fail(
                    draft.name,
                    "needs",
                    f"{need!r} names no step",
                    f"use one of the steps: {', '.join(self.tables)}",
                )
            draft.needs.update(d.id for d in self._matching(draft, need))
        self._check_multi(draft, values)
        converted = P.check_with(draft.id, stage.name, stage.params_type, stage.hints, values)
        pending = self._inputs(draft, converted)
        try:
            stage.params_type(**converted)
        except (ValueError, TypeError, IclpipeError) as e:
            # Checks that look at upstream outputs not made yet run again in the worker.
            if not pending:
                msg = e.what if isinstance(e, IclpipeError) else str(e)
                raise self.fail(
                    draft.id,
                    "with",
                    f"params refused by stage {stage.name!r}: {msg}",
                    "fix the values under the step's `with` table",
                ) from None
        return Step(
            id=draft.id,
            name=draft.name,
            uses=stage.name,
            coords=draft.coords,
            params={k: P.to_jsonable(v) for k, v in converted.items()},
            inputs=tuple(f for f in stage.input_fields if f in converted),
            needs=tuple(sorted(draft.needs)),
            out=draft.out,
            cpus=int(table.get("cpus", stage.cpus)),
        )

    def _resolve_value(self, draft: _Draft, key: str, raw: Any) -> Any:
        if isinstance(raw, str):
            return self._substitute(draft, key, raw, allow_steps=True)
        if isinstance(raw, list):
            items: list[Any] = []
            for i, item in enumerate(raw):
                value = self._resolve_value(draft, f"{key}[{i}]", item)
                # A matrix step's outputs inside a list literal are spliced into the list.
                if isinstance(item, str) and isinstance(value, list):
                    items.extend(value)
                else:
                    items.append(value)
            return items
        return raw

    def _check_multi(self, draft: _Draft, values: dict[str, Any]) -> None:
        for key, raw in draft.table.get("with", {}).items():
            value = values.get(key)
            hint = draft.stage.hints.get(key)
            if hint is None or not (isinstance(raw, str) and isinstance(value, list)):
                continue
            try:
                P.coerce(value, hint)
            except P.Mismatch:
                raise self.fail(
                    draft.id,
                    f"with.{key}",
                    f"{raw} names {len(value)} outputs of a matrix step but {key!r} takes "
                    "one value",
                    "give this step the same matrix variables (one output each), or use a "
                    "stage whose param takes a list",
                ) from None

    def _inputs(self, draft: _Draft, converted: dict[str, Any]) -> list[str]:
        """Make input paths absolute, link them to the steps producing them, and refuse
        missing ones. Returns the inputs that upstream steps will produce."""
        producers = {d.out: d for d in self._all() if d.id != draft.id}
        pending: list[str] = []
        for name in draft.stage.input_fields:
            if converted.get(name) is None:
                continue
            key = f"with.{name}"
            try:
                paths = P.path_values(converted[name])
            except P.Mismatch as e:
                raise self.fail(draft.id, key, str(e), "give input params paths") from None
            absolute = {p: str((self.folder / p).resolve()) for p in paths}
            converted[name] = _map_paths(converted[name], absolute)
            draft.literal_inputs.extend(
                (name, Path(a)) for p, a in absolute.items() if p not in draft.from_steps
            )
            for p in absolute.values():
                made_by = [d for out, d in producers.items() if Path(p).is_relative_to(out)]
                if made_by:
                    draft.needs.update(d.id for d in made_by)
                    pending.append(p)
                elif not Path(p).exists():
                    raise self.fail(
                        draft.id,
                        key,
                        f"input {p} does not exist",
                        "create it first, or produce it with a step and refer to it as "
                        "${steps.NAME.out}",
                    )
        return pending


def _text(piece: Any) -> str:
    return _format_value(piece) if isinstance(piece, bool | int | float) else str(piece)


def _map_paths(value: Any, mapping: dict[str, str]) -> Any:
    if isinstance(value, list | tuple):
        return type(value)(_map_paths(v, mapping) for v in value)
    if value is None:
        return None
    return type(value)(mapping[str(value)])


def _toposort(file: Path, steps: list[Step]) -> list[Step]:
    """Kahn's algorithm, taking steps in file order whenever several are ready."""
    by_id = {s.id: s for s in steps}
    order: list[Step] = []
    done: set[str] = set()
    remaining = list(steps)
    while remaining:
        ready = [s for s in remaining if all(n in done for n in s.needs)]
        if not ready:
            raise IclpipeError(
                f"{file}: the steps form a cycle: {_cycle(by_id, remaining)}",
                "remove one of these `needs` or ${steps.NAME.out} references",
            )
        order.extend(ready)
        done.update(s.id for s in ready)
        remaining = [s for s in remaining if s.id not in done]
    return order


def _cycle(by_id: dict[str, Step], remaining: list[Step]) -> str:
    left = {s.id for s in remaining}
    node = remaining[0].id
    path: list[str] = []
    while node not in path:
        path.append(node)
        node = next(n for n in by_id[node].needs if n in left)
    cycle = [*path[path.index(node) :], node]
    names = [by_id[n].name for n in cycle]
    return " -> ".join(names)
