"""Feature selection speed and agreement against the references, printed as ratios in one run.

1. KS2ST on 121 features x 200k expert x 200k nominal rows (the size of MuJoCo Ant) against a
   per-feature loop of `scipy.stats.ks_2samp`: same statistics and p-values (max abs difference
   printed), time ratio with 1 thread (CPU time) and with threads (wall time). scipy spends
   most of its time in `kstwo.sf` (the asymptotic p-value, one element at a time in Python);
   iclpipe computes all p-values in one vectorized pass
   (`iclpipe.features.kolmogorov`). Both parts are also timed on their own.
2. CIFE, DISR, CMIM, MRMR and JMI on 24 discrete features x 20k rows against
   `skfeature-chappers` (`skfeature.function.information_theoretical_based`): time ratio, and
   the selection order. Where the orders differ, every pick of the reference is checked against
   the criterion's own formula (given the reference's previous picks), and the first pick that
   breaks it is printed.

Run: `python benchmarks/feature_selection.py [--quick]`.
"""

from __future__ import annotations

import argparse
import time
import warnings
from collections.abc import Callable
from typing import Any

import numpy as np
import scipy.stats

from iclpipe.features.information import METHODS, MiTerms, SymbolData, rank_mi, score_candidates
from iclpipe.features.kolmogorov import kstwo_sf
from iclpipe.features.ks import default_workers, ks_2samp_many

FORMULAS = {
    "mrmr": "I(f;y) - 1/|S| sum I(f;f_j)",
    "cife": "I(f;y) - sum I(f;f_j) + sum I(f;f_j|y)",
    "jmi": "I(f;y) - 1/|S| sum (I(f;f_j) - I(f;f_j|y))",
    "cmim": "min_j I(f;y|f_j)",
    "disr": "sum_j I(f,f_j;y) / H(f,f_j,y)",
}


def _timed(fn: Callable[[], Any]) -> tuple[Any, float, float]:
    """(result, wall seconds, CPU seconds of this process). On a shared machine the CPU time
    is the steadier measure of single-threaded work; the ratios below use it."""
    w, c = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - w, time.process_time() - c


def ks_data(rng: np.random.Generator, n: int, n_features: int) -> tuple[np.ndarray, np.ndarray]:
    """Columns (features x rows) with the kinds of differences expert vs nominal data show."""
    x = np.empty((n_features, n))
    y = np.empty((n_features, n))
    for k in range(n_features):
        kind = k % 6
        if kind == 0:  # clearly shifted continuous feature
            x[k], y[k] = rng.normal(0, 1, n), rng.normal(0.2 + 0.01 * k, 1.1, n)
        elif kind == 1:  # slightly shifted
            x[k], y[k] = rng.normal(0, 1, n), rng.normal(0.01, 1, n)
        elif kind == 2:  # same distribution
            x[k], y[k] = rng.standard_t(5, n), rng.standard_t(5, n)
        elif kind == 3:  # discrete with many ties
            x[k], y[k] = rng.integers(-5, 6, n), rng.integers(-5, 7, n)
        elif kind == 4:  # float32 sensor values, coarse
            x[k] = np.round(rng.normal(0, 2, n), 2).astype(np.float32)
            y[k] = np.round(rng.normal(0.05, 2, n), 2).astype(np.float32)
        else:  # positive, heavy tailed
            x[k], y[k] = rng.lognormal(0, 1, n), rng.lognormal(0.02, 1, n)
    x[-1] = y[-1] = 1.5  # a constant column
    return x, y


