"""KS2ST against scipy.stats.ks_2samp (default method) on random, tied and constant samples."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import scipy.stats
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from iclpipe.features import ks
from iclpipe.features.conditional import Column, cell_ids
from iclpipe.features.ks import (
    MAX_EXACT_N,
    KsResult,
    ks_2samp,
    ks_2samp_columns,
    ks_2samp_many,
    ks_statistic,
    log10_p_value,
    rejection_threshold,
)

TOL = 1e-12


def _assert_same(x: np.ndarray, y: np.ndarray) -> ks.KsResult:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        ref = scipy.stats.ks_2samp(x, y)
        ours = ks_2samp(x, y)
    assert abs(ours.statistic - float(ref.statistic)) <= TOL, (ours, ref)
    assert abs(ours.p_value - float(ref.pvalue)) <= TOL, (ours, ref)
    assert ours.n_x == len(x) and ours.n_y == len(y)
    return ours


floats = st.floats(-1e6, 1e6, allow_nan=False, width=64)
sizes = st.integers(1, 80)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(floats, min_size=1, max_size=80), st.lists(floats, min_size=1, max_size=80))
def test_random_samples_of_unequal_sizes(x: list[float], y: list[float]) -> None:
    _assert_same(np.array(x), np.array(y))


@settings(max_examples=150, deadline=None)
@given(
    st.lists(st.integers(-3, 3), min_size=1, max_size=120),
    st.lists(st.integers(-3, 3), min_size=1, max_size=120),
    st.sampled_from([1.0, 0.5, -1.0, 1e-300]),
)
def test_ties(x: list[int], y: list[int], scale: float) -> None:
    _assert_same(np.array(x) * scale, np.array(y) * scale)
    _assert_same(np.array(x, dtype=np.int64), np.array(y, dtype=np.int32))


@settings(max_examples=60, deadline=None)
@given(sizes, sizes, st.floats(-10, 10, allow_nan=False), st.floats(-10, 10, allow_nan=False))
def test_constant_columns(n: int, m: int, a: float, b: float) -> None:
    _assert_same(np.full(n, a), np.full(m, a))  # D = 0, p = 1
    _assert_same(np.full(n, a), np.full(m, b))


@settings(max_examples=60, deadline=None)
@given(
    st.lists(
        st.sampled_from([-np.inf, -1e308, -1.5, -5e-324, -0.0, 0.0, 5e-324, 2.0, 1e308, np.inf]),
        min_size=1,
        max_size=40,
    ),
    st.lists(st.sampled_from([-1e308, -0.0, 0.0, 3.0, 1e308, np.inf]), min_size=1, max_size=40),
)
def test_extreme_values_signed_zeros_and_infinities(x: list[float], y: list[float]) -> None:
    _assert_same(np.array(x), np.array(y))


def test_packing_falls_back_when_the_range_spans_nearly_all_floats() -> None:
    x = np.array([-1e308, -5e-324, 5e-324, 1e308])
    assert ks._packed_keys(x, x.copy()) is None
    assert ks._packed_keys(np.array([-2.0, 3.0]), np.array([0.0])) is not None
    _assert_same(x, np.array([0.0, 1.0, -1e308]))


def test_large_integers_stay_exact() -> None:
    rng = np.random.default_rng(3)
    x = rng.integers(-(1 << 62), 1 << 62, 300)
    y = x[:200] + 1  # neighbours that float64 could not tell apart
    _assert_same(x, y)
    _assert_same(np.array([True, False, True]), np.array([0, 1, 1, 1]))


@pytest.mark.parametrize(
    ("n", "m", "shift", "decimals"),
    [
        (MAX_EXACT_N, MAX_EXACT_N - 1, 0.02, None),  # exact, unequal sizes
        (MAX_EXACT_N, MAX_EXACT_N, 0.05, None),  # exact, equal sizes
        (MAX_EXACT_N + 1, 300, 0.1, None),  # asymptotic
        (30_000, 20_000, 0.0, 1),  # asymptotic with heavy ties
        (15_000, 15_000, 0.3, 2),
    ],
)
def test_exact_and_asymptotic_branches(n: int, m: int, shift: float, decimals: int | None) -> None:
    rng = np.random.default_rng(n + m)
    x, y = rng.normal(size=n), rng.normal(shift, size=m)
    if decimals is not None:
        x, y = np.round(x, decimals), np.round(y, decimals)
    res = _assert_same(x, y)
    assert res.exact == (max(n, m) <= MAX_EXACT_N)


def test_many_and_columns_match_one_at_a_time() -> None:
    rng = np.random.default_rng(0)
    x = rng.normal(size=(500, 6))
    y = rng.normal(0.1, size=(300, 6))
    y[:, 2] = x[0, 2]  # a constant column
    x[:, 3] = np.round(x[:, 3])
    y[:, 3] = np.round(y[:, 3])
    one = [ks_2samp(x[:, k], y[:, k]) for k in range(6)]
    assert ks_2samp_columns(x, y) == one
    assert ks_2samp_columns(x, y, workers=3) == one
    ragged = ks_2samp_many([x[:10, 0], x[:, 1]], [y[:, 0], y[:7, 1]], workers=2)
    assert ragged == [ks_2samp(x[:10, 0], y[:, 0]), ks_2samp(x[:, 1], y[:7, 1])]
    assert ks_statistic(x[:, 0], y[:, 0]) == pytest.approx(one[0].statistic, abs=1e-15)


def test_bad_input() -> None:
    with pytest.raises(ValueError, match="empty"):
        ks_2samp(np.zeros(0), np.ones(3))
    with pytest.raises(ValueError, match="NaN"):
        ks_2samp(np.array([1.0, np.nan]), np.ones(3))
    with pytest.raises(TypeError, match="numbers"):
        ks_2samp(np.array(["a", "b"]), np.ones(3))
    with pytest.raises(ValueError, match="samples"):
        ks_2samp_many([np.ones(2)], [])


def test_rejection_threshold_is_the_standard_one() -> None:
    # c(0.05) = 1.358, c(0.01) = 1.628 for n = m -> sqrt(2/n) scaling.
    assert rejection_threshold(0.05, 100, 100) == pytest.approx(1.3581 * np.sqrt(2 / 100), rel=1e-4)
    assert rejection_threshold(0.01, 50, 200) == pytest.approx(
        1.6276 * np.sqrt(250 / 10_000), rel=1e-4
    )


def test_slow_paths_agree(monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(9)
    cases = [
        (rng.normal(size=3000), rng.normal(0.05, size=2000)),
        (np.round(rng.normal(size=12_000), 1), np.round(rng.normal(0.02, size=11_000), 1)),
        (rng.integers(0, 4, 500).astype(float), rng.integers(0, 4, 500).astype(float)),
    ]
    # Float candidates everywhere (as for n_x * n_y > 2**40), and the argsort path.
    monkeypatch.setattr(ks, "_EXACT_ORDER_LIMIT", 0)
    for x, y in cases:
        _assert_same(x, y)
    monkeypatch.setattr(ks, "_packed_keys", lambda x, y: None)
    for x, y in cases:
        _assert_same(x, y)


@settings(max_examples=150, deadline=None)
@given(
    st.lists(st.one_of(floats, st.integers(-3, 3).map(float)), min_size=1, max_size=90),
    st.lists(st.one_of(floats, st.integers(-3, 3).map(float)), min_size=1, max_size=90),
    st.sampled_from([1, 2, 5]),
)
def test_bucket_pruning_on_small_samples(x: list[float], y: list[float], per_bucket: int) -> None:
    # Force the pruned paths (normally from 20k rows) onto small samples with few buckets.
    a, b = np.array(x), np.array(y)
    with pytest.MonkeyPatch.context() as mp, warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        mp.setattr(ks, "_BUCKET_MIN_N", 1)
        mp.setattr(ks, "_ROWS_PER_BUCKET", per_bucket)
        mp.setattr(ks, "_MAX_CANDIDATE_SHARE", 1)
        walk = ks._walk_of(a, b)
        assert walk.statistic == scipy.stats.ks_2samp(a, b, method="asymp").statistic
        _assert_same(a, b)


def test_pruning_on_large_samples_and_its_fallback() -> None:
    rng = np.random.default_rng(11)
    z = rng.normal(size=40_000)
    w = rng.normal(0.2, 1, 30_000)
    vb = ks._value_buckets(z, w)
    assert vb is not None and ks._candidates(*vb) is not None  # pruned
    _assert_same(z, w)
    x, y = rng.lognormal(0, 1.5, 60_000), rng.lognormal(0.03, 1.5, 50_000)
    x[:10] = 1e6  # outliers squeeze the equal-width buckets
    vb = ks._value_buckets(x, y)
    assert vb is not None and ks._candidates(*vb) is None  # falls back to the full sort
    _assert_same(x, y)


# ---- integers beyond int64


def _ranks(*samples: list[int]) -> list[np.ndarray]:
    """Each value's rank among all distinct values (Python ints: exact at any size)."""
    order = {v: k for k, v in enumerate(sorted({v for s in samples for v in s}))}
    return [np.array([order[v] for v in s], dtype=np.int64) for s in samples]


