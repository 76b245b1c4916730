"""Running pipelines: caching, partial reruns, content hashes, force, failures, status."""

from __future__ import annotations

import json
import os

import pytest
from dagtools import changed, fingerprint, lineage, outputs, read_value

from iclpipe.dag import runner
from iclpipe.dag.cache import key_parts
from iclpipe.dag.spec import load
from iclpipe.dag.stages import REGISTRY, register
from iclpipe.errors import IclpipeError

SEEDS = """
[pipeline]
name = "seeds"

[steps.gen]
uses = "builtin.write-json"
matrix = {{ seed = {seeds} }}
with = {{ value = 1.0, noise = 0.5 }}

[steps.double]
uses = "builtin.sum"
matrix = {{ seed = {seeds} }}
with = {{ inputs = ["${{steps.gen.out}}", "${{steps.gen.out}}"] }}

[steps.total]
uses = "builtin.sum"
with = {{ inputs = ["${{steps.double.out}}", "../data/x.json"] }}

[steps.table]
uses = "aggregate"
with = {{ runs = "${{steps.gen.out}}" }}
"""


def test_second_run_does_no_work(write):
    p = load(write(SEEDS.format(seeds="[1, 2, 3]")))
    first = runner.run(p)
    assert len(first.ran) == 8 and first.cached == []
    before = fingerprint(p)
    second = runner.run(load(p.file))
    assert second.ran == [] and len(second.cached) == 8
    assert fingerprint(p) == before
    assert all(s.state == "cached" for s in runner.status(p))
    # The values are what the stages compute from their seeded params.
    doubles = [read_value(p.step(f"double[seed={k}]").out) for k in (1, 2, 3)]
    gens = [read_value(p.step(f"gen[seed={k}]").out) for k in (1, 2, 3)]
    assert doubles == [2 * g for g in gens]
    assert read_value(p.step("total").out) == pytest.approx(sum(doubles) + 10)


def test_changing_one_seed_reruns_only_that_branch(write):
    path = write(SEEDS.format(seeds="[1, 2, 3]"))
    p = load(path)
    runner.run(p)
    before = fingerprint(p)
    write(SEEDS.format(seeds="[1, 2, 4]"))
    p2 = load(path)
    report = runner.run(p2)
    assert set(report.ran) == {"gen[seed=4]", "double[seed=4]", "total", "table"}
    assert set(report.cached) == {"gen[seed=1]", "gen[seed=2]", "double[seed=1]", "double[seed=2]"}
    after = fingerprint(p2)
    assert changed(before, after) == {"gen[seed=4]", "double[seed=4]", "total", "table"}


def test_input_content_not_mtime_decides(write, project):
    p = load(write(SEEDS.format(seeds="[1]")))
    runner.run(p)
    data = project / "data" / "x.json"
    st = data.stat()
    os.utime(data, ns=(st.st_atime_ns + 10**9, st.st_mtime_ns + 10**9))
    assert runner.run(load(p.file)).ran == []
    # Same size, same mtime, other content: still a change.
    data.write_text('{"value": 20}\n')
    os.utime(data, ns=(st.st_atime_ns, st.st_mtime_ns))
    rows = {r.step: r for r in runner.status(load(p.file))}
    assert rows["total"].state == "stale"
    assert rows["total"].reasons == ("content of input inputs changed",)
    assert rows["gen[seed=1]"].state == "cached"
    assert runner.run(load(p.file)).ran == ["total"]
    assert read_value(p.step("total").out) == pytest.approx(
        2 * read_value(p.step("gen[seed=1]").out) + 20
    )


def test_status_says_why_and_dry_run_runs_nothing(write, project):
    path = write(SEEDS.format(seeds="[1, 2]"))
    p = load(path)
    rows = runner.status(p)
    assert {r.state for r in rows} == {"missing"}
    assert rows[0].reasons == ("not run yet",)
    assert "upstream gen[seed=1] is missing" in rows[2].reasons[0]
    runner.run(p)
    write(SEEDS.format(seeds="[1, 2]").replace("value = 1.0", "value = 2.0"))
    rows = {r.step: r for r in runner.status(load(path))}
    assert rows["gen[seed=1]"].state == "stale"
    assert rows["gen[seed=1]"].reasons == ("param value changed: 1.0 -> 2.0",)
    assert rows["double[seed=1]"].state == "stale"
    assert "will run first" in rows["double[seed=1]"].reasons[0]
    forced = {r.step: r for r in runner.status(p, force=["double"])}
    assert forced["double[seed=2]"].reasons == ("forced with --force",)
    assert forced["gen[seed=2]"].state == "cached"


def test_force_reruns_a_step_and_deterministic_outputs_keep_dependants_cached(write):
    p = load(write(SEEDS.format(seeds="[1, 2]")))
    runner.run(p)
    before = fingerprint(p)
    report = runner.run(load(p.file), force=["gen[seed=1]"])
    # gen is seeded, so its rerun reproduces the same bytes: nothing below it reruns.
    assert report.ran == ["gen[seed=1]"]
    assert changed(before, fingerprint(p)) == {"gen[seed=1]"}
    report = runner.run(load(p.file), force=["double"])
    assert report.ran == ["double[seed=1]", "double[seed=2]"]
    with pytest.raises(IclpipeError, match="no step 'nope'"):
        runner.run(load(p.file), force=["nope"])


