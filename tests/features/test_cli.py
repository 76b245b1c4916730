"""`iclpipe select-features` in-process: JSON on stdout, table on stderr, exit codes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import polars as pl
import pytest
from feature_stores import MakeStore, feature

from iclpipe.cli.app import run


@pytest.fixture
def stores(make_store: MakeStore) -> tuple[str, str]:
    rng = np.random.default_rng(0)
    feats = [feature("x"), feature("y"), feature("acc", role="action")]
    e = make_store(
        "e",
        {"x": rng.normal(0, 1, 500), "y": rng.normal(size=500), "acc": rng.normal(size=500)},
        feats,
    )
    n = make_store(
        "n",
        {"x": rng.normal(1, 1, 500), "y": rng.normal(size=500), "acc": rng.normal(0.2, 1, 500)},
        feats,
    )
    return str(e), str(n)


def test_json_object_and_table(stores: tuple[str, str], capsys: pytest.CaptureFixture[str]) -> None:
    code = run(["select-features", "--expert", stores[0], "--nominal", stores[1], "--json"])
    out = capsys.readouterr()
    assert code == 0
    obj = json.loads(out.out)
    assert list(obj) == ["method", "alpha", "bins", "n_expert", "n_nominal", "ranking", "selected"]
    assert [set(e) for e in obj["ranking"]] == [
        {"rank", "feature", "score", "statistic", "p_value"}
    ] * 3
    assert obj["ranking"][0]["feature"] == "x" and obj["selected"][0] == "x"
    assert "feature ranking (ks2st)" in out.err and "not independent" in out.err
    assert "nulls:" in out.err and "stop rule" in out.err


def test_mi_method_with_bins_features_and_out(
    stores: tuple[str, str], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out_dir = tmp_path / "ranking"
    code = run(
        [
            "select-features",
            "--expert",
            stores[0],
            "--nominal",
            stores[1],
            "--method",
            "MRMR",
            "--bins",
            "raw",
            "--features",
            "x, acc",
            "--max-features",
            "1",
            "--json",
            "--out",
            str(out_dir),
        ]
    )
    obj = json.loads(capsys.readouterr().out)
    assert code == 0
    assert obj["method"] == "mrmr" and obj["bins"] == "raw"
    assert [e["feature"] for e in obj["ranking"]] == ["x", "acc"]
    assert obj["selected"] == ["x"]
    assert (out_dir / "ecdf.png").is_file()
    assert json.loads((out_dir / "ranking.json").read_text())["ranking"] == obj["ranking"]
    assert (
        run(
            [
                "select-features",
                "--expert",
                stores[0],
                "--nominal",
                stores[1],
                "--out",
                str(out_dir),
            ]
        )
        == 1
    )
    assert (
        run(
            [
                "select-features",
                "--expert",
                stores[0],
                "--nominal",
                stores[1],
                "--out",
                str(out_dir),
                "--force",
            ]
        )
        == 0
    )


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--alpha", "0"], "outside (0, 1)"),
        (["--alpha", "1.5"], "outside (0, 1)"),
        (["--bins", "many"], "neither a number nor"),
        (["--method", "lasso"], "not known"),
        (["--features", "x,nope"], "not in both stores"),
        (["--with-icl", "--env", "iclpipe/CartPoleMR-v0"], "not features of"),
        (["--with-icl"], "--env"),
    ],
)
def test_bad_input_exits_1(
    stores: tuple[str, str], extra: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    code = run(["select-features", "--expert", stores[0], "--nominal", stores[1], *extra])
    err = capsys.readouterr().err
    assert code == 1
    assert message in " ".join(err.split())
    assert "Traceback" not in err


def test_store_errors_exit_1(
    make_store: MakeStore, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    e = make_store("a", {"speed": np.ones(30)}, [feature("speed")])
    n = make_store("b", {"gap": np.ones(30)}, [feature("gap")])
    assert run(["select-features", "--expert", str(e), "--nominal", str(n)]) == 1
    err = " ".join(capsys.readouterr().err.split())
    assert "share no" in err and "speed" in err and "gap" in err
    feats = [feature("gap", nullable=True)]
    nul = make_store("c", {"gap": pl.Series([None] * 30, dtype=pl.Float64)}, feats)
    ok = make_store("d", {"gap": np.ones(30)}, feats)
    assert run(["select-features", "--expert", str(ok), "--nominal", str(nul)]) == 1
    assert "null in every row of the nominal store" in " ".join(capsys.readouterr().err.split())
    assert (
        run(["select-features", "--expert", str(tmp_path / "missing"), "--nominal", str(ok)]) == 1
    )


def test_help_lists_the_options(capsys: pytest.CaptureFixture[str]) -> None:
    assert run(["select-features", "--help"]) == 0
    text = capsys.readouterr().out
    for opt in (
        "--expert",
        "--nominal",
        "--features",
        "--method",
        "--alpha",
        "--bins",
        "--with-icl",
        "--env",
        "--max-features",
        "--json",
        "--out",
    ):
        assert opt in text
