"""kstwo_sf against scipy.stats.kstwo.sf in every branch of the method choice."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.special
import scipy.stats
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from iclpipe.features.kolmogorov import TINY, kstwo_log10_sf, kstwo_sf, log_smirnov

TOL = 1e-12


def _check(ds: np.ndarray, n: int) -> None:
    ours = kstwo_sf(ds, n)
    ref = np.array([float(scipy.stats.kstwo.sf(d, n)) for d in ds])
    diff = np.abs(ours - ref)
    assert diff.max() <= TOL, (n, ds[np.argmax(diff)], ours[np.argmax(diff)], ref[np.argmax(diff)])
    # Relative agreement too (the ranking compares tiny p-values).
    big = ref > 1e-280
    assert np.all(diff[big] <= 1e-11 * ref[big]), (n, ds[big][np.argmax(diff[big] / ref[big])])


def _branch_points(n: int, rng: np.random.Generator) -> np.ndarray:
    """Statistics in every region of Simard & L'Ecuyer's choice for this n."""
    fixed = [0.5 / n, 0.5 / n * 1.001, 0.8 / n, 1.0 / n, 1.0 - 1.5 / n, 0.5, 0.7, 1.0, 1.2]
    nx2 = np.concatenate(
        (rng.uniform(0.01, 2.2, 4), rng.uniform(2.2, 20, 3), rng.uniform(20, 400, 3))
    )
    dmtw = (rng.uniform(0.05, 1.4, 3) / n) ** (2.0 / 3.0)
    return np.clip(np.concatenate((fixed, np.sqrt(nx2 / n), dmtw)), 0.0, 1.2)


@pytest.mark.parametrize("n", [1, 2, 7, 60, 140, 141, 333, 2_000, 12_345])
def test_matches_scipy_in_every_branch(n: int) -> None:
    _check(_branch_points(n, np.random.default_rng(n)), n)


def test_large_n_the_size_of_real_data() -> None:
    # n = 1e5 (200k vs 200k rows): Durbin matrix, Pelz-Good and Smirnov's sum; n > 1e6: scipy's
    # smirnov switches to its asymptotic formula, and so do we.
    n = 100_000
    _check(np.array([3e-4, 5.5e-4, 2e-3, 4e-3, 6e-3, 0.02]), n)
    _check(np.array([1e-4, 1e-3, 2e-3, 0.6]), 2_000_000)


def test_broadcasts_and_keeps_shape() -> None:
    d = np.array([[0.1, 0.2], [0.3, 0.05]])
    out = kstwo_sf(d, np.array([[50], [400]]))
    assert out.shape == (2, 2)
    ref = [
        [scipy.stats.kstwo.sf(0.1, 50), scipy.stats.kstwo.sf(0.2, 50)],
        [scipy.stats.kstwo.sf(0.3, 400), scipy.stats.kstwo.sf(0.05, 400)],
    ]
    assert np.abs(out - np.array(ref)).max() <= TOL


def test_rejects_nan_and_bad_sizes() -> None:
    with pytest.raises(ValueError):
        kstwo_sf([np.nan], 10)
    with pytest.raises(ValueError):
        kstwo_sf([0.1], 0)


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 5_000), st.floats(0.0, 1.0, allow_nan=False))
def test_property_random_points(n: int, d: float) -> None:
    _check(np.array([d]), n)


@settings(max_examples=80, deadline=None)
@given(st.integers(1, 20_000), st.floats(0.001, 0.999))
def test_log_smirnov_matches_scipys_smirnov(n: int, d: float) -> None:
    ref = float(scipy.special.smirnov(n, d))
    assume(ref > 1e-300)
    assert log_smirnov(d, n) == pytest.approx(math.log(ref), rel=1e-10, abs=1e-13)


def _birnbaum_tingey_log10(n: int, d: float) -> float:
    import mpmath

    mpmath.mp.dps = 60
    dm, nm = mpmath.mpf(d), mpmath.mpf(n)
    top = math.ceil(n * (1 - d)) - 1
    total = (1 - dm) ** nm
    for j in range(1, top + 1):
        total += (
            dm * mpmath.binomial(n, j) * (1 - dm - j / nm) ** (n - j) * (dm + j / nm) ** (j - 1)
        )
    return float(mpmath.log10(2 * total))


@pytest.mark.parametrize(("n", "d"), [(1000, 0.7), (400, 0.97), (5000, 0.3), (3000, 0.4)])
def test_log10_sf_below_the_double_range_against_high_precision(n: int, d: float) -> None:
    pytest.importorskip("mpmath")
    assert kstwo_sf(d, n) < TINY
    assert float(kstwo_log10_sf(d, n)) == pytest.approx(_birnbaum_tingey_log10(n, d), rel=1e-12)


def test_log10_sf_is_log10_of_sf_in_the_double_range_and_keeps_shape() -> None:
    d = np.array([[0.01, 0.05], [0.2, 1.0]])
    out = kstwo_log10_sf(d, 1000)
    assert out.shape == (2, 2)
    sf = kstwo_sf(d, 1000)
    assert out[0, 0] == math.log10(sf[0, 0]) and out[1, 1] == -np.inf
    assert np.isfinite(out[1, 0]) and sf[1, 0] > 0
