"""Trajectory store v1: the column model shared by the writer, the reader and the validator.

info.json is canonical; the same feature facts are mirrored into Arrow field metadata so a
Parquet file read on its own still says what each column means.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field
from typing import Any, Literal

import polars as pl
import pyarrow as pa

from iclpipe.errors import IclpipeError

FORMAT = "iclpipe.trajectories"
FORMAT_VERSION = 1
INFO_FILE = "info.json"
EPISODES_FILE = "episodes.parquet"
STEPS_DIR = "steps"
SCHEMA_FILE = "trajectory-store.v1.json"

Role = Literal["state", "action", "context"]
DType = Literal["float32", "float64", "int32", "int64", "bool", "string"]
ROLES: tuple[str, ...] = ("state", "action", "context")

ARROW_TYPES: dict[str, pa.DataType] = {
    "float32": pa.float32(),
    "float64": pa.float64(),
    "int32": pa.int32(),
    "int64": pa.int64(),
    "bool": pa.bool_(),
    "string": pa.large_string(),
}
POLARS_TYPES: dict[str, pl.DataType] = {
    "float32": pl.Float32(),
    "float64": pl.Float64(),
    "int32": pl.Int32(),
    "int64": pl.Int64(),
    "bool": pl.Boolean(),
    "string": pl.String(),
}
FLOAT_DTYPES = frozenset({"float32", "float64"})


def dtype_name(dtype: pl.DataType) -> str:
    """The store's dtype name for a polars dtype, or an error naming what is supported."""
    for name, pdt in POLARS_TYPES.items():
        if dtype == pdt:
            return name
    raise IclpipeError(
        f"column dtype {dtype} is not a store dtype",
        f"cast it to one of {', '.join(POLARS_TYPES)} before writing",
    )


@dataclass(frozen=True)
class Feature:
    """One scalar feature column of the steps table."""

    name: str
    """Column name, lower snake case (`ego_speed`, `gap_front`)."""
    role: Role
    """`state`, `action` or `context` (known to the agent but neither state nor action)."""
    dtype: DType
    unit: str
    """SI unit (`m`, `m/s`, `s`, `1` for dimensionless, `` for ids and flags)."""
    description: str
    """One line: what the value is and how it was derived."""
    nullable: bool = False
    """True when null means "absent" (e.g. no preceding vehicle); NaN is never allowed."""

    def __post_init__(self) -> None:
        if self.role not in ROLES:
            raise IclpipeError(
                f"feature {self.name!r} has role {self.role!r}",
                f"use one of {', '.join(ROLES)}",
            )
        if self.dtype not in POLARS_TYPES:
            raise IclpipeError(
                f"feature {self.name!r} has dtype {self.dtype!r}",
                f"use one of {', '.join(POLARS_TYPES)}",
            )
        if not self.description.strip():
            raise IclpipeError(
                f"feature {self.name!r} has no description",
                "give every feature a one-line description",
            )
        if self.name in STANDARD_STEP_COLUMNS:
            raise IclpipeError(
                f"feature name {self.name!r} is a standard step column",
                f"rename it; reserved names are {', '.join(STANDARD_STEP_COLUMNS)}",
            )

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    @staticmethod
    def from_json(obj: dict[str, Any]) -> Feature:
        return Feature(
            name=obj["name"],
            role=obj["role"],
            dtype=obj["dtype"],
            unit=obj["unit"],
            description=obj["description"],
            nullable=bool(obj.get("nullable", False)),
        )

    def arrow_field(self) -> pa.Field:
        return pa.field(
            self.name,
            ARROW_TYPES[self.dtype],
            nullable=True,
            metadata={
                b"role": self.role.encode(),
                b"unit": self.unit.encode(),
                b"description": self.description.encode(),
                b"nullable": b"true" if self.nullable else b"false",
            },
        )


@dataclass(frozen=True)
class StandardColumn:
    name: str
    dtype: DType
    description: str
    unit: str = ""


# Fixed columns of every steps table, in file order; reward and cost are optional.
STANDARD_STEP_COLUMNS: dict[str, StandardColumn] = {
    c.name: c
    for c in (
        StandardColumn("episode", "int64", "episode id, matches episodes.parquet"),
        StandardColumn("step", "int64", "step index within the episode, contiguous from 0"),
        StandardColumn("t", "float64", "time since the episode start", "s"),
        StandardColumn("reward", "float64", "reward received after the step's action"),
        StandardColumn("cost", "float64", "true constraint cost of the step, when known"),
        StandardColumn("terminated", "bool", "the episode ended in a terminal state here"),
        StandardColumn("truncated", "bool", "the episode was cut here (time limit, end of data)"),
    )
}
OPTIONAL_STEP_COLUMNS = ("reward", "cost")

STANDARD_EPISODE_COLUMNS: dict[str, StandardColumn] = {
    c.name: c
    for c in (
        StandardColumn("episode", "int64", "episode id"),
        StandardColumn("length", "int64", "number of steps"),
        StandardColumn("source", "string", "where the episode came from, e.g. highd/17/track/342"),
        StandardColumn("split", "string", "dataset split (train, test, ...)"),
        StandardColumn("return", "float64", "undiscounted sum of rewards, null when unknown"),
        StandardColumn("cost", "float64", "undiscounted sum of true costs, null when unknown"),
        StandardColumn(
            "outcome", "string", "how the episode ended (goal, collision, ...), or null"
        ),
    )
}


