"""torch on one thread for the small networks of RL and constraint learning.

Their tensors are a few hundred numbers: extra intra-op threads only add overhead, and on a
machine whose cores are busy their spin-waiting can make a run hundreds of times slower.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import torch


@contextlib.contextmanager
def single_threaded() -> Iterator[None]:
    """Run the block with torch on one thread, then restore the previous count."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)
