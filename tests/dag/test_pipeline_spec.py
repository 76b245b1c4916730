"""Loading pipeline files: expansion, references, and everything refused before a run."""

from __future__ import annotations

from pathlib import Path

import pytest

from iclpipe.dag.spec import load
from iclpipe.errors import IclpipeError

SWEEP = """
[pipeline]
name = "sweep"

[steps.gen]
uses = "builtin.write-json"
matrix = { seed = [1, 2, 3], env = ["A", "B"] }
with = { value = 1.0, label = "${matrix.env}" }

[steps.per_seed]
uses = "builtin.sum"
matrix = { seed = [1, 2, 3] }
with = { inputs = ["${steps.gen.out}", "../data/x.json"] }

[steps.pair]
uses = "builtin.sum"
matrix = { seed = [1, 2, 3], env = ["A", "B"] }
with = { inputs = ["${steps.gen.out}/value.json"] }

[steps.table]
uses = "aggregate"
with = { runs = "${steps.gen.out}", rows = "env" }
"""


def refused(path: Path, *needles: str) -> IclpipeError:
    with pytest.raises(IclpipeError) as info:
        load(path)
    text = f"{info.value.what}\n{info.value.fix}"
    for needle in needles:
        assert needle in text, f"{needle!r} not in {text!r}"
    return info.value


def test_matrix_expands_with_readable_ids_and_matching_references(write, project):
    p = load(write(SWEEP))
    ids = [s.id for s in p.steps]
    assert ids[:6] == [
        "gen[seed=1,env=A]",
        "gen[seed=1,env=B]",
        "gen[seed=2,env=A]",
        "gen[seed=2,env=B]",
        "gen[seed=3,env=A]",
        "gen[seed=3,env=B]",
    ]
    gen = p.step("gen[seed=2,env=B]")
    # seed fills the param of the same name; env reaches `label` through ${matrix.env}.
    assert gen.params == {"value": 1.0, "label": "B", "seed": 2}
    assert gen.out == project / ".iclpipe" / "sweep" / "gen[seed=2,env=B]"
    # per_seed has only `seed`: it gets both env cells of its seed, spliced into the list.
    per_seed = p.step("per_seed[seed=2]")
    assert per_seed.params["inputs"] == [
        str(p.step("gen[seed=2,env=A]").out),
        str(p.step("gen[seed=2,env=B]").out),
        str(project / "data" / "x.json"),
    ]
    assert per_seed.needs == ("gen[seed=2,env=A]", "gen[seed=2,env=B]")
    # Same variables: one output each, with the text around the reference kept.
    pair = p.step("pair[seed=3,env=A]")
    assert pair.params["inputs"] == [str(p.step("gen[seed=3,env=A]").out / "value.json")]
    assert pair.needs == ("gen[seed=3,env=A]",)
    table = p.step("table")
    assert len(table.params["runs"]) == 6 and len(table.needs) == 6
    assert ids[-1] == "table"


def test_topological_order_follows_references_not_file_order(write):
    p = load(
        write("""
        [steps.last]
        uses = "builtin.sum"
        with = { inputs = ["${steps.first.out}"] }
        [steps.first]
        uses = "builtin.write-json"
        needs = []
    """)
    )
    assert [s.id for s in p.steps] == ["first", "last"]


def test_lone_matrix_reference_keeps_its_type_and_dollar_escapes(write):
    p = load(
        write("""
        [steps.a]
        uses = "builtin.write-json"
        matrix = { v = [2, 3] }
        with = { value = "${matrix.v}", label = "cost $$5 at v=${matrix.v}" }
    """)
    )
    a = p.step("a[v=3]")
    assert a.params["value"] == 3.0 and isinstance(a.params["value"], float)
    assert a.params["label"] == "cost $5 at v=3"


def test_schema_errors_name_the_step_and_key(write):
    refused(
        write('[steps.a]\nuses = "builtin.write-json"\nwiht = { value = 1 }\n'), "step 'a'", "wiht"
    )
    refused(
        write('[steps.a]\nuses = "builtin.write-json"\nmatrix = { seed = [] }\n'),
        "step 'a'",
        "matrix.seed",
    )
    refused(write('[steps.a]\nuses = "builtin.write-json"\ncpus = 0\n'), "step 'a'", "cpus")


def test_toml_syntax_error_names_line(write):
    refused(write('[steps.a]\nuses = "builtin.write-json\n'), "not valid TOML", "line 2")


def test_unknown_stage_param_and_types_are_refused(write):
    refused(
        write('[steps.a]\nuses = "builtin.write-jsn"\n'),
        "step 'a'",
        "unknown stage 'builtin.write-jsn'",
        "builtin.write-json",
    )
    refused(
        write('[steps.a]\nuses = "builtin.write-json"\nwith = { vaule = 1 }\n'),
        "step 'a'",
        "with.vaule",
        "did you mean 'value'",
    )
    refused(
        write('[steps.a]\nuses = "builtin.write-json"\nwith = { seed = "one" }\n'),
        "step 'a'",
        "with.seed",
        "expected an int",
    )
    refused(
        write('[steps.a]\nuses = "builtin.write-json"\nwith = { seed = 1.5 }\n'),
        "with.seed",
        "expected an int",
    )
    refused(write('[steps.a]\nuses = "builtin.sum"\n'), "step 'a'", "needs param(s) inputs")
    # The params' own checks run at load time too.
    refused(
        write('[steps.a]\nuses = "builtin.write-json"\nwith = { seed = -1 }\n'),
        "step 'a'",
        "seed must be >= 0",
    )


