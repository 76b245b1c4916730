"""Store test data: a feature of every dtype, random steps frames with nulls, a provenance."""

from __future__ import annotations

import numpy as np
import polars as pl

from iclpipe.store import Feature

ALL_DTYPE_FEATURES = [
    Feature("pos_x", "state", "float64", "m", "position along the road"),
    Feature("speed32", "state", "float32", "m/s", "speed as float32"),
    Feature("lane", "state", "int32", "", "lane index"),
    Feature("counter", "context", "int64", "", "a 64-bit counter"),
    Feature("has_front", "state", "bool", "", "a preceding vehicle exists"),
    Feature("gap_front", "state", "float64", "m", "gap to the preceding vehicle", nullable=True),
    Feature("front_id", "context", "int64", "", "id of the preceding vehicle", nullable=True),
    Feature("action_accel", "action", "float32", "m/s^2", "commanded acceleration"),
]


def random_steps(
    rng: np.random.Generator, lengths: np.ndarray, *, with_cost: bool = True
) -> pl.DataFrame:
    """A steps frame with every supported dtype, nullable columns and the given episode lengths."""
    n = int(lengths.sum())
    episode = np.repeat(np.arange(len(lengths), dtype=np.int64), lengths)
    starts = np.repeat(np.cumsum(lengths) - lengths, lengths)
    step = np.arange(n, dtype=np.int64) - starts
    has_front = rng.random(n) < 0.7
    gap = rng.normal(30.0, 10.0, n)
    front_id = rng.integers(0, 1 << 40, n)
    terminated = np.zeros(n, dtype=bool)
    truncated = np.zeros(n, dtype=bool)
    last = np.cumsum(lengths) - 1
    terminated[last] = rng.random(len(lengths)) < 0.5
    truncated[last] = ~terminated[last]
    cols: dict[str, pl.Series] = {
        "episode": pl.Series(episode),
        "step": pl.Series(step),
        "t": pl.Series(step * 0.04),
        "pos_x": pl.Series(rng.normal(size=n)),
        "speed32": pl.Series(rng.random(n).astype(np.float32)),
        "lane": pl.Series(rng.integers(-3, 4, n).astype(np.int32)),
        "counter": pl.Series(rng.integers(-(1 << 60), 1 << 60, n)),
        "has_front": pl.Series(has_front),
        "gap_front": pl.Series(np.where(has_front, gap, np.nan)).fill_nan(None),
        "front_id": pl.Series(front_id).zip_with(
            pl.Series(has_front), pl.Series([None] * n, dtype=pl.Int64)
        ),
        "action_accel": pl.Series(rng.normal(size=n).astype(np.float32)),
        "reward": pl.Series(rng.normal(size=n)),
    }
    if with_cost:
        cols["cost"] = pl.Series((rng.random(n) < 0.1).astype(np.float64))
    cols["terminated"] = pl.Series(terminated)
    cols["truncated"] = pl.Series(truncated)
    return pl.DataFrame(cols)


PROVENANCE = {"source_kind": "test", "inputs": [], "parameters": {"seed": 0}}
