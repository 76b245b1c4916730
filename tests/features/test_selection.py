"""The select-features stage: KS2ST and MI rankings from stores, nulls, bad input, outputs."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import pytest
import scipy.stats
from feature_stores import MakeStore, feature, with_values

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

    def without_selected(res: dict[str, Any]) -> list[dict[str, Any]]:
        return [{k: v for k, v in e.items() if k != "selected"} for e in res["ranking"]]

    assert without_selected(capped) == without_selected(full)
    assert capped["selected"] == full["selected"][:2]
    assert [e["selected"] for e in capped["ranking"]] == [True, True] + [False] * (
        len(full["ranking"]) - 2
    )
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
    # Below the double range: flagged, with a finite log10. far: complete separation, whose
    # exact probability is 2 / C(2n, n); near: Smirnov's asymptotic tail at D = 0.9.
    far, near = res["ranking"]
    assert far["p_value_underflow"] and near["p_value_underflow"]
    log_c = math.lgamma(2 * n + 1) - 2 * math.lgamma(n + 1)
    assert far["log10_p_value"] == pytest.approx((math.log(2) - log_c) / math.log(10), rel=1e-12)
    # D = 0.9 with n_eff = n/2: the two-sided tail is 2 P(D+ >= d), its leading terms about
    # 2 (1 - d)^n_eff, so log10 p is close to log10(2) + n_eff log10(0.1).
    assert near["log10_p_value"] == pytest.approx(math.log10(2) - n / 2, rel=1e-3)
    assert near["log10_p_value"] > far["log10_p_value"]
    feats = res["details"]["features"]
    assert feats["far"]["log10_p_value_method"].startswith("exact: complete separation")
    assert feats["near"]["log10_p_value_method"].startswith("asymptotic")
    assert any("below the double range" in note for note in res["details"]["notes"])


@pytest.mark.parametrize("method", ["cife", "disr", "cmim", "mrmr", "jmi"])
def test_mi_methods_rank_every_feature_with_scores(pair: tuple[Path, Path], method: str) -> None:
    res = select_features(_params(pair, method=method, bins=8))
    assert res["alpha"] == 0.01 and res["bins"] == 8
    names = [e["feature"] for e in res["ranking"]]
    assert sorted(names) == ["a", "gap", "label", "lane", "x", "y"]  # strings are symbols here
    assert names[0] == "x"
    assert all(e["statistic"] is None and isinstance(e["score"], float) for e in res["ranking"])
    assert res["details"]["features"]["gap"]["discretization"].endswith("null symbol")
    assert res["details"]["features"]["label"]["symbols"] == 2
    sel = res["selected"]
    # The permutation test stops the selection: x (a large shift) passes, y and label (no
    # difference at all) are never selected, and the first pick that fails is the last tested.
    assert sel[0] == "x" and "y" not in sel and "label" not in sel
    tested = [e for e in res["ranking"] if e["p_value"] is not None]
    assert len(tested) == len(sel) + (len(sel) < len(names))
    assert all(e["p_value"] <= 0.01 for e in tested[: len(sel)])
    assert all(e["p_value"] > 0.01 for e in tested[len(sel) :])
    assert res["details"]["features"]["x"]["p_value_method"] == "permutation"
    assert "permutations" in res["details"]["stop_rule"]
    # Same params, same result; the seed is a param.
    assert select_features(_params(pair, method=method, bins=8)) == res


def test_mi_without_permutations_selects_while_the_criterion_is_positive(
    pair: tuple[Path, Path],
) -> None:
    res = select_features(_params(pair, method="cmim", bins=8, permutations=0))
    assert res["alpha"] is None
    # CMIM's criterion is never negative: scikit-feature's rule selects (nearly) everything.
    assert len(res["selected"]) >= 5
    assert all(e["p_value"] is None for e in res["ranking"])
    assert "<= 0" in res["details"]["stop_rule"]


def test_raw_values_of_a_continuous_feature_are_not_selected(pair: tuple[Path, Path]) -> None:
    # One symbol per distinct value: every row its own symbol, I(x; y) = H(y) whatever the
    # labels; the permutation test sees that the criterion is what chance gives.
    res = select_features(_params(pair, method="jmi", bins="raw", features=("x", "y")))
    assert res["selected"] == []
    assert res["ranking"][0]["p_value"] == 1.0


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


def test_too_few_permutations_for_alpha(pair: tuple[Path, Path]) -> None:
    with pytest.raises(IclpipeError) as err:
        _params(pair, method="cmim", permutations=50)
    assert "1/51" in err.value.what and "at least 99" in err.value.fix
    _params(pair, method="cmim", permutations=19, alpha=0.05)  # 1/20 <= 0.05
    _params(pair, permutations=5)  # ks2st has no permutation test


# ---- NaN, inf and nulls


def _with_bad_values(make_store: MakeStore) -> tuple[Path, Path]:
    rng = np.random.default_rng(4)
    feats = [feature("x"), feature("y"), feature("gap", nullable=True)]

    def cols(shift: float) -> dict[str, object]:
        gap = rng.normal(shift, 1, N)
        return {
            "x": rng.normal(shift, 1, N),
            "y": rng.normal(0, 1, N),
            "gap": pl.Series(np.where(np.arange(N) % 10 == 0, np.nan, gap)).fill_nan(None),
        }

    e = with_values(make_store("e", cols(0.0), feats), "x", {3: np.nan, 7: np.inf, 9: -np.inf})
    with_values(e, "y", {7: np.nan, 11: np.nan})
    n = make_store("n", cols(1.0), feats)
    return e, n


@pytest.mark.parametrize("method", ["ks2st", "cmim"])
def test_nan_and_inf_are_an_error_naming_the_feature(make_store: MakeStore, method: str) -> None:
    e, n = _with_bad_values(make_store)
    with pytest.raises(IclpipeError) as err:
        select_features(FeatureSelectionParams(expert=str(e), nominal=str(n), method=method))
    what = err.value.what
    assert f"expert store {e}" in what and f"({N:,} rows)" in what
    assert "'x' in 3 rows" in what and "'y' in 2 rows" in what and "gap" not in what
    assert "--drop-nonfinite" in err.value.fix and "null" in err.value.fix


def test_drop_nonfinite_drops_those_rows_and_counts_them(make_store: MakeStore) -> None:
    e, n = _with_bad_values(make_store)
    res = select_features(
        FeatureSelectionParams(expert=str(e), nominal=str(n), drop_nonfinite=True)
    )
    # Rows 3, 7, 9 (x) and 7, 11 (y): four rows; the nulls of gap are absent values, kept.
    assert res["n_expert"] == N - 4 and res["n_nominal"] == N
    dropped = res["details"]["dropped_nonfinite"]
    assert dropped["expert"] == {"rows": 4, "features": {"x": 3, "y": 2}}
    assert dropped["nominal"] == {"rows": 0, "features": {}}
    assert any("dropped 4 expert row(s)" in note for note in res["details"]["notes"])
    ex = pl.read_parquet(e / "steps")
    keep = np.ones(N, dtype=bool)
    keep[[3, 7, 9, 11]] = False
    no = pl.read_parquet(n / "steps")
    by = {r["feature"]: r for r in res["ranking"]}
    for f in ("x", "gap"):
        x = ex[f].to_numpy()[keep]
        ref = scipy.stats.ks_2samp(x[~np.isnan(x)], no[f].drop_nulls().to_numpy())
        assert by[f]["p_value"] == pytest.approx(ref.pvalue, abs=1e-12)
    assert res["details"]["features"]["gap"]["n_expert"] == int(
        (~np.isnan(ex["gap"].to_numpy()[keep])).sum()
    )
    mi = select_features(
        FeatureSelectionParams(expert=str(e), nominal=str(n), method="mrmr", drop_nonfinite=True)
    )
    assert mi["n_expert"] == N - 4


def test_nulls_are_absent_values_not_bad_ones(pair: tuple[Path, Path]) -> None:
    # gap has nulls in both stores: nothing is dropped, KS drops them per feature.
    res = select_features(_params(pair, drop_nonfinite=True))
    assert res["details"]["dropped_nonfinite"]["expert"]["rows"] == 0
    assert res["n_expert"] == N
    assert res["details"]["features"]["gap"]["n_expert"] < N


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
        assert res["details"]["rounds"] == {"run": 3, "icl_trainings": 2, "stopped": "limit"}
    else:
        # Round 2's best p-value is above alpha: Algorithm 7 stops, round 2 orders the rest.
        assert calls == [("x",)] and rounds == [1, 2, 2]
        assert "p-value > alpha" in res["details"]["stop_rule"]
        assert res["details"]["rounds"] == {
            "run": 2,
            "icl_trainings": 1,
            "stopped": "insignificant",
        }
    details = res["details"]["features"]
    assert details["x"]["cells"] == 1 and details["x"]["p_value_method"] == "exact"
    for f in ranked:
        want = "one group per value" if f == "lane" else "5 equal-width bins"
        assert details[f]["conditioning"] == want
    assert [e["selected"] for e in res["ranking"]] == [True, False, False]
    assert ranked[0] == "x"
    assert len(ranked) == 3
    assert all(e["p_value"] > 0.01 for e in res["ranking"][1:])  # nominal now matches the expert
    assert res["selected"] == ["x"]


def test_with_icl_rollouts_with_nan_name_the_round(pair: tuple[Path, Path]) -> None:
    expert = pl.read_parquet(pair[0] / "steps")

    def trainer(params: FeatureSelectionParams, selected: tuple[str, ...]) -> pl.DataFrame:
        rows = expert.sample(fraction=1.0, seed=1)
        return rows.with_columns(rows["y"].scatter([0, 5], [np.nan, np.inf]))

    register_icl_trainer(trainer)
    try:
        with pytest.raises(IclpipeError) as err:
            select_features(_params(pair, with_icl=True, env="e", max_features=2))
        assert "nominal rollouts of ICL round 2" in err.value.what
        assert "'y' in 2 rows" in err.value.what
        res = select_features(
            _params(pair, with_icl=True, env="e", max_features=2, drop_nonfinite=True)
        )
    finally:
        register_icl_trainer(None)
    assert res["details"]["dropped_nonfinite"]["rounds"] == {"2": {"rows": 2, "features": {"y": 2}}}


def test_the_schema_refuses_what_the_format_does_not_allow(pair: tuple[Path, Path]) -> None:
    from iclpipe import schemas
    from iclpipe.features.selection import SCHEMA_FILE

    res = json.loads(json.dumps(select_features(_params(pair))))
    assert schemas.errors(SCHEMA_FILE, res) == []
    for broken, where in (
        ({k: v for k, v in res.items() if k != "format_version"}, "(top level)"),
        ({**res, "format_version": 2}, "format_version"),
        ({**res, "ranking": [{**res["ranking"][0], "selected": "yes"}]}, "ranking/0/selected"),
        ({**res, "ranking": [{**res["ranking"][0], "p_value": 1.5}]}, "ranking/0/p_value"),
    ):
        problems = schemas.errors(SCHEMA_FILE, broken)
        assert problems and problems[0].startswith(where), problems
