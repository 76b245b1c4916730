"""Flow training cost on a 1-D input (MuJoCo's x), with and without the identity shortcut.

    nice -n 10 python benchmarks/flow_speed.py --points 20000 --epochs 2 --repeats 3

A 1-D RealNVP's even blocks mask out the only input, so their coupling layers are the identity
(pipeline/constraints/flow.py). The reference is the same `fit_flow` with that shortcut turned
off, so those layers evaluate their nets and multiply by the zero mask, as the general formula
does. Both run in one process, alternating, on the same data and seed; reported: CPU seconds
per fit (process time: the machine may be shared), the ratio reference / current, and whether
the two flows give identical NLLs (they must: the shortcut changes no number).
"""

from __future__ import annotations

import argparse
import contextlib
import time
from collections.abc import Callable
from pathlib import Path
from unittest import mock

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]

from iclpipe.constraints import flow as flow_module  # noqa: E402


def _general_init(original: Callable[..., None]) -> Callable[..., None]:
    def init(self: flow_module.AffineCoupling, *args: object, **kwargs: object) -> None:
        original(self, *args, **kwargs)
        self.identity = False

    return init


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--points", type=int, default=20_000)
    ap.add_argument("--epochs", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    # Two modes, like an expert's x that mostly runs one way: a density the flow must shape.
    points = np.concatenate(
        [
            rng.normal(2.0, 1.0, args.points * 3 // 4),
            rng.normal(-0.5, 0.2, args.points - args.points * 3 // 4),
        ]
    )
    times: dict[str, list[float]] = {"current": [], "reference": []}
    nll: dict[str, np.ndarray] = {}
    for _ in range(args.repeats):
        for name in ("reference", "current"):
            patch = (
                mock.patch.object(
                    flow_module.AffineCoupling,
                    "__init__",
                    _general_init(flow_module.AffineCoupling.__init__),
                )
                if name == "reference"
                else contextlib.nullcontext()
            )
            with patch:
                t0 = time.process_time()
                density = flow_module.fit_flow(points, epochs=args.epochs, seed=1)
                times[name].append(time.process_time() - t0)
                nll[name] = density.nll(points)
    cur, ref = min(times["current"]), min(times["reference"])
    print(
        f"1-D flow, {args.points} points x {args.epochs} epochs, batch 64 "
        f"(best of {args.repeats}, CPU s): reference {ref:.2f}, current {cur:.2f}, "
        f"ratio {ref / cur:.2f}"
    )
    print(f"identical NLLs: {bool(np.array_equal(nll['current'], nll['reference']))}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
