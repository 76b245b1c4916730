"""Minari datasets in and out: `iclpipe ingest minari` and `iclpipe export minari`.

A Minari episode of n steps holds n + 1 observations (the last one after the last action), n
actions, rewards, terminations and truncations. Ingest makes step k of the store from
observation k and action k, split into scalar features: a Box space's flattened components (C
order) are `obs_0 ... obs_{d-1}` and `action_0 ...`, a Discrete space is one `obs` or `action`
column, or a TOML mapping names them (`load_mapping`). The observation after the last step
goes into the episodes table as `final_<feature>` columns, and the spaces, the env spec and
the dataset's metadata into the store's provenance, so that exporting the store writes the
same episodes back (`export_minari`, through Minari's own `create_dataset_from_buffers`).

Minari has no time axis and no cost: a step's `t` is step * dt (mapping key `dt`, default 1
second), and a store's `cost` column is not exported. Episode infos are not read.

A mapping file:

    dt = 0.02                     # seconds per step (optional, default 1)

    [[features]]
    name = "cart_position"        # lower snake case
    role = "state"                # state | context: an observation component; action: an action one
    index = 0                     # index into the flattened observation (or action)
    unit = "m"
    description = "cart position along the track"

Components the mapping leaves out are not ingested (such a store exports with the spaces of
its features instead of the dataset's).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import tomllib
import warnings
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from iclpipe.errors import IclpipeError, from_os_error
from iclpipe.provenance import code_version, file_records
from iclpipe.store.atomic import (
    check_export_target,
    check_inputs,
    remove_path,
    remove_stale,
    temp_sibling,
)
from iclpipe.store.schema import ROLES, STANDARD_STEP_COLUMNS, EpisodeColumn, Feature, StoreInfo

SOURCE_KIND = "minari"
EXPORT_KEY = "iclpipe_export"
"""Key of the dataset metadata that marks a Minari dataset `export_minari` wrote."""
EXPORT_FORMAT = "iclpipe.minari-export/1"
FINAL_PREFIX = "final_"
BATCH_EPISODES = 256
_INSTALL = "install it with: pip install 'iclpipe[minari]'"
_DTYPES = {"float32": "float32", "float64": "float64", "int32": "int32", "int64": "int64"}
_METADATA_KEYS = ("author", "author_email", "algorithm_name", "code_permalink", "description")


@dataclass(frozen=True)
class MinariIngestParams:
    dataset: str = field(metadata={"input": True})
    """A local dataset id (under MINARI_DATASETS_PATH or ~/.minari/datasets) or a path to a
    dataset folder (the one holding data/, or data/ itself)."""
    mapping: str | None = field(default=None, metadata={"input": True})
    """TOML file naming the observation and action components (module docstring)."""

    def __post_init__(self) -> None:
        if not self.dataset:
            raise IclpipeError("MinariIngestParams.dataset is empty", "pass a dataset id or path")


@dataclass(frozen=True)
class MinariExportParams:
    store: str = field(metadata={"input": True})
    """The trajectory store to export."""
    dataset_id: str = ""
    """Minari id of the new dataset, `(namespace/)name-vN`."""
    out_root: str | None = None
    """Datasets root to write under (default: MINARI_DATASETS_PATH, else ~/.minari/datasets)."""

    def __post_init__(self) -> None:
        if not self.dataset_id:
            raise IclpipeError(
                "MinariExportParams.dataset_id is empty", "pass --dataset-id, e.g. iclpipe/a-v0"
            )


@dataclass(frozen=True)
class Component:
    """One store feature read from component `index` of the flattened observation or action."""

    feature: Feature
    index: int


def _minari() -> Any:
    try:
        import minari
    except ImportError as e:
        raise IclpipeError(f"Minari is not installed ({e.name} is missing)", _INSTALL) from None
    return minari


def datasets_root() -> Path:
    """Minari's local datasets root: MINARI_DATASETS_PATH, else ~/.minari/datasets (as Minari
    resolves it, without creating it)."""
    given = os.environ.get("MINARI_DATASETS_PATH")
    return Path(given) if given else Path.home() / ".minari" / "datasets"


def dataset_data_path(dataset: str) -> Path:
    """The data/ folder of a dataset given as a path or a local id."""
    given = Path(dataset).expanduser()
    for candidate in (given / "data", given):
        if (candidate / "metadata.json").is_file():
            return candidate
    by_id = datasets_root() / dataset / "data"
    if (by_id / "metadata.json").is_file():
        return by_id
    raise IclpipeError(
        f"no Minari dataset {dataset!r}: neither a folder holding data/metadata.json nor a "
        f"local dataset id under {datasets_root()}",
        "pass the dataset folder, or an id listed by `minari list local` (set "
        "MINARI_DATASETS_PATH for another root)",
    )


# --- the mapping ------------------------------------------------------------------------------


def _space_components(space: Any, what: str, where: str) -> tuple[int, str]:
    """(number of scalar components, store dtype) of a Box or Discrete space."""
    import gymnasium as gym

    if isinstance(space, gym.spaces.Discrete):
        return 1, "int64"
    if isinstance(space, gym.spaces.Box):
        dtype = np.dtype(space.dtype)
        if dtype.name in _DTYPES:
            return int(np.prod(space.shape, dtype=np.int64)), _DTYPES[dtype.name]
        if dtype.kind in "iu" and dtype.itemsize < 8:
            return int(np.prod(space.shape, dtype=np.int64)), "int64"
    raise IclpipeError(
        f"{where}: the {what} space {space} is not a Box of numbers or a Discrete space",
        "iclpipe stores scalar features: ingest datasets whose observations and actions are "
        "flat vectors or integers (image and Dict spaces are not supported)",
    )


def default_components(obs_space: Any, act_space: Any, where: str) -> list[Component]:
    """obs_i / action_i for Box components, obs / action for a Discrete space."""
    out = []
    for role, space, stem in (("state", obs_space, "obs"), ("action", act_space, "action")):
        n, dtype = _space_components(space, "observation" if role == "state" else "action", where)
        discrete = not hasattr(space, "shape") or space.shape == ()
        for i in range(n):
            name = stem if discrete else f"{stem}_{i}"
            what = "observation" if role == "state" else "action"
            description = f"{what} component {i} of the Minari dataset (unit unknown)"
            out.append(Component(Feature(name, role, dtype, "", description), i))  # type: ignore[arg-type]
    return out


def _bad(where: str, key: str, problem: str, fix: str) -> IclpipeError:
    return IclpipeError(f"{where}: key `{key}` {problem}", fix)


def mapping_components(
    obj: Mapping[str, Any], obs_space: Any, act_space: Any, where: str
) -> tuple[list[Component], float]:
    """Validate parsed mapping data against the dataset's spaces: (components, dt)."""
    for key in obj:
        if key not in ("dt", "features"):
            raise _bad(where, key, "is not a mapping key", "use only: dt, features")
    dt = obj.get("dt", 1.0)
    if (
        isinstance(dt, bool)
        or not isinstance(dt, int | float)
        or not (math.isfinite(dt) and dt > 0)
    ):
        raise _bad(where, "dt", f"must be a positive number of seconds, got {dt!r}", "fix it")
    entries = obj.get("features")
    if not isinstance(entries, list) or not entries:
        raise _bad(where, "features", "is missing or empty", "add one [[features]] per component")
    sizes = {
        "state": _space_components(obs_space, "observation", where),
        "action": _space_components(act_space, "action", where),
    }
    sizes["context"] = sizes["state"]
    allowed = ("name", "role", "index", "unit", "description")
    out: list[Component] = []
    for i, entry in enumerate(entries):
        prefix = f"features[{i}]."
        if not isinstance(entry, Mapping):
            raise _bad(where, f"features[{i}]", "must be a table", "write each as [[features]]")
        for key in entry:
            if key not in allowed:
                raise _bad(
                    where, prefix + key, "is not a feature key", f"use only: {', '.join(allowed)}"
                )
        for key in allowed:
            if key not in entry:
                raise _bad(
                    where, prefix + key, "is missing", f"every feature needs {', '.join(allowed)}"
                )
        name, role, index = entry["name"], entry["role"], entry["index"]
        if (
            not isinstance(name, str)
            or not name
            or name != name.strip()
            or name in STANDARD_STEP_COLUMNS
        ):
            raise _bad(
                where,
                prefix + "name",
                f"is {name!r}",
                "use lower snake case that is not a standard step column (reward, cost, ...)",
            )
        if role not in ROLES:
            raise _bad(where, prefix + "role", f"is {role!r}", f"use one of: {', '.join(ROLES)}")
        n, dtype = sizes[role]
        source = "action" if role == "action" else "observation"
        if isinstance(index, bool) or not isinstance(index, int) or not 0 <= index < n:
            raise _bad(
                where,
                prefix + "index",
                f"is {index!r}, but the {source} has {n} component(s)",
                f"use an index from 0 to {n - 1} into the flattened {source}",
            )
        unit, description = entry["unit"], entry["description"]
        if not isinstance(unit, str):
            raise _bad(where, prefix + "unit", f"must be a string, got {unit!r}", 'use "" for ids')
        if not isinstance(description, str) or not description.strip():
            raise _bad(where, prefix + "description", "is empty", "say in one line what it is")
        feature = Feature(name, role, dtype, unit, description.strip())  # type: ignore[arg-type]
        out.append(Component(feature, index))
    names = [c.feature.name for c in out]
    used = [("action" if c.feature.role == "action" else "observation", c.index) for c in out]
    for i, c in enumerate(out):
        if names.index(c.feature.name) != i:
            raise _bad(where, f"features[{i}].name", f"repeats {c.feature.name!r}", "rename it")
        if used.index(used[i]) != i:
            raise _bad(
                where,
                f"features[{i}].index",
                f"repeats {used[i][0]} component {c.index}",
                "map each component once",
            )
    return out, float(dt)


