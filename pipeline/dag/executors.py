"""Where steps run: in this process, in a local process pool, or as Ray tasks.

Every executor runs the same function (`iclpipe.dag.task.execute`) on the same plain-data
task, so a pipeline gives the same outputs whichever runs it. Each returns a
`concurrent.futures.Future` of an `Outcome`; the runner waits on those and decides what runs
next, so scheduling (and caching) never depends on the executor.
"""

from __future__ import annotations

import os
from concurrent.futures import Future
from typing import Any, Protocol

from iclpipe.dag.task import Outcome, StepTask, execute
from iclpipe.errors import IclpipeError
from iclpipe.workers import process_pool

EXECUTORS = ("local", "ray")


class Executor(Protocol):
    name: str
    slots: int
    """CPU cores the runner may keep busy at once; a step takes min(cpus, slots) of them."""

    def submit(self, task: StepTask, cpus: int) -> Future[Outcome]: ...

    def close(self) -> None: ...


class InlineExecutor:
    """`--jobs 1`: run each step in this process (no pickling, plain tracebacks with --debug)."""

    name = "local"
    slots = 1

    def submit(self, task: StepTask, cpus: int) -> Future[Outcome]:
        future: Future[Outcome] = Future()
        future.set_result(execute(task))
        return future

    def close(self) -> None:
        return None


class PoolExecutor:
    """`--jobs N`: a pool of N worker processes (spawned, so no state leaks from the parent).

    The workers die with this process (`iclpipe.workers`): a killed run leaves none behind,
    and none publishes a step after the run was killed.
    """

    name = "local"

    def __init__(self, jobs: int) -> None:
        self.slots = jobs
        self._pool = process_pool(jobs)

    def submit(self, task: StepTask, cpus: int) -> Future[Outcome]:
        return self._pool.submit(execute, task)

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


class RayExecutor:
    """Ray tasks with `num_cpus` = the step's cpus.

    Connects to the cluster in RAY_ADDRESS, joins a Ray already initialised in this process
    (tests), or starts a local Ray with `jobs` CPUs. Workers must see the same file system as
    the driver (a shared folder on a cluster): outputs are written where the pipeline says.
    """

    name = "ray"

    def __init__(self, jobs: int | None) -> None:
        try:
            import ray
        except ImportError as e:
            raise IclpipeError(
                "--executor ray needs the ray package, which is not installed",
                "pip install 'iclpipe[ray]', or use --executor local",
            ) from e
        self._ray: Any = ray
        self._owned = False
        if not ray.is_initialized():
            address = os.environ.get("RAY_ADDRESS")
            try:
                if address:
                    ray.init(address=address)
                else:
                    ray.init(num_cpus=jobs, include_dashboard=False)
            except Exception as e:
                raise IclpipeError(
                    f"cannot start or reach Ray ({type(e).__name__}: {e})",
                    "check RAY_ADDRESS (unset it to start a local Ray), or use --executor local",
                ) from e
            self._owned = True
        self.capacity = int(ray.cluster_resources().get("CPU", 1))
        self.slots = min(jobs, self.capacity) if jobs else self.capacity
        self._remote = ray.remote(execute)

    def submit(self, task: StepTask, cpus: int) -> Future[Outcome]:
        if cpus > self.capacity:
            raise IclpipeError(
                f"step {task.step!r} needs {cpus} CPUs but the Ray cluster has {self.capacity}",
                "lower the step's `cpus`, or add nodes to the cluster",
            )
        ref = self._remote.options(num_cpus=cpus, max_retries=0).remote(task)
        future: Future[Outcome] = ref.future()
        return future

    def close(self) -> None:
        if self._owned:
            self._ray.shutdown()


def make_executor(kind: str, jobs: int | None) -> Executor:
    if kind not in EXECUTORS:
        raise IclpipeError(f"unknown executor {kind!r}", f"use one of: {', '.join(EXECUTORS)}")
    if jobs is not None and jobs < 1:
        raise IclpipeError(f"--jobs must be at least 1, got {jobs}", "pass --jobs 1 or more")
    if kind == "ray":
        return RayExecutor(jobs)
    if not jobs or jobs == 1:
        return InlineExecutor()
    return PoolExecutor(jobs)
