"""The survival function of the two-sided one-sample KS statistic D_n, many values at once.

`kstwo_sf(d, n)` equals `scipy.stats.kstwo.sf(d, n)` (within about 1e-14) for arrays of
statistics and sample sizes. `scipy.stats.ks_2samp` takes its asymptotic p-value from it, and
scipy evaluates it one element at a time in Python: for the sizes of real data (n around 1e5)
one call costs 0.1-0.4 s, because its exact pieces do O(n) work per element (a Python loop of
n multiplications for n!/n^n, an O(n) double-double sum for Smirnov's one-sided tail).

The method choice follows Simard & L'Ecuyer (2011), as scipy implements it (scipy 1.17,
`scipy/stats/_ksstats.py`), so each element is computed by the same formula:

    d <= 1/(2n): 1;  d >= 1: 0
    n d <= 1:        Ruben-Gambino, cdf = n!/n^n (2nd - 1)^n
    n d >= n - 1:    sf = 2 (1 - d)^n
    d >= 1/2:        sf = 2 P(D_n^+ >= d)
    n <= 140:        scipy itself (its pieces are cheap at this size)
    n d^2 >= 370:    sf = 0
    n d^2 >= 2.2:    sf = 2 P(D_n^+ >= d)
    n <= 1e5 and n d^1.5 <= 1.4:  cdf by the Durbin matrix (Marsaglia-Tsang-Wang)
    otherwise:       cdf by the Pelz-Good expansion

P(D_n^+ >= d) (scipy.special.smirnov) is the Birnbaum-Tingey sum
    d * sum_{j=0}^{floor(n(1-d))} C(n, j) (1 - d - j/n)^(n-j) (d + j/n)^(j-1),
summed here in one vectorized pass over j with each term written as a binomial probability
(Loader's saddle-point form, accurate to a few ulps without large cancelling logarithms).
For n > 1e6 scipy's smirnov switches to an asymptotic formula that costs microseconds, so
that case calls scipy's ufunc directly.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.special
import scipy.stats
from numpy.typing import ArrayLike, NDArray

SMALL_N = 140
"""At and below this n scipy's own per-element code is cheap and is called as it is."""
SMIRNOV_EXACT_MAX_N = 1_000_000
"""scipy.special.smirnov sums exactly up to this n and uses an asymptotic formula above."""
DMTW_MAX_N = 100_000
_TERMS_PER_CHUNK = 1 << 20
_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)
_PI2 = math.pi**2
_SQRT_2PI = math.sqrt(2.0 * math.pi)


def _stirlerr_table(top: int) -> NDArray[np.float64]:
    """stirlerr(t) = log(t!) - [(t + 1/2) log t - t + log sqrt(2 pi)] for t = 0..top (t=0: 0)."""
    t = np.arange(top + 1, dtype=np.float64)
    out = np.zeros(top + 1)
    small = min(top, 35)
    ts = t[1 : small + 1]
    out[1 : small + 1] = (
        scipy.special.gammaln(ts + 1.0) - (ts + 0.5) * np.log(ts) + ts - _LOG_SQRT_2PI
    )
    if top > 35:
        # Asymptotic series; at t > 35 the first omitted term is below 1e-17.
        tb = t[36:]
        r2 = 1.0 / (tb * tb)
        out[36:] = (1.0 / 12 - r2 * (1.0 / 360 - r2 * (1.0 / 1260 - r2 / 1680))) / tb
    return out


def _log_terms(
    j: NDArray[np.float64],
    nd: NDArray[np.float64],
    n: NDArray[np.float64],
    s_n: NDArray[np.float64],
    table: NDArray[np.float64],
) -> NDArray[np.float64]:
    """log of the Birnbaum-Tingey term j >= 1: log(d/b) + log Binomial(n, b){j}, b = d + j/n.

    Loader's form: log C(n,j) b^j a^(n-j) = stirlerr(n) - stirlerr(j) - stirlerr(n-j)
    - bd0(j, nb) - bd0(n-j, na) + log sqrt(n / (2 pi j (n-j))); here j - nb = -(n-j - na) =
    -nd, so the two deviances add up to j log1p(-nd/nb) + (n-j) log1p(nd/na), every piece at
    most a few thousand: no large cancelling logarithms.
    """
    ji = j.astype(np.int64)
    return _log_terms_of(j, nd, n, s_n, table[ji], table[(n - j).astype(np.int64)])