def load_mapping(path: Path, obs_space: Any, act_space: Any) -> tuple[list[Component], float]:
    """Read a TOML mapping file and check it against the dataset's spaces."""
    try:
        obj = tomllib.loads(path.read_bytes().decode("utf-8"))
    except FileNotFoundError:
        raise IclpipeError(
            f"mapping file {path} does not exist", "check the --mapping path"
        ) from None
    except (OSError, UnicodeDecodeError) as e:
        raise IclpipeError(
            f"mapping file {path} cannot be read: {e}", "pass a UTF-8 TOML file"
        ) from None
    except tomllib.TOMLDecodeError as e:
        raise IclpipeError(
            f"mapping file {path} is not valid TOML: {e}", "fix the TOML syntax"
        ) from None
    return mapping_components(obj, obs_space, act_space, f"mapping {path}")


# --- ingest -----------------------------------------------------------------------------------


def _flat(values: Any, n_rows: int) -> np.ndarray:
    return np.asarray(values).reshape(n_rows, -1)


def _batches(dataset: Any, components: list[Component], dt: float, where: str) -> Iterator[Any]:
    from iclpipe.store.writer import StoreBatch

    obs_parts = [c for c in components if c.feature.role != "action"]
    act_parts = [c for c in components if c.feature.role == "action"]
    steps: list[pl.DataFrame] = []
    episodes: list[dict[str, Any]] = []
    seeds = {
        int(m["id"]): m.get("seed")
        for m in dataset.storage.get_episode_metadata(dataset.episode_indices)
    }
    for ep in dataset.iterate_episodes():
        n = len(ep.rewards)
        obs, act = _flat(ep.observations, n + 1), _flat(ep.actions, n)
        if not isinstance(ep.observations, np.ndarray) or not isinstance(ep.actions, np.ndarray):
            raise IclpipeError(
                f"{where}: episode {ep.id} holds nested observations", "use a Box dataset"
            )
        columns: dict[str, Any] = {
            "episode": np.full(n, int(ep.id), dtype=np.int64),
            "step": np.arange(n, dtype=np.int64),
            "t": np.arange(n, dtype=np.float64) * dt,
        }
        for c in obs_parts:
            columns[c.feature.name] = obs[:n, c.index]
        for c in act_parts:
            columns[c.feature.name] = act[:, c.index]
        columns["reward"] = np.asarray(ep.rewards, dtype=np.float64)
        columns["terminated"] = np.asarray(ep.terminations, dtype=bool)
        columns["truncated"] = np.asarray(ep.truncations, dtype=bool)
        steps.append(pl.DataFrame(columns))
        row: dict[str, Any] = {
            "episode": int(ep.id),
            "source": f"minari/{dataset.spec.dataset_id}/{ep.id}",
        }
        row.update({FINAL_PREFIX + c.feature.name: obs[n, c.index].item() for c in obs_parts})
        seed = seeds.get(int(ep.id))
        # Minari's seeds are unsigned 64-bit, beyond int64: kept as decimal text.
        row["seed"] = None if seed is None else str(int(seed))
        episodes.append(row)
        if len(episodes) == BATCH_EPISODES:
            yield StoreBatch(pl.concat(steps), _episode_frame(episodes, obs_parts))
            steps, episodes = [], []
    if episodes:
        yield StoreBatch(pl.concat(steps), _episode_frame(episodes, obs_parts))


