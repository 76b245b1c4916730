"""Algorithm 7's conditioning on selected features, with a synthetic nominal sampler."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
import scipy.stats

from iclpipe.errors import IclpipeError
from iclpipe.features.conditional import (
    Column,
    Rounds,
    Table,
    cell_ids,
    conditional_scores,
    run_rounds,
)
from iclpipe.features.ks import ks_2samp


def _table(**cols: np.ndarray) -> dict[str, Column]:
    return {k: Column(v) for k, v in cols.items()}


def test_cells_continuous_bins_discrete_groups_and_nulls() -> None:
    # Continuous: 5 equal-width bins over [min, max] of the pooled unique values, top value in
    # the last bin. Discrete: one group per value. Null: a group of its own.
    e = {"c": Column(np.array([0.0, 1.9, 2.0, 10.0])), "d": Column(np.array([3, 3, 7, 7]))}
    n = {
        "c": Column(
            np.array([4.0, 6.0, 7.9, 8.0, 0.0]), np.array([False, False, False, False, True])
        ),
        "d": Column(np.array([7, 3, 5, 7, 3])),
    }
    discrete = {"c": False, "d": True}
    ids_e, ids_n, k = cell_ids(e, n, ["c"], discrete)
    # bins [0,2), [2,4), [4,6), [6,8), [8,10]; the null nominal row is a sixth group.
    assert (ids_e.tolist(), ids_n.tolist(), k) == ([0, 0, 1, 4], [2, 3, 3, 4, 5], 6)
    ids_e, ids_n, k = cell_ids(e, n, ["d"], discrete)
    assert (ids_e.tolist(), ids_n.tolist(), k) == ([0, 0, 2, 2], [2, 0, 1, 2, 0], 3)
    both_e, both_n, k = cell_ids(e, n, ["c", "d"], discrete)
    pairs = sorted(set(zip([0, 0, 1, 4, 2, 3, 3, 4, 5], [0, 0, 2, 2, 2, 0, 1, 2, 0], strict=True)))
    assert k == len(pairs)
    got = list(both_e) + list(both_n)
    want = [
        pairs.index(p)
        for p in zip([0, 0, 1, 4, 2, 3, 3, 4, 5], [0, 0, 2, 2, 2, 0, 1, 2, 0], strict=True)
    ]
    assert got == want
    _, _, k0 = cell_ids(e, n, [], discrete)
    assert k0 == 1


def test_worst_cell_score_against_brute_force() -> None:
    rng = np.random.default_rng(0)
    n_e, n_n = 400, 300
    e = _table(s=rng.integers(0, 3, n_e), f=rng.normal(size=n_e))
    n = _table(s=rng.integers(0, 4, n_n), f=rng.normal(size=n_n))
    n["f"] = Column(n["f"].values + 0.5 * (n["s"].values == 1))  # differs in cell s=1 only
    scores, cells = conditional_scores(e, n, ["f"], ["s"], {"s": True, "f": False})
    assert cells == 4
    best = (0.0, 1.0)
    for v in range(4):
        x = e["f"].values[e["s"].values == v]
        y = n["f"].values[n["s"].values == v]
        if x.size and y.size:
            r = scipy.stats.ks_2samp(x, y)
            best = max(best, (float(r.statistic), float(r.pvalue)), key=lambda t: (t[0], -t[1]))
    assert (scores["f"].statistic, scores["f"].p_value) == pytest.approx(best, abs=1e-12)
    y1 = n["f"].values[n["s"].values == 1]
    assert scores["f"].statistic == pytest.approx(
        scipy.stats.ks_2samp(e["f"].values[e["s"].values == 1], y1).statistic
    )


def test_cells_missing_a_class_score_zero_one() -> None:
    e = _table(s=np.zeros(50, dtype=np.int64), f=np.arange(50.0))
    n = _table(s=np.ones(50, dtype=np.int64), f=np.arange(50.0) + 100)
    scores, cells = conditional_scores(e, n, ["f"], ["s"], {"s": True, "f": False})
    assert cells == 2
    assert (scores["f"].statistic, scores["f"].p_value) == (0.0, 1.0)
    nulls = {
        "s": Column(np.zeros(50, dtype=np.int64)),
        "f": Column(np.arange(50.0), np.ones(50, dtype=bool)),
    }
    scores, _ = conditional_scores(nulls, n, ["f"], [], {"s": True, "f": False})
    assert (scores["f"].statistic, scores["f"].p_value) == (0.0, 1.0)


def _bogus_world(rng: np.random.Generator, n: int, constrained: set[str]) -> Table:
    """x is limited to [0, 1] by the expert's constraint, v to N(0, 1); x_bogus copies x."""
    x = rng.uniform(0, 1 if "x" in constrained or "x_bogus" in constrained else 2, n)
    return _table(
        x=x,
        x_bogus=x + rng.normal(0, 1e-3, n),
        v=rng.normal(0 if "v" in constrained else 0.6, 1, n),
        w=rng.normal(0, 1, n),
    )


