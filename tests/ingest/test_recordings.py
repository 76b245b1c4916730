from __future__ import annotations

import hashlib
import threading
from collections.abc import Iterator

import pytest

from iclpipe.errors import IclpipeError
from iclpipe.ingest.recordings import BackgroundHash, prefetch


def test_prefetch_yields_everything_in_order() -> None:
    assert list(prefetch(iter(range(50)), depth=2)) == list(range(50))
    assert list(prefetch(iter([]))) == []


def test_prefetch_raises_the_producers_error_after_its_items() -> None:
    def items() -> Iterator[int]:
        yield 1
        yield 2
        raise IclpipeError("line 7: bad", "fix it")

    got: list[int] = []
    with pytest.raises(IclpipeError, match="line 7"):
        for x in prefetch(items()):
            got.append(x)
    assert got == [1, 2]


def test_closing_prefetch_stops_the_producer() -> None:
    made: list[int] = []

    def items() -> Iterator[int]:
        for i in range(10_000):
            made.append(i)
            yield i

    it = prefetch(items(), depth=1)
    assert next(it) == 0
    it.close()
    # The producer stopped a few items ahead, not at the end, and its thread is gone.
    assert len(made) <= 4
    assert not any(t.name == "iclpipe-prefetch" for t in threading.enumerate())


def test_background_hash_is_the_hash_of_the_bytes_in_order() -> None:
    data = bytes(range(256)) * 3000
    h = BackgroundHash("sha256")
    for k in range(0, len(data), 7001):
        h.update(memoryview(data)[k : k + 7001])
    assert h.hexdigest() == hashlib.sha256(data).hexdigest()
    assert h.hexdigest() == hashlib.sha256(data).hexdigest()  # idempotent once closed
    with pytest.raises(RuntimeError):
        h.update(b"more")
    assert not any(t.name == "iclpipe-hash" for t in threading.enumerate())


def test_closing_a_background_hash_early_ends_its_thread() -> None:
    h = BackgroundHash("sha256")
    h.update(b"abc")
    h.close()
    assert not any(t.name == "iclpipe-hash" for t in threading.enumerate())