def _log_terms_of(
    j: NDArray[np.float64],
    nd: NDArray[np.float64],
    n: NDArray[np.float64],
    s_n: NDArray[np.float64],
    s_j: NDArray[np.float64],
    s_k: NDArray[np.float64],
) -> NDArray[np.float64]:
    """`_log_terms` given stirlerr(n), stirlerr(j) and stirlerr(n - j)."""
    k = n - j
    nb = j + nd
    na = k - nd
    dev = j * np.log1p(-nd / nb)
    with np.errstate(divide="ignore"):
        # na = 0 (the term at j = n(1 - d), which is 0) gives -inf below: exp -> 0.
        dev += k * np.log1p(nd / np.maximum(na, 0.0))
    out = s_n - s_j - s_k - dev
    out += 0.5 * np.log(n / (2.0 * math.pi * j * k))
    out += np.log(nd / nb)
    return out


def _smirnov_sums(d: NDArray[np.float64], n: NDArray[np.int64]) -> NDArray[np.float64]:
    """P(D_n^+ >= d) for each element by the Birnbaum-Tingey sum (0 < d < 1, n >= 2).

    A coarse grid of each element's terms finds where they matter; terms more than e^-50
    below the largest (the terms are unimodal in j) are left out: together they are below
    n e^-50 < 2e-16 of the sum.
    """
    out = np.empty(d.size)
    if d.size == 0:
        return out
    table = _stirlerr_table(int(n.max()))
    nf = n.astype(np.float64)
    nd = nf * d
    s_n = table[n]
    # Terms j = 1..J with J < n (1 - d) (at j = n(1 - d) the term is 0); j = 0 is (1 - d)^n.
    top = np.ceil(nf * (1.0 - d)).astype(np.int64) - 1
    lo = np.ones(d.size, dtype=np.int64)
    hi = top.copy()
    coarse = 256
    many = top > 4 * coarse
    if many.any():
        e = np.flatnonzero(many)
        grid = np.linspace(1.0, top[e].astype(np.float64), coarse, axis=1).round()
        lt = _log_terms(grid, nd[e, None], nf[e, None], s_n[e, None], table)
        keep = lt >= lt.max(axis=1, keepdims=True) - 50.0
        first = keep.argmax(axis=1)
        last = coarse - 1 - keep[:, ::-1].argmax(axis=1)
        rows = np.arange(e.size)
        lo[e] = grid[rows, np.maximum(first - 1, 0)].astype(np.int64)
        hi[e] = grid[rows, np.minimum(last + 1, coarse - 1)].astype(np.int64)
    counts = np.maximum(hi - lo + 1, 0)
    zero_term = np.exp(nf * np.log1p(-d))
    start = 0
    while start < d.size:
        # Elements in chunks of about _TERMS_PER_CHUNK terms: memory stays bounded.
        stop = start + 1
        total = int(counts[start])
        while stop < d.size and total + int(counts[stop]) <= _TERMS_PER_CHUNK:
            total += int(counts[stop])
            stop += 1
        c = counts[start:stop]
        idx = np.repeat(np.arange(start, stop), c)
        offset = np.repeat(np.cumsum(c) - c - lo[start:stop], c)
        j = (np.arange(idx.size) - offset).astype(np.float64)
        terms = np.exp(_log_terms(j, nd[idx], nf[idx], s_n[idx], table))
        out[start:stop] = np.bincount(idx - start, weights=terms, minlength=stop - start)
        start = stop
    return out + zero_term


def _smirnov(d: NDArray[np.float64], n: NDArray[np.int64]) -> NDArray[np.float64]:
    out = np.empty(d.size)
    exact = n <= SMIRNOV_EXACT_MAX_N
    out[exact] = _smirnov_sums(d[exact], n[exact])
    if (~exact).any():
        out[~exact] = scipy.special.smirnov(n[~exact], d[~exact])
    return out


