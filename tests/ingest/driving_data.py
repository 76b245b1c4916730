"""Small synthetic highD/exiD recordings shared by the driving ingest tests (generated once)."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from iclpipe.demos.synthetic_exid import ExiDSynthParams, synth_exid
from iclpipe.demos.synthetic_highd import HighDSynthParams, synth_highd

HIGHD = HighDSynthParams(recordings=2, vehicles=30, seed=3)
EXID = ExiDSynthParams(recordings=2, vehicles=30, seed=5)
_CACHE: dict[str, Path] = {}


def _cached(key: str, factory: pytest.TempPathFactory, make: object) -> Path:
    if key not in _CACHE:
        out = factory.mktemp(key) / "rec"
        make(out)  # type: ignore[operator]
        _CACHE[key] = out
    return _CACHE[key]


@pytest.fixture(name="highd_dir")
def highd_dir_fixture(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two synthetic highD recordings (read-only: copy before changing anything)."""
    return _cached("highd", tmp_path_factory, lambda out: synth_highd(HIGHD, out))


@pytest.fixture(name="exid_root")
def exid_root_fixture(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two synthetic exiD recordings: ROOT/data and ROOT/maps/lanelet2 (read-only)."""
    return _cached("exid", tmp_path_factory, lambda out: synth_exid(EXID, out))


def copy_tree(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst
