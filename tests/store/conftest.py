"""Fixtures of the store tests (the data helpers are in store_data.py)."""

from __future__ import annotations

import numpy as np
import polars as pl
import pytest
from store_data import random_steps


@pytest.fixture
def small_steps() -> pl.DataFrame:
    rng = np.random.default_rng(0)
    return random_steps(rng, rng.integers(1, 30, size=20))
