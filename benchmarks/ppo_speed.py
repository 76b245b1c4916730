"""PPO epoch cost (CPU ms per epoch) for the thesis and the fast settings, vs a reference.

    nice -n 10 python benchmarks/ppo_speed.py --env iclpipe/GridworldA-v0 --epochs 20 \
        --reference-rev <git revision before the speed-up>

The reference is an older `pipeline/rl/ppo.py` + `policies.py` read from git (`git show`),
imported as separate modules and run in the same process, alternating with the current code
so both see the same machine load. Reported: CPU time per epoch (process time: the machine is
shared), the ratio reference / current, and the last epoch's mean return and cost (same seed;
they differ slightly between versions because the minibatch and projection order changed).
"""

from __future__ import annotations

import argparse
import importlib.util
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import ModuleType
from typing import Any

ROOT = Path(__file__).resolve().parents[1]


def _reference(rev: str, folder: Path) -> ModuleType:
    """The ppo module of git revision `rev`, importing its own policies module."""
    for name in ("ppo", "policies"):
        text = subprocess.run(
            ["git", "show", f"{rev}:pipeline/rl/{name}.py"],
            cwd=ROOT,
            check=True,
            capture_output=True,
            text=True,
        ).stdout
        text = text.replace("from pipeline.rl.policies import", "from ref_policies import")
        text = text.replace("from pipeline.", "from iclpipe.")
        (folder / f"ref_{name}.py").write_text(text)
    module = ModuleType("ref_ppo")
    for name in ("policies", "ppo"):
        spec = importlib.util.spec_from_file_location(f"ref_{name}", folder / f"ref_{name}.py")
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        sys.modules[f"ref_{name}"] = module  # dataclasses look their module up while created
        spec.loader.exec_module(module)
    return module


def _time(mod: Any, env: str, epochs: int, setting: str) -> tuple[float, dict[str, float]]:
    if setting == "thesis":
        params = mod.PPOParams(env, epochs=epochs, seed=0)
    else:
        params = mod.penalty_fast_defaults(env, epochs=epochs, seed=0)
    t0 = time.process_time()
    result = mod.train_ppo(params)
    return (time.process_time() - t0) / epochs * 1000.0, result.history[-1]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--env", default="iclpipe/GridworldA-v0")
    ap.add_argument("--epochs", type=int, default=20)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument(
        "--reference-rev",
        default=None,
        help="git revision whose pipeline/rl/ppo.py is the reference (none: skip)",
    )
    args = ap.parse_args(argv)
    from iclpipe.rl import ppo as current

    with tempfile.TemporaryDirectory() as tmp:
        versions: list[tuple[str, Any]] = [("current", current)]
        if args.reference_rev:
            versions.insert(
                0, (f"ref {args.reference_rev[:10]}", _reference(args.reference_rev, Path(tmp)))
            )
        best: dict[tuple[str, str], float] = {}
        for _ in range(args.rounds):
            for name, mod in versions:
                for setting in ("thesis", "fast"):
                    ms, last = _time(mod, args.env, args.epochs, setting)
                    key = (name, setting)
                    best[key] = min(best.get(key, float("inf")), ms)
                    print(
                        f"{name:16s} {setting:6s} {ms:7.1f} CPU ms/epoch  return "
                        f"{last['mean_return']:.2f} cost {last['mean_cost']:.2f}",
                        flush=True,
                    )
        if args.reference_rev:
            ref = versions[0][0]
            for setting in ("thesis", "fast"):
                ratio = best[(ref, setting)] / best[("current", setting)]
                print(
                    f"{setting}: reference / current = {ratio:.2f}x "
                    f"({best[(ref, setting)]:.0f} -> {best[('current', setting)]:.0f} ms)"
                )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