def _episode_frame(rows: list[dict[str, Any]], obs_parts: list[Component]) -> pl.DataFrame:
    from iclpipe.store.schema import POLARS_TYPES

    schema: dict[str, Any] = {"episode": pl.Int64, "source": pl.String}
    for c in obs_parts:
        schema[FINAL_PREFIX + c.feature.name] = POLARS_TYPES[c.feature.dtype]
    schema["seed"] = pl.String
    return pl.DataFrame(rows, schema=schema)


def ingest_minari(params: MinariIngestParams, out: Path, *, force: bool = False) -> StoreInfo:
    """Write the Minari dataset `params.dataset` as a trajectory store at `out`."""
    from iclpipe.store.atomic import check_target, input_paths
    from iclpipe.store.writer import write_store

    minari = _minari()
    from minari.serialization import serialize_space

    data_path = dataset_data_path(params.dataset)
    check_target(out, replace=force, kind="store", inputs=[*input_paths(params), data_path.parent])
    where = f"Minari dataset {params.dataset}"
    try:
        dataset = minari.MinariDataset(data_path)
    except Exception as e:
        # Minari raises ValueError, KeyError or h5py/pyarrow errors on a damaged dataset.
        raise IclpipeError(
            f"{where} cannot be opened by Minari ({type(e).__name__}: {e})",
            "check that it is a complete Minari dataset of a supported version",
        ) from None
    obs_space, act_space = dataset.observation_space, dataset.action_space
    if params.mapping is None:
        components, dt = default_components(obs_space, act_space, where), 1.0
    else:
        components, dt = load_mapping(Path(params.mapping), obs_space, act_space)
    metadata = dataset.storage.metadata
    env_spec = metadata.get("env_spec")
    layout = {
        "dataset_id": metadata.get("dataset_id"),
        "minari_version": metadata.get("minari_version"),
        "data_format": metadata.get("data_format"),
        "observation_space": serialize_space(obs_space),
        "action_space": serialize_space(act_space),
        "env_spec": env_spec if isinstance(env_spec, str) else None,
        "observation": _index_names(components, "observation", obs_space),
        "action": _index_names(components, "action", act_space),
        "dt": dt,
        "metadata": {k: _jsonable(metadata[k]) for k in _METADATA_KEYS if k in metadata},
    }
    inputs = sorted(p for p in data_path.rglob("*") if p.is_file())
    if params.mapping is not None:
        inputs.append(Path(params.mapping))
    provenance = {
        "source_kind": SOURCE_KIND,
        "inputs": file_records(inputs),
        "parameters": {"dataset": params.dataset, "mapping": params.mapping, "minari": layout},
    }
    obs_parts = [c for c in components if c.feature.role != "action"]
    episode_columns = [
        EpisodeColumn(
            FINAL_PREFIX + c.feature.name,
            c.feature.dtype,
            f"{c.feature.name} after the episode's last step (Minari's last observation)",
        )
        for c in obs_parts
    ]
    episode_columns.append(
        EpisodeColumn(
            "seed", "string", "reset seed of the episode (decimal), if Minari recorded one"
        )
    )
    try:
        return write_store(
            out,
            _batches(dataset, components, dt, where),
            features=[c.feature for c in components],
            provenance=provenance,
            has_reward=True,
            has_cost=False,
            episode_columns=episode_columns,
            force=force,
        )
    except OSError as e:
        raise from_os_error(e) from None