@dataclass(frozen=True)
class EpisodeColumn:
    """An extra per-episode column (recording id, track id, vehicle class, ...)."""

    name: str
    dtype: DType
    description: str

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class FileRecord:
    """Size and sha256 of one file of a store, as the writer produced it."""

    size: int
    sha256: str

    def to_json(self) -> dict[str, Any]:
        return {"size": self.size, "sha256": self.sha256}


def provenance_digest(provenance: dict[str, Any]) -> str:
    """Hex sha256 of the provenance as canonical JSON: keys sorted, separators `,` and `:`,
    non-ASCII characters as \\u escapes.

    Canonical so that re-indenting or re-ordering info.json keeps the hash, while any edit of a
    value changes it; ASCII so that any string (a file name that is not UTF-8) can be hashed.
    """
    text = json.dumps(provenance, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode("ascii")).hexdigest()


@dataclass
class StoreInfo:
    """The parsed info.json of a store."""

    features: list[Feature]
    provenance: dict[str, Any]
    episodes: int = 0
    steps: int = 0
    has_reward: bool = False
    has_cost: bool = False
    episode_columns: list[EpisodeColumn] = field(default_factory=list)
    parts: list[str] = field(default_factory=list)
    files: dict[str, FileRecord] | None = None
    """Size and sha256 of episodes.parquet and every part file; None in stores written before
    checksums were recorded."""
    provenance_sha256: str | None = None
    """`provenance_digest(provenance)` at write time; None in stores written before it."""

    def feature(self, name: str) -> Feature:
        for f in self.features:
            if f.name == name:
                return f
        raise IclpipeError(
            f"the store has no feature {name!r}",
            f"use one of: {', '.join(f.name for f in self.features)}",
        )

    def feature_names(self, roles: tuple[str, ...] = ROLES) -> list[str]:
        return [f.name for f in self.features if f.role in roles]

    def step_columns(self) -> list[str]:
        """All steps-table columns in file order."""
        cols = ["episode", "step", "t"]
        cols += [f.name for f in self.features]
        if self.has_reward:
            cols.append("reward")
        if self.has_cost:
            cols.append("cost")
        return [*cols, "terminated", "truncated"]

    def step_dtypes(self) -> dict[str, str]:
        out: dict[str, str] = {c: STANDARD_STEP_COLUMNS[c].dtype for c in ("episode", "step", "t")}
        out.update({f.name: f.dtype for f in self.features})
        if self.has_reward:
            out["reward"] = "float64"
        if self.has_cost:
            out["cost"] = "float64"
        out["terminated"] = "bool"
        out["truncated"] = "bool"
        return out

    def nullable_columns(self) -> set[str]:
        return {f.name for f in self.features if f.nullable}

    def arrow_schema(self) -> pa.Schema:
        fields: list[pa.Field] = []
        by_name = {f.name: f for f in self.features}
        for name in self.step_columns():
            if name in by_name:
                fields.append(by_name[name].arrow_field())
            else:
                col = STANDARD_STEP_COLUMNS[name]
                fields.append(
                    pa.field(
                        name,
                        ARROW_TYPES[col.dtype],
                        nullable=True,
                        metadata={
                            b"description": col.description.encode(),
                            b"unit": col.unit.encode(),
                        },
                    )
                )
        return pa.schema(
            fields, metadata={b"iclpipe.format": f"{FORMAT}/{FORMAT_VERSION}".encode()}
        )

    def episode_dtypes(self) -> dict[str, str]:
        out: dict[str, str] = {name: c.dtype for name, c in STANDARD_EPISODE_COLUMNS.items()}
        out.update({c.name: c.dtype for c in self.episode_columns})
        return out

    def to_json(self) -> dict[str, Any]:
        obj: dict[str, Any] = {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "episodes": self.episodes,
            "steps": self.steps,
            "features": [f.to_json() for f in self.features],
            "columns": {"reward": self.has_reward, "cost": self.has_cost},
            "episode_columns": [c.to_json() for c in self.episode_columns],
            "parts": list(self.parts),
        }
        # Optional keys of version 1: written only when known, so info.json of a store that
        # predates them round-trips unchanged.
        if self.files is not None:
            obj["files"] = {rel: rec.to_json() for rel, rec in self.files.items()}
        obj["provenance"] = self.provenance
        if self.provenance_sha256 is not None:
            obj["provenance_sha256"] = self.provenance_sha256
        return obj

    def dumps(self) -> str:
        return json.dumps(self.to_json(), indent=2, sort_keys=False) + "\n"

    @staticmethod
    def from_json(obj: dict[str, Any]) -> StoreInfo:
        return StoreInfo(
            features=[Feature.from_json(f) for f in obj["features"]],
            provenance=obj["provenance"],
            episodes=int(obj["episodes"]),
            steps=int(obj["steps"]),
            has_reward=bool(obj["columns"]["reward"]),
            has_cost=bool(obj["columns"]["cost"]),
            episode_columns=[
                EpisodeColumn(c["name"], c["dtype"], c["description"])
                for c in obj.get("episode_columns", [])
            ],
            parts=list(obj["parts"]),
            files=(
                None
                if obj.get("files") is None
                else {
                    rel: FileRecord(int(rec["size"]), str(rec["sha256"]))
                    for rel, rec in obj["files"].items()
                }
            ),
            provenance_sha256=obj.get("provenance_sha256"),
        )
