"""Worker processes that die with the process that started them.

The process pools of `iclpipe run --jobs N` and `ingest --jobs N` run work in spawned worker
processes. A parent killed with SIGKILL runs no cleanup, so each worker binds itself to its
parent when it starts: on Linux the kernel sends it SIGKILL when the parent dies
(PR_SET_PDEATHSIG), and on every platform a watchdog thread ends it once its parent is no
longer the one that started it. A worker checks `parent_alive()` before it publishes anything,
so a killed run never publishes a step afterwards.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import multiprocessing
import os
import signal
import sys
import threading
import time
from concurrent.futures import ProcessPoolExecutor

_PR_SET_PDEATHSIG = 1
WATCH_INTERVAL_S = 0.5
"""How often the watchdog thread compares the parent's pid with the original one."""

_parent: int | None = None


def _set_parent_death_signal() -> bool:
    """Ask the kernel for SIGKILL when the parent dies (Linux); False where unsupported."""
    if not sys.platform.startswith("linux"):
        return False
    name = ctypes.util.find_library("c")
    if not name:
        return False
    try:
        libc = ctypes.CDLL(name, use_errno=True)
        return int(libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)) == 0
    except (OSError, AttributeError):
        return False


def _watch(parent: int) -> None:
    while True:
        time.sleep(WATCH_INTERVAL_S)
        if os.getppid() != parent:
            os._exit(1)


def bind_to_parent(parent: int) -> None:
    """Pool initializer: end this worker when the process `parent` ends.

    The parent may have died before this ran (the death signal then never comes), so the
    parent's pid is compared once right after the signal is set.
    """
    global _parent
    _parent = parent
    _set_parent_death_signal()
    if os.getppid() != parent:
        os._exit(1)
    threading.Thread(
        target=_watch, args=(parent,), name="iclpipe-parent-watch", daemon=True
    ).start()


def parent_alive() -> bool:
    """Whether the process that started this worker still runs (always True outside a worker)."""
    return _parent is None or os.getppid() == _parent


def process_pool(jobs: int) -> ProcessPoolExecutor:
    """A pool of `jobs` spawned workers bound to this process.

    Spawned rather than forked: forking a process that has started polars' or torch's thread
    pools can deadlock, and a spawned worker inherits no state of the parent. Workers start in
    the thread that submits work, and Linux sends the death signal when that thread ends: use
    the pool from a thread that outlives it (the main thread, as every caller does).
    """
    return ProcessPoolExecutor(
        max_workers=jobs,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=bind_to_parent,
        initargs=(os.getpid(),),
    )


CPUS_VARIABLE = "ICLPIPE_CPUS"
"""Environment variable that sets the cores iclpipe counts on, where the affinity says more
than a container's CPU quota gives."""


def available_cores() -> int:
    """The CPU cores this process may use: ICLPIPE_CPUS where set, else its affinity where the
    platform has one, else the machine's count."""
    given = os.environ.get(CPUS_VARIABLE, "").strip()
    if given:
        try:
            return max(1, int(given))
        except ValueError:
            from iclpipe.errors import IclpipeError

            raise IclpipeError(
                f"{CPUS_VARIABLE}={given!r} is not a whole number",
                f"set {CPUS_VARIABLE} to the number of cores to use, or unset it",
            ) from None
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return max(1, os.cpu_count() or 1)


def parallel_workers(jobs: int) -> int:
    """How many worker processes `--jobs N` gets: at most N, and at most one fewer than the
    cores available, since the parent's writing takes a core of its own. One means: work in
    this process (which, for ingest, already overlaps reading and writing on two threads)."""
    return max(1, min(jobs, available_cores() - 1))
