"""`iclpipe run` and `iclpipe status` in-process."""

from __future__ import annotations

import json

from iclpipe.cli.app import run

PIPE = """
[pipeline]
name = "cli"

[steps.gen]
uses = "builtin.write-json"
matrix = { seed = [1, 2] }

[steps.total]
uses = "builtin.sum"
with = { inputs = ["${steps.gen.out}"] }
"""


def test_run_twice_then_status(write, capsys):
    path = str(write(PIPE))
    assert run(["run", path]) == 0
    err = capsys.readouterr().err
    assert "gen[seed=1]" in err and "ran 3 step(s), 0 cached" in err
    assert run(["run", path]) == 0
    assert "all 3 step(s) cached, nothing to run" in capsys.readouterr().err
    assert run(["status", path, "--json"]) == 0
    status = json.loads(capsys.readouterr().out)
    assert [s["state"] for s in status["steps"]] == ["cached"] * 3
    assert run(["run", path, "--dry-run", "--force", "total", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["would_run"] == ["total"]
    assert run(["run", path, "--force", "gen[seed=2]", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["ran"] == ["gen[seed=2]"] and report["outputs"].keys() == {"total"}


def test_errors_are_two_part_messages(write, capsys):
    path = str(write('[steps.a]\nuses = "nope"\n'))
    assert run(["run", path]) == 1
    err = capsys.readouterr().err
    assert "error:" in err and "unknown stage 'nope'" in err and "what to do:" in err
    assert run(["run", str(write(PIPE)), "--executor", "dask"]) == 1
    assert "unknown executor 'dask'" in capsys.readouterr().err


def test_default_pipeline_is_the_projects_quickstart(project, monkeypatch, capsys):
    (project / "pipelines" / "quickstart.toml").write_text(PIPE)
    monkeypatch.chdir(project)
    assert run(["run", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["pipeline"] == "cli" and len(report["ran"]) == 3
    assert (project / ".iclpipe" / "cli" / "total" / "lineage.json").is_file()
    assert run(["status", "--stages", "--json"]) == 0
    assert "aggregate" in json.loads(capsys.readouterr().out)