def _bogus_case(seed: int) -> tuple[list[str], dict[str, bool], Table, Table]:
    """Features, their discreteness, expert data (x and v constrained) and nominal data."""
    rng = np.random.default_rng(seed)
    features = ["x", "x_bogus", "v", "w"]
    return (
        features,
        dict.fromkeys(features, False),
        _bogus_world(rng, 2000, {"x", "v"}),
        _bogus_world(rng, 2000, set()),
    )


def _recording_sampler(calls: list[tuple[str, ...]]) -> Callable[[tuple[str, ...]], Table]:
    """Nominal data from an agent constrained on the selected features; records each call."""

    def sampler(selected: tuple[str, ...]) -> Table:
        calls.append(selected)
        return _bogus_world(np.random.default_rng(len(calls)), 2000, set(selected))

    return sampler


def test_bogus_copy_falls_behind_with_resampling() -> None:
    """Thesis Table 6.2 in miniature: without ICL x and its copy come first; with nominal data
    from an agent that respects the constraint on the selected features, the copy falls back."""
    features, discrete, expert, nominal = _bogus_case(1)
    calls: list[tuple[str, ...]] = []
    sampler = _recording_sampler(calls)

    def never(selected: tuple[str, ...]) -> Table:
        raise AssertionError("plain KS2ST must not resample")

    plain = run_rounds(expert, nominal, features, discrete, never, limit=1).picks
    scores, _ = conditional_scores(expert, nominal, features, [], discrete)
    assert {plain[0].feature} <= {"x", "x_bogus"}
    no_icl = sorted(features, key=lambda f: (scores[f].p_value, -scores[f].statistic))
    assert set(no_icl[:2]) == {"x", "x_bogus"}

    picks = run_rounds(expert, nominal, features, discrete, sampler).picks
    order = [p.feature for p in picks]
    assert set(order[:1]) <= {"x", "x_bogus"}
    assert order[1] == "v"
    assert order.index("x_bogus" if order[0] == "x" else "x") >= 2
    assert calls == [tuple(order[:k]) for k in range(1, 4)]
    assert picks[0].n_cells == 1 and picks[1].n_cells == 5


def test_resampled_data_is_checked() -> None:
    rng = np.random.default_rng(2)
    expert = _bogus_world(rng, 100, {"x"})
    nominal = _bogus_world(rng, 100, set())
    features = ["x", "v"]
    with pytest.raises(IclpipeError, match="lacks feature"):
        run_rounds(
            expert,
            nominal,
            features,
            dict.fromkeys(features, False),
            lambda s: _table(x=np.ones(5)),
        )
    with pytest.raises(IclpipeError, match="no rows"):
        run_rounds(
            expert,
            nominal,
            features,
            dict.fromkeys(features, False),
            lambda s: _table(x=np.ones(0), v=np.ones(0)),
        )


def test_until_stops_the_rounds_once_its_features_are_picked() -> None:
    features, discrete, expert, nominal = _bogus_case(3)
    calls: list[tuple[str, ...]] = []
    sampler = _recording_sampler(calls)

    picks = run_rounds(expert, nominal, features, discrete, sampler, until=["v"]).picks
    order = [p.feature for p in picks]
    # v comes second (test above), so exactly one resampling round runs and nothing after v.
    assert order[-1] == "v" and len(order) == 2
    assert calls == [tuple(order[:1])]
    with pytest.raises(IclpipeError, match="not ranked: nope"):
        run_rounds(expert, nominal, features, discrete, sampler, until=["nope"])


