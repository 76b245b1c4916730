"""Running one step: the unit of work an executor ships to a process or a Ray worker.

The stage writes into a staging folder next to the step's output; only when it returned and
its lineage is written is the result moved into place (an atomic rename, or an atomic swap
with the previous output). A step killed half-way leaves a ``.NAME.tmp-PID-...`` folder that
no reader takes for an output and that the next run removes. The previous output is replaced
only when it is an output iclpipe wrote (`iclpipe.store.atomic.check_target`), and a worker
whose run was killed publishes nothing (`iclpipe.workers.parent_alive`).
"""

from __future__ import annotations

import json
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from iclpipe.dag import params as P
from iclpipe.dag.cache import LINEAGE, LINEAGE_FORMAT, summarize_result
from iclpipe.dag.stages import StageEntry, load_entry
from iclpipe.errors import IclpipeError, from_os_error
from iclpipe.provenance import code_version, host_info, utc_now
from iclpipe.store.atomic import (
    check_target,
    publish_dir,
    remove_path,
    remove_stale,
    temp_sibling,
    write_text_atomic,
)
from iclpipe.workers import parent_alive


@dataclass(frozen=True)
class StepTask:
    """Everything a worker needs to run a step; plain data, so it crosses process bounds."""

    pipeline: str
    step: str
    uses: str
    target: str
    """The stage's ``module:function`` (resolved in the driver)."""
    params: dict[str, Any]
    matrix: dict[str, Any]
    out: str
    key: str
    key_parts: dict[str, Any]
    inputs: dict[str, list[dict[str, str]]]
    """Input param -> [{"path", "sha256"}] as hashed when the key was made."""
    executor: str
    cpus: int
    """CPU cores the step was given (Ray's num_cpus; slots of the local pool)."""
    log: str
    """Where a traceback goes if the stage fails with an unexpected exception."""


@dataclass(frozen=True)
class Outcome:
    """What came back from a worker: the lineage on success, or the error's two parts."""

    step: str
    ok: bool
    lineage: dict[str, Any] | None = None
    what: str = ""
    fix: str = ""


def execute(task: StepTask) -> Outcome:
    """Run the stage of `task`; never raises for a stage failure (it is in the Outcome)."""
    try:
        return Outcome(task.step, True, lineage=_execute(task))
    except IclpipeError as e:
        return Outcome(task.step, False, what=e.what, fix=e.fix)
    except OSError as e:
        if e.filename is None:
            return _crashed(task, e)
        mapped = from_os_error(e)
        return Outcome(task.step, False, what=mapped.what, fix=mapped.fix)
    except Exception as e:
        return _crashed(task, e)


def _crashed(task: StepTask, e: Exception) -> Outcome:
    """An unexpected exception (called while it is handled): its traceback goes to the log."""
    log = Path(task.log)
    try:
        log.parent.mkdir(parents=True, exist_ok=True)
        log.write_text(traceback.format_exc(), encoding="utf-8")
        where = f"the traceback is in {log}"
    except OSError:
        where = "rerun with --jobs 1 --debug for the traceback"
    return Outcome(
        task.step,
        False,
        what=f"{type(e).__name__}: {e}",
        fix=f"{where}; fix the cause and run again (finished steps stay cached)",
    )


def _execute(task: StepTask) -> dict[str, Any]:
    stage = load_entry(task.uses, StageEntry(task.target))
    try:
        params = P.build(stage.params_type, stage.hints, task.params)
    except (ValueError, TypeError) as e:
        raise IclpipeError(
            f"step {task.step!r}: params refused by stage {task.uses!r}: {e}",
            "fix the values under the step's `with` table",
        ) from None
    out = Path(task.out)
    inputs = [entry["path"] for entries in task.inputs.values() for entry in entries]
    # Refused before the stage runs, so a step never works for hours to be refused at the end.
    check_target(out, replace=True, kind="step", inputs=inputs)
    out.parent.mkdir(parents=True, exist_ok=True)
    remove_stale(out)
    staging = temp_sibling(out)
    staging.mkdir()
    try:
        # The stage sees a fresh path inside the staging folder, so its own atomic writes
        # (temporary siblings) also land inside it and vanish with it.
        target = staging / out.name
        started, t0 = utc_now(), time.perf_counter()
        result = stage.fn(params, target, force=False)
        if not target.exists():
            raise IclpipeError(
                f"step {task.step!r}: stage {task.uses!r} returned without writing its output",
                "the stage must write a file or folder at the `out` path it is given",
            )
        lineage = {
            "format": LINEAGE_FORMAT,
            "format_version": 1,
            "pipeline": task.pipeline,
            "step": task.step,
            "stage": task.uses,
            "matrix": task.matrix,
            "key": task.key,
            "key_parts": task.key_parts,
            "code_version": task.key_parts["code_version"],
            "iclpipe_version": code_version(),
            "params": task.params,
            "inputs": task.inputs,
            "started": started,
            "finished": utc_now(),
            "duration_s": round(time.perf_counter() - t0, 3),
            "host": host_info(),
            "executor": task.executor,
            "cpus": task.cpus,
            "result": summarize_result(result),
        }
        if not parent_alive():
            raise IclpipeError(
                f"step {task.step!r}: the run that started it has ended; its output is not "
                "published",
                "run the pipeline again",
            )
        _publish(target, out, lineage, inputs)
        return lineage
    finally:
        remove_path(staging)


def _publish(target: Path, out: Path, lineage: dict[str, Any], inputs: list[str]) -> None:
    """Move the stage's finished `target` to `out` with its lineage.

    A folder carries its lineage inside, so it appears with the output in one rename. A file's
    lineage lies beside it: an unfinished placeholder first, then the file, then the lineage,
    so a kill in between leaves an output that is rerun (and still recognised as the step's),
    never new content under an old lineage.
    """
    text = json.dumps(lineage, indent=2, sort_keys=True) + "\n"
    beside = out.with_name(out.name + ".lineage.json")
    check_target(out, replace=True, kind="step", inputs=inputs)
    if target.is_dir():
        (target / LINEAGE).write_text(text, encoding="utf-8")
        publish_dir(target, out, replace=True, kind="step", inputs=inputs)
        remove_path(beside)
        return
    placeholder = {"format": LINEAGE_FORMAT, "step": lineage["step"], "complete": False}
    write_text_atomic(beside, json.dumps(placeholder, indent=2) + "\n")
    publish_dir(target, out, replace=True, kind="step", inputs=inputs)
    write_text_atomic(beside, text)
