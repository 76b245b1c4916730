"""`iclpipe learn --features-from RANKING [--top K]`: learning on what `select-features` ranked,
and the same plumbing as a pipeline step (`features_from = "${steps.rank.out}"`)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from iclpipe.cli.app import run
from iclpipe.constraints.learn_stage import LearnParams
from iclpipe.demos.rollouts import RolloutsParams, ingest_rollouts
from iclpipe.errors import IclpipeError
from iclpipe.features.selection import FeatureSelectionParams, select_features

ENV = "iclpipe/GridworldA-v0"
TINY = ["--iterations", "1", "--rl-epochs", "2", "--adjust-steps", "2"]


@pytest.fixture(scope="module")
def ranked(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(expert store, ranking folder): the exact GridworldA expert against random moves."""
    root = tmp_path_factory.mktemp("ranked")
    expert, nominal, ranking = root / "expert", root / "nominal", root / "rank"
    ingest_rollouts(RolloutsParams(ENV, policy="expert", episodes=20, seed=3), expert)
    ingest_rollouts(RolloutsParams(ENV, policy="random", episodes=20, seed=4), nominal)
    select_features(FeatureSelectionParams(str(expert), str(nominal)), ranking)
    return expert, ranking


def _ranking(folder: Path) -> dict[str, object]:
    return json.loads((folder / "ranking.json").read_text(encoding="utf-8"))


def test_learn_on_the_selected_features(
    ranked: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    expert, ranking = ranked
    selected = _ranking(ranking)["selected"]
    assert selected  # the expert avoids the wall: its cells differ from random moves'
    out = tmp_path / "run"
    args = ["learn", "--env", "GridworldA", "--expert", str(expert), "--out", str(out), *TINY]
    code = run([*args, "--features-from", str(ranking / "ranking.json")])
    assert code == 0, capsys.readouterr().err
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["features"] == selected
    lineage = json.loads((out / "lineage.json").read_text())
    assert lineage["inputs"]["features_from"]["path"] == str(ranking / "ranking.json")
    assert len(lineage["inputs"]["features_from"]["sha256"]) == 64


def test_top_k_takes_the_first_ranked(
    ranked: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    expert, ranking = ranked
    first = _ranking(ranking)["ranking"][0]["feature"]  # type: ignore[index]
    out = tmp_path / "run"
    args = ["learn", "--env", "GridworldA", "--expert", str(expert), "--out", str(out), *TINY]
    # The folder a select-features step writes is accepted as well as its ranking.json.
    assert run([*args, "--features-from", str(ranking), "--top", "1"]) == 0
    assert json.loads((out / "metrics.json").read_text())["features"] == [first]
    capsys.readouterr()


def test_features_and_features_from_exclude_each_other(
    ranked: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    expert, ranking = ranked
    base = ["learn", "--expert", str(expert), "--out", str(tmp_path / "run")]
    assert run([*base, "--features", "row", "--features-from", str(ranking)]) == 2
    assert run([*base, "--top", "2"]) == 2
    assert "--features-from" in capsys.readouterr().err
    with pytest.raises(IclpipeError, match="both given"):
        LearnParams(expert="e", features=("row",), features_from="r.json")


def _bad_ranking(ranking: Path, tmp_path: Path, change: dict[str, object]) -> Path:
    data = {**_ranking(ranking), **change}
    path = tmp_path / "ranking.json"
    path.write_text(json.dumps(data), encoding="utf-8")
    return path


@pytest.mark.parametrize(
    ("change", "top", "message"),
    [
        ({"selected": []}, None, "selected no features"),
        ({"selected": ["speed"]}, None, "speed, which iclpipe/GridworldA-v0 does not have"),
        ({"format": "something else"}, None, "is not a feature ranking"),
        ({}, 9, "more features than the ranking"),
    ],
    ids=["empty", "unknown feature", "not a ranking", "top too large"],
)
def test_bad_rankings_are_two_part_errors(
    ranked: tuple[Path, Path],
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    change: dict[str, object],
    top: int | None,
    message: str,
) -> None:
    expert, ranking = ranked
    path = _bad_ranking(ranking, tmp_path, change)
    out = tmp_path / "run"
    args = ["learn", "--expert", str(expert), "--out", str(out), "--features-from", str(path)]
    assert run([*args, *(["--top", str(top)] if top else []), *TINY]) == 1
    err = " ".join(capsys.readouterr().err.split())
    assert message in err and "what to do:" in err and not out.exists()


def test_missing_ranking(
    ranked: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    expert, _ = ranked
    args = ["learn", "--expert", str(expert), "--out", str(tmp_path / "run")]
    assert run([*args, "--features-from", str(tmp_path / "nowhere.json")]) == 1
    assert "does not exist" in capsys.readouterr().err


def test_pipeline_step_takes_features_from_a_rank_step(
    ranked: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """`features_from = "${steps.rank.out}"`: the ranking is an input of the learn step, so
    the step depends on the rank step and its cache key changes with the ranking."""
    expert, _ = ranked
    nominal = expert.parent / "nominal"
    pipeline = tmp_path / "p.toml"
    pipeline.write_text(
        f"""
[pipeline]
name = "ff"

[steps.rank]
uses = "select-features"
with = {{ expert = "{expert}", nominal = "{nominal}", method = "ks2st" }}

[steps.learn]
uses = "learn"
with = {{ expert = "{expert}", env = "{ENV}", features_from = "${{steps.rank.out}}", top = 1, iterations = 1, rl_epochs = 2, adjust_outer = 2, adjust_inner = 2 }}
""",
        encoding="utf-8",
    )
    root = tmp_path / "root"
    assert run(["run", str(pipeline), "--out-root", str(root)]) == 0, capsys.readouterr().err
    runs = list(root.rglob("metrics.json"))
    assert len(runs) == 1
    metrics = json.loads(runs[0].read_text())
    ranking = json.loads(next(root.rglob("ranking.json")).read_text())
    assert metrics["features"] == [ranking["ranking"][0]["feature"]]
    capsys.readouterr()
    assert run(["status", str(pipeline), "--out-root", str(root)]) == 0
    assert "cached" in capsys.readouterr().err
