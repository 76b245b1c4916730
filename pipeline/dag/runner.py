"""Run a pipeline: topological order, skip finished steps, resume after a kill, one run at a time.

Keys are made in this process just before a step is dispatched (its inputs exist by then), so
any executor only ever runs steps whose inputs are finished, published outputs. A failed step
blocks only the steps below it; independent branches of a sweep go on, and the run ends with
an error naming every failed step.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, wait
from dataclasses import asdict, dataclass, field
from typing import Any, Literal

from iclpipe import progress
from iclpipe.dag import params as P
from iclpipe.dag.cache import (
    KeyParts,
    is_finished,
    key_parts,
    read_lineage,
    stale_reasons,
)
from iclpipe.dag.executors import make_executor
from iclpipe.dag.spec import Pipeline, Step, dir_name
from iclpipe.dag.stages import REGISTRY
from iclpipe.dag.task import Outcome, StepTask
from iclpipe.errors import IclpipeError
from iclpipe.provenance import host_info, utc_now

State = Literal["cached", "stale", "missing"]


@dataclass(frozen=True)
class StepStatus:
    step: str
    state: State
    reasons: tuple[str, ...]
    out: str


def status(pipeline: Pipeline, force: Iterable[str] = ()) -> list[StepStatus]:
    """Each step: cached, stale (and why) or missing, without running or locking anything."""
    forced = forced_ids(pipeline, force)
    result: dict[str, StepStatus] = {}
    for step in pipeline.steps:
        lineage = read_lineage(step.out)
        upstream = [n for n in step.needs if result[n].state != "cached"]
        state: State
        if upstream:
            reasons = [f"upstream {n} is {result[n].state} and will run first" for n in upstream]
            state = "stale" if lineage is not None else "missing"
        elif lineage is None:
            state = "missing"
            reasons = [
                "output exists without lineage (an unfinished run)"
                if step.out.exists()
                else "not run yet"
            ]
        else:
            try:
                parts = key_parts(step, pipeline.project)
            except IclpipeError as e:
                result[step.id] = StepStatus(step.id, "missing", (e.what,), str(step.out))
                continue
            if lineage.get("key") != parts.key:
                state, reasons = "stale", stale_reasons(lineage, parts)
            elif step.id in forced:
                state, reasons = "stale", ["forced with --force"]
            else:
                state, reasons = "cached", []
        result[step.id] = StepStatus(step.id, state, tuple(reasons), str(step.out))
    return list(result.values())


def forced_ids(pipeline: Pipeline, force: Iterable[str]) -> set[str]:
    return {s.id for pattern in force for s in pipeline.select(pattern)}


@dataclass
class RunReport:
    pipeline: str
    executor: str
    ran: list[str] = field(default_factory=list)
    cached: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)
    blocked: list[str] = field(default_factory=list)
    outputs: dict[str, str] = field(default_factory=dict)
    """Step id -> output path of the steps nothing else depends on."""

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


Event = Callable[[str, Step, dict[str, Any]], None]
"""on_event(kind, step, info) with kind in cached|start|done|failed|blocked."""


def _quiet(kind: str, step: Step, info: dict[str, Any]) -> None:
    return None


def lock_holder(pipeline: Pipeline) -> dict[str, Any] | None:
    """Who runs `pipeline` now ({"pid", "host", "started"}), or None when nobody does."""
    path = pipeline.lock_file
    if not path.exists():
        return None
    with open(path, "a+", encoding="utf-8") as f:
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            try:
                holder = json.loads(f.read() or "{}")
            except ValueError:
                holder = {}
            return holder if isinstance(holder, dict) else {}
        fcntl.flock(f.fileno(), fcntl.LOCK_UN)
    return None


@contextlib.contextmanager
def pipeline_lock(pipeline: Pipeline) -> Iterator[None]:
    """An exclusive lock per pipeline (flock: released by the OS when the holder dies)."""
    path = pipeline.lock_file
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a+", encoding="utf-8") as f:
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = lock_holder(pipeline) or {}
            who = (
                f"pid {holder.get('pid', '?')} on {holder.get('host', '?')}, started "
                f"{holder.get('started', '?')}"
            )
            raise IclpipeError(
                f"pipeline {pipeline.name!r} is already running ({who}; lock {path})",
                "wait for that run to finish (`iclpipe status` shows its progress), or stop it "
                "and run again: finished steps stay cached",
            ) from None
        f.seek(0)
        f.truncate()
        info = host_info()
        f.write(json.dumps({"pid": os.getpid(), "host": info["host"], "started": utc_now()}))
        f.flush()
        try:
            yield
        finally:
            f.seek(0)
            f.truncate()
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)


_ENDS = ("cached", "done", "failed", "blocked")
"""The events that end a step (one progress unit each)."""


def run(
    pipeline: Pipeline,
    *,
    executor: str = "local",
    jobs: int | None = None,
    force: Iterable[str] = (),
    on_event: Event = _quiet,
) -> RunReport:
    """Run every step that is not finished; raise `IclpipeError` if any step failed."""
    forced = forced_ids(pipeline, force)
    with (
        pipeline_lock(pipeline),
        progress.task(f"pipeline {pipeline.name}", len(pipeline.steps), "steps") as bar,
    ):

        def counted(kind: str, step: Step, info: dict[str, Any]) -> None:
            if kind in _ENDS:
                bar.advance(info=f"{step.id} {kind}")
            on_event(kind, step, info)

        ex = make_executor(executor, jobs)
        try:
            report = _schedule(pipeline, ex, forced, counted)
        finally:
            ex.close()
    if report.failed:
        lines = "; ".join(f"{k}: {v}" for k, v in report.failed.items())
        blocked = (
            f" ({len(report.blocked)} step(s) below them did not run)" if report.blocked else ""
        )
        raise IclpipeError(
            f"{len(report.failed)} step(s) of pipeline {pipeline.name!r} failed{blocked}: {lines}",
            "fix the cause and run again: finished steps stay cached",
        )
    return report


def _schedule(pipeline: Pipeline, ex: Any, forced: set[str], on_event: Event) -> RunReport:
    report = RunReport(pipeline.name, ex.name)
    state: dict[str, str] = {s.id: "pending" for s in pipeline.steps}
    running: dict[Future[Outcome], tuple[Step, int]] = {}
    free = ex.slots
    while True:
        for step in pipeline.steps:
            if state[step.id] != "pending":
                continue
            needs = [state[n] for n in step.needs]
            if any(s in ("failed", "blocked") for s in needs):
                state[step.id] = "blocked"
                report.blocked.append(step.id)
                on_event("blocked", step, {})
                continue
            if not all(s in ("cached", "done") for s in needs):
                continue
            # A step wider than the pool takes all of it (locally) rather than never running.
            need = min(step.cpus, ex.slots)
            if need > free:
                continue
            try:
                parts = key_parts(step, pipeline.project)
            except IclpipeError as e:
                state[step.id] = "failed"
                report.failed[step.id] = e.what
                on_event("failed", step, {"what": e.what, "fix": e.fix})
                continue
            if step.id not in forced and is_finished(step.out, parts.key):
                state[step.id] = "cached"
                report.cached.append(step.id)
                on_event("cached", step, {})
                continue
            task = _task(pipeline, step, parts, ex.name)
            on_event("start", step, {"cpus": step.cpus})
            try:
                future = ex.submit(task, step.cpus)
            except IclpipeError as e:
                state[step.id] = "failed"
                report.failed[step.id] = e.what
                on_event("failed", step, {"what": e.what, "fix": e.fix})
                continue
            running[future] = (step, need)
            state[step.id] = "running"
            free -= need
        if not running:
            break
        done, _ = wait(list(running), return_when=FIRST_COMPLETED)
        for future in done:
            step, need = running.pop(future)
            free += need
            outcome = _outcome(step, future)
            if outcome.ok:
                state[step.id] = "done"
                report.ran.append(step.id)
                on_event("done", step, {"duration_s": (outcome.lineage or {}).get("duration_s")})
            else:
                state[step.id] = "failed"
                report.failed[step.id] = outcome.what
                on_event("failed", step, {"what": outcome.what, "fix": outcome.fix})
    needed = {n for s in pipeline.steps for n in s.needs}
    report.outputs = {s.id: str(s.out) for s in pipeline.steps if s.id not in needed}
    return report


def _outcome(step: Step, future: Future[Outcome]) -> Outcome:
    try:
        return future.result()
    except Exception as e:
        # The worker itself died (killed, out of memory, Ray node lost), not the stage.
        return Outcome(
            step.id,
            False,
            what=f"the worker running it died ({type(e).__name__}: {e})",
            fix="run again: finished steps stay cached",
        )


def _task(pipeline: Pipeline, step: Step, parts: KeyParts, executor: str) -> StepTask:
    inputs = {
        name: [
            {"path": p, "sha256": h}
            for p, h in zip(P.path_values(step.params[name]), parts.inputs[name], strict=True)
        ]
        for name in step.inputs
    }
    return StepTask(
        pipeline=pipeline.name,
        step=step.id,
        uses=step.uses,
        target=REGISTRY[step.uses].target,
        params=step.params,
        matrix=step.matrix,
        out=str(step.out),
        key=parts.key,
        key_parts=asdict(parts),
        inputs=inputs,
        executor=executor,
        cpus=step.cpus,
        log=str(pipeline.state_dir / "logs" / pipeline.name / f"{dir_name(step.id)}.log"),
    )