def _factorial_over_power(n: int) -> tuple[float, int]:
    """n!/n^n as (mantissa, binary exponent), from the product of i/n in frexp'd chunks."""
    r = np.arange(1, n + 1, dtype=np.float64) / n
    mant, expo = np.frexp(r)
    total_exp = int(expo.sum())
    # Products of 256 mantissas in [0.5, 1) stay above 2**-256: no underflow.
    pad = (-mant.size) % 256
    blocks = np.concatenate((mant, np.ones(pad))).reshape(-1, 256).prod(axis=1)
    m, e = np.frexp(blocks)
    total_exp += int(e.sum())
    value = 1.0
    for part in m:  # at most n/256 values: a short scalar loop with renormalization
        value *= float(part)
        fm, fe = math.frexp(value)
        value, total_exp = fm, total_exp + fe
    return value, total_exp


def _durbin_matrix(m: int, h: float) -> NDArray[np.float64]:
    """The m x m matrix H of Marsaglia-Tsang-Wang for d = (k - h)/n, m = 2k - 1."""
    r = np.arange(m)
    diff = r[:, None] - r[None, :] + 1
    # H[i, j] = 1/(i - j + 1)! where i - j + 1 >= 0; first column and last row corrected.
    big = np.where(diff >= 0, np.exp(-scipy.special.gammaln(np.maximum(diff, 0) + 1.0)), 0.0)
    col = (1.0 - h ** np.arange(1, m + 1)) * np.exp(-scipy.special.gammaln(np.arange(2, m + 2.0)))
    big[:, 0] = col
    big[m - 1, :] = col[::-1]
    big[m - 1, 0] = (1.0 - 2.0 * h**m + max(0.0, 2.0 * h - 1.0) ** m) * math.exp(
        -math.lgamma(m + 1.0)
    )
    return big


def _scaled(a: NDArray[np.float64], expo: int) -> tuple[NDArray[np.float64], int]:
    """a scaled by a power of two so its largest entry is about 1 (an exact scaling)."""
    peak = float(np.abs(a).max())
    if peak == 0.0:
        return a, expo
    e = math.frexp(peak)[1]
    return np.ldexp(a, -e), expo + e


def _dmtw_cdf(d: NDArray[np.float64], n: NDArray[np.int64]) -> NDArray[np.float64]:
    """P(D_n < d) by the Durbin matrix: n!/n^n (H^n)[k-1, k-1], H^n by repeated squaring.

    2-D products one matrix at a time (OpenBLAS does them far faster than a batched matmul),
    on one BLAS thread: for matrices this small, BLAS threads only contend (40x slower on a
    loaded 2-core machine).
    """
    from threadpoolctl import threadpool_limits  # a scikit-learn dependency

    with threadpool_limits(limits=1, user_api="blas"):
        return _dmtw_loop(d, n)


def _dmtw_loop(d: NDArray[np.float64], n: NDArray[np.int64]) -> NDArray[np.float64]:
    out = np.empty(d.size)
    factors: dict[int, tuple[float, int]] = {}
    for e in range(d.size):
        nv = int(n[e])
        t = nv * float(d[e])
        k = math.ceil(t)
        base, b_exp = _durbin_matrix(2 * k - 1, k - t), 0
        power: NDArray[np.float64] | None = None
        p_exp = 0
        rem = nv
        while rem > 0:
            if rem & 1:
                power, p_exp = (
                    (base, b_exp) if power is None else _scaled(power @ base, p_exp + b_exp)
                )
            rem >>= 1
            if rem:
                base, b_exp = _scaled(base @ base, 2 * b_exp)
        assert power is not None
        if nv not in factors:
            factors[nv] = _factorial_over_power(nv)
        f_mant, f_exp = factors[nv]
        out[e] = math.ldexp(float(power[k - 1, k - 1]) * f_mant, p_exp + f_exp)
    return out


