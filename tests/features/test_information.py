"""MI criteria against brute-force implementations of their formulas, and known answers."""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from iclpipe.features import information
from iclpipe.features.information import (
    METHODS,
    MiTerms,
    SymbolData,
    discretize,
    entropy_rows,
    rank_mi,
    score_candidates,
)

# ---- brute force: entropies from Counters over tuples, criteria straight from their formulas


def H(*cols: Sequence[int]) -> float:
    rows = list(zip(*cols, strict=True))
    n = len(rows)
    return -sum(c / n * math.log(c / n) for c in Counter(rows).values())


def mi(a: Sequence[int], b: Sequence[int]) -> float:
    return H(a) + H(b) - H(a, b)


def cmi(a: Sequence[int], b: Sequence[int], z: Sequence[int]) -> float:
    return H(a, z) + H(b, z) - H(a, b, z) - H(z)


def mi_pair(a: Sequence[int], b: Sequence[int], y: Sequence[int]) -> float:
    """mi(a, b; y)."""
    return H(a, b) + H(y) - H(a, b, y)


def brute_score(method: str, X: list[list[int]], y: list[int], f: int, S: list[int]) -> float:
    rel = mi(X[f], y)
    if not S:
        return rel
    if method == "mrmr":
        return rel - sum(mi(X[f], X[j]) for j in S) / len(S)
    if method == "cife":
        return rel - sum(mi(X[f], X[j]) - cmi(X[f], X[j], y) for j in S)
    if method == "jmi":
        return rel - sum(mi(X[f], X[j]) - cmi(X[f], X[j], y) for j in S) / len(S)
    if method == "cmim":
        return min(cmi(X[f], y, X[j]) for j in S)
    if method == "disr":
        total = 0.0
        for j in S:
            h = H(X[f], X[j], y)
            total += mi_pair(X[f], X[j], y) / h if h > 0 else 0.0
        return total
    raise AssertionError(method)


def brute_rank(method: str, X: list[list[int]], y: list[int]) -> tuple[list[int], list[float]]:
    order: list[int] = []
    scores: list[float] = []
    while len(order) < len(X):
        cands = [f for f in range(len(X)) if f not in order]
        vals = [brute_score(method, X, y, f, order) for f in cands]
        best = max(vals)
        # Near-ties (float noise) may go either way; the test below allows them.
        k = vals.index(best)
        order.append(cands[k])
        scores.append(best)
    return order, scores


def _data(X: np.ndarray, y: np.ndarray) -> SymbolData:
    return SymbolData.from_columns(list(X), y)


@settings(max_examples=25, deadline=None)
@given(
    st.integers(0, 2**32 - 1),
    st.integers(2, 6),
    st.integers(20, 120),
    st.sampled_from(METHODS),
)
def test_every_criterion_matches_its_formula(
    seed: int, n_features: int, n: int, method: str
) -> None:
    rng = np.random.default_rng(seed)
    cards = rng.integers(1, 5, n_features)
    X = np.stack([rng.integers(0, c, n) for c in cards])
    y = rng.integers(0, 2, n)
    X[0] = (X[0] + y) % max(cards[0], 1)  # some relevance
    ours = rank_mi(_data(X, y), method)
    Xl, yl = X.tolist(), y.tolist()
    # Check each pick against the brute-force criterion given our own previous picks (so a
    # float near-tie cannot send the two greedy paths apart).
    for t, (pick, score) in enumerate(zip(ours.order, ours.scores, strict=True)):
        S = ours.order[:t]
        cands = [f for f in range(n_features) if f not in S]
        brute = {f: brute_score(method, Xl, yl, f, S) for f in cands}
        assert score == pytest.approx(brute[pick], abs=1e-9)
        assert brute[pick] >= max(brute.values()) - 1e-9
    # And the from-scratch scorer agrees with the brute force everywhere.
    terms = MiTerms(_data(X, y))
    S = ours.order[: min(2, n_features - 1)]
    sc = score_candidates(terms, method, S)
    for f in range(n_features):
        if f in S:
            assert np.isnan(sc[f])
        else:
            assert sc[f] == pytest.approx(brute_score(method, Xl, yl, f, S), abs=1e-9)


def test_brute_force_greedy_gives_the_same_order_on_clear_data() -> None:
    rng = np.random.default_rng(7)
    n = 400
    y = rng.integers(0, 2, n)
    X = np.stack(
        [
            np.where(rng.random(n) < 0.9, y, 1 - y),
            np.where(rng.random(n) < 0.7, y, 1 - y) * 2 + rng.integers(0, 2, n),
            rng.integers(0, 3, n),
            (y + rng.integers(0, 3, n)) % 3,
        ]
    )
    for method in METHODS:
        order, scores = brute_rank(method, X.tolist(), y.tolist())
        ours = rank_mi(_data(X, y), method)
        assert ours.order == order, method
        assert np.allclose(ours.scores, scores, atol=1e-9)


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from(METHODS))
def test_first_pick_is_the_most_relevant_feature(seed: int, method: str) -> None:
    rng = np.random.default_rng(seed)
    n = 200
    y = rng.integers(0, 2, n)
    X = np.stack([(rng.integers(0, 3, n) + y * rng.integers(0, 2, n)) for _ in range(5)])
    data = _data(X, y)
    rel = [mi(X[f].tolist(), y.tolist()) for f in range(5)]
    assert rank_mi(data, method).order[0] == int(np.argmax(rel))
    assert np.allclose(MiTerms(data).relevance, rel, atol=1e-12)


