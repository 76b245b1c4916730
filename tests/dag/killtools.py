"""kill -9 of `iclpipe` commands at chosen points, and what survives the parent.

`run_and_kill` starts a command in a session of its own, watches its descendants (the worker
processes) until the moment it sends SIGKILL to the command, then measures how long each
descendant outlives it. Whatever still runs after the limit is killed, so a failing test
leaves no processes behind.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import polars as pl
import psutil

CLI = [sys.executable, "-c", "from iclpipe.cli.app import main; main()"]


@dataclass(frozen=True)
class Kill:
    completed: bool
    """The command finished before the kill (nothing was killed)."""
    descendants: int
    """Processes the command had started by the time of the kill."""
    outlived_s: float
    """Longest time a descendant ran on after the command was killed."""
    survivors: tuple[int, ...]
    """Descendants still running at the limit (killed by this helper then)."""
    stderr: str


def _running(p: psutil.Process) -> bool:
    try:
        return p.is_running() and p.status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


def run_and_kill(
    args: list[str],
    cwd: Path,
    delay: float,
    trigger: Callable[[psutil.Process], bool] | None = None,
    limit: float = 10.0,
    trigger_timeout: float = 120.0,
) -> Kill:
    """Run `iclpipe ARGS`, SIGKILL it `delay` s after `trigger(process)` holds (or after start)."""
    proc = subprocess.Popen(
        [*CLI, *args],
        cwd=cwd,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    parent = psutil.Process(proc.pid)
    seen: dict[int, psutil.Process] = {}

    def watch() -> None:
        try:
            for child in parent.children(recursive=True):
                seen.setdefault(child.pid, child)
        except psutil.NoSuchProcess:
            pass

    start = time.monotonic()
    deadline = None if trigger is not None else start + delay
    while proc.poll() is None:
        watch()
        now = time.monotonic()
        if (
            deadline is None
            and trigger is not None
            and (trigger(parent) or now - start > trigger_timeout)
        ):
            deadline = now + delay
        if deadline is not None and now >= deadline:
            break
        time.sleep(0.02)
    if proc.poll() is not None:
        _, err = proc.communicate()
        return Kill(True, len(seen), 0.0, (), err)
    watch()
    os.kill(proc.pid, signal.SIGKILL)
    killed = time.monotonic()
    _, err = proc.communicate()
    alive = {pid: p for pid, p in seen.items() if _running(p)}
    outlived = 0.0
    while alive and time.monotonic() - killed < limit:
        for pid, p in list(alive.items()):
            if not _running(p):
                outlived = max(outlived, time.monotonic() - killed)
                del alive[pid]
        time.sleep(0.02)
    for p in alive.values():
        with contextlib.suppress(psutil.NoSuchProcess):
            p.kill()
    return Kill(False, len(seen), outlived, tuple(alive), err)


def has_children(n: int) -> Callable[[psutil.Process], bool]:
    """A trigger: the command has started at least `n` processes."""

    def check(p: psutil.Process) -> bool:
        try:
            return len(p.children(recursive=True)) >= n
        except psutil.NoSuchProcess:
            return False

    return check


def tree(root: Path) -> dict[str, str]:
    """Relative path -> sha256 of every file under `root` ("dir" for folders): two equal trees
    mean nothing was changed, removed or left behind."""
    out: dict[str, str] = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for name in dirnames + filenames:
            p = Path(dirpath) / name
            rel = p.relative_to(root).as_posix()
            out[rel] = "dir" if p.is_dir() else hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def temporaries(folder: Path) -> list[str]:
    """Names of the temporary siblings (``.NAME.tmp-...``, ``.NAME.old-...``) in `folder`."""
    return sorted(
        p.name
        for p in folder.iterdir()
        if p.name.startswith(".") and (".tmp-" in p.name or ".old-" in p.name)
    )


def gridworld_expert(path: Path, episodes: int = 20) -> Path:
    """GridworldA expert trajectories from the exact LP solution, as a store."""
    from iclpipe.envs.registry import get_spec, make_batched
    from iclpipe.rl.buffers import collect_episodes
    from iclpipe.rl.lp import cmdp_for_env, solve_lp
    from iclpipe.store import Feature, write_store

    env_id = "iclpipe/GridworldA-v0"
    spec = get_spec(env_id)
    sol = solve_lp(cmdp_for_env(env_id), spec.beta)
    venv = make_batched(env_id, episodes, seed=3, autoreset_mode="Disabled")
    batch = collect_episodes(
        venv, sol.act_fn(np.random.default_rng(3)), episodes, spec.horizon, seed=3
    )
    venv.close()
    rows = []
    for e in range(episodes):
        n = int(batch.lengths[e])
        obs = batch.obs[e, :n].reshape(n, -1)
        rows.append(
            pl.DataFrame(
                {
                    "episode": np.full(n, e, dtype=np.int64),
                    "step": np.arange(n, dtype=np.int64),
                    "t": np.arange(n, dtype=np.float64),
                    "row": obs[:, 0].astype(np.int64),
                    "col": obs[:, 1].astype(np.int64),
                    "action": batch.actions[e, :n].reshape(n).astype(np.int64),
                    "terminated": np.arange(n) == n - 1,
                    "truncated": np.zeros(n, dtype=bool),
                }
            )
        )
    features = [
        Feature("row", "state", "int64", "cell", "grid row"),
        Feature("col", "state", "int64", "cell", "grid column"),
        Feature("action", "action", "int64", "index", "move index"),
    ]
    provenance = {"source_kind": "rollouts", "inputs": [], "parameters": {"env": env_id}}
    write_store(path, pl.concat(rows), features=features, provenance=provenance)
    return path