def _index_names(components: list[Component], source: str, space: Any) -> list[str | None]:
    """Feature name of each component of the flattened observation or action (None: unmapped)."""
    n = _space_components(space, source, source)[0]
    names: list[str | None] = [None] * n
    for c in components:
        if (c.feature.role == "action") == (source == "action"):
            names[c.index] = c.feature.name
    return names


def _jsonable(value: Any) -> Any:
    return sorted(value) if isinstance(value, set | frozenset) else value


# --- export -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Layout:
    observation: list[str]
    action: list[str]
    obs_space: Any
    act_space: Any
    env_spec: Any
    metadata: dict[str, Any]


def _store_layout(info: StoreInfo, store_path: Path) -> _Layout:
    """The spaces and columns to export: the dataset's own when the store came from Minari with
    every component, else Box/Discrete spaces over the store's features."""
    import gymnasium as gym
    from minari.serialization import deserialize_space

    recorded = info.provenance.get("parameters", {}).get("minari")
    names = set(info.feature_names())
    if (
        info.provenance.get("source_kind") == SOURCE_KIND
        and isinstance(recorded, dict)
        and all(
            n is not None and n in names for n in [*recorded["observation"], *recorded["action"]]
        )
    ):
        env_spec = None
        if recorded.get("env_spec"):
            with contextlib.suppress(Exception):
                env_spec = gym.envs.registration.EnvSpec.from_json(recorded["env_spec"])
        return _Layout(
            list(recorded["observation"]),
            list(recorded["action"]),
            deserialize_space(recorded["observation_space"]),
            deserialize_space(recorded["action_space"]),
            env_spec,
            dict(recorded.get("metadata", {})),
        )
    by_name = {f.name: f for f in info.features}
    observation = [f.name for f in info.features if f.role in ("state", "context")]
    action = [f.name for f in info.features if f.role == "action"]
    if not observation or not action:
        raise IclpipeError(
            f"the store {store_path} has no {'state' if not observation else 'action'} feature, "
            "and a Minari dataset needs observations and actions",
            "export a store with state and action features",
        )
    for n in observation + action:
        if by_name[n].dtype in ("bool", "string") or by_name[n].nullable:
            raise IclpipeError(
                f"the store's feature {n!r} is {by_name[n].dtype}"
                + (" and nullable" if by_name[n].nullable else ""),
                "a Minari export needs numeric features without nulls",
            )
    obs_dtype = (
        np.float32 if all(by_name[n].dtype == "float32" for n in observation) else np.float64
    )
    obs_space = gym.spaces.Box(-np.inf, np.inf, (len(observation),), obs_dtype)
    only = by_name[action[0]]
    if len(action) == 1 and only.dtype in ("int32", "int64"):
        act_space: Any = None  # Discrete, sized from the data
    else:
        act_dtype = np.float32 if all(by_name[n].dtype == "float32" for n in action) else np.float64
        act_space = gym.spaces.Box(-np.inf, np.inf, (len(action),), act_dtype)
    return _Layout(observation, action, obs_space, act_space, None, {})


