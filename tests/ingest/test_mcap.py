"""MCAP ingest and export: round trips, JSON/protobuf/ROS 2 messages, episode splits."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
import polars as pl
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap.writer import IndexType, Writer

from iclpipe.cli.app import run
from iclpipe.ingest.mcap_export import EXPORT_METADATA, McapExportParams, export_mcap
from iclpipe.ingest.mcap_ingest import McapIngestParams, ingest_mcap
from iclpipe.provenance import sha256_file
from iclpipe.store import EpisodeColumn, Feature, Store, StoreBatch, write_store

EXAMPLE_MAPPING = Path(__file__).resolve().parents[2] / "datasets" / "mcap-example-mapping.toml"
PROV = {"source_kind": "test", "inputs": [], "parameters": {}}

FEATURES = [
    Feature("pos", "state", "float64", "m", "position"),
    Feature("vel", "state", "float32", "m/s", "velocity"),
    Feature("lane", "context", "int32", "", "lane index"),
    Feature("count", "state", "int64", "1", "a big counter"),
    Feature("braking", "action", "bool", "", "brake pressed"),
    Feature("label", "context", "string", "", "a text label"),
    Feature("gap", "state", "float64", "m", "gap to the leader, null when none", nullable=True),
    Feature("note", "context", "string", "", "optional note", nullable=True),
]


def make_store(path: Path) -> Store:
    """A store with every dtype, nullable features, reward, cost and an extra episode column."""
    rng = np.random.default_rng(7)
    frames = []
    for ep, n in enumerate([5, 1, 8]):
        gap: list[float | None] = [float(v) for v in rng.normal(20, 5, n)]
        gap[0] = None
        frames.append(
            pl.DataFrame(
                {
                    "episode": [ep * 3] * n,  # non-contiguous ids must survive
                    "step": list(range(n)),
                    "t": (np.arange(n) * 0.04 + (ep - 1) * 0.5).tolist(),  # one episode t < 0
                    "pos": rng.normal(0, 1e6, n).tolist(),
                    "vel": pl.Series(rng.normal(0, 3, n), dtype=pl.Float32),
                    "lane": pl.Series(rng.integers(-3, 3, n), dtype=pl.Int32),
                    "count": (rng.integers(0, 2**40, n) * 1000).tolist(),
                    "braking": (rng.random(n) < 0.5).tolist(),
                    "label": [f'ep{ep} "q"\n{i}' for i in range(n)],
                    "gap": gap,
                    "note": [None if i % 2 else "ünï" for i in range(n)],
                    "reward": rng.normal(size=n).tolist(),
                    "cost": (rng.random(n) < 0.3).astype(float).tolist(),
                    "terminated": [False] * (n - 1) + [ep == 0],
                    "truncated": [False] * (n - 1) + [ep != 0],
                }
            )
        )
    episodes = pl.DataFrame(
        {
            "episode": [0, 3, 6],
            "source": ["a/0", "a/1", "b/2"],
            "split": ["train", "test", "train"],
            "outcome": ["goal", None, "timeout"],
            "driver": ["x", "y", "z"],
        }
    )
    write_store(
        path,
        StoreBatch(pl.concat(frames), episodes),
        features=FEATURES,
        provenance=PROV,
        episode_columns=[EpisodeColumn("driver", "string", "who drove")],
    )
    return Store(path)


def test_export_then_ingest_restores_steps_features_and_episodes(tmp_path: Path) -> None:
    store = make_store(tmp_path / "store")
    mcap = tmp_path / "steps.mcap"
    summary = export_mcap(McapExportParams(str(store.path)), mcap)
    assert summary["episodes"] == 3 and summary["steps"] == 14
    back = ingest_mcap(McapIngestParams(str(mcap)), tmp_path / "back")
    restored = Store(tmp_path / "back")
    assert back.features == store.info.features
    assert restored.steps().equals(store.steps())
    assert restored.steps().schema == store.steps().schema
    cols = ["episode", "length", "source", "split", "return", "cost", "outcome", "driver"]
    assert restored.episodes().select(cols).equals(store.episodes().select(cols))
    prov = restored.info.provenance
    assert prov["inputs"][0]["sha256"] == sha256_file(mcap)
    assert prov["parameters"]["mapping_source"] == "embedded"
    assert prov["parameters"]["exported_from"]["source_kind"] == "test"


def test_export_is_a_valid_json_mcap_with_schema_and_time_layout(tmp_path: Path) -> None:
    store = make_store(tmp_path / "store")
    mcap = tmp_path / "steps.mcap"
    export_mcap(McapExportParams(str(store.path), gap_s=2.0), mcap)
    again = tmp_path / "again.mcap"
    export_mcap(McapExportParams(str(store.path), gap_s=2.0), again)
    assert mcap.read_bytes() == again.read_bytes()  # same store -> same file
    with open(mcap, "rb") as f:
        reader = make_reader(f)
        messages = list(reader.iter_messages())
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    schema_rec, channel, _ = messages[0]
    assert channel.topic == "/iclpipe/steps" and channel.message_encoding == "json"
    assert schema_rec is not None and schema_rec.encoding == "jsonschema"
    schema = json.loads(schema_rec.data)
    jsonschema.Draft202012Validator.check_schema(schema)
    decoded = [json.loads(m.data) for _, _, m in messages]
    for d in decoded:
        jsonschema.validate(d, schema)
    assert schema["properties"]["gap"]["type"] == ["number", "null"]
    assert "[m]" in schema["properties"]["pos"]["description"]
    log_times = [m.log_time for _, _, m in messages]
    assert log_times == sorted(log_times) and log_times[0] == 0
    layout = json.loads(meta[EXPORT_METADATA]["episode_layout"])
    assert [e["episode"] for e in layout] == [0, 3, 6]
    steps = store.steps()
    for d, lt in zip(decoded, log_times, strict=True):
        e = next(e for e in layout if e["episode"] == d["episode"])
        assert lt == e["start_ns"] + round((d["t"] - e["t_min"]) * 1e9)
    # Episodes follow each other gap_s apart on the log-time axis.
    last_of_first = max(lt for d, lt in zip(decoded, log_times, strict=True) if d["episode"] == 0)
    assert layout[1]["start_ns"] == last_of_first + 2_000_000_000
    assert [d["t"] for d in decoded] == steps["t"].to_list()


@settings(
    max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    lengths=st.lists(st.integers(1, 6), min_size=1, max_size=3),
    values=st.lists(
        st.one_of(st.none(), st.floats(allow_nan=False, allow_infinity=False, width=64)),
        min_size=18,
        max_size=18,
    ),
    ints=st.lists(st.integers(-(2**63), 2**63 - 1), min_size=18, max_size=18),
)
def test_round_trip_property(
    tmp_path_factory: pytest.TempPathFactory, lengths: list[int], values: list, ints: list[int]
) -> None:
    tmp = tmp_path_factory.mktemp("rt")
    n = sum(lengths)
    df = pl.DataFrame(
        {
            "episode": [e for e, k in enumerate(lengths) for _ in range(k)],
            "step": [i for k in lengths for i in range(k)],
            "t": [i * 0.1 for k in lengths for i in range(k)],
            "x": pl.Series(values[:n], dtype=pl.Float64),
            "k": pl.Series(ints[:n], dtype=pl.Int64),
            "terminated": [False] * n,
            "truncated": [i == k - 1 for k in lengths for i in range(k)],
        }
    )
    feats = [
        Feature("x", "state", "float64", "m", "x", nullable=True),
        Feature("k", "action", "int64", "", "k"),
    ]
    write_store(tmp / "s", df, features=feats, provenance=PROV)
    export_mcap(McapExportParams(str(tmp / "s")), tmp / "f.mcap")
    ingest_mcap(McapIngestParams(str(tmp / "f.mcap")), tmp / "b")
    assert Store(tmp / "b").steps().equals(Store(tmp / "s").steps())


def _json_file(path: Path, messages: list[tuple[str, int, Any]], *, summary: bool = True) -> None:
    kwargs: dict[str, Any] = {}
    if not summary:
        kwargs = {"index_types": IndexType.NONE, "use_chunking": False, "use_statistics": False}
        kwargs |= {"use_summary_offsets": False, "repeat_channels": False, "repeat_schemas": False}
    with open(path, "wb") as f:
        w = Writer(f, **kwargs)
        w.start()
        sid = w.register_schema("robot.State", "jsonschema", b'{"type": "object"}')
        channels: dict[str, int] = {}
        for topic, log_time, payload in messages:
            if topic not in channels:
                channels[topic] = w.register_channel(topic, "json", sid if topic != "/m" else 0)
            data = payload if isinstance(payload, bytes) else json.dumps(payload).encode()
            w.add_message(channels[topic], log_time, data, log_time + 7)
        w.finish()


JSON_MAPPING = """
topic = "/state"
[episodes]
split = "field"
field = "meta.run"
[columns]
reward = "r"
[[features]]
name = "speed"
field = "twist.linear[0]"
role = "state"
dtype = "float64"
unit = "m/s"
description = "forward speed"
[[features]]
name = "pos_mm"
field = "pose.x"
role = "state"
dtype = "float32"
unit = "m"
description = "position (logged in mm)"
scale = 0.001
[[features]]
name = "lead"
field = "lead.gap"
role = "state"
dtype = "float64"
unit = "m"
description = "gap to the leader"
nullable = true
"""


def _state(i: int, run: str, lead: float | None) -> dict[str, Any]:
    msg: dict[str, Any] = {
        "meta": {"run": run},
        "twist": {"linear": [0.5 * i, 0.0, 0.0]},
        "pose": {"x": 1000 * i},
        "r": -1.0,
    }
    if lead is not None:
        msg["lead"] = {"gap": lead}
    elif i % 2:
        msg["lead"] = None
    return msg


def test_json_ingest_split_by_field(tmp_path: Path) -> None:
    msgs = [
        ("/state", 10 + i * 100, _state(i, "a" if i < 3 else "b", 5.0 if i else None))
        for i in range(5)
    ]
    msgs.append(("/other", 50, {"z": 1}))
    _json_file(tmp_path / "f.mcap", msgs)
    (tmp_path / "m.toml").write_text(JSON_MAPPING)
    code = run(
        [
            "ingest",
            "mcap",
            str(tmp_path / "f.mcap"),
            "--mapping",
            str(tmp_path / "m.toml"),
            "--out",
            str(tmp_path / "s"),
        ]
    )
    assert code == 0
    store = Store(tmp_path / "s")
    steps = store.steps()
    assert steps["episode"].to_list() == [0, 0, 0, 1, 1]
    assert steps["step"].to_list() == [0, 1, 2, 0, 1]
    assert steps["t"].to_list() == pytest.approx([0, 1e-7, 2e-7, 0, 1e-7])
    assert steps["speed"].to_list() == [0.0, 0.5, 1.0, 1.5, 2.0]
    assert steps["pos_mm"].to_list() == pytest.approx([0, 1, 2, 3, 4])
    assert steps["lead"].to_list() == [None, 5.0, 5.0, 5.0, 5.0]
    assert steps["reward"].to_list() == [-1.0] * 5
    assert steps["truncated"].to_list() == [False, False, True, False, True]
    assert not steps["terminated"].any()
    assert store.episodes()["source"].to_list() == ["mcap/f.mcap//state/a", "mcap/f.mcap//state/b"]
    prov = store.info.provenance
    assert [r["sha256"] for r in prov["inputs"]] == [
        sha256_file(tmp_path / "f.mcap"),
        sha256_file(tmp_path / "m.toml"),
    ]
    assert prov["parameters"]["mapping"]["features"][1]["scale"] == 0.001
    # Same input -> identical steps.
    ingest_mcap(
        McapIngestParams(str(tmp_path / "f.mcap"), str(tmp_path / "m.toml")), tmp_path / "s2"
    )
    assert Store(tmp_path / "s2").steps().equals(steps)


SPLIT_MAPPING = """
topic = "/state"
[time]
source = "{source}"
{time_extra}
[episodes]
{split}
[[features]]
name = "speed"
field = "v"
role = "state"
dtype = "float64"
unit = "m/s"
description = "speed"
"""


@pytest.mark.parametrize("summary", [True, False])
@pytest.mark.parametrize(
    ("split", "expected"),
    [
        ('split = "file"', [0, 0, 0, 0, 0, 0]),
        ('split = "topic"\ntopic = "/m"', [0, 0, 1, 1, 1, 2]),
        ('split = "gap"\ngap = 1.5', [0, 0, 0, 1, 1, 2]),
    ],
)
def test_split_modes(tmp_path: Path, split: str, expected: list[int], summary: bool) -> None:
    times = [0, 1, 2, 4, 5, 7]  # seconds
    msgs: list[tuple[str, int, Any]] = [
        ("/state", t * 10**9, {"v": float(i), "ts": t * 1000}) for i, t in enumerate(times)
    ]
    msgs += [("/m", 2 * 10**9, {}), ("/m", 6 * 10**9, {}), ("/m", 6 * 10**9 + 1, {})]
    _json_file(tmp_path / "f.mcap", sorted(msgs, key=lambda m: m[1]), summary=summary)
    text = SPLIT_MAPPING.format(source="field", time_extra='field = "ts"\nunit = "ms"', split=split)
    (tmp_path / "m.toml").write_text(text)
    ingest_mcap(
        McapIngestParams(str(tmp_path / "f.mcap"), str(tmp_path / "m.toml")), tmp_path / "s"
    )
    steps = Store(tmp_path / "s").steps()
    assert steps["episode"].to_list() == expected
    assert steps["speed"].to_list() == [float(i) for i in range(6)]
    starts = {e: times[expected.index(e)] for e in set(expected)}
    assert steps["t"].to_list() == pytest.approx(
        [t - starts[e] for t, e in zip(times, expected, strict=True)]
    )


def test_time_from_publish_time_kept_absolute(tmp_path: Path) -> None:
    _json_file(tmp_path / "f.mcap", [("/state", i * 10**9, {"v": 1.0}) for i in range(3)])
    text = SPLIT_MAPPING.format(source="publish_time", time_extra='origin = "keep"', split="")
    (tmp_path / "m.toml").write_text(text)
    ingest_mcap(
        McapIngestParams(str(tmp_path / "f.mcap"), str(tmp_path / "m.toml")), tmp_path / "s"
    )
    assert Store(tmp_path / "s").steps()["t"].to_list() == [7e-9, 1 + 7e-9, 2 + 7e-9]


def _protobuf_classes() -> tuple[Any, Any]:
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    fdp = descriptor_pb2.FileDescriptorProto(name="robot.proto", package="robot", syntax="proto3")
    f = descriptor_pb2.FieldDescriptorProto
    stamp = fdp.message_type.add(name="Stamp")
    stamp.field.add(name="seconds", number=1, type=f.TYPE_INT64, label=f.LABEL_OPTIONAL)
    stamp.field.add(name="nanos", number=2, type=f.TYPE_INT32, label=f.LABEL_OPTIONAL)
    state = fdp.message_type.add(name="State")
    state.field.add(name="stamp", number=1, type=f.TYPE_MESSAGE, type_name=".robot.Stamp", label=1)
    state.field.add(name="joints", number=2, type=f.TYPE_FLOAT, label=f.LABEL_REPEATED)
    state.field.add(name="mode", number=3, type=f.TYPE_STRING, label=f.LABEL_OPTIONAL)
    lead = state.field.add(name="lead", number=4, type=f.TYPE_DOUBLE, label=f.LABEL_OPTIONAL)
    lead.proto3_optional = True
    lead.oneof_index = 0
    state.oneof_decl.add(name="_lead")
    pool = descriptor_pool.DescriptorPool()
    pool.Add(fdp)
    return (
        message_factory.GetMessageClass(pool.FindMessageTypeByName("robot.State")),
        message_factory.GetMessageClass(pool.FindMessageTypeByName("robot.Stamp")),
    )


PROTO_MAPPING = """
topic = "/pb"
[time]
source = "field"
field = "stamp"
[episodes]
split = "topic"
topic = "/reset"
[[features]]
name = "j1"
field = "joints[1]"
role = "state"
dtype = "float32"
unit = "rad"
description = "joint 1"
[[features]]
name = "mode"
field = "mode"
role = "context"
dtype = "string"
unit = ""
description = "controller mode"
[[features]]
name = "lead"
field = "lead"
role = "state"
dtype = "float64"
unit = "m"
description = "gap"
nullable = true
"""


def test_protobuf_ingest(tmp_path: Path) -> None:
    from mcap_protobuf.writer import Writer as PbWriter

    state_cls, stamp_cls = _protobuf_classes()
    with open(tmp_path / "pb.mcap", "wb") as f, PbWriter(f) as w:
        for i in range(4):
            msg = state_cls(stamp=stamp_cls(seconds=100 + i, nanos=250_000_000), mode=f"m{i}")
            msg.joints.extend([0.0, 0.25 * i])
            if i != 1:
                msg.lead = 2.0 * i
            w.write_message("/pb", msg, log_time=i * 1000, publish_time=i * 1000)
            if i == 1:
                w.write_message("/reset", stamp_cls(), log_time=2000, publish_time=2000)
    (tmp_path / "m.toml").write_text(PROTO_MAPPING)
    ingest_mcap(
        McapIngestParams(str(tmp_path / "pb.mcap"), str(tmp_path / "m.toml")), tmp_path / "s"
    )
    steps = Store(tmp_path / "s").steps()
    assert steps["episode"].to_list() == [0, 0, 1, 1]
    assert steps["t"].to_list() == [0.0, 1.0, 0.0, 1.0]
    assert steps["j1"].to_list() == [0.0, 0.25, 0.5, 0.75]
    assert steps["mode"].to_list() == ["m0", "m1", "m2", "m3"]
    assert steps["lead"].to_list() == [0.0, None, 4.0, 6.0]  # unset optional -> null


ROS_MSGDEF = """builtin_interfaces/Time stamp
int32 episode_id
geometry_msgs/Point position
float64[] joint_velocity
float64[] lead_gap
float32 accel_cmd
float64 reward
bool done
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
================================================================================
MSG: geometry_msgs/Point
float64 x
float64 y
float64 z
"""


def test_ros2_ingest_with_example_mapping(tmp_path: Path) -> None:
    from mcap_ros2.writer import Writer as Ros2Writer

    with open(tmp_path / "ros.mcap", "wb") as f:
        w = Ros2Writer(f)
        schema = w.register_msgdef("robot_msgs/msg/Step", ROS_MSGDEF)
        for i in range(6):
            msg = {
                "stamp": {"sec": 5 + i // 2, "nanosec": 500_000_000 * (i % 2)},
                "episode_id": i // 3,
                "position": {"x": 0.1 * i, "y": 0.0, "z": 0.0},
                "joint_velocity": [0.0, -1.0 * i],
                "lead_gap": [] if i % 3 == 0 else [10.0 + i],
                "accel_cmd": 0.5,
                "reward": 1.0,
                "done": i == 2,
            }
            w.write_message("/robot/step", schema, msg, log_time=i * 10**8)
        w.finish()
    code = run(
        [
            "ingest",
            "mcap",
            str(tmp_path / "ros.mcap"),
            "--mapping",
            str(EXAMPLE_MAPPING),
            "--out",
            str(tmp_path / "s"),
            "--json",
        ]
    )
    assert code == 0
    steps = Store(tmp_path / "s").steps()
    assert steps["episode"].to_list() == [0, 0, 0, 1, 1, 1]
    assert steps["t"].to_list() == [0.0, 0.5, 1.0, 0.0, 0.5, 1.0]
    assert steps["x"].to_list() == pytest.approx([0.1 * i for i in range(6)])
    assert steps["joint_velocity_1"].to_list() == [-1.0 * i for i in range(6)]
    assert steps["gap_front"].to_list() == [None, 11.0, 12.0, None, 14.0, 15.0]
    assert steps["acceleration"].dtype == pl.Float32
    assert steps["terminated"].to_list() == [False, False, True, False, False, False]
    assert steps["truncated"].to_list() == [False, False, False, False, False, True]


def test_cli_export_and_ingest_round_trip(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    store = make_store(tmp_path / "store")
    out = tmp_path / "e.mcap"
    assert run(["export", "mcap", str(store.path), "--out", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["steps"] == 14 and summary["sha256"] == sha256_file(out)
    assert run(["export", "mcap", str(store.path), "--out", str(out)]) == 1  # exists
    assert "already exists" in capsys.readouterr().err
    assert (
        run(
            [
                "export",
                "mcap",
                str(store.path),
                "--out",
                str(out),
                "--force",
                "--compression",
                "lz4",
            ]
        )
        == 0
    )
    assert run(["ingest", "mcap", str(out), "--out", str(tmp_path / "b")]) == 0
    assert Store(tmp_path / "b").steps().equals(store.steps())


def test_field_paths_walk_objects_arrays_and_report_misses() -> None:
    from iclpipe.ingest.mcap_fields import FieldMiss, resolve
    from iclpipe.ingest.mcap_mapping import FieldPath

    msg = {"a": {"b": [[1, 2], [3, 4]], "c": None}, "k-ey/x": 5, "raw": b"\x07\x08"}
    get = lambda text: resolve(msg, FieldPath.parse(text, "test"))  # noqa: E731
    assert get("a.b[1][0]") == 3
    assert get("a.b[-1][-1]") == 4
    assert get("k-ey/x") == 5
    assert get("raw[1]") == 8
    assert FieldPath.parse("a.b[1][0]", "t").steps == ("a", "b", 1, 0)
    with pytest.raises(FieldMiss, match="index 2 is out of range") as e:
        get("a.b[2]")
    assert not e.value.missing
    with pytest.raises(FieldMiss, match=r"a\.c is null"):
        get("a.c.d")
    with pytest.raises(FieldMiss, match="has no key 'z'") as e:
        get("a.z")
    assert e.value.missing
    with pytest.raises(FieldMiss, match="not an array"):
        get("a[0]")