def test_code_version_change_reruns_the_stage(write, project, monkeypatch, tmp_path):
    pkg = tmp_path / "plugin"
    pkg.mkdir()
    module = pkg / "iclpipe_test_plugin.py"
    source = (
        "from dataclasses import dataclass\n"
        "from pathlib import Path\n"
        "@dataclass(frozen=True)\n"
        "class Params:\n"
        "    n: int = 1\n"
        "def stage(params: Params, out: Path, *, force: bool = False) -> dict:\n"
        "    out.mkdir()\n"
        "    (out / 'n.txt').write_text(str(params.n))\n"
        "    return {}\n"
    )
    module.write_text(source)
    monkeypatch.syspath_prepend(str(pkg))
    monkeypatch.setitem(REGISTRY, "plugin", REGISTRY["builtin.sleep"])
    register("plugin", "iclpipe_test_plugin:stage")
    p = load(write('[steps.a]\nuses = "plugin"\nwith = { n = 2 }\n'))
    assert runner.run(p).ran == ["a"]
    assert runner.run(load(p.file)).ran == []
    from iclpipe.dag import stages

    # Prose is not code: a new comment or docstring keeps the step cached.
    module.write_text('"""A plugin stage."""\n' + source + "# a comment about the stage\n")
    stages.module_code_version.cache_clear()
    assert [r.state for r in runner.status(load(p.file))] == ["cached"]
    module.write_text(source.replace("str(params.n)", "str(params.n + 0)"))
    stages.module_code_version.cache_clear()
    rows = runner.status(load(p.file))
    assert rows[0].reasons == ("code of stage 'plugin' changed",)
    assert runner.run(load(p.file)).ran == ["a"]
    # A worker process has never seen register(): the stage's target travels with the task.
    assert runner.run(load(p.file), jobs=2, force=["a"]).ran == ["a"]
    stages.resolve.cache_clear()


def test_a_failed_step_blocks_only_what_needs_it(write, project):
    p = load(
        write(
            """
        [steps.bad]
        uses = "builtin.sum"
        with = { inputs = ["../data/notanumber.json"] }
        [steps.after_bad]
        uses = "builtin.sum"
        with = { inputs = ["${steps.bad.out}"] }
        [steps.good]
        uses = "builtin.write-json"
    """.replace("../data/notanumber.json", "../data/x.json")
        )
    )
    (project / "data" / "x.json").write_text('{"value": "ten"}')
    with pytest.raises(IclpipeError) as info:
        runner.run(p)
    assert "1 step(s)" in info.value.what and "bad" in info.value.what
    assert "is not a number" in info.value.what
    assert lineage(p.step("good").out)["step"] == "good"
    assert not p.step("bad").out.exists() and not p.step("after_bad").out.exists()
    leftovers = [x for x in p.out_root.iterdir() if x.name.startswith(".")]
    assert leftovers == []
    (project / "data" / "x.json").write_text('{"value": 3}')
    report = runner.run(load(p.file))
    assert report.ran == ["bad", "after_bad"] and report.cached == ["good"]


def test_lineage_records_inputs_params_key_and_times(write, project):
    p = load(write(SEEDS.format(seeds="[1]")))
    runner.run(p)
    rec = lineage(p.step("total").out)
    assert rec["format"] == "iclpipe.lineage" and rec["step"] == "total"
    assert rec["params"]["inputs"][1] == str(project.resolve() / "data" / "x.json")
    assert [i["path"] for i in rec["inputs"]["inputs"]] == rec["params"]["inputs"]
    assert all(len(i["sha256"]) == 64 for i in rec["inputs"]["inputs"])
    assert rec["key_parts"]["params"]["inputs"][1] == "data/x.json"
    assert rec["started"] <= rec["finished"] and rec["host"]["host"]
    assert rec["matrix"] == {} and lineage(p.step("gen[seed=1]").out)["matrix"] == {"seed": 1}
    assert len(rec["key"]) == 64 and rec["code_version"] == rec["key_parts"]["code_version"]


def test_process_pool_gives_the_same_outputs_as_inline(write, tmp_path):
    text = SEEDS.format(seeds="[1, 2, 3]")
    path = write(text)
    a = load(path, out_root=tmp_path / "inline")
    b = load(path, out_root=tmp_path / "pool")
    runner.run(a, jobs=1)
    report = runner.run(b, jobs=2)
    assert len(report.ran) == 8
    assert outputs(a) == outputs(b)
    assert json.loads((b.step("table").out / "table.json").read_text())["tables"]


def test_key_ignores_layout_of_the_file_but_not_values(write, project):
    a = load(write('[steps.s]\nuses = "builtin.write-json"\nwith = { seed = 1, value = 2 }\n'))
    b = load(write('[steps.s]\nuses = "builtin.write-json"\n\nwith = {value=2.0,seed=1}\n', "q"))
    c = load(write('[steps.s]\nuses = "builtin.write-json"\nwith = { seed = 2, value = 2 }\n', "r"))
    ka, kb, kc = (key_parts(x.step("s"), x.project).key for x in (a, b, c))
    assert ka == kb != kc
