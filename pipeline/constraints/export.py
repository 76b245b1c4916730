"""Export a run's learned constraint as an ONNX model, checked against the torch network.

The model has one float32 input of shape [N] per constraint feature, named by the feature, and
one output `cost` of shape [N] in [0, 1]. Named inputs keep a deployed model self-describing:
a caller feeds `{"row": ..., "col": ...}` from its own columns and cannot pass them in the wrong
order, and each input's doc string gives the feature's unit and description where the run's env
is known. The model's metadata records the features in order (JSON), the env, the run and the
iclpipe format, so `is_export` can tell a model iclpipe wrote from any other file.

After the export onnxruntime evaluates the model on the run's metric grid (grid.parquet in the
run directory when it has rows, else the env family's thesis grid for these inputs, else a
seeded sample of the box that the network's input normalization maps to [-1, 1]) and the file
is written only when the largest absolute difference from the torch network is below
`TOLERANCE`.
"""

from __future__ import annotations

import json
import os
import tempfile
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from iclpipe import __version__
from iclpipe.constraints.use import LearnedConstraint, load_constraint
from iclpipe.errors import IclpipeError, from_os_error
from iclpipe.provenance import code_version, sha256_file
from iclpipe.store.atomic import (
    check_export_target,
    check_inputs,
    input_paths,
    remove_path,
    remove_stale,
    temp_sibling,
)

FORMATS = ("onnx",)
ONNX_FORMAT = "iclpipe.constraint-onnx"
ONNX_FORMAT_VERSION = 1
OUTPUT = "cost"
TOLERANCE = 1e-6
"""Largest absolute difference between onnxruntime and torch accepted on the check points."""
OPSET = 17
"""ONNX opset of the model: every operator of the MLP exists there, and runtimes since 2022 read it."""
BOX_POINTS = 1000
_MAX_MODEL_BYTES = 256 << 20
_INSTALL = "install them with: pip install 'iclpipe[onnx]'"


@dataclass(frozen=True)
class ConstraintExportParams:
    run: str = field(metadata={"input": True})
    """The run directory of `iclpipe learn` (or its constraint.safetensors)."""
    format: str = "onnx"
    """The file format to write (onnx)."""

    def __post_init__(self) -> None:
        if not self.run:
            raise IclpipeError("ConstraintExportParams.run is empty", "pass the run directory")
        if self.format not in FORMATS:
            raise IclpipeError(
                f"unknown constraint export format {self.format!r}",
                f"use one of: {', '.join(FORMATS)}",
            )


class _NamedInputs(nn.Module):
    """The constraint net with one 1-D input per feature, stacked into its input columns."""

    def __init__(self, net: nn.Module) -> None:
        super().__init__()
        self.net = net

    def forward(self, *columns: torch.Tensor) -> torch.Tensor:
        return self.net(torch.stack(columns, dim=-1))


def _onnx_modules() -> tuple[Any, Any]:
    try:
        import onnx
        import onnxruntime
    except ImportError as e:
        raise IclpipeError(
            f"exporting to ONNX needs the onnx and onnxruntime packages ({e.name} is not "
            "installed)",
            _INSTALL,
        ) from None
    return onnx, onnxruntime


def onnx_model(constraint: LearnedConstraint) -> Any:
    """The constraint as an onnx.ModelProto (named inputs, output `cost`, metadata)."""
    onnx, _ = _onnx_modules()
    names = constraint.features
    if OUTPUT in names or len(set(names)) != len(names):
        raise IclpipeError(
            f"the constraint's inputs {', '.join(names)} cannot be ONNX input names (a name "
            f"repeats or is {OUTPUT!r}, the output's name)",
            "learn the constraint on distinctly named features",
        )
    module = _NamedInputs(constraint.net).eval()
    example = tuple(torch.zeros(2) for _ in names)
    # The TorchScript exporter: the graph is a fixed MLP without control flow, which it
    # exports completely, in a fraction of a second and without onnxscript; torch deprecates
    # it in favour of torch.export, whose warning is not the user's concern here. The
    # onnxruntime check after the export guards the result either way.
    with warnings.catch_warnings(), tempfile.TemporaryDirectory() as scratch:
        warnings.simplefilter("ignore", DeprecationWarning)
        file = Path(scratch) / "constraint.onnx"
        torch.onnx.export(
            module,
            example,
            file,
            dynamo=False,
            input_names=list(names),
            output_names=[OUTPUT],
            dynamic_axes={n: {0: "N"} for n in (*names, OUTPUT)},
            opset_version=OPSET,
        )
        model = onnx.load(str(file))
    model.producer_name = "iclpipe"
    model.producer_version = __version__
    model.doc_string = (
        "Learned constraint of an iclpipe run: cost in [0, 1] (0 safe, 1 unsafe) of each row "
        f"of the float32 inputs {', '.join(names)} (shape [N] each)"
    )
    info = _feature_info(constraint)
    for graph_input in model.graph.input:
        unit, description = info.get(graph_input.name, ("", ""))
        if description:
            graph_input.doc_string = f"{description} [{unit or '-'}]"
    model.graph.output[0].doc_string = "learned cost in [0, 1] (0 safe, 1 unsafe)"
    meta = {
        "format": ONNX_FORMAT,
        "format_version": str(ONNX_FORMAT_VERSION),
        "features": json.dumps(list(names)),
        "units": json.dumps([info.get(n, ("", ""))[0] for n in names]),
        "env": constraint.env or "",
        "run": "" if constraint.run is None else str(constraint.run),
        "code_version": code_version(),
    }
    for key, value in meta.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.checker.check_model(model)
    return model


