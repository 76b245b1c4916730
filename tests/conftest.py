"""Fixtures for every test."""

from __future__ import annotations

import random

import numpy as np
import pytest
import torch


@pytest.fixture(autouse=True)
def _seeded_global_rngs() -> None:
    """Seed the global RNGs before each test, so a test that draws from them sees the same
    numbers whichever tests ran before it (and alone as in the whole suite)."""
    random.seed(0)
    np.random.seed(0)  # legacy global state, which some libraries still draw from
    torch.manual_seed(0)