def bench_ks(n: int, n_features: int) -> None:
    rng = np.random.default_rng(0)
    x, y = ks_data(rng, n, n_features)
    xs, ys = list(x), list(y)
    print(f"== KS2ST: {n_features} features x {n:,} expert x {n:,} nominal rows")
    print(
        "(times: wall / CPU of this process; the 1-thread ratio uses CPU time, which other "
        "jobs on the machine disturb less)"
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        ref, w_ref, c_ref = _timed(
            lambda: [scipy.stats.ks_2samp(a, b) for a, b in zip(xs, ys, strict=True)]
        )
    ours, w_one, c_one = _timed(lambda: ks_2samp_many(xs, ys, workers=1))
    workers = default_workers()
    ours_par, w_par, _ = _timed(lambda: ks_2samp_many(xs, ys, workers=workers))
    assert ours == ours_par
    d_stat = max(abs(a.statistic - float(b.statistic)) for a, b in zip(ours, ref, strict=True))
    d_p = max(abs(a.p_value - float(b.pvalue)) for a, b in zip(ours, ref, strict=True))
    rel_p = max(
        abs(a.p_value - float(b.pvalue)) / float(b.pvalue)
        for a, b in zip(ours, ref, strict=True)
        if b.pvalue > 0
    )
    en = np.round(n * n / (2.0 * n))
    stats_ = np.array([float(r.statistic) for r in ref])
    _, w_sf, c_sf = _timed(lambda: [scipy.stats.kstwo.sf(s, en) for s in stats_])
    _, w_vsf, c_vsf = _timed(lambda: kstwo_sf(stats_, en))
    print(f"scipy.stats.ks_2samp loop         {w_ref:7.2f} s / {c_ref:7.2f} s")
    print(
        f"iclpipe ks_2samp_many, 1 thread   {w_one:7.2f} s / {c_one:7.2f} s   ratio {c_ref / c_one:5.1f}x (CPU)"
    )
    print(
        f"iclpipe ks_2samp_many, {workers} threads  {w_par:7.2f} s (wall)        "
        f"ratio {w_ref / w_par:5.1f}x (wall vs the loop's wall)"
    )
    print(
        f"  p-values alone: scipy kstwo.sf per feature {w_sf:.2f} s / {c_sf:.2f} s, iclpipe kstwo_sf "
        f"(one vectorized pass) {w_vsf:.3f} s / {c_vsf:.3f} s, ratio {c_sf / max(c_vsf, 1e-9):.0f}x (CPU)"
    )
    print(
        f"  statistics alone (loop minus its kstwo.sf): scipy {c_ref - c_sf:.2f} s vs iclpipe "
        f"{c_one - c_vsf:.2f} s CPU, ratio {(c_ref - c_sf) / max(c_one - c_vsf, 1e-9):.1f}x"
    )
    print(
        f"max |statistic - scipy| = {d_stat:.3g}   max |p-value - scipy| = {d_p:.3g}   "
        f"max relative p-value difference = {rel_p:.3g}"
    )


def mi_data(rng: np.random.Generator, n: int, n_features: int) -> tuple[np.ndarray, np.ndarray]:
    """Discrete features (rows x features) and a label from a few of them."""
    cards = rng.integers(2, 7, n_features)
    X = np.stack([rng.integers(0, c, n) for c in cards], axis=1)
    logit = 0.8 * (X[:, 0] - cards[0] / 2) + 0.6 * ((X[:, 1] + X[:, 2]) % 2) + 0.4 * (X[:, 3] > 1)
    y = (rng.random(n) < 1 / (1 + np.exp(-logit))).astype(np.int64)
    X[:, 4] = np.where(rng.random(n) < 0.9, X[:, 0], rng.integers(0, cards[0], n))  # near copy
    X[:, 5] = np.where(rng.random(n) < 0.7, y, rng.integers(0, 2, n))  # noisy label
    return X, y


def _reference(method: str) -> Callable[..., Any]:
    from skfeature.function.information_theoretical_based import CIFE, CMIM, DISR, JMI, MRMR

    return {
        "cife": CIFE.cife,
        "disr": DISR.disr,
        "cmim": CMIM.cmim,
        "mrmr": MRMR.mrmr,
        "jmi": JMI.jmi,
    }[method]


def first_violation(terms: MiTerms, method: str, order: list[int]) -> str | None:
    """The first pick of `order` that is not the argmax of the criterion, or None."""
    f = terms.data.n_features
    if sorted(order) != list(range(f)):
        return f"is not a permutation of the {f} features: {order}"
    for t, pick in enumerate(order):
        scores = score_candidates(terms, method, order[:t])
        best = int(np.nanargmax(scores))
        if scores[pick] < scores[best] - 1e-9:
            return (
                f"pick #{t + 1} = f{pick} scores {scores[pick]:.5f} but f{best} scores "
                f"{scores[best]:.5f} under {FORMULAS[method]} (given its picks before)"
            )
    return None


def bench_mi(n: int, n_features: int) -> None:
    rng = np.random.default_rng(1)
    X, y = mi_data(rng, n, n_features)
    print(f"\n== MI criteria: {n_features} discrete features x {n:,} rows, full selection order")
    print("(CPU seconds of this process)")
    print(f"{'method':6s} {'skfeature':>10s} {'iclpipe':>9s} {'ratio':>8s}  agreement")
    for method in METHODS:
        ref_fn = _reference(method)
        c0 = time.process_time()
        ref_out = ref_fn(X, y, mode="index", n_selected_features=n_features)
        t_ref = time.process_time() - c0
        c0 = time.process_time()
        ranking = rank_mi(SymbolData.from_columns(list(X.T), y), method)
        t_ours = time.process_time() - c0
        terms = MiTerms(SymbolData.from_columns(list(X.T), y))
        ref_order = [int(v) for v in np.asarray(ref_out).ravel()]
        ours_bad = first_violation(terms, method, ranking.order)
        assert ours_bad is None, f"iclpipe {method} breaks its formula: {ours_bad}"
        if ref_order == ranking.order:
            verdict = "same order"
        else:
            bad = first_violation(terms, method, ref_order)
            verdict = (
                f"orders differ; reference result breaks the formula: {bad}"
                if bad
                else "orders differ at a near-tie; both satisfy the formula"
            )
        print(f"{method:6s} {t_ref:9.2f}s {t_ours:8.3f}s {t_ref / t_ours:7.0f}x  {verdict}")
        if method in ("cife", "mrmr", "jmi"):
            # The wrappers pass LCSI's rank-mode output on; LCSI's own pick order, for comparison.
            from skfeature.function.information_theoretical_based import LCSI

            kw = {"cife": {"beta": 1, "gamma": 1}, "mrmr": {"gamma": 0}, "jmi": {}}[method]
            engine = [
                int(v) for v in LCSI.lcsi(X, y, mode="index", n_selected_features=n_features, **kw)
            ]
            bad = first_violation(terms, method, engine)
            same = "same as iclpipe" if engine == ranking.order else "differs from iclpipe"
            print(
                f"{'':6s} reference LCSI pick order (mode='index' inside): {same}; "
                + (f"breaks the formula: {bad}" if bad else "satisfies the formula")
            )
    print(f"iclpipe order ({n_features} features) satisfies each criterion's formula at every pick")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small sizes, to check the script runs")
    args = ap.parse_args()
    if args.quick:
        bench_ks(30_000, 12)
        bench_mi(2_000, 8)
    else:
        bench_ks(200_000, 121)
        bench_mi(20_000, 24)


if __name__ == "__main__":
    main()