def _pelz_good_cdf(d: NDArray[np.float64], n: NDArray[np.int64]) -> NDArray[np.float64]:
    """P(D_n <= d) by the Pelz-Good expansion K0 + K1/sqrt(n) + K2/n + K3/n^1.5."""
    nf = n.astype(np.float64)
    z = np.sqrt(nf) * d
    out = np.zeros(d.size)
    ok = -_PI2 / 8.0 / z**2 >= -708.0
    if not ok.any():
        return out
    z, nf = z[ok], nf[ok]
    z2, z3, z4, z6 = z**2, z**3, z**4, z**6
    maxk = np.ceil(16.0 * z / math.pi).astype(np.int64)
    kk = np.arange(1, int(maxk.max()) + 1, dtype=np.float64)[None, :]
    use = kk <= maxk[:, None]
    m = 2.0 * kk - 1.0
    m2 = m * m
    w = np.where(use, np.exp(-m2 * _PI2 / (8.0 * z2[:, None])), 0.0)
    s0 = w.sum(axis=1)
    c1 = -z2[:, None] + _PI2 / 4.0 * m2
    c2 = (
        (6 * z6 + 2 * z4)[:, None]
        + ((2 * z4 - 5 * z2) * _PI2 / 4)[:, None] * m2
        + (math.pi**4 * (1 - 2 * z2) / 16)[:, None] * m2**2
    )
    c3 = (
        (-30 * z6 - 90 * z**8)[:, None]
        + (_PI2 * (135 * z4 - 96 * z6) / 4)[:, None] * m2
        + (math.pi**4 * (-60 * z2 + 212 * z4) / 16)[:, None] * m2**2
        + (math.pi**6 * (5 - 30 * z2) / 64)[:, None] * m2**3
    )
    k0 = _SQRT_2PI * s0 / z
    k1 = _SQRT_2PI * (c1 * w).sum(axis=1) / (6 * z4)
    k2 = _SQRT_2PI * (c2 * w).sum(axis=1) / (72 * z**7)
    k3 = _SQRT_2PI * (c3 * w).sum(axis=1) / (6480 * z**10)
    k2i = kk * kk
    w2 = np.where(use, np.exp(-k2i * _PI2 / (2.0 * z2[:, None])), 0.0)
    k2 += (k2i * w2).sum(axis=1) * (_PI2 * _SQRT_2PI / (-36 * z3))
    sq3z = math.sqrt(3.0) * z[:, None]
    kpi = math.pi * kk
    k3 += ((sq3z + kpi) * (sq3z - kpi) * k2i * w2).sum(axis=1) * (_PI2 * _SQRT_2PI / (216 * z6))
    out[ok] = k0 + k1 / np.sqrt(nf) + k2 / nf + k3 / nf**1.5
    return out


def kstwo_sf(d: ArrayLike, n: ArrayLike) -> NDArray[np.float64]:
    """P(D_n >= d) for arrays d (statistics) and n (integer sizes >= 1), like scipy's kstwo.sf."""
    d_arr, n_arr = np.broadcast_arrays(np.asarray(d, dtype=np.float64), np.asarray(n))
    shape = d_arr.shape
    dv = d_arr.ravel().copy()
    nv = n_arr.ravel().astype(np.int64)
    if np.isnan(dv).any() or (nv < 1).any():
        raise ValueError("kstwo_sf needs statistics without NaN and sample sizes >= 1")
    nf = nv.astype(np.float64)
    sf = np.full(dv.size, np.nan)
    todo = np.ones(dv.size, dtype=bool)

    def take(mask: NDArray[np.bool_]) -> NDArray[np.intp]:
        idx = np.flatnonzero(todo & mask)
        todo[idx] = False
        return idx

    i = take(dv <= 0.5 / nf)
    sf[i] = 1.0
    i = take(dv >= 1.0)
    sf[i] = 0.0
    t = nf * dv
    i = take(t <= 1.0)
    if i.size:
        log_cdf = (
            scipy.special.gammaln(nf[i] + 1) - nf[i] * np.log(nf[i]) + nf[i] * np.log(2 * t[i] - 1)
        )
        sf[i] = 1.0 - np.exp(log_cdf)
    i = take(t >= nf - 1)
    sf[i] = 2.0 * (1.0 - dv[i]) ** nf[i]
    i = take(dv >= 0.5)
    sf[i] = 2.0 * _smirnov(dv[i], nv[i])
    i = take(nv <= SMALL_N)
    if i.size:
        sf[i] = np.asarray(scipy.stats.kstwo.sf(dv[i], nf[i]), dtype=np.float64)
    nx2 = t * dv
    i = take(nx2 >= 370.0)
    sf[i] = 0.0
    i = take(nx2 >= 2.2)
    sf[i] = 2.0 * _smirnov(dv[i], nv[i])
    i = take((nv <= DMTW_MAX_N) & (nf * dv**1.5 <= 1.4))
    if i.size:
        sf[i] = 1.0 - _dmtw_cdf(dv[i], nv[i])
    i = take(np.ones(dv.size, dtype=bool))
    if i.size:
        sf[i] = 1.0 - _pelz_good_cdf(dv[i], nv[i])
    return np.clip(sf, 0.0, 1.0).reshape(shape)


