"""kill -9 at random points of `ingest --jobs 2`, `learn` and `run --jobs 2`.

After every kill the output is absent (when there was none) or the previous complete output,
or the new complete one when the command got to publish it; no worker process outlives the
killed command by more than 5 seconds, and no step is published after the kill. The next
complete run removes whatever temporary files the killed ones left. The default tier kills
each command a few times at its most delicate point (workers running); the slow tier
(`pytest -m slow`) kills each one 20 times at uniformly random moments of a whole run.
"""

from __future__ import annotations

import json
import random
import shutil
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import psutil
import pytest
from killtools import Kill, gridworld_expert, has_children, run_and_kill, temporaries

from iclpipe.dag import runner
from iclpipe.dag.spec import load
from iclpipe.demos.synthetic_highd import HighDSynthParams, synth_highd
from iclpipe.ingest.highd import HighDIngestParams, ingest_highd
from iclpipe.store import Store

OUTLIVE_LIMIT_S = 5.0
TINY = ["--iterations", "1", "--rl-epochs", "2", "--adjust-steps", "2"]


def _bytes(path: Path) -> bytes | None:
    try:
        return path.read_bytes()
    except OSError:
        return None


def _single(out: Path, before: Any, now: Any, complete: bool) -> str:
    """absent / previous / new for one output; "broken" for anything else."""
    if not out.exists():
        return "absent" if before is None else "broken"
    if before is not None and now == before:
        return "previous"
    return "new" if complete else "broken"


@dataclass
class Case:
    """One command under test: how to run it, and what its output looks like on disk."""

    root: Path
    name: str
    trigger: Any = None
    fast_delays: tuple[float, float] = (0.0, 1.0)
    tally: Counter[str] = field(default_factory=Counter)
    longest_s: float = 0.0
    most_processes: int = 0

    def args(self, i: int) -> list[str]:
        raise NotImplementedError

    def snapshot(self) -> Any:
        raise NotImplementedError

    def classify(self, before: Any, i: int) -> str:
        raise NotImplementedError

    def outputs(self) -> list[Path]:
        raise NotImplementedError

    def parents(self) -> list[Path]:
        return sorted({out.parent for out in self.outputs()})

    def clear(self) -> None:
        """Remove the outputs, so the next kill must leave none (or the new ones)."""
        for out in self.outputs():
            shutil.rmtree(out, ignore_errors=True)

    def check_after_kill(self) -> None:
        return None


class Ingest(Case):
    def __init__(self, root: Path) -> None:
        super().__init__(root, "ingest --jobs 2", trigger=has_children(3), fast_delays=(0.0, 1.5))
        self.data = root / "data"
        synth_highd(HighDSynthParams(recordings=4, vehicles=60, seed=8), self.data)
        self.out = root / "out" / "store"
        ingest_highd(HighDIngestParams(str(self.data), recordings=(1,)), self.out)
        self.all_episodes = ingest_highd(HighDIngestParams(str(self.data)), root / "full").episodes

    def args(self, i: int) -> list[str]:
        return ["ingest", "highd", str(self.data), "--out", str(self.out), "--force", "--jobs", "2"]

    def snapshot(self) -> Any:
        return _bytes(self.out / "info.json")

    def classify(self, before: Any, i: int) -> str:
        now = self.snapshot()
        complete = False
        if self.out.exists() and now != before:
            store = Store(self.out)
            complete = (
                store.info.episodes == self.all_episodes
                and store.steps().height == store.info.steps
            )
        return _single(self.out, before, now, complete)

    def outputs(self) -> list[Path]:
        return [self.out]


class Learn(Case):
    FILES = (
        "params.json",
        "metrics.json",
        "history.json",
        "constraint.safetensors",
        "policy.safetensors",
        "lineage.json",
    )

    def __init__(self, root: Path) -> None:
        super().__init__(root, "learn", fast_delays=(1.0, 6.0))
        self.expert = gridworld_expert(root / "expert")
        self.out = root / "out" / "run"
        self.out.mkdir(parents=True)
        (self.out / "lineage.json").write_text(json.dumps({"stage": "learn", "seed": 0}) + "\n")
        (self.out / "metrics.json").write_text('{"cmse": 0.5}\n')

    def args(self, i: int) -> list[str]:
        out = str(self.out)
        return [
            "learn",
            "--expert",
            str(self.expert),
            "--out",
            out,
            "--force",
            "--seed",
            str(i + 1),
            *TINY,
        ]

    def snapshot(self) -> Any:
        return _bytes(self.out / "lineage.json")

    def classify(self, before: Any, i: int) -> str:
        now = self.snapshot()
        complete = all((self.out / n).is_file() for n in self.FILES) and (
            json.loads((self.out / "params.json").read_text())["given"]["seed"] == i + 1
        )
        return _single(self.out, before, now, complete)

    def outputs(self) -> list[Path]:
        return [self.out]


