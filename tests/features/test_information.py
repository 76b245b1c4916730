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
    PermutationTest,
    PickTest,
    SymbolData,
    discretize,
    entropy_rows,
    min_permutations,
    permutation_test,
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


# ---- the permutation test that stops the selection


def _planted(seed: int, n: int = 1500, noise: int = 8) -> tuple[list[str], SymbolData]:
    """Expert (y = 0) and nominal (y = 1) rows: a and b are shifted by the label, a_copy is an
    exact copy of a (2a + 1), b_noisy a redundant, noisier copy of b, the rest pure noise."""
    rng = np.random.default_rng(seed)
    y = np.repeat(np.array([0, 1], dtype=np.int64), n)
    a = rng.normal(0.8 * y, 1.0)
    b = rng.normal(-0.6 * y, 1.0)
    cols = {"a": a, "b": b, "a_copy": 2 * a + 1, "b_noisy": b + rng.normal(0, 0.5, 2 * n)}
    cols |= {f"noise{k}": rng.normal(size=2 * n) for k in range(noise)}
    ds = [discretize(v, None, 8) for v in cols.values()]
    codes = np.vstack([d.codes for d in ds])
    return list(cols), SymbolData(codes, np.array([d.cardinality for d in ds]), y)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("seed", [0, 1])
def test_planted_signal_is_selected_and_the_selection_stops_before_noise(
    method: str, seed: int
) -> None:
    names, data = _planted(seed)
    ranking = rank_mi(data, method, test=PermutationTest(99, 0.01, seed))
    selected = [names[k] for k in ranking.order[: ranking.n_selected]]
    assert set(selected) >= {"a", "b"}
    assert not any(f.startswith("noise") for f in selected)
    if method in ("mrmr", "cife", "cmim"):
        # Their redundancy terms leave nothing to a copy of a selected feature.
        assert sorted(selected) == ["a", "b"]
    else:
        # JMI and DISR reward a copy for its information with the other selected feature:
        # copies are selected, noise is not.
        assert set(selected) <= {"a", "b", "a_copy", "b_noisy"}
    # One test per selected pick, then the failed one; all passed ones beat all 99.
    assert len(ranking.tests) == ranking.n_selected + 1
    assert all(t.selected and t.p_value == 0.01 for t in ranking.tests[:-1])
    assert not ranking.tests[-1].selected and ranking.tests[-1].p_value > 0.01
    # The order is the criterion's whatever the test.
    assert ranking.order == rank_mi(data, method).order


def test_no_signal_nothing_selected_though_the_best_noise_feature_is_picked() -> None:
    # The pick is the best of 30 noise features: tested against its own permutations it would
    # pass about 26% of the time at alpha = 0.01; against the best permuted candidate, 1%.
    passed = 0
    for seed in range(10):
        rng = np.random.default_rng(100 + seed)
        y = np.repeat(np.array([0, 1], dtype=np.int64), 400)
        X = rng.integers(0, 6, (30, y.size))
        ranking = rank_mi(_data(X, y), "cmim", test=PermutationTest(99, 0.01, seed))
        passed += ranking.n_selected
        first = ranking.tests[0]
        if first.permutations < 99:  # stopped early: Besag and Clifford's g / runs
            assert first.p_value == max(first.exceeded / first.permutations, 0.02)
        else:
            assert first.p_value == (1 + first.exceeded) / 100
    assert passed <= 1


def test_permutation_p_values_by_hand() -> None:
    # y itself as a feature: no permutation of 20 rows (10 of each label) but the identity and
    # the swap reaches I = H(y), so all 99 fall below: p = 1/100.
    y = np.repeat(np.array([0, 1], dtype=np.int64), 10)
    const = np.zeros(20, dtype=np.int64)
    data = _data(np.vstack([y, const]), y)
    terms = MiTerms(data)
    test = PermutationTest(99, 0.01, 3)
    assert permutation_test(terms, "jmi", [], test, 0) == PickTest(0.01, 99, 0, True)
    # A constant feature given y: every permutation ties its criterion 0, and one tie is
    # already more than alpha allows: it stops after one permutation, p = 1/1.
    assert permutation_test(terms, "cmim", [0], test, 1) == PickTest(1.0, 1, 1, False)
    # alpha 0.05 with 99 permutations allows 4 ties: the fifth stops it, p = 5/5.
    loose = PermutationTest(99, 0.05, 3)
    assert loose.allowed() == 4
    assert permutation_test(terms, "cmim", [0], loose, 1) == PickTest(1.0, 5, 5, False)
    ranking = rank_mi(data, "cmim", test=test)
    assert ranking.order == [0, 1] and ranking.n_selected == 1


def test_permutation_test_is_seeded_and_checked() -> None:
    _, data = _planted(5, n=300, noise=4)
    one = rank_mi(data, "jmi", test=PermutationTest(99, 0.05, 7))
    assert rank_mi(data, "jmi", test=PermutationTest(99, 0.05, 7)) == one
    capped = rank_mi(data, "jmi", test=PermutationTest(99, 0.05, 7), select_at_most=1)
    assert capped.n_selected == 1 and len(capped.tests) == 1 and capped.order == one.order
    assert min_permutations(0.01) == 99 and min_permutations(0.05) == 19
    assert min_permutations(0.5) == 1
    with pytest.raises(ValueError, match="at least 99"):
        PermutationTest(98, 0.01)
    PermutationTest(19, 0.05)
    # Without a test: scikit-feature's rule, criterion > 0; CMIM's is never negative.
    plain = rank_mi(data, "cmim")
    assert plain.tests == [] and plain.n_selected == sum(s > 0 for s in plain.scores)


@pytest.mark.parametrize("method", METHODS)
def test_permuted_scores_dense_and_sorted_paths_agree(
    method: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    _, data = _planted(2, n=200, noise=3)
    terms = MiTerms(data)
    selected = [0, 1]
    cand = np.arange(2, data.n_features)
    perm = np.random.default_rng(0).permutation(data.y.size)
    fast = information._permuted_scores(terms, method, cand, data.codes[cand], selected, perm)
    # The identity order gives the criterion itself.
    same = information._permuted_scores(
        terms, method, cand, data.codes[cand], selected, np.arange(data.y.size)
    )
    assert np.allclose(same, score_candidates(terms, method, selected)[cand], atol=1e-12)
    monkeypatch.setattr(information, "_DENSE_CELLS", 0)
    slow = information._permuted_scores(terms, method, cand, data.codes[cand], selected, perm)
    assert np.allclose(fast, slow, atol=1e-12)
    # Permuting the label and the selected features together is permuting the candidates.
    inverse = np.argsort(perm)
    moved = SymbolData(data.codes.copy(), data.cards, data.y)
    moved.codes[2:] = data.codes[2:][:, inverse]
    by_candidates = score_candidates(MiTerms(moved), method, selected)[cand]
    assert np.allclose(fast, by_candidates, atol=1e-12)


def test_discretize_uint64_beyond_int64_keeps_every_value_apart() -> None:
    v = np.array([2**64 - 1, 2**63, 1, 2**63 + 1, 2**63], dtype=np.uint64)
    raw = discretize(v, None, "raw")
    assert raw.codes.tolist() == [3, 1, 0, 2, 1] and raw.cardinality == 4
    binned = discretize(v, None, 2)
    assert binned.codes.tolist() == [1, 1, 0, 1, 1]  # edge at the pooled median 2^63
