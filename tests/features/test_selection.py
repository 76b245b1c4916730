"""The select-features stage: KS2ST and MI rankings from stores, nulls, bad input, outputs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import polars as pl
import pytest
import scipy.stats
from feature_stores import MakeStore, feature

from iclpipe.errors import IclpipeError
from iclpipe.features.selection import (
    RESULT_KEYS,
    FeatureSelectionParams,
    register_icl_trainer,
    select_features,
)

N = 600


@pytest.fixture
def pair(make_store: MakeStore) -> tuple[Path, Path]:
    """Expert and nominal stores: x differs a lot, a a little, y not at all; gap has nulls."""
    rng = np.random.default_rng(0)

    def cols(shift: float, null_rate: float) -> dict[str, object]:
        gap = np.where(rng.random(N) < null_rate, np.nan, rng.normal(30 + 3 * shift, 5, N))
        return {
            "x": rng.normal(2 * shift, 1, N),
            "y": rng.normal(0, 1, N),
            "lane": rng.integers(0, 3 + int(shift), N).astype(np.int64),
            "gap": pl.Series(gap).fill_nan(None),
            "label": pl.Series(rng.choice(["a", "b"], N)),
            "a": rng.normal(0.3 * shift, 1, N).astype(np.float32),
            "ctx": rng.normal(size=N),
        }

    feats = [
        feature("x"),
        feature("y"),
        feature("lane", "int64"),
        feature("gap", nullable=True),
        feature("label", "string"),
        feature("a", "float32", "action"),
        feature("ctx", role="context"),
    ]
    return make_store("expert", cols(0.0, 0.1), feats), make_store("nominal", cols(1.0, 0.3), feats)


def _params(pair: tuple[Path, Path], **kw: object) -> FeatureSelectionParams:
    return FeatureSelectionParams(expert=str(pair[0]), nominal=str(pair[1]), **kw)  # type: ignore[arg-type]


def test_ks2st_ranking_matches_scipy_and_documents_nulls(pair: tuple[Path, Path]) -> None:
    res = select_features(_params(pair))
    assert list(res)[: len(RESULT_KEYS)] == list(RESULT_KEYS)
    assert res["method"] == "ks2st" and res["alpha"] == 0.01 and res["bins"] is None
    assert res["n_expert"] == N and res["n_nominal"] == N
    names = [e["feature"] for e in res["ranking"]]
    # Default: shared state + action features, strings left out for KS (with a note), no context.
    assert sorted(names) == ["a", "gap", "lane", "x", "y"]
    assert any("label" in n for n in res["details"]["notes"])
    assert any("not independent" in n for n in res["details"]["notes"])
    assert "null" in res["details"]["nulls"]
    ex = pl.read_parquet(pair[0] / "steps")
    no = pl.read_parquet(pair[1] / "steps")
    for e in res["ranking"]:
        x, y = ex[e["feature"]].drop_nulls().to_numpy(), no[e["feature"]].drop_nulls().to_numpy()
        ref = scipy.stats.ks_2samp(x, y)
        assert e["statistic"] == pytest.approx(ref.statistic, abs=1e-12)
        assert e["p_value"] == pytest.approx(ref.pvalue, abs=1e-12)
        assert e["score"] is None
    gap = res["details"]["features"]["gap"]
    assert gap["n_expert"] == ex["gap"].drop_nulls().len() < N
    keys = [(e["p_value"], -e["statistic"]) for e in res["ranking"]]
    assert keys == sorted(keys)
    assert names[0] == "x" and "y" not in res["selected"]
    assert (
        res["selected"]
        == [e["feature"] for e in res["ranking"] if e["p_value"] <= 0.01][: len(res["selected"])]
    )
    assert all(e["p_value"] <= 0.01 for e in res["ranking"][: len(res["selected"])])


def test_alpha_and_max_features_shape_the_selection_not_the_ranking(
    pair: tuple[Path, Path],
) -> None:
    full = select_features(_params(pair, alpha=0.999999))
    capped = select_features(_params(pair, alpha=0.999999, max_features=2))
    assert capped["ranking"] == full["ranking"]
    assert capped["selected"] == full["selected"][:2]
    strict = select_features(_params(pair, alpha=1e-300))
    assert len(strict["selected"]) < len(full["selected"])


def test_ties_in_p_value_are_broken_by_the_statistic(make_store: MakeStore) -> None:
    n = 12_000  # asymptotic p-values, which are exactly 0 this far out
    base = np.arange(n, dtype=np.float64)
    # Both far apart: statistic 1.0 vs 0.9, p-value 0 for both.
    e = {"far": base, "near": base}
    m = {"far": base + 10 * n, "near": np.where(np.arange(n) < n // 10, base, base + 10 * n)}
    feats = [feature("near"), feature("far")]
    res = select_features(
        FeatureSelectionParams(
            expert=str(make_store("e", e, feats)), nominal=str(make_store("n", m, feats))
        )
    )
    assert [r["p_value"] for r in res["ranking"]] == [0.0, 0.0]
    assert [r["feature"] for r in res["ranking"]] == ["far", "near"]


@pytest.mark.parametrize("method", ["cife", "disr", "cmim", "mrmr", "jmi"])
def test_mi_methods_rank_every_feature_with_scores(pair: tuple[Path, Path], method: str) -> None:
    res = select_features(_params(pair, method=method, bins=8))
    assert res["alpha"] is None and res["bins"] == 8
    names = [e["feature"] for e in res["ranking"]]
    assert sorted(names) == ["a", "gap", "label", "lane", "x", "y"]  # strings are symbols here
    assert names[0] == "x"
    assert all(e["statistic"] is None and isinstance(e["score"], float) for e in res["ranking"])
    assert res["details"]["features"]["gap"]["discretization"].endswith("null symbol")
    assert res["details"]["features"]["label"]["symbols"] == 2
    sel = res["selected"]
    assert sel == names[: len(sel)] and all(e["score"] > 0 for e in res["ranking"][: len(sel)])


def test_raw_bins_give_one_symbol_per_value(pair: tuple[Path, Path]) -> None:
    res = select_features(_params(pair, method="cmim", bins="raw", features=("x", "lane")))
    syms = res["details"]["features"]
    assert syms["x"]["symbols"] == 2 * N  # continuous: every value distinct
    assert syms["lane"]["symbols"] == 4


def test_out_writes_ranking_and_figure_atomically(pair: tuple[Path, Path], tmp_path: Path) -> None:
    out = tmp_path / "rank"
    res = select_features(_params(pair), out)
    on_disk = json.loads((out / "ranking.json").read_text())
    assert on_disk == json.loads(json.dumps(res))
    assert (out / "ecdf.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(IclpipeError, match="already exists"):
        select_features(_params(pair), out)
    select_features(_params(pair, method="jmi"), out, force=True)
    assert json.loads((out / "ranking.json").read_text())["method"] == "jmi"
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".rank")) == []


# ---- bad input


def test_no_shared_features_lists_both_stores(make_store: MakeStore) -> None:
    e = make_store("e", {"speed": np.ones(50)}, [feature("speed")])
    n = make_store("n", {"gap": np.ones(50)}, [feature("gap")])
    with pytest.raises(IclpipeError) as err:
        select_features(FeatureSelectionParams(expert=str(e), nominal=str(n)))
    assert "share no" in err.value.what
    assert "speed" in err.value.fix and "gap" in err.value.fix


def test_requested_feature_missing_from_one_store(
    pair: tuple[Path, Path], make_store: MakeStore
) -> None:
    other = make_store("other", {"x": np.ones(50)}, [feature("x")])
    with pytest.raises(IclpipeError) as err:
        select_features(
            FeatureSelectionParams(expert=str(pair[0]), nominal=str(other), features=("x", "y"))
        )
    assert "y" in err.value.what and "has: x" in err.value.fix


def test_feature_null_in_every_row_of_one_store(make_store: MakeStore) -> None:
    feats = [feature("x"), feature("gap", nullable=True)]
    e = make_store(
        "e", {"x": np.arange(50.0), "gap": pl.Series([None] * 50, dtype=pl.Float64)}, feats
    )
    n = make_store("n", {"x": np.arange(50.0), "gap": np.ones(50)}, feats)
    for method in ("ks2st", "cmim"):
        with pytest.raises(IclpipeError, match="null in every row of the expert store"):
            select_features(FeatureSelectionParams(expert=str(e), nominal=str(n), method=method))


def test_empty_store(make_store: MakeStore) -> None:
    feats = [feature("x")]
    e = make_store("e", {"x": np.arange(50.0)}, feats)
    n = make_store("n", {"x": np.arange(50.0)}, feats)
    # A store with no steps (the writer refuses to make one; another tool might, without the
    # checksums iclpipe records).
    part = next((n / "steps").glob("*.parquet"))
    pl.read_parquet(part).head(0).write_parquet(part)
    pl.read_parquet(n / "episodes.parquet").head(0).write_parquet(n / "episodes.parquet")
    info = json.loads((n / "info.json").read_text())
    info["steps"] = info["episodes"] = 0
    del info["files"], info["provenance_sha256"]
    (n / "info.json").write_text(json.dumps(info))
    with pytest.raises(IclpipeError, match="no steps"):
        select_features(FeatureSelectionParams(expert=str(e), nominal=str(n)))


@pytest.mark.parametrize("alpha", [0.0, 1.0, -0.1, 1.5])
def test_alpha_outside_unit_interval(pair: tuple[Path, Path], alpha: float) -> None:
    with pytest.raises(IclpipeError, match="outside"):
        _params(pair, alpha=alpha)


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"method": "lasso"}, "not known"),
        ({"bins": 1}, "bins"),
        ({"bins": "auto"}, "bins"),
        ({"max_features": 0}, "max_features"),
        ({"features": ()}, "empty"),
        ({"with_icl": True}, "environment"),
        ({"with_icl": True, "env": "e", "method": "cmim"}, "ks2st only"),
        ({"with_icl": True, "env": "e", "icl_rl_epochs": 0}, "icl_rl_epochs"),
        ({"with_icl": True, "env": "e", "icl_mixture_trajectories": 0}, "icl_mixture_trajectories"),
        ({"until": ("x",)}, "ICL rounds only"),
        ({"full_order": True}, "ICL rounds only"),
        ({"with_icl": True, "env": "e", "until": ()}, "empty"),
    ],
)
def test_bad_params(pair: tuple[Path, Path], kw: dict[str, object], match: str) -> None:
    with pytest.raises(IclpipeError, match=match):
        _params(pair, **kw)


def test_string_feature_requested_for_ks(pair: tuple[Path, Path]) -> None:
    with pytest.raises(IclpipeError, match="strings"):
        select_features(_params(pair, features=("x", "label")))


def test_with_icl_unknown_env_fails_before_training(pair: tuple[Path, Path]) -> None:
    register_icl_trainer(None)
    with pytest.raises(IclpipeError, match="GridworldA"):
        select_features(_params(pair, with_icl=True, env="NoSuchEnv"))


def test_with_icl_features_that_are_not_env_features(pair: tuple[Path, Path]) -> None:
    # The default trainer runs ICL in the env: its constraint inputs must be env features.
    register_icl_trainer(None)
    with pytest.raises(IclpipeError, match="not features of iclpipe/GridworldA-v0"):
        select_features(_params(pair, with_icl=True, env="GridworldA", max_features=2))


@pytest.mark.parametrize("full_order", [False, True])
def test_with_icl_uses_a_registered_trainer(pair: tuple[Path, Path], full_order: bool) -> None:
    calls: list[tuple[str, ...]] = []
    expert = pl.read_parquet(pair[0] / "steps")

    def trainer(params: FeatureSelectionParams, selected: tuple[str, ...]) -> pl.DataFrame:
        # A perfect "ICL": new nominal rows that look like the expert's.
        calls.append(selected)
        return expert.sample(fraction=1.0, seed=len(calls))

    register_icl_trainer(trainer)
    try:
        res = select_features(
            _params(pair, with_icl=True, env="e", max_features=3, full_order=full_order)
        )
    finally:
        register_icl_trainer(None)
    ranked = [e["feature"] for e in res["ranking"]]
    rounds = [res["details"]["features"][f]["round"] for f in ranked]
    if full_order:
        assert calls == [("x",), tuple(ranked[:2])] and rounds == [1, 2, 3]
    else:
        # Round 2's best p-value is above alpha: Algorithm 7 stops, round 2 orders the rest.
        assert calls == [("x",)] and rounds == [1, 2, 2]
        assert "p-value > alpha" in res["details"]["stop_rule"]
    assert ranked[0] == "x"
    assert len(ranked) == 3
    assert all(e["p_value"] > 0.01 for e in res["ranking"][1:])  # nominal now matches the expert
    assert res["selected"] == ["x"]