PIPELINE = """
[pipeline]
name = "kill"

[steps.nap]
uses = "builtin.sleep"
matrix = { seconds = [0.4, 0.8, 1.2] }

[steps.total]
uses = "builtin.sum"
with = { inputs = ["${steps.nap.out}"] }
"""


class Run(Case):
    def __init__(self, root: Path) -> None:
        project = root / "proj"
        (project / "pipelines").mkdir(parents=True)
        self.file = project / "pipelines" / "kill.toml"
        self.file.write_text(PIPELINE)
        self.pipeline = load(self.file)
        runner.run(self.pipeline)
        staging = self.pipeline.out_root

        def step_running(parent: psutil.Process) -> bool:
            """A worker of this run is inside a step (its staging folder carries its pid)."""
            try:
                workers = {str(c.pid) for c in parent.children(recursive=True)}
            except psutil.NoSuchProcess:
                return False
            names = [p.name for p in staging.iterdir() if p.name.startswith(".nap")]
            return any(n.rsplit("-", 2)[-2] in workers for n in names if ".tmp-" in n)

        super().__init__(root, "run --jobs 2", trigger=step_running, fast_delays=(0.0, 1.0))

    def args(self, i: int) -> list[str]:
        return ["run", str(self.file), "--jobs", "2", "--force", "nap", "--force", "total"]

    def snapshot(self) -> Any:
        return {s.id: _bytes(s.out / "lineage.json") for s in self.pipeline.steps}

    def classify(self, before: Any, i: int) -> str:
        """Each step's output on its own: absent / previous / new, joined with "+"."""
        states = set()
        for s in self.pipeline.steps:
            now = _bytes(s.out / "lineage.json")
            complete = now is not None and (s.out / "value.json").is_file()
            states.add(_single(s.out, before[s.id], now, complete))
        return "broken" if "broken" in states else "+".join(sorted(states))

    def outputs(self) -> list[Path]:
        return [s.out for s in self.pipeline.steps]

    def check_after_kill(self) -> None:
        # A worker of the killed run must never publish its step afterwards.
        now = self.snapshot()
        time.sleep(1.5)
        assert self.snapshot() == now, "a step was published after the run was killed"


def _trial(case: Case, i: int, kill: Kill, before: Any) -> None:
    state = case.classify(before, i)
    assert state != "broken", (case.name, i, kill.stderr[-2000:])
    case.tally[state] += 1
    if kill.completed:
        case.tally["finished before the kill"] += 1
    assert not kill.survivors, f"{case.name}: processes {kill.survivors} outlived the kill by 10 s"
    assert kill.outlived_s <= OUTLIVE_LIMIT_S, (case.name, kill.outlived_s)
    case.longest_s = max(case.longest_s, kill.outlived_s)
    case.most_processes = max(case.most_processes, kill.descendants)
    case.check_after_kill()


def _finish(case: Case, i: int) -> None:
    """A complete run after the kills: new output, and no temporaries left anywhere."""
    before = case.snapshot()
    kill = run_and_kill(case.args(i), case.root, delay=600.0)
    assert kill.completed, kill.stderr
    assert case.classify(before, i) == "new"
    for folder in case.parents():
        assert temporaries(folder) == [], (case.name, temporaries(folder))


def _report(case: Case) -> None:
    print(
        f"\n{case.name}: {dict(case.tally)}; up to {case.most_processes} processes started; "
        f"the longest any of them outlived the kill: {case.longest_s:.2f} s"
    )


CASES = {"ingest": Ingest, "learn": Learn, "run": Run}


@pytest.mark.parametrize("which", list(CASES))
def test_kill_9_a_few_times_at_the_delicate_point(
    which: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Worker processes for `ingest --jobs 2` need three cores (the parent writes on one).
    monkeypatch.setenv("ICLPIPE_CPUS", "3")
    case = CASES[which](tmp_path)
    rng = random.Random(7)
    for i in range(2):
        if i == 1 and which != "learn":
            case.clear()
        before = case.snapshot()
        delay = rng.uniform(*case.fast_delays)
        kill = run_and_kill(case.args(i), tmp_path, delay=delay, trigger=case.trigger)
        _trial(case, i, kill, before)
        if which != "learn":
            assert kill.descendants >= 2, "the kill came before the workers started"
    if which != "learn":
        _finish(case, 2)
    _report(case)


@pytest.mark.slow
@pytest.mark.parametrize("which", list(CASES))
def test_kill_9_twenty_times_at_random_points(
    which: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("ICLPIPE_CPUS", "3")  # workers for `ingest --jobs 2`, as above
    case = CASES[which](tmp_path)
    t0 = time.monotonic()
    _finish(case, 0)
    full_s = time.monotonic() - t0
    rng = random.Random(20)
    for i in range(1, 21):
        if i % 5 == 0:
            case.clear()
        before = case.snapshot()
        kill = run_and_kill(case.args(i), tmp_path, delay=rng.uniform(0.0, 1.1 * full_s))
        _trial(case, i, kill, before)
    _finish(case, 21)
    print(f"\n{case.name}: a whole run took {full_s:.1f} s")
    _report(case)