def test_matrix_reference_into_a_scalar_param_is_refused(write):
    refused(
        write("""
        [steps.a]
        uses = "builtin.write-json"
        matrix = { seed = [1, 2] }
        [steps.b]
        uses = "builtin.write-json"
        with = { label = "${steps.a.out}" }
    """),
        "step 'b'",
        "with.label",
        "names 2 outputs",
    )


def test_unknown_references_needs_and_unused_matrix_variables(write):
    refused(
        write('[steps.a]\nuses = "builtin.write-json"\nwith = { label = "${env.HOME}" }\n'),
        "unknown reference ${env.HOME}",
    )
    refused(
        write('[steps.a]\nuses = "builtin.sum"\nwith = { inputs = ["${steps.b.out}"] }\n'),
        "step 'a'",
        "names no step",
    )
    refused(
        write('[steps.a]\nuses = "builtin.write-json"\nneeds = ["zzz"]\n'),
        "step 'a'",
        "needs",
        "'zzz' names no step",
    )
    refused(
        write('[steps.a]\nuses = "builtin.write-json"\nmatrix = { lr = [1, 2] }\n'),
        "matrix.lr",
        "not a param",
    )
    refused(
        write('[steps.a]\nuses = "builtin.write-json"\nwith = { label = "${matrix.x}" }\n'),
        "no matrix variable 'x'",
    )


def test_cycles_are_refused(write):
    refused(
        write("""
        [steps.a]
        uses = "builtin.sum"
        with = { inputs = ["${steps.c.out}"] }
        [steps.b]
        uses = "builtin.sum"
        with = { inputs = ["${steps.a.out}"] }
        [steps.c]
        uses = "builtin.sleep"
        needs = ["b"]
    """),
        "cycle",
        "a -> c -> b -> a",
    )


def test_missing_inputs_are_refused_but_step_outputs_are_not(write, project):
    refused(
        write('[steps.a]\nuses = "builtin.sum"\nwith = { inputs = ["../data/nope.json"] }\n'),
        "step 'a'",
        "with.inputs",
        "does not exist",
    )
    # A literal path inside another step's output is fine and makes that step a dependency.
    p = load(
        write("""
        [steps.b]
        uses = "builtin.sum"
        with = { inputs = ["../out/a/value.json"] }
        [steps.a]
        uses = "builtin.write-json"
        out = "../out/a"
    """)
    )
    assert [s.id for s in p.steps] == ["a", "b"] and p.step("b").needs == ("a",)


def test_outputs_stay_inside_the_project_unless_given_on_the_command_line(write, tmp_path):
    refused(
        write('[steps.a]\nuses = "builtin.write-json"\nout = "../../elsewhere"\n'),
        "outside the project folder",
        "--out-root",
    )
    refused(write('[steps.a]\nuses = "builtin.write-json"\nout = "/tmp/x"\n'), "outside")
    path = write('[steps.a]\nuses = "builtin.write-json"\n')
    p = load(path, out_root=tmp_path / "big-disk")
    assert p.step("a").out == (tmp_path / "big-disk").resolve() / "p" / "a"


def test_colliding_outputs_are_refused(write):
    refused(
        write("""
        [steps.a]
        uses = "builtin.write-json"
        matrix = { seed = [1, 2] }
        out = "../out/a"
    """),
        "overlaps",
        "${matrix.VAR}",
    )


def test_a_pipeline_file_cannot_run_code(write, project):
    marker = project / "pwned"
    # Only registered stage names: a module path is an unknown stage, nothing is imported.
    refused(write('[steps.a]\nuses = "os.system"\n'), "unknown stage 'os.system'")
    refused(write('[steps.a]\nuses = "os:system"\n'), "step 'a'", "uses")
    # Values are data: Python in a string stays a string, nothing is evaluated.
    code = f"__import__('os').system('touch {marker}')"
    p = load(write(f'[steps.a]\nuses = "builtin.write-json"\nwith = {{ label = "{code}" }}\n'))
    assert p.step("a").params["label"] == code
    refused(
        write(f'[steps.a]\nuses = "builtin.write-json"\nwith = {{ label = "${{{code}}}" }}\n'),
        "unknown reference",
    )
    assert not marker.exists()
    import iclpipe.dag.spec as spec_module

    source = Path(spec_module.__file__).read_text()
    assert "eval(" not in source and "pickle" not in source and "exec(" not in source


def test_project_folder_and_pipeline_name(write, project, tmp_path):
    p = load(write('[steps.a]\nuses = "builtin.write-json"\n', name="my-study"))
    assert p.name == "my-study" and p.project == project.resolve()
    assert p.lock_file == project.resolve() / ".iclpipe" / "my-study.lock"
    loose = tmp_path / "loose.toml"
    loose.write_text('[pipeline]\nname = "x"\n[steps.a]\nuses = "builtin.write-json"\n')
    assert load(loose).project == tmp_path.resolve()
    bad = tmp_path / "bad name.toml"
    bad.write_text('[steps.a]\nuses = "builtin.write-json"\n')
    with pytest.raises(IclpipeError, match="not a plain name"):
        load(bad)