def _xor_data(seed: int = 0, n: int = 6000) -> tuple[np.ndarray, np.ndarray]:
    """x1 weakly relevant on its own, x2 relevant only together with x1 (XOR), x3 a decoy."""
    rng = np.random.default_rng(seed)
    x1 = rng.integers(0, 2, n)
    x2 = rng.integers(0, 2, n)
    y = np.where(rng.random(n) < 0.3, x1, x1 ^ x2)
    x3 = y ^ (rng.random(n) < 0.4)
    noise = rng.integers(0, 2, (3, n))
    return np.vstack([noise[0], x1, noise[1], x2, x3, noise[2]]), y


@pytest.mark.parametrize("method", ["jmi", "cmim"])
def test_xor_pair_found_by_jmi_and_cmim(method: str) -> None:
    X, y = _xor_data()
    assert rank_mi(_data(X, y), method).order[:2] == [1, 3]


def test_xor_pair_missed_by_mrmr() -> None:
    X, y = _xor_data()
    order = rank_mi(_data(X, y), "mrmr").order
    assert order[0] == 1
    assert order[1] == 4  # the decoy: MRMR has no conditional term to see the XOR
    assert order.index(3) > 1


def _duplicate_data() -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(1)
    n = 4000
    y = rng.integers(0, 2, n)
    a = np.where(rng.random(n) < 0.85, y, 1 - y)
    b = np.where(rng.random(n) < 0.7, y, 1 - y)
    return np.vstack([a, a.copy(), b, rng.integers(0, 2, n)]), y


@pytest.mark.parametrize("method", ["mrmr", "cife", "jmi", "cmim"])
def test_duplicated_feature_is_pushed_down(method: str) -> None:
    X, y = _duplicate_data()
    order = rank_mi(_data(X, y), method).order
    assert order[:2] == [0, 2], (method, order)
    assert order.index(1) > order.index(2)


def test_disr_has_no_redundancy_penalty_for_a_copy() -> None:
    # DISR scores a pair by mi(f,f_j;y)/H(f,f_j,y): a copy adds no information but no entropy
    # either, so SR(a,a;y) = mi(a;y)/H(a,y) beats SR(b,a;y) here. A property of the formula.
    X, y = _duplicate_data()
    Xl, yl = X.tolist(), y.tolist()
    assert brute_score("disr", Xl, yl, 1, [0]) > brute_score("disr", Xl, yl, 2, [0])
    assert rank_mi(_data(X, y), "disr").order[:2] == [0, 1]


def test_constant_feature_has_zero_information() -> None:
    rng = np.random.default_rng(2)
    y = rng.integers(0, 2, 500)
    X = np.vstack([np.zeros(500, dtype=np.int64), y])
    terms = MiTerms(_data(X, y))
    assert abs(terms.relevance[0]) < 1e-12
    assert terms.h_f[0] == pytest.approx(0.0, abs=1e-12)
    t = terms.terms(np.array([0]), 1)
    for key in ("i_ff", "i_ff_y", "i_fy_j"):
        assert abs(t[key][0]) < 1e-12, key
    for method in METHODS:
        assert rank_mi(_data(X, y), method).order == [1, 0]


def test_dense_and_sorted_counting_agree(monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(5)
    codes = rng.integers(0, 7, (4, 300))
    cards = np.full(4, 7)
    dense = entropy_rows(codes, cards)
    monkeypatch.setattr(information, "_DENSE_CELLS", 0)
    assert np.allclose(entropy_rows(codes, cards), dense, atol=1e-12)
    assert np.allclose(dense, [H(row) for row in codes.tolist()], atol=1e-12)


def test_discretize_equal_frequency_raw_and_nulls() -> None:
    rng = np.random.default_rng(4)
    v = rng.normal(size=1000)
    d = discretize(v, None, 10)
    assert d.cardinality == 10
    assert np.all(np.abs(np.bincount(d.codes) - 100) <= 1)
    assert np.all(np.diff(d.codes[np.argsort(v)]) >= 0)  # monotone in the value
    few = discretize(np.array([3.0, 1.0, 3.0, 2.0]), None, 10)
    assert few.codes.tolist() == [2, 0, 2, 1] and few.cardinality == 3
    raw = discretize(v, None, "raw")
    assert raw.cardinality == 1000
    null = np.zeros(1000, dtype=bool)
    null[:50] = True
    withnull = discretize(v, null, 4)
    assert withnull.cardinality == 5 and np.all(withnull.codes[:50] == 4)
    assert "null" in withnull.how
    s = discretize(np.array(["b", "a", "b"], dtype=object), None, 10)
    assert s.codes.tolist() == [1, 0, 1]
    ties = discretize(
        np.repeat([0.0, 1.0, 2.0, 5.0], [700, 100, 100, 100]) + 0 * rng.random(1000), None, 3
    )
    assert len(set(ties.codes[:700].tolist())) == 1  # equal values share a bin


def test_unknown_method() -> None:
    X, y = _xor_data(n=50)
    with pytest.raises(ValueError, match="unknown method"):
        rank_mi(_data(X, y), "mifs")
