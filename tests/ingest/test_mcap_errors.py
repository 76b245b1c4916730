"""MCAP ingest on bad input: clear two-part errors, exit code 1, nothing written, input intact."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from mcap.writer import CompressionType, Writer

from iclpipe.cli.app import run
from iclpipe.errors import IclpipeError
from iclpipe.ingest.mcap_ingest import McapIngestParams, ingest_mcap
from iclpipe.ingest.mcap_mapping import load_mapping
from iclpipe.provenance import sha256_file

MAPPING = """
topic = "/state"
[episodes]
split = "field"
field = "run"
[[features]]
name = "speed"
field = "v.x"
role = "state"
dtype = "float64"
unit = "m/s"
description = "speed"
[[features]]
name = "lead"
field = "{lead_field}"
role = "state"
dtype = "float64"
unit = "m"
description = "gap to the leader"
nullable = true
"""


def _messages(n: int = 4) -> list[dict[str, Any]]:
    return [{"run": 0, "v": {"x": float(i)}, "lead": None} for i in range(n)]


def _write(
    path: Path,
    payloads: list[Any],
    *,
    topic: str = "/state",
    encoding: str = "json",
    compression: CompressionType = CompressionType.ZSTD,
) -> None:
    with open(path, "wb") as f:
        w = Writer(f, compression=compression)
        w.start()
        sid = w.register_schema("State", "jsonschema", b"{}")
        cid = w.register_channel(topic, encoding, sid)
        w.register_channel("/camera", "json", 0)
        for i, p in enumerate(payloads):
            data = p if isinstance(p, bytes) else json.dumps(p).encode()
            w.add_message(cid, 1_000 + i * 500, data, 1_000 + i * 500)
        w.finish()


def _case_missing_topic(tmp: Path) -> None:
    _write(tmp / "f.mcap", _messages(), topic="/status")


def _case_missing_field(tmp: Path) -> None:
    msgs = _messages()
    del msgs[2]["v"]["x"]
    _write(tmp / "f.mcap", msgs)


def _case_wrong_type(tmp: Path) -> None:
    msgs = _messages()
    msgs[1]["v"]["x"] = "fast"
    _write(tmp / "f.mcap", msgs)


def _case_null_value(tmp: Path) -> None:
    msgs = _messages()
    msgs[3]["v"]["x"] = None
    _write(tmp / "f.mcap", msgs)


def _case_undecodable(tmp: Path) -> None:
    msgs: list[Any] = _messages()
    msgs[2] = b'{"run": 0, "v": {"x": 1.0'
    _write(tmp / "f.mcap", msgs)


def _case_nan_token(tmp: Path) -> None:
    msgs: list[Any] = _messages()
    msgs[1] = b'{"run": 0, "v": {"x": NaN}, "lead": null}'
    _write(tmp / "f.mcap", msgs)


def _case_unsupported_encoding(tmp: Path) -> None:
    _write(tmp / "f.mcap", _messages(), encoding="cbor")


def _case_episode_reappears(tmp: Path) -> None:
    msgs = _messages(5)
    for m, run_id in zip(msgs, [0, 0, 1, 1, 0], strict=True):
        m["run"] = run_id
    _write(tmp / "f.mcap", msgs)


def _full_file(tmp: Path) -> bytes:
    _write(tmp / "ok.mcap", _messages(50))
    return (tmp / "ok.mcap").read_bytes()


def _case_truncated(tmp: Path) -> None:
    data = _full_file(tmp)
    (tmp / "f.mcap").write_bytes(data[: len(data) * 2 // 3])


def _case_not_mcap(tmp: Path) -> None:
    (tmp / "f.mcap").write_text("episode,step,t\n0,0,0.0\n" * 20)


def _case_corrupt_chunk(tmp: Path) -> None:
    _write(tmp / "ok.mcap", _messages(50), compression=CompressionType.NONE)
    data = bytearray((tmp / "ok.mcap").read_bytes())
    at = data.index(b'"x": 20.0')
    data[at + 6 : at + 8] = b"99"  # same length, wrong CRC
    (tmp / "f.mcap").write_bytes(bytes(data))


CASES: list[tuple[str, Callable[[Path], None], str, list[str]]] = [
    ("missing topic", _case_missing_topic, "lead", ["key `topic`", "'/state'", "/status (4)"]),
    ("missing field", _case_missing_field, "lead", ["message 2", "log time 2000 ns", "'v.x'"]),
    (
        "misspelled",
        lambda t: _write(t / "f.mcap", _messages()),
        "leed",
        ["'leed'", "missing from all 4"],
    ),
    ("wrong type", _case_wrong_type, "lead", ["message 1", "'fast'", "speed"]),
    ("null value", _case_null_value, "lead", ["message 3", "v.x is null"]),
    (
        "undecodable",
        _case_undecodable,
        "lead",
        ["message 2", "log time 2000 ns", "cannot be decoded"],
    ),
    ("nan token", _case_nan_token, "lead", ["message 1", "NaN"]),
    ("encoding", _case_unsupported_encoding, "lead", ["'cbor'", "no decoder"]),
    ("reappears", _case_episode_reappears, "lead", ["message 4", "appears again"]),
    ("truncated", _case_truncated, "lead", ["truncated"]),
    ("not mcap", _case_not_mcap, "lead", ["not an MCAP file"]),
    ("corrupt chunk", _case_corrupt_chunk, "lead", ["corrupt", "crc"]),
]


@pytest.mark.parametrize(
    ("name", "make", "lead_field", "needles"), CASES, ids=[c[0] for c in CASES]
)
def test_bad_input_is_a_clear_error_and_writes_nothing(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    name: str,
    make: Callable[[Path], None],
    lead_field: str,
    needles: list[str],
) -> None:
    make(tmp_path)
    mcap = tmp_path / "f.mcap"
    (tmp_path / "m.toml").write_text(MAPPING.format(lead_field=lead_field))
    before = sha256_file(mcap)
    out = tmp_path / "out" / "store"
    code = run(
        ["ingest", "mcap", str(mcap), "--mapping", str(tmp_path / "m.toml"), "--out", str(out)]
    )
    err = capsys.readouterr().err
    assert code == 1, err
    assert "error:" in err and "what to do:" in err
    assert "Traceback" not in err
    flat = " ".join(err.split())
    for needle in needles:
        assert needle.lower() in flat.lower(), (needle, flat)
    assert not out.exists()
    assert not (tmp_path / "out").exists() or list((tmp_path / "out").iterdir()) == []
    assert sha256_file(mcap) == before


MAPPING_CASES = [
    ("unknown key", 'topic = "/s"\nfeatures = []\nspeed = 1', "key `speed`"),
    ("no features", 'topic = "/s"', "key `features`"),
    (
        "bad dtype",
        'topic = "/s"\n[[features]]\nname="a"\nfield="a"\nrole="state"\ndtype="float"\n'
        'unit="m"\ndescription="d"',
        "key `features[0].dtype`",
    ),
    (
        "misspelled feature key",
        'topic = "/s"\n[[features]]\nname="a"\nfeild="a"\nrole="state"\ndtype="float64"\n'
        'unit="m"\ndescription="d"',
        "key `features[0].feild`",
    ),
    (
        "bad path",
        'topic = "/s"\n[[features]]\nname="a"\nfield="a..b"\nrole="state"\ndtype="float64"\n'
        'unit="m"\ndescription="d"',
        "features[0].field",
    ),
    (
        "split without field",
        'topic = "/s"\n[episodes]\nsplit = "field"\n[[features]]\nname="a"\nfield="a"\n'
        'role="state"\ndtype="float64"\nunit="m"\ndescription="d"',
        "key `episodes.field`",
    ),
    (
        "reserved name",
        'topic = "/s"\n[[features]]\nname="reward"\nfield="a"\nrole="state"\ndtype="float64"\n'
        'unit="m"\ndescription="d"',
        "key `features[0].name`",
    ),
    ("not toml", "topic = ", "not valid TOML"),
]


@pytest.mark.parametrize(
    ("name", "text", "needle"), MAPPING_CASES, ids=[c[0] for c in MAPPING_CASES]
)
def test_bad_mapping_names_the_key(tmp_path: Path, name: str, text: str, needle: str) -> None:
    (tmp_path / "m.toml").write_text(text)
    with pytest.raises(IclpipeError) as e:
        load_mapping(tmp_path / "m.toml")
    assert needle in e.value.what
    assert str(tmp_path / "m.toml") in e.value.what


def test_protobuf_unknown_field_and_bad_bytes(tmp_path: Path) -> None:
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
    from mcap_protobuf.writer import Writer as PbWriter

    fdp = descriptor_pb2.FileDescriptorProto(name="p.proto", package="p", syntax="proto3")
    m = fdp.message_type.add(name="M")
    m.field.add(
        name="speed", number=1, type=descriptor_pb2.FieldDescriptorProto.TYPE_DOUBLE, label=1
    )
    pool = descriptor_pool.DescriptorPool()
    pool.Add(fdp)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName("p.M"))
    with open(tmp_path / "pb.mcap", "wb") as f, PbWriter(f) as w:
        for i in range(3):
            w.write_message("/pb", cls(speed=float(i)), log_time=i, publish_time=i)
    mapping = MAPPING.replace('"/state"', '"/pb"').replace("v.x", "speed")
    mapping = mapping.replace('split = "field"\nfield = "run"', "")
    (tmp_path / "m.toml").write_text(mapping.format(lead_field="sped"))
    params = McapIngestParams(str(tmp_path / "pb.mcap"), str(tmp_path / "m.toml"))
    with pytest.raises(IclpipeError) as e:
        ingest_mcap(params, tmp_path / "s")
    assert "message 0" in e.value.what and "has no field 'sped'" in e.value.what
    assert "speed" in e.value.what  # lists the fields the type has
    # Garbage bytes on a protobuf channel: a decode error naming the message.
    from mcap.reader import make_reader

    with open(tmp_path / "pb.mcap", "rb") as f:
        schema, _, _ = next(make_reader(f).iter_messages())
    with open(tmp_path / "bad.mcap", "wb") as f:
        w2 = Writer(f)
        w2.start()
        sid = w2.register_schema(schema.name, schema.encoding, schema.data)
        cid = w2.register_channel("/pb", "protobuf", sid)
        w2.add_message(cid, 5, cls(speed=1.0).SerializeToString(), 5)
        w2.add_message(cid, 9, b"\xff\xff\xff\xff", 9)
        w2.finish()
    (tmp_path / "m.toml").write_text(mapping.format(lead_field="speed"))
    params = McapIngestParams(str(tmp_path / "bad.mcap"), str(tmp_path / "m.toml"))
    with pytest.raises(IclpipeError) as e:
        ingest_mcap(params, tmp_path / "s")
    assert "message 1 (log time 9 ns)" in e.value.what and "cannot be decoded" in e.value.what
    assert not (tmp_path / "s").exists()


def test_ros2_bad_bytes(tmp_path: Path) -> None:
    with open(tmp_path / "r.mcap", "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("m/msg/S", "ros2msg", b"float64 speed\n")
        cid = w.register_channel("/r", "cdr", sid)
        w.add_message(cid, 3, b"\x00\x01", 3)
        w.finish()
    mapping = MAPPING.replace('"/state"', '"/r"').replace("v.x", "speed")
    mapping = mapping.replace('split = "field"\nfield = "run"', "")
    (tmp_path / "m.toml").write_text(mapping.format(lead_field="speed"))
    with pytest.raises(IclpipeError) as e:
        ingest_mcap(
            McapIngestParams(str(tmp_path / "r.mcap"), str(tmp_path / "m.toml")), tmp_path / "s"
        )
    assert "topic '/r', message 0 (log time 3 ns)" in e.value.what
    assert "cannot be decoded as cdr" in e.value.what


def test_no_mapping_for_a_foreign_file_and_existing_output(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    _write(tmp_path / "f.mcap", _messages())
    assert run(["ingest", "mcap", str(tmp_path / "f.mcap"), "--out", str(tmp_path / "s")]) == 1
    assert "--mapping" in capsys.readouterr().err
    (tmp_path / "m.toml").write_text(MAPPING.format(lead_field="lead"))
    args = ["ingest", "mcap", str(tmp_path / "f.mcap"), "--mapping", str(tmp_path / "m.toml")]
    assert run([*args, "--out", str(tmp_path / "s")]) == 0
    stamp = (tmp_path / "s" / "info.json").read_text()
    assert run([*args, "--out", str(tmp_path / "s")]) == 1
    assert "already exists" in capsys.readouterr().err
    assert (tmp_path / "s" / "info.json").read_text() == stamp
    assert run([*args, "--out", str(tmp_path / "s"), "--force"]) == 0
