"""A step's `out` can never replace the project, the pipeline file, an input or foreign files.

Every run replaces a step's output without asking, so the rules are checked when the file is
loaded (nothing runs) and again by the worker right before it publishes. Each refusal leaves
the whole project tree byte for byte as it was.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from killtools import tree

from iclpipe.cli.app import run as cli_run
from iclpipe.dag import runner, task
from iclpipe.dag.cache import read_lineage
from iclpipe.dag.spec import load
from iclpipe.errors import IclpipeError
from iclpipe.store.atomic import OUTPUT_MARKER


def _refused(path: Path, project: Path, capsys: pytest.CaptureFixture[str], *needles: str) -> None:
    before = tree(project)
    with pytest.raises(IclpipeError) as info:
        load(path)
    text = " ".join(f"{info.value.what} {info.value.fix}".split())
    for n in needles:
        assert n in text, (n, text)
    assert cli_run(["run", str(path)]) == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err and "what to do" in err
    assert tree(project) == before


def test_out_may_not_be_the_project_folder(write, project, capsys) -> None:
    path = write('[steps.a]\nuses = "builtin.write-json"\nout = ".."\n')
    _refused(path, project, capsys, "key out", f"{project.resolve()} is the project folder")


def test_out_may_not_contain_the_pipeline_file(write, project, capsys) -> None:
    path = write('[steps.a]\nuses = "builtin.write-json"\nout = "."\n')
    _refused(path, project, capsys, "contains the pipeline file")


def test_out_may_not_contain_the_state_folder(write, project, capsys) -> None:
    path = write('[steps.a]\nuses = "builtin.write-json"\nout = "../.iclpipe"\n')
    _refused(path, project, capsys, "contains the runner's state folder")


def test_out_may_not_replace_data_that_another_step_reads(write, project, capsys) -> None:
    path = write("""
        [steps.a]
        uses = "builtin.write-json"
        out = "../data"
        [steps.b]
        uses = "builtin.sum"
        with = { inputs = ["../data/x.json"] }
    """)
    _refused(path, project, capsys, "/data exists and holds a folder of 1 entry (x.json)")


def test_out_may_not_contain_its_own_input(write, project, capsys) -> None:
    path = write("""
        [steps.b]
        uses = "builtin.sum"
        out = "../data"
        with = { inputs = ["../data/x.json"] }
    """)
    _refused(path, project, capsys, "contains the step's own input", "x.json")


def test_out_may_not_lie_inside_an_input(write, project, capsys) -> None:
    (project / "data" / "more").mkdir()
    (project / "data" / "more" / "value.json").write_text('{"value": 1}\n')
    path = write("""
        [steps.a]
        uses = "builtin.write-json"
        out = "../data/more/derived"
        [steps.b]
        uses = "builtin.sum"
        with = { inputs = ["../data/more"] }
    """)
    _refused(path, project, capsys, "lies inside the input", "of step 'b'")


def test_out_may_not_replace_foreign_files(write, project, capsys) -> None:
    (project / "results").mkdir()
    (project / "results" / "thesis.tex").write_text("\\chapter{Results}\n")
    path = write('[steps.a]\nuses = "builtin.write-json"\nout = "../results"\n')
    _refused(
        path, project, capsys, "holds a folder of 1 entry (thesis.tex) that iclpipe did not write"
    )


def test_foreign_files_that_appear_after_loading_are_not_replaced(write, project) -> None:
    path = write('[steps.a]\nuses = "builtin.write-json"\nout = "../results"\n')
    p = load(path)
    (project / "results").mkdir()
    (project / "results" / "notes.md").write_text("mine\n")
    before = tree(project / "results")
    with pytest.raises(IclpipeError) as info:
        runner.run(p)
    assert "a pipeline step replaces only an earlier output of iclpipe" in info.value.what
    assert tree(project / "results") == before
    assert not [x for x in project.iterdir() if x.name.startswith(".results")]


def test_an_iclpipe_output_at_out_is_replaced(write, project) -> None:
    out = project / "results"
    out.mkdir()
    (out / OUTPUT_MARKER).write_text('{"format": "iclpipe.output", "kind": "builtin"}\n')
    report = runner.run(load(write('[steps.a]\nuses = "builtin.write-json"\nout = "../results"\n')))
    assert report.ran == ["a"]
    assert json.loads((out / "lineage.json").read_text())["step"] == "a"


def test_a_step_of_a_killed_run_publishes_nothing(write, project, monkeypatch) -> None:
    p = load(write('[steps.a]\nuses = "builtin.write-json"\n'))
    monkeypatch.setattr(task, "parent_alive", lambda: False)
    with pytest.raises(IclpipeError, match="the run that started it has ended"):
        runner.run(p)
    assert not p.step("a").out.exists()
    assert not [x for x in p.out_root.iterdir() if x.name.startswith(".")]


def test_file_outputs_are_replaced_with_their_lineage_and_no_debris(tmp_path: Path) -> None:
    out = tmp_path / "export.mcap"
    for content in (b"first", b"second"):
        staging = tmp_path / ".staging"
        staging.mkdir()
        (staging / "export.mcap").write_bytes(content)
        task._publish(
            staging / "export.mcap", out, {"format": "iclpipe.lineage", "step": "x", "key": "k"}, []
        )
        staging.rmdir()
        assert out.read_bytes() == content
        assert read_lineage(out) == {"format": "iclpipe.lineage", "step": "x", "key": "k"}
        assert sorted(x.name for x in tmp_path.iterdir()) == [
            "export.mcap",
            "export.mcap.lineage.json",
        ]


def test_a_file_output_killed_between_its_renames_is_rerun_and_still_ours(tmp_path: Path) -> None:
    out = tmp_path / "export.mcap"
    out.write_bytes(b"content")
    beside = tmp_path / "export.mcap.lineage.json"
    beside.write_text(json.dumps({"format": "iclpipe.lineage", "step": "x", "complete": False}))
    assert read_lineage(out) is None
    staging = tmp_path / ".staging"
    staging.mkdir()
    (staging / "export.mcap").write_bytes(b"new")
    task._publish(staging / "export.mcap", out, {"format": "iclpipe.lineage", "step": "x"}, [])
    assert out.read_bytes() == b"new" and read_lineage(out) is not None
