"""A learned constraint as a plain function of named features, for use outside iclpipe.

`load_constraint(RUN)` reads the network of a run directory written by `iclpipe learn` (or a
constraint.safetensors file itself) and returns a `LearnedConstraint`: its `features` name the
inputs in order, and calling it on a mapping, a table or a 2-D array of those features gives
the cost c(s, a) in [0, 1] of each row (0 safe, 1 unsafe), the cost signal of the CMDP (thesis
section 2.3, eq. 2.12). The network itself (`ConstraintNet`, thesis section 4.3.5) carries its
input normalization, so the features are passed raw, in the units of the store they were
learned from.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from iclpipe.constraints import network
from iclpipe.errors import IclpipeError

CONSTRAINT_FILE = "constraint.safetensors"
PARAMS_FILE = "params.json"
METRICS_FILE = "metrics.json"


@dataclass(frozen=True, eq=False)
class LearnedConstraint:
    """A learned constraint: `constraint(data)` is the cost in [0, 1] of each row of `data`.

    `data` is a mapping from feature name to a number or a 1-D array-like (one row per entry),
    a polars or pandas DataFrame, a pyarrow Table or RecordBatch (columns named by the
    features; other columns are ignored), or a 2-D numpy array of shape (n, len(features))
    whose columns are `features` in order. The result is a float64 array of shape (n,).
    """

    net: network.ConstraintNet
    """The torch module (raw inputs in feature order -> costs), in eval mode."""
    env: str | None
    """The id of the environment the run learned on (from its params.json), None when unknown."""
    env_card: Path | None
    """The env card the run learned on, as its params recorded it (None: a registered env)."""
    run: Path | None
    """The run directory the constraint came from, None for a file outside a run directory."""

    @property
    def features(self) -> tuple[str, ...]:
        """The input feature names, in the order of the network's input columns."""
        return tuple(self.net.feature_names)

    def inputs(self, data: Any) -> np.ndarray:
        """`data` (any form `__call__` takes) as a float64 array (n, len(features)) in feature
        order; an IclpipeError naming the missing features, or the features holding NaN,
        infinity or null."""
        names = self.features
        if isinstance(data, np.ndarray):
            matrix = _matrix_from_array(data, names)
        else:
            matrix = np.stack(_columns(data, names), axis=1)
        bad = [
            n for n, column in zip(names, matrix.T, strict=True) if not np.isfinite(column).all()
        ]
        if bad:
            raise IclpipeError(
                f"the constraint input(s) {', '.join(bad)} hold NaN, infinity or null",
                "drop or fill those rows before asking for their cost (a cost needs every "
                "feature of the row)",
            )
        return matrix

    def __call__(self, data: Any) -> np.ndarray:
        """The cost in [0, 1] of each row of `data`, float64 of shape (n,)."""
        x = self.inputs(data).astype(np.float32)
        with torch.no_grad():
            cost = self.net(torch.from_numpy(np.ascontiguousarray(x)))
        return cost.double().numpy().reshape(len(x))


def load_constraint(run: str | os.PathLike[str]) -> LearnedConstraint:
    """The learned constraint of the run directory `run` (its constraint.safetensors), or of a
    constraint.safetensors file given directly; `env` comes from the run's params.json."""
    path = Path(run)
    run_dir: Path | None
    if path.is_dir():
        weights, run_dir = path / CONSTRAINT_FILE, path
        if not weights.is_file():
            raise IclpipeError(
                f"{path} has no {CONSTRAINT_FILE}, so it is not a finished run directory",
                "pass the --out folder of a finished `iclpipe learn` (or the constraint file)",
            )
    else:
        weights = path
        run_dir = path.parent if (path.parent / PARAMS_FILE).is_file() else None
    net = network.load_constraint(weights)
    net.eval()
    net.requires_grad_(False)
    env, card = (None, None) if run_dir is None else run_record(run_dir)
    return LearnedConstraint(net, env, card, run_dir)


def run_record(run_dir: Path) -> tuple[str | None, Path | None]:
    """(env id, env card) a run directory records: the env from params.json (else
    metrics.json), the card from params.json's given params; None where there is none."""
    env: str | None = None
    card: Path | None = None
    for name in (PARAMS_FILE, METRICS_FILE):
        file = run_dir / name
        if not file.is_file():
            continue
        try:
            content = json.loads(file.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, ValueError) as e:
            raise IclpipeError(
                f"{file} cannot be read as JSON ({e})",
                "the run directory is damaged: learn the constraint again",
            ) from None
        if not isinstance(content, dict):
            continue
        given = content.get("given")
        recorded_card = given.get("env_card") if isinstance(given, dict) else None
        if card is None and isinstance(recorded_card, str) and recorded_card:
            card = Path(recorded_card)
        recorded_env = content.get("env")
        if env is None and isinstance(recorded_env, str) and recorded_env:
            env = recorded_env
    return env, card


def _matrix_from_array(data: np.ndarray, names: tuple[str, ...]) -> np.ndarray:
    if data.ndim != 2 or data.shape[1] != len(names):
        raise IclpipeError(
            f"an array of shape {data.shape} is not a table of the constraint's "
            f"{len(names)} input(s) ({', '.join(names)})",
            f"pass shape (n, {len(names)}) with the columns in that order (reshape one row "
            "with .reshape(1, -1)), or a mapping / DataFrame with those column names",
        )
    return _as_float(data, "the array")


def _columns(data: Any, names: tuple[str, ...]) -> list[np.ndarray]:
    """One float64 1-D array per name from a mapping or a table, all of the same length."""
    getter, have = _column_access(data)
    missing = [n for n in names if n not in have]
    if missing:
        raise IclpipeError(
            f"the constraint's input(s) {', '.join(missing)} are missing from the "
            f"{type(data).__name__} (it has: {', '.join(map(str, have)) or 'nothing'})",
            f"pass every input of the constraint, by these names: {', '.join(names)}",
        )
    columns = [np.atleast_1d(_as_float(getter(n), f"input {n!r}")) for n in names]
    for name, column in zip(names, columns, strict=True):
        if column.ndim != 1 or len(column) != len(columns[0]):
            raise IclpipeError(
                f"input {name!r} has shape {column.shape}, input {names[0]!r} has "
                f"{columns[0].shape}",
                "pass one number, or one 1-D array of the same length, per input",
            )
    return columns


def _column_access(data: Any) -> tuple[Any, list[str]]:
    """(name -> column values, the column names) of a mapping, DataFrame or Arrow table."""
    if isinstance(data, Mapping):
        return data.__getitem__, [str(k) for k in data]
    module = type(data).__module__.split(".")[0]
    if module == "polars" and hasattr(data, "get_column"):
        return lambda n: data.get_column(n).to_numpy(), list(data.columns)
    if module == "pyarrow" and hasattr(data, "column_names"):
        return lambda n: data.column(n).to_numpy(zero_copy_only=False), list(data.column_names)
    if module == "pandas" and hasattr(data, "columns"):
        return lambda n: data[n].to_numpy(), [str(c) for c in data.columns]
    raise IclpipeError(
        f"cannot read constraint inputs from a {type(data).__name__}",
        "pass a mapping name -> values, a polars/pandas DataFrame, a pyarrow Table or a 2-D "
        "numpy array with the columns in feature order",
    )


def _as_float(values: Any, what: str) -> np.ndarray:
    try:
        return np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise IclpipeError(
            f"{what} does not hold numbers ({e})", "pass numeric values for every input"
        ) from None
