"""A writer killed at any point leaves no store or the previous complete store."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import polars as pl
import pytest
from polars.testing import assert_frame_equal
from store_data import ALL_DTYPE_FEATURES, PROVENANCE, random_steps

from iclpipe.errors import IclpipeError
from iclpipe.store import Store, validate_store, write_store
from iclpipe.store.atomic import is_temporary


def _batches(n: int, fail_at: int | None = None) -> Iterator[pl.DataFrame]:
    rng = np.random.default_rng(5)
    for i in range(n):
        if fail_at is not None and i == fail_at:
            raise RuntimeError("source broke")
        yield random_steps(rng, np.full(10, 4)).with_columns(pl.col("episode") + 10 * i)


@pytest.mark.parametrize("fail_at", [0, 1, 3])
def test_exception_in_iterator_leaves_no_store(tmp_path: Path, fail_at: int) -> None:
    with pytest.raises(RuntimeError, match="source broke"):
        write_store(
            tmp_path / "s", _batches(5, fail_at), features=ALL_DTYPE_FEATURES, provenance=PROVENANCE
        )
    assert list(tmp_path.iterdir()) == []


def test_exception_keeps_previous_store(tmp_path: Path) -> None:
    write_store(tmp_path / "s", _batches(2), features=ALL_DTYPE_FEATURES, provenance=PROVENANCE)
    before = Store(tmp_path / "s").steps()
    with pytest.raises(RuntimeError):
        write_store(
            tmp_path / "s",
            _batches(5, 3),
            features=ALL_DTYPE_FEATURES,
            provenance=PROVENANCE,
            force=True,
        )
    assert_frame_equal(Store(tmp_path / "s").steps(), before)
    assert [p.name for p in tmp_path.iterdir()] == ["s"]


_KILL_SCRIPT = textwrap.dedent(
    """
    import importlib.util, sys, time
    import numpy as np, polars as pl
    spec = importlib.util.spec_from_file_location("store_data", {helpers!r})
    helpers = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(helpers)
    ALL_DTYPE_FEATURES, PROVENANCE = helpers.ALL_DTYPE_FEATURES, helpers.PROVENANCE
    random_steps = helpers.random_steps
    from iclpipe.store import write_store

    def batches():
        rng = np.random.default_rng(1)
        for i in range(10_000):
            if i == 3:
                print("writing", flush=True)
            yield random_steps(rng, np.full(50, 20)).with_columns(pl.col("episode") + 50 * i)
            time.sleep(0.01)

    write_store({out!r}, batches(), features=ALL_DTYPE_FEATURES, provenance=PROVENANCE, force=True,
                target_part_bytes=50_000)
    """
)


@pytest.mark.parametrize("previous", [False, True])
def test_sigkill_mid_write(tmp_path: Path, previous: bool) -> None:
    out = tmp_path / "s"
    if previous:
        write_store(out, _batches(2), features=ALL_DTYPE_FEATURES, provenance=PROVENANCE)
        before = Store(out).steps()
    script = _KILL_SCRIPT.format(helpers=str(Path(__file__).parent / "store_data.py"), out=str(out))
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    assert proc.stdout.readline().strip() == "writing"
    time.sleep(0.3)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    leftovers = [p for p in tmp_path.iterdir() if p.name != "s"]
    assert leftovers and all(is_temporary(p) for p in leftovers)
    if previous:
        assert_frame_equal(Store(out).steps(), before)
        assert validate_store(out) == []
    else:
        assert not out.exists()
    # A leftover temporary folder is never mistaken for a store ...
    with pytest.raises(IclpipeError, match="temporary"):
        Store(leftovers[0])
    # ... and the next writer removes it.
    write_store(out, _batches(1), features=ALL_DTYPE_FEATURES, provenance=PROVENANCE, force=True)
    assert [p.name for p in tmp_path.iterdir()] == ["s"]