def test_stop_above_ends_the_rounds_and_orders_the_rest_by_the_last_round() -> None:
    features, discrete, expert, nominal = _bogus_case(3)
    calls: list[tuple[str, ...]] = []

    def matching(selected: tuple[str, ...]) -> Table:
        # An agent that now behaves like the expert: no feature differs any more.
        calls.append(selected)
        return _bogus_world(np.random.default_rng(99), 2000, set(features))

    picks = run_rounds(expert, nominal, features, discrete, matching, stop_above=0.01).picks
    assert calls == [(picks[0].feature,)]
    assert [p.round for p in picks] == [1] + [2] * (len(features) - 1)
    assert sorted(p.feature for p in picks) == sorted(features)
    last = picks[1:]
    assert all(p.p_value > 0.01 for p in last[:1])
    keys = [(p.p_value, -p.statistic) for p in last]
    assert keys == sorted(keys)
    capped = run_rounds(
        expert, nominal, features, discrete, matching, stop_above=0.01, limit=2
    ).picks
    assert [p.feature for p in capped] == [p.feature for p in picks[:2]]


# ---- Algorithm 7's control flow: which rounds run, what each costs, why they stop


@pytest.mark.parametrize(
    ("kw", "rounds", "stopped"),
    [
        ({}, 4, "all ranked"),  # every feature ranked: 4 rounds, 3 trainings
        ({"limit": 2}, 2, "limit"),
        ({"until": ["v"]}, 2, "until"),  # v is the second pick (test above)
        ({"stop_above": 0.01}, 3, "insignificant"),  # x, v, then nothing differs any more
    ],
)
def test_rounds_run_and_why_they_stop(kw: dict[str, object], rounds: int, stopped: str) -> None:
    features, discrete, expert, nominal = _bogus_case(3)
    calls: list[tuple[str, ...]] = []
    res = run_rounds(expert, nominal, features, discrete, _recording_sampler(calls), **kw)  # type: ignore[arg-type]
    assert isinstance(res, Rounds)
    assert (res.rounds, res.stopped) == (rounds, stopped)
    assert res.trainings == rounds - 1 == len(calls)
    order = [p.feature for p in res.picks]
    # Round r trains on the r - 1 features picked before it, and only then.
    assert calls == [tuple(order[:k]) for k in range(1, rounds)]
    assert [p.round for p in res.picks[:rounds]] == list(range(1, rounds + 1))
    if stopped == "insignificant":
        last = res.picks[rounds - 1]
        assert last.p_value > 0.01 and all(p.p_value <= 0.01 for p in res.picks[: rounds - 1])
        assert len(res.picks) == len(features)  # the last round orders the rest
        assert {p.round for p in res.picks[rounds - 1 :]} == {rounds}
    assert (
        run_rounds(
            expert,
            nominal,
            features,
            discrete,
            _recording_sampler([]),
            **kw,  # type: ignore[arg-type]
        ).picks
        == res.picks
    )


def test_first_round_is_plain_ks2st_and_picks_carry_their_cell() -> None:
    features, discrete, expert, nominal = _bogus_case(4)
    res = run_rounds(expert, nominal, features, discrete, _recording_sampler([]), limit=2)
    first = res.picks[0]
    ref = ks_2samp(expert[first.feature].values, nominal[first.feature].values)
    assert (first.statistic, first.p_value, first.n_expert, first.n_nominal) == (
        ref.statistic,
        ref.p_value,
        2000,
        2000,
    )
    assert first.ks == ref
    second = res.picks[1]
    assert second.n_cells == 5 and 0 < second.n_expert < 2000 and 0 < second.n_nominal <= 2000


def test_nan_in_a_table_names_the_feature() -> None:
    features, discrete, expert, nominal = _bogus_case(5)
    bad = dict(expert)
    values = expert["v"].values.copy()
    values[[1, 2]] = [np.nan, np.inf]
    bad["v"] = Column(values)
    with pytest.raises(IclpipeError, match=r"expert data \(2,000 rows\): feature 'v' in 2 rows"):
        run_rounds(bad, nominal, features, discrete, _recording_sampler([]))

    def nan_sampler(selected: tuple[str, ...]) -> Table:
        table = dict(_bogus_world(np.random.default_rng(0), 100, set(selected)))
        w = table["w"].values.copy()
        w[0] = np.nan
        table["w"] = Column(w)
        return table

    with pytest.raises(IclpipeError, match=r"nominal data for x.*'w' in 1 row"):
        run_rounds(expert, nominal, features, discrete, nan_sampler)
