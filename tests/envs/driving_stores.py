"""Small synthetic highD and exiD stores for the driving-env tests (built once per session)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from iclpipe.demos.synthetic_exid import ExiDSynthParams, synth_exid
from iclpipe.demos.synthetic_highd import HighDSynthParams, synth_highd
from iclpipe.ingest.exid import ExiDIngestParams, ingest_exid
from iclpipe.ingest.highd import HighDIngestParams, ingest_highd


def assert_random_actions_stay_in_bounds(venv: Any, steps: int, limit: float, seed: int) -> None:
    """Drive `venv` with uniform actions in [-limit, limit] (beyond the env's clip on purpose)
    and check every observation lies in its finite single observation space."""
    space = venv.single_observation_space
    assert np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high))
    obs, _ = venv.reset()
    rng = np.random.default_rng(seed)
    seen = [obs]
    for _ in range(steps):
        obs, *_ = venv.step(rng.uniform(-limit, limit, size=(venv.num_envs, 1)))
        seen.append(obs)
    every = np.concatenate(seen)
    assert np.all(every >= space.low) and np.all(every <= space.high)


HIGHD = HighDSynthParams(recordings=2, vehicles=20, seed=11)
EXID = ExiDSynthParams(recordings=2, vehicles=20, seed=7)


@pytest.fixture(name="highd_store", scope="session")
def highd_store_fixture(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A highD store of two synthetic recordings (ids 1, 2; read-only)."""
    root = tmp_path_factory.mktemp("highd_env")
    synth_highd(HIGHD, root / "raw")
    ingest_highd(HighDIngestParams(data_dir=str(root / "raw")), root / "store")
    return root / "store"


@pytest.fixture(name="exid_store", scope="session")
def exid_store_fixture(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An exiD store of two synthetic recordings (ids 0, 1; read-only)."""
    root = tmp_path_factory.mktemp("exid_env")
    synth_exid(EXID, root / "raw")
    ingest_exid(ExiDIngestParams(data_dir=str(root / "raw" / "data")), root / "store")
    return root / "store"