TINY = float(np.finfo(np.float64).tiny)
"""The smallest normal double: a p-value below it has lost precision or underflowed to 0."""
_LN2 = math.log(2.0)
_LN10 = math.log(10.0)


def _stirlerr(t: NDArray[np.float64]) -> NDArray[np.float64]:
    """stirlerr at whole numbers t >= 0 (the values of `_stirlerr_table`, for any t)."""
    out = np.zeros(t.shape)
    small = (t >= 1) & (t <= 35)
    ts = t[small]
    out[small] = scipy.special.gammaln(ts + 1.0) - (ts + 0.5) * np.log(ts) + ts - _LOG_SQRT_2PI
    big = t > 35
    tb = t[big]
    r2 = 1.0 / (tb * tb)
    out[big] = (1.0 / 12 - r2 * (1.0 / 360 - r2 * (1.0 / 1260 - r2 / 1680))) / tb
    return out


def _log_terms_direct(j: NDArray[np.float64], d: float, n: int) -> NDArray[np.float64]:
    nf = np.full(j.shape, float(n))
    s_n = np.full(j.shape, float(_stirlerr(np.array([float(n)]))[0]))
    return _log_terms_of(j, nf * d, nf, s_n, _stirlerr(j), _stirlerr(nf - j))


def log_smirnov(d: float, n: int) -> float:
    """ln P(D_n^+ >= d) for 0 < d < 1: the Birnbaum-Tingey sum of `_smirnov_sums`, in logs.

    Finite however small the probability (the sum underflows from about n d^2 > 370); the
    terms more than e^-50 below the largest are left out, as there.
    """
    top = math.ceil(n * (1.0 - d)) - 1
    logs = np.array([n * math.log1p(-d)])
    if top >= 1:
        lo, hi = 1, top
        coarse = 256
        if top > 4 * coarse:
            grid = np.linspace(1.0, float(top), coarse).round()
            lt = _log_terms_direct(grid, d, n)
            keep = np.flatnonzero(lt >= lt.max() - 50.0)
            lo = int(grid[max(int(keep[0]) - 1, 0)])
            hi = int(grid[min(int(keep[-1]) + 1, coarse - 1)])
        j = np.arange(lo, hi + 1, dtype=np.float64)
        logs = np.concatenate((logs, _log_terms_direct(j, d, n)))
    peak = float(logs.max())
    return peak + math.log(float(np.exp(logs - peak).sum()))


def kstwo_log10_sf(d: ArrayLike, n: ArrayLike) -> NDArray[np.float64]:
    """log10 P(D_n >= d), also where `kstwo_sf` is below the double range.

    log10 of `kstwo_sf` where that is at least `TINY`; below it (then n d^2 is large or d near
    1) the two-sided tail is twice the one-sided one to far beyond double precision, so it is
    log10(2) + log10 P(D_n^+ >= d) from `log_smirnov`. -inf at d >= 1 (D_n < 1 surely).
    """
    d_arr, n_arr = np.broadcast_arrays(np.asarray(d, dtype=np.float64), np.asarray(n))
    shape = d_arr.shape
    dv, nv = d_arr.ravel(), n_arr.ravel()
    sf = kstwo_sf(dv, nv)
    out = np.full(sf.shape, -np.inf)
    ok = sf >= TINY
    out[ok] = np.log10(sf[ok])
    for k in np.flatnonzero(~ok & (dv < 1.0)):
        out[k] = (_LN2 + log_smirnov(float(dv[k]), int(nv[k]))) / _LN10
    return out.reshape(shape)
