"""Two-sided two-sample Kolmogorov-Smirnov test (KS2ST) for many features at once.

Every result equals `scipy.stats.ks_2samp(x, y)` with its defaults (two-sided, method 'auto'):

- statistic: D = max over the pooled sample points of |F_x - F_y|, where both ECDFs are
  evaluated right-continuously (counts of values <= the point) and the difference is the same
  float expression scipy uses, `c_x / n_x - c_y / n_y`. In exact mode scipy replaces D by
  h / lcm(n_x, n_y) with h = round(D * lcm), and so do we.
- p-value: exact (lattice-path count) when max(n_x, n_y) <= 10,000, else Smirnov's asymptotic
  distribution `kstwo.sf(D, round(n_x n_y / (n_x + n_y)))`, here `kolmogorov.kstwo_sf` (the
  same formulas, vectorized over all pairs; scipy spends up to 0.4 s per value on it). scipy falls back to the asymptotic
  value, with a RuntimeWarning, when the exact count overflows; we inherit that fallback because
  the exact value is computed by scipy itself, on a two-valued sample with the same sizes and
  the same statistic (the p-value depends on nothing else), once per distinct (n_x, n_y, h).

The statistic is where a per-feature loop of `ks_2samp` spends its time when the p-values are
cheap (two binary searches of the pooled sample into each sorted sample). Here the ECDF
difference is tracked as the exact integer e = c_x n_y - c_y n_x over the pooled order:

- large float samples are first put into equal-width value buckets; bucket counts give e
  exactly at bucket ends and bound it inside each bucket, so only the rows of the few buckets
  that can hold an extreme are sorted (this fails on skewed or coarse data, and is skipped);
- otherwise each column is sorted once: the values are mapped to order-preserving 63-bit
  integer keys shifted left to carry the sample label in the lowest bit, so one integer sort
  gives both the pooled order and the labels; a cumulative sum of the labels gives the counts.

Floats are compared only among the points where e is extreme, so the statistic is the same
float scipy computes.
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import stats

from iclpipe.features.kolmogorov import TINY, kstwo_log10_sf, kstwo_sf

MAX_EXACT_N = 10_000
"""scipy's 'auto' method computes the exact p-value when max(n_x, n_y) <= this."""

_ONE = np.uint64(1)
_MAG = np.uint64((1 << 63) - 1)
_SHIFT_I63 = np.int64(63)
# Above this n_x * n_y, distinct ECDF differences may round to floats in another order.
_EXACT_ORDER_LIMIT = 1 << 40
# Bucketed statistic: used from this many pooled rows, about this many rows per bucket, and
# given up (full sort) when more than 1/_MAX_CANDIDATE_SHARE of the rows would need sorting.
_BUCKET_MIN_N = 20_000
_ROWS_PER_BUCKET = 8
_MAX_BUCKETS = 1 << 16
_MAX_CANDIDATE_SHARE = 8
_TWO63 = 1 << 63
_MOD64 = 1 << 64
_FLOAT_EXACT_INT = 1 << 53
_INT64_MAX = (1 << 63) - 1


@dataclass(frozen=True)
class KsResult:
    """KS2ST of one feature: expert sample x against nominal sample y."""

    statistic: float
    p_value: float
    n_x: int
    n_y: int
    exact: bool
    """True when the p-value is the exact one, False for the asymptotic one."""


@dataclass(frozen=True)
class _Walk:
    """The ECDF difference walk of one column: D and the counts where it is reached."""

    statistic: float
    c_x: int
    c_y: int


def _checked(a: NDArray[Any], name: str) -> NDArray[Any]:
    arr = np.asarray(a)
    if arr.ndim != 1:
        raise ValueError(f"{name} must be one-dimensional, got shape {arr.shape}")
    if arr.size == 0:
        raise ValueError(f"{name} is empty: the KS test needs at least one value per sample")
    if arr.dtype.kind not in "fbiu":
        raise TypeError(f"{name} has dtype {arr.dtype}; the KS test needs numbers or booleans")
    if arr.dtype.kind == "f" and np.isnan(arr).any():
        raise ValueError(f"{name} contains NaN: drop or encode missing values first")
    return arr


