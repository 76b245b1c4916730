"""Atomic, guarded replacement of output folders and files.

Every output (a store, a run directory, a ranking, synthetic recordings, a pipeline step's
output) is built in a temporary sibling named ``.NAME.tmp-PID-TOKEN`` and moved into place only
when complete. The leading dot and the ``.tmp-`` infix mean a half-built folder is never
mistaken for a finished one, and the PID lets a later writer remove leftovers of a writer that
was killed.

An existing path is replaced (``--force``) only when it is recognisably an output of the same
kind that iclpipe wrote (`output_kinds`), and never when the output is, contains or lies inside
an input of the same command (`check_inputs`): a mistyped ``--out`` must not delete a user's
recordings, documents or the command's own input. `atomic_dir` and `publish_dir` apply these
rules for every writer.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import dataclasses
import json
import os
import re
import secrets
import shutil
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

from iclpipe.errors import IclpipeError, from_os_error

_RENAME_EXCHANGE = 2
_AT_FDCWD = -100

OUTPUT_MARKER = ".iclpipe-output.json"
"""Marker file of the outputs that have no recognisable file of their own."""
MARKER_FORMAT = "iclpipe.output"
STORE_INFO = "info.json"
LINEAGE_FILE = "lineage.json"
LINEAGE_FORMAT = "iclpipe.lineage"
KINDS: dict[str, str] = {
    "store": "a trajectory store",
    "run": "a run directory",
    "step": "the output of a pipeline step",
    "ranking": "a feature ranking",
    "synthetic": "synthetic recordings",
    "aggregate": "an aggregate table",
    "summary": "a report summary",
    "builtin": "the output of a builtin stage",
}
"""Output kinds and how messages name them."""
MARKED = frozenset({"ranking", "synthetic", "aggregate", "summary", "builtin"})
"""Kinds recognised by OUTPUT_MARKER, which `atomic_dir` writes into them."""
_JSON_LIMIT = 64 << 20
_TEMP_TAIL = re.compile(r"(\d+)-[0-9a-f]+")


def _libc_renameat2() -> ctypes._NamedFuncPointer | None:
    name = ctypes.util.find_library("c")
    if not name:
        return None
    try:
        libc = ctypes.CDLL(name, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return None
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    fn.restype = ctypes.c_int
    return fn


_renameat2 = _libc_renameat2()


def exchange(a: Path, b: Path) -> bool:
    """Atomically swap two existing paths (Linux renameat2 RENAME_EXCHANGE).

    Returns False where the platform or file system does not support it; the caller then falls
    back to two renames.
    """
    if _renameat2 is None:
        return False
    rc = _renameat2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE)
    return rc == 0


def pid_alive(pid: int) -> bool:
    """Whether process `pid` exists (this process counts; one of another user's counts)."""
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    except OSError:
        return False
    return True


def temp_sibling(target: Path, kind: str = "tmp") -> Path:
    return target.parent / f".{target.name}.{kind}-{os.getpid()}-{secrets.token_hex(4)}"


def is_temporary(path: Path) -> bool:
    return path.name.startswith(".") and (".tmp-" in path.name or ".old-" in path.name)


def remove_path(path: Path) -> None:
    """Remove a file, link or folder tree, whichever `path` is; missing is fine."""
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
        return
    with contextlib.suppress(OSError):
        path.unlink(missing_ok=True)


def remove_stale(target: Path) -> None:
    """Remove temporary siblings of `target` (files or folders) left by writers that no longer
    run, so a failed or killed write leaves nothing behind once the output is written again."""
    target = Path(target)
    try:
        entries = list(os.scandir(target.parent))
    except OSError:
        return
    for kind in ("tmp", "old"):
        prefix = f".{target.name}.{kind}-"
        for entry in entries:
            if not entry.name.startswith(prefix):
                continue
            m = _TEMP_TAIL.fullmatch(entry.name[len(prefix) :])
            if m is not None and not pid_alive(int(m.group(1))):
                remove_path(Path(entry.path))


def fsync_dir(path: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


# --- recognising outputs -------------------------------------------------------------------


def _read_json(path: Path) -> Any:
    try:
        if not path.is_file() or path.stat().st_size > _JSON_LIMIT:
            return None
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def _is_lineage(obj: Any) -> bool:
    return isinstance(obj, dict) and obj.get("format") == LINEAGE_FORMAT


def _legacy_kinds(folder: Path) -> set[str]:
    """Kinds of outputs written before marker files, by the files each kind always holds."""
    kinds = set()
    ranking = _read_json(folder / "ranking.json")
    if (
        isinstance(ranking, dict)
        and "method" in ranking
        and isinstance(ranking.get("ranking"), list)
    ):
        kinds.add("ranking")
    synthetic = _read_json(folder / "synthetic.json")
    if isinstance(synthetic, dict) and str(synthetic.get("generator", "")).startswith(
        "iclpipe synth"
    ):
        kinds.add("synthetic")
    table = _read_json(folder / "table.json")
    if isinstance(table, dict) and "tables" in table and (folder / "table.md").is_file():
        kinds.add("aggregate")
    summary = _read_json(folder / "summary.json")
    if isinstance(summary, dict) and "figures" in summary and (folder / "summary.md").is_file():
        kinds.add("summary")
    value = _read_json(folder / "value.json")
    if isinstance(value, dict) and "value" in value and (folder / "metrics.json").is_file():
        kinds.add("builtin")
    return kinds


def output_kinds(path: Path) -> frozenset[str]:
    """The kinds of iclpipe output `path` is recognisably (empty: iclpipe did not write it).

    A store by its info.json of format iclpipe.trajectories, a run directory by its
    lineage.json, a pipeline step's output by the runner's lineage (inside a folder, beside a
    file), the other kinds by OUTPUT_MARKER or, for older outputs, by their own files.
    """
    from iclpipe.store.schema import FORMAT

    path = Path(path)
    if path.is_symlink():
        return frozenset()
    if path.is_file():
        beside = _read_json(path.with_name(path.name + ".lineage.json"))
        return frozenset({"step"}) if _is_lineage(beside) else frozenset()
    if not path.is_dir():
        return frozenset()
    kinds: set[str] = set()
    marker = _read_json(path / OUTPUT_MARKER)
    if (
        isinstance(marker, dict)
        and marker.get("format") == MARKER_FORMAT
        and marker.get("kind") in KINDS
    ):
        kinds.add(str(marker["kind"]))
    info = _read_json(path / STORE_INFO)
    if isinstance(info, dict) and info.get("format") == FORMAT:
        kinds.add("store")
    lineage = _read_json(path / LINEAGE_FILE)
    if isinstance(lineage, dict):
        kinds.add("run")
        if _is_lineage(lineage):
            kinds.add("step")
    kinds.update(_legacy_kinds(path))
    return frozenset(kinds)


def is_empty_dir(path: Path) -> bool:
    """Whether `path` is a folder (not a link to one) with nothing in it."""
    try:
        if not path.is_dir() or path.is_symlink():
            return False
        with os.scandir(path) as entries:
            return not any(entries)
    except OSError:
        return False


def check_export_target(
    target: Path,
    force: bool,
    is_export: Callable[[Path], bool],
    kind: str,
    *,
    name: str | None = None,
    other: str = "another output path",
) -> None:
    """Refuse to replace an existing `target` unless `force` is given and it is `kind` (e.g.
    "an MCAP file") that iclpipe exported (`is_export`): the one rule of every export
    command. `name` words the target in the first message; `other` says what else to choose."""
    if not (target.exists() or target.is_symlink()):
        return
    if not force:
        raise IclpipeError(
            f"{name or target} already exists",
            f"pass --force to replace it, or choose {other}",
        )
    if target.is_symlink() or not is_export(target):
        raise IclpipeError(
            f"{target} holds {describe(target)}; --force replaces only {kind} "
            "exported by iclpipe, so nothing was changed",
            f"move or delete it yourself if it may go, or choose {other}",
        )


def describe(path: Path) -> str:
    """What `path` holds, in words, for messages that refuse to touch it."""
    path = Path(path)
    if path.is_symlink():
        try:
            return f"a symbolic link to {os.readlink(path)}"
        except OSError:
            return "a symbolic link"
    kinds = output_kinds(path)
    if kinds:
        # The most specific kind: a step's output or a run directory is also something else.
        for k in KINDS:
            if k in kinds and k not in ("run", "step"):
                return KINDS[k]
        return KINDS["run"] if "run" in kinds else KINDS["step"]
    if path.is_file():
        return f"a file of {path.stat().st_size:,} bytes that iclpipe did not write"
    if path.is_dir():
        try:
            names = sorted(os.listdir(path))
        except OSError as e:
            return f"a folder that cannot be listed ({e.strerror})"
        if not names:
            return "an empty folder"
        shown = ", ".join(names[:3]) + (", ..." if len(names) > 3 else "")
        entries = "entry" if len(names) == 1 else "entries"
        return f"a folder of {len(names)} {entries} ({shown}) that iclpipe did not write"
    return "something that is neither a file nor a folder"


def _real(path: str | Path) -> Path:
    return Path(os.path.realpath(Path(path).expanduser()))


def check_inputs(target: str | Path, inputs: Iterable[str | Path | None]) -> None:
    """Refuse an output that is, contains or lies inside one of the command's `inputs`.

    Paths are compared after resolving links, so a link to the input is the input.
    """
    real = _real(target)
    for given in inputs:
        if given is None or str(given) == "":
            continue
        path = _real(given)
        if real == path:
            relation = "is"
        elif path.is_relative_to(real):
            relation = "contains"
        elif real.is_relative_to(path):
            relation = "lies inside"
        else:
            continue
        raise IclpipeError(
            f"the output {target} {relation} the input {given} of the same command; writing it "
            "would change or delete that input",
            "choose an output path outside every input of the command",
        )


def _wanted(kind: str | None, new: Path | None) -> str:
    if kind == "step":
        return "an earlier output of iclpipe"
    if kind is not None:
        return f"{KINDS[kind]} written by iclpipe"
    if new is None:
        return "an output written by iclpipe"
    names = sorted(KINDS[k] for k in output_kinds(new) if k not in ("run", "step"))
    return f"{names[0]} written by iclpipe" if names else "an output of the same kind"


def check_target(
    target: str | Path,
    *,
    replace: bool,
    kind: str | None = None,
    inputs: Iterable[str | Path | None] = (),
    new: Path | None = None,
) -> None:
    """Refuse to write `target` where doing so could destroy something iclpipe did not write.

    The output must not overlap an input (`check_inputs`). An existing `target` needs `replace`
    and must be an empty folder or recognisably an output of `kind` (`output_kinds`); kind
    "step" (a pipeline step's declared output) accepts any iclpipe output, and no `kind` takes
    the kind of the finished folder `new` (any iclpipe output while `new` is not yet written).
    Links are never replaced. The message names the path and what it holds; nothing is touched.
    """
    if kind is not None and kind not in KINDS:
        raise ValueError(f"unknown output kind {kind!r}")
    target = Path(target).absolute()
    check_inputs(target, inputs)
    if not (target.exists() or target.is_symlink()):
        return
    if not replace:
        raise IclpipeError(
            f"{target} already exists",
            "pass --force to replace it, or choose another output path",
        )
    if not target.is_symlink() and is_empty_dir(target):
        return
    have = output_kinds(target)
    if kind == "step":
        ok = bool(have)
    elif kind is not None:
        ok = kind in have
    elif new is not None:
        ok = bool(have & output_kinds(new))
    else:
        ok = bool(have)
    if not ok:
        who = "a pipeline step" if kind == "step" else "--force"
        raise IclpipeError(
            f"{target} holds {describe(target)}; {who} replaces only {_wanted(kind, new)}, "
            "so nothing was changed",
            "move or delete it yourself if it may go, or choose another output path",
        )


def input_paths(params: Any) -> list[str]:
    """The paths in a params dataclass's fields marked `field(metadata={"input": True})`."""
    paths: list[str] = []
    for f in dataclasses.fields(params):
        if not f.metadata.get("input"):
            continue
        value = getattr(params, f.name)
        if value is None:
            continue
        values = value if isinstance(value, list | tuple) else [value]
        paths.extend(str(v) for v in values if v is not None)
    return paths


# --- writing ---------------------------------------------------------------------------------


def publish_dir(
    tmp: Path,
    target: Path,
    *,
    replace: bool,
    kind: str | None = None,
    inputs: Iterable[str | Path | None] = (),
) -> None:
    """Move the finished `tmp` (a folder, or a file) to `target`, under `check_target`'s rules.

    An existing `target` is swapped out atomically where the OS allows it, so a reader sees
    either the old complete output or the new one; the old one is then deleted.
    """
    target = Path(target)
    check_target(target, replace=replace, kind=kind, inputs=inputs, new=tmp)
    if target.exists() or target.is_symlink():
        if exchange(tmp, target):
            fsync_dir(target.parent)
            remove_path(tmp)
            return
        old = temp_sibling(target, "old")
        os.rename(target, old)
        os.rename(tmp, target)
        fsync_dir(target.parent)
        remove_path(old)
        return
    os.rename(tmp, target)
    fsync_dir(target.parent)


def write_marker(folder: Path, kind: str) -> None:
    """Mark `folder` as an output of `kind` (one of MARKED) for a later `--force`."""
    text = json.dumps({"format": MARKER_FORMAT, "kind": kind}, sort_keys=True) + "\n"
    (folder / OUTPUT_MARKER).write_text(text, encoding="utf-8")


@contextlib.contextmanager
def atomic_dir(
    target: str | Path,
    *,
    replace: bool = False,
    kind: str | None = None,
    inputs: Iterable[str | Path | None] = (),
) -> Iterator[Path]:
    """Yield a temporary folder that becomes `target` when the block finishes without error.

    `kind` names the output (KINDS) and `inputs` the command's input paths; both are checked
    (`check_target`) before the block runs and again before the folder is published. Kinds in
    MARKED get their marker file. On any exception (or a kill) the temporary folder is removed
    (or left for `remove_stale`), and an existing `target` is untouched.
    """
    target = Path(target).absolute()
    inputs = tuple(inputs)
    check_target(target, replace=replace, kind=kind, inputs=inputs)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        remove_stale(target)
        tmp = temp_sibling(target)
        tmp.mkdir()
    except OSError as e:
        raise from_os_error(e, target) from None
    try:
        yield tmp
        if kind is not None and kind in MARKED:
            write_marker(tmp, kind)
        publish_dir(tmp, target, replace=replace, kind=kind, inputs=inputs)
    except BaseException:
        remove_path(tmp)
        raise


def write_text_atomic(path: str | Path, text: str) -> None:
    """Write a small text file so that readers see the old or the new content, never a mix."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_stale(path)
    tmp = temp_sibling(path)
    try:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        remove_path(tmp)
        raise