@settings(max_examples=80, deadline=None)
@given(
    st.lists(st.integers(0, 2**64 - 1), max_size=60),
    st.integers(2**63, 2**64 - 1),
    st.lists(st.integers(-(2**63), 2**63 - 1), min_size=1, max_size=60),
    st.booleans(),
)
def test_uint64_beyond_int64_does_not_wrap(
    x: list[int], big: int, y: list[int], both_unsigned: bool
) -> None:
    x = [*x, big]  # at least one value a cast to int64 would wrap
    if both_unsigned:
        y = [abs(v) for v in y]
    a = np.array(x, dtype=np.uint64)
    b = np.array(y, dtype=np.uint64 if both_unsigned else np.int64)
    # KS depends on the order only: the same samples as ranks, which scipy handles exactly.
    rx, ry = _ranks(x, y)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        ref = scipy.stats.ks_2samp(rx, ry)
        ours = ks_2samp(a, b)
    assert abs(ours.statistic - float(ref.statistic)) <= TOL
    assert abs(ours.p_value - float(ref.pvalue)) <= TOL


def test_uint64_hand_case_and_discrete_cells() -> None:
    x = np.array([2**63 + 5, 2**64 - 1, 3], dtype=np.uint64)
    y = np.array([1, 2, 2**63], dtype=np.uint64)
    # Order 1 2 3 2^63 2^63+5 2^64-1 with labels y y x y x x: D = 2/3 (cast to int64, the
    # values >= 2^63 would wrap below 1 and give 1/3).
    assert ks_2samp(x, y).statistic == pytest.approx(2 / 3)
    assert ks_2samp(x, -np.array([5, 7], dtype=np.int64)).statistic == 1.0
    # Discrete cells of int64 expert and uint64 nominal values: no value merged with another.
    e = {"d": Column(np.array([-1, 5, 5], dtype=np.int64))}
    n = {"d": Column(np.array([2**63 + 1, 2**63 + 2, 5], dtype=np.uint64))}
    ids_e, ids_n, k = cell_ids(e, n, ["d"], {"d": True})
    assert (ids_e.tolist(), ids_n.tolist(), k) == ([0, 1, 1], [2, 3, 1], 4)