def order_codes(a: NDArray[Any], b: NDArray[Any]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Integer samples as int64 codes with the same order and ties, whatever their range.

    For integers beyond int64 (uint64 from 2**63), which a cast would wrap to negative values:
    the dense rank of each value among the pooled distinct values (negative ones first, as
    int64, then the others as uint64), so nothing is rounded or wrapped.
    """
    parts = [a, b]
    negs = [
        v[v < 0].astype(np.int64) if v.dtype.kind == "i" else v[:0].astype(np.int64) for v in parts
    ]
    uniq_neg = np.unique(np.concatenate(negs))
    pos = [(v[v >= 0] if v.dtype.kind == "i" else v).astype(np.uint64) for v in parts]
    uniq_pos = np.unique(np.concatenate(pos))
    out = []
    for v in parts:
        codes = np.empty(v.size, dtype=np.int64)
        neg = v < 0 if v.dtype.kind == "i" else np.zeros(v.size, dtype=bool)
        codes[neg] = np.searchsorted(uniq_neg, v[neg].astype(np.int64))
        codes[~neg] = uniq_neg.size + np.searchsorted(uniq_pos, v[~neg].astype(np.uint64))
        out.append(codes)
    return out[0], out[1]


def _sortable(x: NDArray[Any], y: NDArray[Any], name: str) -> tuple[NDArray[Any], NDArray[Any]]:
    """Both samples as float64 when that is exact (floats, bools, ints below 2**53), else int64
    (integers beyond int64 as order-preserving codes: `order_codes`)."""
    a, b = _checked(x, f"x{name}"), _checked(y, f"y{name}")
    kinds = {a.dtype.kind, b.dtype.kind}
    if kinds <= {"i", "u", "b"} and kinds != {"b"}:
        lo = min(int(a.min()), int(b.min()))
        hi = max(int(a.max()), int(b.max()))
        if hi > _INT64_MAX:
            return order_codes(a, b)
        if hi >= _FLOAT_EXACT_INT or lo <= -_FLOAT_EXACT_INT:
            return a.astype(np.int64), b.astype(np.int64)
    # Mixed float/int samples compare as float64 in scipy too.
    return a.astype(np.float64, copy=False), b.astype(np.float64, copy=False)


def _packed_keys(x: NDArray[np.float64], y: NDArray[np.float64]) -> NDArray[np.uint64] | None:
    """Keys whose unsigned order is the pooled value order, sample label in the lowest bit.

    Non-negative floats are ordered by their bit patterns u, negative ones in reverse. We map
    negatives to `c - u` and non-negatives to `u + offset`, which also closes the gap between
    the smallest negative and the smallest non-negative magnitude, so the keys fit in 63 bits
    unless the column spans nearly the whole float range on both sides of zero (then None, and
    the caller sorts with an argsort instead).
    """
    n_x = x.size
    v = np.concatenate((x, y))
    v += 0.0  # -0.0 -> +0.0: equal values must get equal keys
    u = v.view(np.uint64)
    i = v.view(np.int64)
    i_min, i_max = int(i.min()), int(i.max())
    if i_min >= 0:
        keys = u - np.uint64(int(u.min()))
    else:
        # Negative floats: u = 2**63 + mag and i = mag - 2**63; they map to n_hi - mag.
        n_hi, n_lo = int(u.max()) - _TWO63, i_min + _TWO63
        offset = 0
        if i_max >= 0:
            p_lo, p_hi = int(u.min()), i_max
            base = n_hi - n_lo + 1
            if base + (p_hi - p_lo) >= _TWO63:
                return None
            offset = (base - p_lo) % _MOD64
        neg_c = (n_hi + _TWO63) % _MOD64  # n_hi - mag == neg_c - u
        all_ones = (i >> _SHIFT_I63).view(np.uint64)  # 2**64 - 1 for negatives, 0 otherwise
        keys = u ^ all_ones  # ~u for negatives; ~u + neg_c + 1 == neg_c - u (mod 2**64)
        all_ones &= np.uint64((neg_c + 1 - offset) % _MOD64)
        keys += all_ones
        keys += np.uint64(offset)
    keys <<= _ONE
    keys[n_x:] |= _ONE
    return keys


def _float_diff(
    c_x: NDArray[np.int64], c_y: NDArray[np.int64], n_x: int, n_y: int
) -> NDArray[np.float64]:
    return np.asarray(c_x / n_x - c_y / n_y)  # scipy's cdf1 - cdf2, the same float operations


def _extremes(c_x: NDArray[np.int64], c_y: NDArray[np.int64], n_x: int, n_y: int) -> _Walk:
    """D from the ECDF counts at every point where it can be reached (the group ends)."""
    if n_x * n_y <= _EXACT_ORDER_LIMIT:
        # e = (F_x - F_y) n_x n_y is exact in int64, and distinct e differ by far more than the
        # float error, so the float extremes lie where e is extreme; only ties in e (other
        # counts, same e) need the floats compared.
        e = c_x * n_y - c_y * n_x
        top, bottom = np.flatnonzero(e == e.max()), np.flatnonzero(e == e.min())
    else:
        top = bottom = np.arange(c_x.size)
    f_top = _float_diff(c_x[top], c_y[top], n_x, n_y)
    f_bot = _float_diff(c_x[bottom], c_y[bottom], n_x, n_y)
    k_hi, k_lo = int(f_top.argmax()), int(f_bot.argmin())
    max_s = float(f_top[k_hi])
    min_s = float(np.clip(-f_bot[k_lo], 0.0, 1.0))
    at = int(bottom[k_lo]) if min_s > max_s else int(top[k_hi])
    return _Walk(min_s if min_s > max_s else max_s, int(c_x[at]), int(c_y[at]))


@dataclass(frozen=True)
class _Buckets:
    """Rows of the buckets that may hold an extreme of the walk, and counts before each bucket."""

    take_x: NDArray[np.bool_]
    take_y: NDArray[np.bool_]
    cum_x: NDArray[np.int64]
    cum_y: NDArray[np.int64]


def _candidates(b_x: NDArray[np.int64], b_y: NDArray[np.int64], n_buckets: int) -> _Buckets | None:
    """Bucket pruning: bucket order must be value order (equal values share a bucket).

    Counts give the walk exactly at bucket ends; inside bucket b it stays between
    C_x(b) n_y - C_y(b+1) n_x and C_x(b+1) n_y - C_y(b) n_x. A bucket whose upper bound is below
    the largest bucket-end value and whose lower bound is above the smallest cannot hold an
    extreme, nor a tie with one. None when more than 1/_MAX_CANDIDATE_SHARE of the rows remain.
    """
    n_x, n_y = b_x.size, b_y.size
    cum_x = np.zeros(n_buckets + 1, dtype=np.int64)
    cum_y = np.zeros(n_buckets + 1, dtype=np.int64)
    np.cumsum(np.bincount(b_x, minlength=n_buckets), out=cum_x[1:])
    np.cumsum(np.bincount(b_y, minlength=n_buckets), out=cum_y[1:])
    nonempty = (cum_x[1:] + cum_y[1:]) > (cum_x[:-1] + cum_y[:-1])
    end = cum_x[1:] * n_y - cum_y[1:] * n_x
    upper = cum_x[1:] * n_y - cum_y[:-1] * n_x
    lower = cum_x[:-1] * n_y - cum_y[1:] * n_x
    cand = nonempty & ((upper >= end[nonempty].max()) | (lower <= end[nonempty].min()))
    rows = np.diff(cum_x) + np.diff(cum_y)
    if int(rows[cand].sum()) * _MAX_CANDIDATE_SHARE > n_x + n_y:
        return None
    return _Buckets(cand[b_x], cand[b_y], cum_x, cum_y)


def _walk_sorted(
    labels: NDArray[np.int64],
    group_end: NDArray[np.bool_],
    n_x: int,
    n_y: int,
    buckets: NDArray[np.int64] | None = None,
    kept: _Buckets | None = None,
) -> _Walk:
    """D from the labels (1 = y) of rows in value order and the mask of each tie group's last
    row. With `buckets`, the rows are those of some buckets only (`kept` has the counts)."""
    run_y = np.cumsum(labels)
    if buckets is None or kept is None:
        c_y = run_y
        c_x = np.arange(1, labels.size + 1, dtype=np.int64) - c_y
    else:
        start = np.ones(labels.size, dtype=bool)
        np.not_equal(buckets[1:], buckets[:-1], out=start[1:])
        first = np.flatnonzero(start)[np.cumsum(start) - 1]
        in_y = run_y - (run_y[first] - labels[first])
        c_y = kept.cum_y[buckets] + in_y
        c_x = kept.cum_x[buckets] + (np.arange(labels.size) - first + 1) - in_y
    if not group_end.all():
        c_x, c_y = c_x[group_end], c_y[group_end]
    return _extremes(c_x, c_y, n_x, n_y)


def _group_end_values(ordered: NDArray[Any]) -> NDArray[np.bool_]:
    end = np.ones(ordered.size, dtype=bool)
    np.not_equal(ordered[1:], ordered[:-1], out=end[:-1])
    return end


def _group_end_keys(keys: NDArray[np.uint64]) -> NDArray[np.bool_]:
    end = np.ones(keys.size, dtype=bool)
    np.greater(keys[1:] ^ keys[:-1], _ONE, out=end[:-1])  # keys differ above the label bit
    return end


def _value_buckets(
    x: NDArray[np.float64], y: NDArray[np.float64]
) -> tuple[NDArray[np.int64], NDArray[np.int64], int] | None:
    """Equal-width buckets over the value range (cheap; good unless the data are skewed)."""
    lo = min(float(x.min()), float(y.min()))
    span = max(float(x.max()), float(y.max())) - lo
    n_buckets = max(1, min(_MAX_BUCKETS, (x.size + y.size) // _ROWS_PER_BUCKET))
    if not (math.isfinite(span) and span > 0 and math.isfinite(n_buckets / span)):
        return None
    scale = n_buckets / span

    def bucket(v: NDArray[np.float64]) -> NDArray[np.int64]:
        t = v - lo  # float rounding is monotone, so the bucket index is monotone in v
        t *= scale
        np.minimum(t, n_buckets - 1, out=t)
        return t.astype(np.int64)

    return bucket(x), bucket(y), n_buckets


def _walk_of(x: NDArray[Any], y: NDArray[Any]) -> _Walk:
    """The walk of one pair.

    Large float samples first try equal-width value buckets, sorting only the rows of the
    buckets that can hold an extreme (most smooth, not too skewed data); otherwise one sort of
    all packed keys, or for samples that cannot be packed one stable argsort.
    """
    n_x, n_y = x.size, y.size
    floats = x.dtype == np.float64 and y.dtype == np.float64
    if floats and n_x + n_y >= _BUCKET_MIN_N and n_x * n_y <= _EXACT_ORDER_LIMIT:
        vb = _value_buckets(x, y)
        kept = None if vb is None else _candidates(vb[0], vb[1], vb[2])
        if vb is not None and kept is not None:
            vals = np.concatenate((x[kept.take_x], y[kept.take_y]))
            order = np.argsort(vals, kind="stable")
            labels = (order >= np.count_nonzero(kept.take_x)).astype(np.int64)
            buckets = np.concatenate((vb[0][kept.take_x], vb[1][kept.take_y]))[order]
            return _walk_sorted(labels, _group_end_values(vals[order]), n_x, n_y, buckets, kept)
    keys = _packed_keys(x, y) if floats else None
    if keys is not None:
        keys.sort()
        return _walk_sorted((keys & _ONE).view(np.int64), _group_end_keys(keys), n_x, n_y)
    # Any orderable dtype (int64 beyond 2**53, extreme float ranges): one stable argsort.
    pooled = np.concatenate((x, y))
    order = np.argsort(pooled, kind="stable")
    return _walk_sorted((order >= n_x).astype(np.int64), _group_end_values(pooled[order]), n_x, n_y)


def ks_statistic(x: NDArray[Any], y: NDArray[Any]) -> float:
    """The KS statistic before scipy's exact-mode rounding (its 'asymp' statistic)."""
    a, b = _sortable(x, y, "")
    return _walk_of(a, b).statistic


# p-values depend only on the sample sizes and the statistic; with-ICL rounds and conditioning
# cells ask for the same ones again and again.
_P_CACHE: dict[tuple[int, int, float], tuple[float, float, bool]] = {}
_P_CACHE_MAX = 65_536


def _remember(key: tuple[int, int, float], value: tuple[float, float, bool]) -> None:
    if len(_P_CACHE) >= _P_CACHE_MAX:
        _P_CACHE.clear()
    _P_CACHE[key] = value


def _exact(n_x: int, n_y: int, walk: _Walk) -> tuple[float, float, bool]:
    """(statistic, p-value, exact) as scipy's exact mode gives them."""
    g = math.gcd(n_x, n_y)
    lcm = (n_x // g) * n_y
    key = (n_x, n_y, float(int(np.round(walk.statistic * lcm))))
    hit = _P_CACHE.get(key)
    if hit is not None:
        return hit
    # A sample that is 0 for its first c values and 1 after has, against its partner, exactly
    # the ECDF difference of the real samples at the point where D is reached, and 0 elsewhere:
    # scipy then computes the same exact p-value (and falls back to asymp when it would).
    a = np.ones(n_x)
    a[: walk.c_x] = 0.0
    b = np.ones(n_y)
    b[: walk.c_y] = 0.0
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = stats.ks_2samp(a, b)
    exact = not any("Switching to method=asymp" in str(w.message) for w in caught)
    out = (float(res.statistic), float(res.pvalue), exact)
    _remember(key, out)
    return out


def _asymptotic_p(
    n_x: NDArray[np.int64], n_y: NDArray[np.int64], d: NDArray[np.float64]
) -> NDArray[np.float64]:
    """scipy's 'asymp' two-sided p-values, Smirnov's limit with n = round(n_x n_y / (n_x + n_y)),
    for all pairs in one vectorized pass (scipy's kstwo.sf costs up to 0.4 s per value)."""
    m = np.maximum(n_x, n_y).astype(np.float64)
    n = np.minimum(n_x, n_y).astype(np.float64)
    return np.clip(kstwo_sf(d, np.round(m * n / (m + n))), 0.0, 1.0)


def default_workers() -> int:
    """Threads for the per-column work (numpy sorts and scipy's matrix powers release the GIL)."""
    return max(1, min(4, os.cpu_count() or 1))


def ks_2samp_many(
    xs: Sequence[NDArray[Any]], ys: Sequence[NDArray[Any]], *, workers: int = 1
) -> list[KsResult]:
    """KS2ST of each pair (xs[k], ys[k]); samples may differ in length from pair to pair.

    The statistics are computed pair by pair (in `workers` threads: the sorts release the
    GIL); the asymptotic p-values of all pairs then in one vectorized pass.
    """
    if len(xs) != len(ys):
        raise ValueError(f"{len(xs)} x samples but {len(ys)} y samples")
    pairs = [_sortable(x, y, f"[{k}]") for k, (x, y) in enumerate(zip(xs, ys, strict=True))]
    if workers > 1 and len(pairs) > 1:
        with ThreadPoolExecutor(max_workers=workers) as pool:
            walks = list(pool.map(lambda pair: _walk_of(*pair), pairs))
    else:
        walks = [_walk_of(x, y) for x, y in pairs]
    sizes = np.array([(x.size, y.size) for x, y in pairs], dtype=np.int64).reshape(-1, 2)
    asymp = np.flatnonzero(sizes.max(axis=1, initial=0) > MAX_EXACT_N)
    p_asymp = _asymptotic_p(
        sizes[asymp, 0], sizes[asymp, 1], np.array([walks[k].statistic for k in asymp])
    )
    out: list[KsResult | None] = [None] * len(pairs)
    for a, p_a in zip(asymp, p_asymp, strict=True):
        out[a] = KsResult(walks[a].statistic, float(p_a), int(sizes[a, 0]), int(sizes[a, 1]), False)
    for k, walk in enumerate(walks):
        if out[k] is None:
            d, p, exact = _exact(int(sizes[k, 0]), int(sizes[k, 1]), walk)
            out[k] = KsResult(d, p, int(sizes[k, 0]), int(sizes[k, 1]), exact)
    return [r for r in out if r is not None]


def ks_2samp_columns(x: NDArray[Any], y: NDArray[Any], *, workers: int = 1) -> list[KsResult]:
    """KS2ST of every column of x (n_x, F) against the same column of y (n_y, F)."""
    x2, y2 = np.asarray(x), np.asarray(y)
    if x2.ndim != 2 or y2.ndim != 2 or x2.shape[1] != y2.shape[1]:
        raise ValueError(
            f"need two 2-D arrays with the same number of columns, got {x2.shape} and {y2.shape}"
        )
    return ks_2samp_many(list(x2.T), list(y2.T), workers=workers)


def ks_2samp(x: NDArray[Any], y: NDArray[Any]) -> KsResult:
    """KS2ST of one pair of samples."""
    return ks_2samp_many([x], [y])[0]


@dataclass(frozen=True)
class LogP:
    """log10 of a KS p-value, finite where the p-value itself is below the double range."""

    log10_p_value: float
    underflow: bool
    """True when the p-value is below the smallest normal double (reported as it is, often 0)."""
    method: str | None
    """How log10_p_value was computed when it is not log10 of the p-value (else None)."""


def _log_choose(n: int, k: int) -> float:
    return math.lgamma(n + 1) - math.lgamma(k + 1) - math.lgamma(n - k + 1)


def log10_p_value(result: KsResult) -> LogP:
    """log10 of `result.p_value`, computed in logs where the p-value is below `TINY`.

    - Complete separation (D = 1): the exact P(D >= 1) = 2 / C(n_x + n_y, n_x), the two
      orderings that put one sample entirely below the other.
    - An exact p-value of equal sizes n: scipy's series 2 sum_j (-1)^(j+1) C(2n, n - j h) /
      C(2n, n) with h = D n, summed in logs.
    - Otherwise: log10 of Smirnov's asymptotic p-value (`kolmogorov.kstwo_log10_sf`, the
      distribution the asymptotic p-value comes from, also for an exact p-value of unequal sizes
      that underflows).
    """
    p = result.p_value
    if p >= TINY:
        return LogP(math.log10(p), False, None)
    n, m = result.n_x, result.n_y
    if result.statistic >= 1.0:
        return LogP(
            (math.log(2.0) - _log_choose(n + m, n)) / math.log(10.0),
            True,
            "exact: complete separation, 2 / C(n_expert + n_nominal, n_expert)",
        )
    if result.exact and n == m:
        h = int(np.round(result.statistic * n))
        logs = np.array([_log_choose(2 * n, n - j * h) for j in range(1, n // h + 1)])
        signs = np.where(np.arange(logs.size) % 2 == 0, 1.0, -1.0)
        rest = float(np.sum(signs[1:] * np.exp(logs[1:] - logs[0])))
        log_p = math.log(2.0) + float(logs[0]) - _log_choose(2 * n, n) + math.log1p(rest)
        return LogP(
            log_p / math.log(10.0),
            True,
            "exact: the equal-size series 2 sum_j (-1)^(j+1) C(2n, n - jh) / C(2n, n), in logs",
        )
    big, small = max(n, m), min(n, m)
    n_eff = int(np.round(big * small / (big + small)))
    return LogP(
        float(kstwo_log10_sf(result.statistic, n_eff)),
        True,
        "asymptotic: log of Smirnov's tail sum (Birnbaum-Tingey)",
    )


def rejection_threshold(alpha: float, n_x: int, n_y: int) -> float:
    """The standard asymptotic critical D at level alpha: sqrt(-ln(alpha/2)/2) sqrt((n+m)/(nm))."""
    return math.sqrt(-math.log(alpha / 2.0) / 2.0) * math.sqrt((n_x + n_y) / (n_x * n_y))
