"""Help and output conventions of every command: defaults shown, no `<bool>` on flags, one
meaning per option name, and tables that fit an 80-column terminal."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from iclpipe.cli import console
from iclpipe.cli.app import app, run
from iclpipe.store import Feature, write_store

NARROW = {"COLUMNS": "80", "TERMINAL_WIDTH": "80"}
# The command modules whose help texts this suite checks for stated defaults.
OWN_MODULES = {
    "iclpipe.cli.features",
    "iclpipe.cli.run_cmds",
    "iclpipe.cli.store_cmds",
    "iclpipe.cli.ingest_driving",
    "iclpipe.cli.mcap_cmds",
}


def _commands(cmd: Any, path: tuple[str, ...] = ()) -> Iterator[tuple[tuple[str, ...], Any]]:
    yield path, cmd
    for name, sub in sorted(getattr(cmd, "commands", {}).items()):
        yield from _commands(sub, (*path, name))


ALL = list(_commands(typer.main.get_command(app)))


@pytest.fixture
def narrow(monkeypatch: pytest.MonkeyPatch) -> None:
    """An 80-column terminal for the stderr console (its width may be fixed at import)."""
    monkeypatch.setattr(console.err, "width", 80)


@pytest.mark.parametrize("path", [p for p, _ in ALL], ids=lambda p: " ".join(p) or "iclpipe")
def test_help_fits_80_columns_and_flags_show_no_type(path: tuple[str, ...]) -> None:
    result = CliRunner().invoke(app, [*path, "--help"], env=NARROW)
    assert result.exit_code == 0, result.output
    lines = result.output.splitlines()
    assert max(len(line) for line in lines) <= 80
    assert "<bool>" not in result.output
    assert "--help" in result.output


def test_defaults_are_shown() -> None:
    head = CliRunner().invoke(app, ["store", "head", "--help"], env=NARROW).output
    assert "[default: 10]" in head
    features = CliRunner().invoke(app, ["select-features", "--help"], env=NARROW).output
    assert "[default: ks2st]" in features and "[default: no limit]" in features


def test_every_option_with_a_value_states_its_default() -> None:
    """A value option either has a default Typer prints, is required, or says in its help what
    leaving it out means."""
    missing = []
    for path, cmd in ALL:
        callback = getattr(cmd, "callback", None)
        if callback is None or callback.__module__ not in OWN_MODULES:
            continue
        for p in cmd.params:
            if p.param_type_name != "option" or p.is_flag or p.hidden or p.required:
                continue
            if p.default is None and "default" not in (p.help or ""):
                missing.append(f"{' '.join(path)} {p.opts[0]}")
    assert not missing, missing


def test_recordings_means_ids_in_ingest_and_synth_takes_count(tmp_path: Path) -> None:
    by_name: dict[str, list[str]] = {}
    for path, cmd in ALL:
        for p in getattr(cmd, "params", []):
            if "--recordings" in p.opts and not p.hidden:
                by_name.setdefault(p.help or "", []).append(" ".join(path))
    assert list(by_name) == ["Recording ids, e.g. 1,3-5. \\[default: all in DATA_DIR]"]
    assert sorted(by_name[next(iter(by_name))]) == ["ingest exid", "ingest highd"]
    synth = {" ".join(p): c for p, c in ALL if p[:1] == ("synth",) and len(p) == 2}
    for cmd in synth.values():
        assert any("--count" in p.opts for p in cmd.params)


def _synth(tmp_path: Path, name: str, *flags: str) -> tuple[int, list[int]]:
    out = tmp_path / name
    code = run(["synth", "highd", "--out", str(out), "--vehicles", "4", "--json", *flags])
    return code, sorted(int(p.name[:2]) for p in out.glob("*_recordingMeta.csv"))


def test_synth_count_and_its_deprecated_spelling(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert _synth(tmp_path, "a", "--count", "2") == (0, [1, 2])
    first = capsys.readouterr()
    assert "deprecated" not in first.err and json.loads(first.out)["recordings"]
    assert _synth(tmp_path, "b", "--recordings", "2") == (0, [1, 2])
    old = capsys.readouterr()
    assert "deprecated" in old.err and "--count" in old.err
    assert len(json.loads(old.out)["recordings"]) == 2
    code, _ = _synth(tmp_path, "c", "--count", "3", "--recordings", "2")
    err = capsys.readouterr().err
    assert code == 1 and "disagree" in err and "what to do" in err


@pytest.fixture
def wide_store(tmp_path: Path) -> Path:
    import polars as pl

    n = 6
    columns: dict[str, Any] = {
        "episode": np.repeat([0, 1], 3),
        "step": np.tile(np.arange(3), 2),
        "t": np.tile(np.arange(3) * 0.04, 2),
    }
    names = [f"feature_{i:02d}" for i in range(12)]
    for i, name in enumerate(names):
        columns[name] = np.linspace(-1000.0, 1000.0, n) * (i + 1) / 7.0
    columns["terminated"] = [False] * n
    columns["truncated"] = [False, False, True] * 2
    feats = [Feature(name, "state", "float64", "m", "a wide column") for name in names]
    write_store(
        tmp_path / "s",
        pl.DataFrame(columns),
        features=feats,
        provenance={"source_kind": "test", "inputs": [], "parameters": {}},
    )
    return tmp_path / "s"


def test_store_head_fits_80_columns_and_wide_shows_all(wide_store: Path, narrow: None) -> None:
    result = CliRunner().invoke(app, ["store", "head", str(wide_store), "-n", "3"], env=NARROW)
    assert result.exit_code == 0, result.output
    lines = result.output.splitlines()
    assert max(len(line) for line in lines) <= 80, result.output
    header = lines[1]
    shown = [c.strip() for c in header.strip("│").split("┆")]
    assert shown[:3] == ["episode", "step", "t"] and "feature_11" not in shown
    total = 3 + 12 + 2
    assert f"{len(shown)} of {total} column(s); not shown: " in result.output
    assert "feature_11" in result.output and "--wide shows every column" in result.output

    wide = CliRunner().invoke(
        app, ["store", "head", str(wide_store), "-n", "3", "--wide"], env=NARROW
    )
    assert wide.exit_code == 0, wide.output
    header = wide.output.splitlines()[1]
    assert len([c for c in header.strip("│").split("┆")]) == total
    assert f"{total} of {total} column(s)" in wide.output and "not shown" not in wide.output
