"""`iclpipe select-features` in-process: JSON on stdout, table on stderr, exit codes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import polars as pl
import pytest
from feature_stores import MakeStore, feature, with_values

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
    assert list(obj) == [
        "format",
        "format_version",
        "method",
        "alpha",
        "bins",
        "n_expert",
        "n_nominal",
        "ranking",
        "selected",
        "details",
    ]
    assert obj["format"] == "iclpipe.ranking" and obj["format_version"] == 1
    assert [set(e) for e in obj["ranking"]] == [
        {
            "rank",
            "feature",
            "score",
            "statistic",
            "p_value",
            "log10_p_value",
            "p_value_underflow",
            "selected",
        }
    ] * 3
    assert obj["ranking"][0]["feature"] == "x" and obj["selected"][0] == "x"
    assert obj["ranking"][0]["selected"] is True
    # --json keeps the details: the p-value method of every feature, the stop rule, the notes.
    assert {f["p_value_method"] for f in obj["details"]["features"].values()} == {"exact"}
    assert "p-value > 0.01" in obj["details"]["stop_rule"]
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
            "--permutations",
            "0",
            "--json",
            "--out",
            str(out_dir),
        ]
    )
    obj = json.loads(capsys.readouterr().out)
    assert code == 0
    assert obj["method"] == "mrmr" and obj["bins"] == "raw" and obj["alpha"] is None
    assert [e["feature"] for e in obj["ranking"]] == ["x", "acc"]
    assert obj["selected"] == ["x"]  # no test: criterion > 0, capped at 1
    assert obj["details"]["features"]["x"]["discretization"] == "1000 raw values"
    assert (out_dir / "ecdf.png").is_file()
    assert json.loads((out_dir / "ranking.json").read_text()) == obj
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


def test_nan_in_a_store_exits_1_naming_the_feature_or_is_dropped(
    make_store: MakeStore, capsys: pytest.CaptureFixture[str]
) -> None:
    rng = np.random.default_rng(1)
    feats = [feature("x"), feature("speed")]
    e = make_store("e", {"x": rng.normal(0, 1, 300), "speed": rng.normal(size=300)}, feats)
    n = make_store("n", {"x": rng.normal(2, 1, 300), "speed": rng.normal(size=300)}, feats)
    with_values(n, "speed", {4: np.nan, 8: np.inf})
    assert run(["select-features", "--expert", str(e), "--nominal", str(n)]) == 1
    err = " ".join(capsys.readouterr().err.split())
    assert "NaN or infinite values in the nominal store" in err
    assert "'speed' in 2 rows" in err and "--drop-nonfinite" in err
    assert "Traceback" not in err
    code = run(
        ["select-features", "--expert", str(e), "--nominal", str(n), "--drop-nonfinite", "--json"]
    )
    out = capsys.readouterr()
    assert code == 0
    obj = json.loads(out.out)
    assert obj["n_nominal"] == 298
    assert obj["details"]["dropped_nonfinite"]["nominal"] == {"rows": 2, "features": {"speed": 2}}
    assert "dropped 2 nominal row(s)" in " ".join(out.err.split())


def test_mi_permutation_options_and_underflowing_p_values(
    make_store: MakeStore, capsys: pytest.CaptureFixture[str]
) -> None:
    n = 12_000
    feats = [feature("far"), feature("y")]
    rng = np.random.default_rng(2)
    e = make_store("e", {"far": np.arange(n, dtype=np.float64), "y": rng.normal(size=n)}, feats)
    m = make_store("m", {"far": np.arange(n) + 2.0 * n, "y": rng.normal(size=n)}, feats)
    assert run(["select-features", "--expert", str(e), "--nominal", str(m), "--json"]) == 0
    out = capsys.readouterr()
    far = json.loads(out.out)["ranking"][0]
    assert far["p_value"] == 0.0 and far["p_value_underflow"] and far["log10_p_value"] < -7000
    # The table prints the p-value from its log10, not a bare 0.
    mantissa = 10 ** (far["log10_p_value"] % 1)
    assert f"{mantissa:.3g}e{int(far['log10_p_value'] // 1)}" in out.err
    common = ["select-features", "--expert", str(e), "--nominal", str(m), "--method", "cmim"]
    assert run([*common, "--permutations", "20"]) == 1
    assert "at least 99 permutations" in " ".join(capsys.readouterr().err.split())
    assert run([*common, "--permutations", "19", "--alpha", "0.05", "--seed", "4", "--json"]) == 0
    out = capsys.readouterr()
    obj = json.loads(out.out)
    assert obj["selected"] == ["far"] and obj["alpha"] == 0.05
    assert obj["details"]["params"]["permutations"] == 19
    assert "perm. p-value" in out.err and "19 seeded permutations (seed 4" in " ".join(
        out.err.split()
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
        "--permutations",
        "--drop-nonfinite",
        "--seed",
        "--json",
        "--out",
    ):
        assert opt in text
