"""The same pipeline through a local Ray (started by the test) and the local executor."""

from __future__ import annotations

import shutil

import pytest
from dagtools import lineage, outputs

from iclpipe.dag import runner
from iclpipe.dag.spec import load

ray = pytest.importorskip("ray")

PIPE = """
[pipeline]
name = "rayed"

[steps.gen]
uses = "builtin.write-json"
matrix = { seed = [1, 2, 3], env = ["A", "B"] }
with = { value = 1.0, noise = 0.3, label = "${matrix.env}" }

[steps.per_env]
uses = "builtin.sum"
matrix = { env = ["A", "B"] }
with = { inputs = ["${steps.gen.out}"] }
cpus = 2

[steps.table]
uses = "aggregate"
with = { runs = "${steps.gen.out}", rows = "env", better = "higher" }
"""


@pytest.fixture(scope="module")
def local_ray():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        yield
    finally:
        ray.shutdown()


def test_ray_and_local_give_identical_outputs(write, project, tmp_path, local_ray):
    path = write(PIPE)
    # Two copies of the project, so the cache keys (paths relative to the project) match too.
    other = tmp_path / "proj-ray"
    shutil.copytree(project, other)
    local = load(path)
    rayed = load(other / "pipelines" / path.name)
    runner.run(local, jobs=1)
    report = runner.run(rayed, executor="ray")
    assert report.executor == "ray" and len(report.ran) == 9
    assert outputs(local) == outputs(rayed)
    for step in local.steps:
        a, b = lineage(step.out), lineage(rayed.step(step.id).out)
        assert a["key"] == b["key"], step.id
        assert b["executor"] == "ray" and b["cpus"] == (2 if step.name == "per_env" else 1)
    # Ray's run is cached for the local executor and the other way round.
    assert runner.run(load(rayed.file)).ran == []
    assert runner.run(load(local.file), executor="ray").ran == []