def _export_buffers(store: Any, layout: _Layout) -> tuple[list[Any], dict[str, Any]]:
    """Minari episode buffers of the store (episodes renumbered 0..N-1) and a summary."""
    from minari.data_collector import EpisodeBuffer

    info: StoreInfo = store.info
    episodes = store.episodes()
    finals = [FINAL_PREFIX + n for n in layout.observation]
    have_finals = all(c in episodes.columns for c in finals)
    seeds = (
        dict(zip(episodes["episode"], episodes["seed"], strict=True))
        if "seed" in episodes.columns
        else {}
    )
    final_rows = (
        {int(row[0]): row[1:] for row in episodes.select(["episode", *finals]).iter_rows()}
        if have_finals
        else {}
    )
    columns = [*layout.observation, *layout.action, "terminated", "truncated"]
    if info.has_reward:
        columns.append("reward")
    buffers: list[Any] = []
    ids: list[int] = []
    cut = dropped = 0
    obs_shape = getattr(layout.obs_space, "shape", ()) or ()
    act_shape = getattr(layout.act_space, "shape", ()) if layout.act_space is not None else ()
    for df in store.iter_episodes(columns):
        episode = int(df["episode"][0])
        obs = df.select(layout.observation).to_numpy()
        final = final_rows.get(episode)
        if final is not None and all(v is not None for v in final):
            obs = np.concatenate([obs, np.asarray([final], dtype=obs.dtype)])
            rows = slice(0, df.height)
        else:
            # No observation after the last step: the last step's state becomes the final
            # observation, its transition is dropped and the episode ends truncated.
            if df.height < 2:
                dropped += 1
                continue
            cut += 1
            rows = slice(0, df.height - 1)
        n = rows.stop
        terminated = df["terminated"].to_numpy()[rows].copy()
        truncated = df["truncated"].to_numpy()[rows].copy()
        if n < df.height:
            truncated[-1] = not terminated[-1]
        rewards = df["reward"].to_numpy()[rows] if info.has_reward else np.zeros(n)
        actions = df.select(layout.action).to_numpy()[rows]
        obs_dtype = getattr(layout.obs_space, "dtype", np.int64)
        act_dtype = (
            getattr(layout.act_space, "dtype", np.int64)
            if layout.act_space is not None
            else np.int64
        )
        seed = seeds.get(episode)
        buffers.append(
            EpisodeBuffer(
                id=len(buffers),
                seed=None if seed is None else int(seed),
                observations=obs.astype(obs_dtype).reshape(n + 1, *obs_shape),
                actions=actions.astype(act_dtype).reshape(n, *act_shape),
                rewards=np.asarray(rewards, dtype=np.float64),
                terminations=terminated.astype(bool),
                truncations=truncated.astype(bool),
                infos={},
            )
        )
        ids.append(episode)
    return buffers, {"episode_ids": ids, "cut": cut, "dropped": dropped}


