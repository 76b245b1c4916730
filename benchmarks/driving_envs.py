"""Throughput of the store-built driving envs (HighD car following, ExiD lane change).

Prints, for each env, the store load time, scalar steps per second (Gymnasium Env, one lane)
and batched lane-steps per second (the NumPy VectorEnv), and their ratio. The stores come from
synthetic recordings generated once into the cache folder.

    python benchmarks/driving_envs.py [--cache DIR] [--vehicles 300] [--lanes 64] [--steps 300]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from iclpipe.demos.synthetic_exid import ExiDSynthParams, synth_exid
from iclpipe.demos.synthetic_highd import HighDSynthParams, synth_highd
from iclpipe.envs.exid_lane import make_exid, make_exid_batched
from iclpipe.envs.highd_replay import make_highd, make_highd_batched
from iclpipe.ingest.exid import ExiDIngestParams, ingest_exid
from iclpipe.ingest.highd import HighDIngestParams, ingest_highd


def _stores(cache: Path, vehicles: int) -> tuple[Path, Path]:
    hd, ex = cache / f"highd_{vehicles}", cache / f"exid_{vehicles}"
    if not (hd / "store").exists():
        synth_highd(
            HighDSynthParams(recordings=1, vehicles=vehicles, seed=0), hd / "raw", force=True
        )
        ingest_highd(HighDIngestParams(data_dir=str(hd / "raw")), hd / "store", force=True)
    if not (ex / "store").exists():
        synth_exid(ExiDSynthParams(recordings=1, vehicles=vehicles, seed=0), ex / "raw", force=True)
        ingest_exid(ExiDIngestParams(data_dir=str(ex / "raw" / "data")), ex / "store", force=True)
    return hd / "store", ex / "store"


def _scalar_rate(env: Any, steps: int) -> float:
    env.reset(seed=0)
    t0 = time.perf_counter()
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(np.zeros(1))
        if term or trunc:
            env.reset()
    return steps / (time.perf_counter() - t0)


def _batched_rate(venv: Any, lanes: int, steps: int) -> float:
    venv.reset(seed=0)
    actions = np.zeros((lanes, 1))
    t0 = time.perf_counter()
    for _ in range(steps):
        venv.step(actions)
    return lanes * steps / (time.perf_counter() - t0)


def _bench(
    name: str,
    store: Path,
    make: Callable[..., Any],
    make_b: Callable[..., Any],
    lanes: int,
    steps: int,
) -> None:
    t0 = time.perf_counter()
    env = make(store=store)  # first make reads and indexes the store; later ones hit the cache
    load = time.perf_counter() - t0
    scalar = _scalar_rate(env, steps)
    batched = _batched_rate(make_b(lanes, store=store), lanes, steps)
    print(
        f"{name}: load {load:.2f} s, scalar {scalar:,.0f} steps/s, batched x{lanes} "
        f"{batched:,.0f} lane-steps/s, ratio {batched / scalar:.1f}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "iclpipe_bench")
    ap.add_argument("--vehicles", type=int, default=300)
    ap.add_argument("--lanes", type=int, default=64)
    ap.add_argument("--steps", type=int, default=300)
    args = ap.parse_args()
    highd, exid = _stores(args.cache, args.vehicles)
    _bench("HighDCarFollowing", highd, make_highd, make_highd_batched, args.lanes, args.steps)
    _bench("ExiDLaneChange", exid, make_exid, make_exid_batched, args.lanes, args.steps)


if __name__ == "__main__":
    main()