# ---- log10 of p-values below the double range


@settings(max_examples=40, deadline=None)
@given(st.integers(700, 3000), st.floats(8.0, 600.0))
def test_log10_p_value_of_equal_sizes_is_scipys_exact_series(n: int, z: float) -> None:
    h = max(1, round(math.sqrt(z / n) * n))  # p about 2 exp(-z)
    ref = scipy.stats.ks_2samp(np.r_[np.zeros(h), np.ones(n - h)], np.ones(n))
    assume(1e-290 < ref.pvalue < 1e-3)
    # Forced through the log path (a p-value of 0 with the same statistic and sizes).
    ours = log10_p_value(KsResult(h / n, 0.0, n, n, True))
    assert ours.underflow and ours.method is not None and "equal-size" in ours.method
    assert ours.log10_p_value == pytest.approx(math.log10(ref.pvalue), rel=1e-9)


@settings(max_examples=40, deadline=None)
@given(st.integers(10_001, 40_000), st.integers(200, 30_000), st.floats(12.0, 300.0))
def test_log10_p_value_asymptotic_is_log10_of_smirnovs_tail(n: int, m: int, z: float) -> None:
    n_eff = round(n * m / (n + m))
    d = math.sqrt(z / n_eff)
    ref = float(scipy.stats.kstwo.sf(d, n_eff))
    assume(ref > 1e-300)
    ours = log10_p_value(KsResult(d, 0.0, n, m, False))
    assert ours.method is not None and ours.method.startswith("asymptotic")
    assert ours.log10_p_value == pytest.approx(math.log10(ref), rel=1e-9)
    # Where the p-value is representable it is simply its log10.
    p = ks.kstwo_sf(d, n_eff)
    assert log10_p_value(KsResult(d, float(p), n, m, False)).log10_p_value == pytest.approx(
        math.log10(float(p)), rel=1e-12
    )


def test_log10_p_value_of_complete_separation() -> None:
    # All x below all y: exact p = 2 / C(n + m, n), here still a double for scipy to compare.
    x, y = np.arange(30.0), np.arange(45.0) + 100
    ref = scipy.stats.ks_2samp(x, y)
    assert ref.statistic == 1.0
    ours = log10_p_value(KsResult(1.0, 0.0, 30, 45, True))
    assert ours.log10_p_value == pytest.approx(math.log10(ref.pvalue), rel=1e-12)
    assert ours.log10_p_value == pytest.approx(math.log10(2 / math.comb(75, 30)), rel=1e-12)
    # The same at a size whose p-value no double holds.
    big = ks_2samp(np.arange(20_000.0), np.arange(30_000.0) + 1e6)
    assert big.p_value == 0.0
    log = log10_p_value(big)
    assert log.underflow
    want = (
        math.log(2) - math.lgamma(50_001) + math.lgamma(20_001) + math.lgamma(30_001)
    ) / math.log(10)
    assert log.log10_p_value == pytest.approx(want, rel=1e-12)
    assert log10_p_value(KsResult(0.1, 0.5, 10, 10, True)) == ks.LogP(math.log10(0.5), False, None)