def check_points(constraint: LearnedConstraint) -> tuple[np.ndarray, str]:
    """Points (n, len(features)) to compare the export on, and where they came from."""
    import polars as pl

    names = constraint.features
    grid_file = None if constraint.run is None else constraint.run / "grid.parquet"
    if grid_file is not None and grid_file.is_file():
        table = pl.read_parquet(grid_file)
        if table.height and all(n in table.columns for n in names):
            points = table.select(names).to_numpy().astype(np.float64)
            return points, f"the {len(points)} points of {grid_file.name}"
    spec = _spec(constraint.env)
    if spec is not None:
        grid = spec.metric_grid
        if grid is not None and tuple(grid.axis_names) == names:
            points = grid.points()
            return points, f"the {len(points)} points of the {spec.family} metric grid"
    # The box the network's normalization maps to [-1, 1]: the inputs' range in training.
    shift = constraint.net.input_shift.double().numpy()
    scale = constraint.net.input_scale.double().numpy()
    rng = np.random.default_rng(0)
    points = rng.uniform(shift - scale, shift + scale, size=(BOX_POINTS, len(names)))
    return points, f"{BOX_POINTS} seeded points of the inputs' normalization box"


def max_difference(model_bytes: bytes, constraint: LearnedConstraint, points: np.ndarray) -> float:
    """The largest |onnxruntime - torch| of the model's cost on `points` (NaN counts as inf)."""
    _, ort = _onnx_modules()
    options = ort.SessionOptions()
    options.log_severity_level = 3
    session = ort.InferenceSession(model_bytes, options, providers=["CPUExecutionProvider"])
    x = points.astype(np.float32)
    feeds = {n: np.ascontiguousarray(x[:, i]) for i, n in enumerate(constraint.features)}
    got = np.asarray(session.run([OUTPUT], feeds)[0], dtype=np.float64)
    want = constraint(points)
    if got.shape != want.shape:
        return float("inf")
    diff = np.abs(got - want)
    return float("inf") if not np.isfinite(diff).all() else float(diff.max(initial=0.0))


def export_constraint(
    params: ConstraintExportParams, out: Path, *, force: bool = False
) -> dict[str, Any]:
    """Write the run's constraint as the ONNX file `out` (atomically, after the onnxruntime
    check) and summarise it. An existing `out` is replaced only with `force` and only when it
    is an ONNX constraint iclpipe exported."""
    _onnx_modules()
    target = Path(out).absolute()
    if target.is_dir() and not target.is_symlink():
        raise IclpipeError(f"{target} is a folder", "give the path of the .onnx file to write")
    check_inputs(target, input_paths(params))
    check_export_target(target, force, is_export, "an ONNX constraint")
    constraint = load_constraint(params.run)
    model_bytes = onnx_model(constraint).SerializeToString()
    points, where = check_points(constraint)
    diff = max_difference(model_bytes, constraint, points)
    if not diff < TOLERANCE:
        raise IclpipeError(
            f"the ONNX model of {params.run} differs from the torch network by {diff:.3g} on "
            f"{where} (the limit is {TOLERANCE:g}), so no file was written",
            "check the onnx and onnxruntime versions (pip install -U 'iclpipe[onnx]'), then "
            "export again; report it if it persists",
        )
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        remove_stale(target)
        tmp = temp_sibling(target)
    except OSError as e:
        raise from_os_error(e, target) from None
    try:
        with open(tmp, "wb") as f:
            f.write(model_bytes)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, target)
    except OSError as e:
        remove_path(tmp)
        raise from_os_error(e, target) from None
    except BaseException:
        remove_path(tmp)
        raise
    return {
        "file": str(target),
        "run": str(params.run),
        "format": params.format,
        "env": constraint.env,
        "inputs": list(constraint.features),
        "input_shape": ["N"],
        "input_dtype": "float32",
        "output": OUTPUT,
        "opset": OPSET,
        "check_points": len(points),
        "checked_on": where,
        "max_abs_diff": diff,
        "bytes": target.stat().st_size,
        "sha256": sha256_file(target),
    }


def is_export(path: Path) -> bool:
    """Whether `path` is an ONNX model that `export_constraint` wrote (by its metadata)."""
    onnx, _ = _onnx_modules()
    try:
        if path.stat().st_size > _MAX_MODEL_BYTES:
            return False
        model = onnx.load(str(path), load_external_data=False)
    except Exception:
        # Whatever the protobuf parser raises on a file that is not ONNX, it is not ours.
        return False
    return any(p.key == "format" and p.value == ONNX_FORMAT for p in model.metadata_props)


def _spec(env: str | None) -> Any:
    if env is None:
        return None
    from iclpipe.envs.registry import get_spec

    try:
        return get_spec(env)
    except IclpipeError:
        return None


def _feature_info(constraint: LearnedConstraint) -> dict[str, tuple[str, str]]:
    """feature -> (unit, description) from the run's env spec; empty when it is unknown."""
    spec = _spec(constraint.env)
    if spec is None:
        return {}
    return {f.name: (f.unit, f.description) for f in spec.features}