def is_export(dataset_dir: Path) -> bool:
    """Whether `dataset_dir` is a Minari dataset folder that `export_minari` wrote."""
    try:
        meta = json.loads((dataset_dir / "data" / "metadata.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    marker = meta.get(EXPORT_KEY) if isinstance(meta, dict) else None
    return isinstance(marker, dict) and marker.get("format") == EXPORT_FORMAT


@contextlib.contextmanager
def _datasets_path(root: Path) -> Iterator[None]:
    """Point Minari at `root` for the block (it reads MINARI_DATASETS_PATH on every call)."""
    before = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(root)
    try:
        yield
    finally:
        if before is None:
            del os.environ["MINARI_DATASETS_PATH"]
        else:
            os.environ["MINARI_DATASETS_PATH"] = before


def export_minari(params: MinariExportParams, *, force: bool = False) -> dict[str, Any]:
    """Write the store `params.store` as the Minari dataset `params.dataset_id` (built in a
    temporary root, moved into place when complete) and summarise it."""
    minari = _minari()
    from minari.dataset.minari_dataset import parse_dataset_id

    from iclpipe.store import Store

    try:
        namespace, _, _ = parse_dataset_id(params.dataset_id)
    except Exception as e:
        raise IclpipeError(
            f"{params.dataset_id!r} is not a Minari dataset id ({e})",
            "use (namespace/)name-vN, e.g. iclpipe/gridworld-expert-v0",
        ) from None
    root = Path(params.out_root).expanduser() if params.out_root else datasets_root()
    target = (root / params.dataset_id).absolute()
    check_inputs(target, [params.store])
    check_export_target(
        target,
        force,
        is_export,
        "a Minari dataset",
        name=f"the Minari dataset {target}",
        other="another --dataset-id",
    )
    store = Store(params.store)
    layout = _store_layout(store.info, store.path)
    buffers, summary = _export_buffers(store, layout)
    if not buffers:
        raise IclpipeError(
            f"the store {params.store} has no episode Minari can hold (episodes of one step "
            "without a final observation are dropped)",
            "export a store with longer episodes",
        )
    act_space = layout.act_space
    if act_space is None:
        import gymnasium as gym

        act_space = gym.spaces.Discrete(int(max(int(b.actions.max()) for b in buffers)) + 1)
    try:
        root.mkdir(parents=True, exist_ok=True)
        remove_stale(target)
        scratch = temp_sibling(root / f"iclpipe-minari-{params.dataset_id.replace('/', '-')}")
        scratch.mkdir()
    except OSError as e:
        raise from_os_error(e, target) from None
    description = layout.metadata.get("description") or (
        f"iclpipe trajectory store {store.path} (source {store.info.provenance.get('source_kind')})"
    )
    try:
        with _datasets_path(scratch), warnings.catch_warnings():
            # Minari warns about every metadata field left unset (author, e-mail, ...).
            warnings.simplefilter("ignore", UserWarning)
            dataset = minari.create_dataset_from_buffers(
                params.dataset_id,
                buffers,
                env=layout.env_spec,
                observation_space=layout.obs_space,
                action_space=act_space,
                algorithm_name=layout.metadata.get("algorithm_name", "iclpipe export"),
                author=_set(layout.metadata.get("author")),
                author_email=_set(layout.metadata.get("author_email")),
                code_permalink=layout.metadata.get("code_permalink"),
                description=description,
            )
            dataset.storage.update_metadata(
                {
                    EXPORT_KEY: {
                        "format": EXPORT_FORMAT,
                        "store": str(store.path),
                        "code_version": code_version(),
                        "episode_ids": summary["episode_ids"],
                    }
                }
            )
        built = scratch / params.dataset_id
        if target.exists():
            old = temp_sibling(target, "old")
            os.rename(target, old)
            os.rename(built, target)
            remove_path(old)
        else:
            target.parent.mkdir(parents=True, exist_ok=True)
            os.rename(built, target)
        if namespace is not None:
            _copy_namespace_metadata(scratch, root, namespace)
    except OSError as e:
        raise from_os_error(e, target) from None
    finally:
        remove_path(scratch)
    return {
        "dataset_id": params.dataset_id,
        "path": str(target),
        "store": str(params.store),
        "episodes": len(buffers),
        "steps": int(sum(len(b.rewards) for b in buffers)),
        "observation": layout.observation,
        "action": layout.action,
        "episodes_cut": summary["cut"],
        "episodes_dropped": summary["dropped"],
        "rewards": "store" if store.info.has_reward else "zero (the store has none)",
    }


def _copy_namespace_metadata(scratch: Path, root: Path, namespace: str) -> None:
    """Give each level of the dataset's namespace in `root` the metadata file Minari wrote for
    it in `scratch`, where the level has none (an existing one is the user's: kept)."""
    marker = "namespace_metadata.json"
    parts = namespace.split("/")
    for depth in range(1, len(parts) + 1):
        level = "/".join(parts[:depth])
        made, have = scratch / level / marker, root / level / marker
        if made.is_file() and not have.is_file():
            have.write_bytes(made.read_bytes())


def _set(value: Any) -> set[str] | None:
    if value is None:
        return None
    return {value} if isinstance(value, str) else set(value)
