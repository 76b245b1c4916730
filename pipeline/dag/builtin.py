"""Small stages built into the runner: for its tests, and as examples of the stage convention.

`builtin.write-json` writes a (seeded, optionally noisy) value, `builtin.sum` adds up the values
of other outputs, `builtin.sleep` waits (to test kills and locks). Each writes its output folder
atomically, like every stage.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from iclpipe.errors import IclpipeError
from iclpipe.store.atomic import atomic_dir, input_paths


def _write(folder: Path, name: str, obj: Any) -> None:
    (folder / name).write_text(json.dumps(obj, indent=2, sort_keys=True) + "\n", encoding="utf-8")


@dataclass(frozen=True)
class WriteJsonParams:
    value: float = 0.0
    """The value written (before noise)."""
    seed: int = 0
    """Seed of the noise generator."""
    noise: float = 0.0
    """Standard deviation of Gaussian noise added to `value` (0: none)."""
    label: str = ""
    """Free text copied into the output (e.g. a method or environment name)."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.value) and math.isfinite(self.noise)) or self.noise < 0:
            raise ValueError(
                f"value must be finite and noise finite and >= 0, got value={self.value}, "
                f"noise={self.noise}"
            )
        if self.seed < 0:
            raise ValueError(f"seed must be >= 0, got {self.seed}")


def write_json(params: WriteJsonParams, out: Path, *, force: bool = False) -> dict[str, Any]:
    """Write value.json and metrics.json with `value + noise * N(0, 1)` drawn from `seed`."""
    rng = np.random.default_rng(params.seed)
    value = params.value + params.noise * float(rng.standard_normal())
    with atomic_dir(out, replace=force, kind="builtin", inputs=input_paths(params)) as tmp:
        _write(tmp, "value.json", {"value": value, "seed": params.seed, "label": params.label})
        _write(tmp, "metrics.json", {"value": value})
    return {"value": value}


@dataclass(frozen=True)
class SumParams:
    inputs: tuple[str, ...] = field(metadata={"input": True})
    """Outputs to add up: folders holding value.json, or JSON files with a "value"."""
    scale: float = 1.0
    """Factor applied to the sum."""

    def __post_init__(self) -> None:
        if not self.inputs:
            raise ValueError("inputs must name at least one output, got none")


def _value_of(path: Path) -> float:
    file = path / "value.json" if path.is_dir() else path
    try:
        data = json.loads(file.read_text(encoding="utf-8"))
        value = data["value"] if isinstance(data, dict) else data
    except (OSError, ValueError, KeyError) as e:
        raise IclpipeError(
            f"{file}: no readable value ({type(e).__name__}: {e})",
            'give builtin.sum folders with value.json or JSON files like {"value": 1.5}',
        ) from None
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise IclpipeError(f"{file}: value {value!r} is not a number", "write a number there")
    return float(value)


def sum_values(params: SumParams, out: Path, *, force: bool = False) -> dict[str, Any]:
    """Write value.json and metrics.json with `scale * sum(values of inputs)`."""
    total = params.scale * sum(_value_of(Path(p)) for p in params.inputs)
    with atomic_dir(out, replace=force, kind="builtin", inputs=input_paths(params)) as tmp:
        _write(tmp, "value.json", {"value": total, "count": len(params.inputs)})
        _write(tmp, "metrics.json", {"sum": total, "count": len(params.inputs)})
    return {"value": total}


@dataclass(frozen=True)
class SleepParams:
    seconds: float = 1.0
    """How long to wait before writing the output."""
    inputs: tuple[str, ...] = field(default=(), metadata={"input": True})
    """Outputs to wait for (ordering only)."""

    def __post_init__(self) -> None:
        if not (0 <= self.seconds <= 3600):
            raise ValueError(f"seconds must be in [0, 3600], got {self.seconds}")


def sleep(params: SleepParams, out: Path, *, force: bool = False) -> dict[str, Any]:
    """Sleep `seconds` inside the output's temporary folder, then publish it."""
    with atomic_dir(out, replace=force, kind="builtin", inputs=input_paths(params)) as tmp:
        _write(tmp, "started.json", {"seconds": params.seconds})
        time.sleep(params.seconds)
        _write(tmp, "value.json", {"value": params.seconds})
    return {"slept_s": params.seconds}
