"""Mutual-information feature selection on discretized features: CIFE, DISR, CMIM, MRMR, JMI.

All quantities are plug-in (count) estimates in nats over integer symbol codes. Every feature
is first turned into dense codes 0..K-1 (`discretize`), then all entropies come from
`np.bincount` over combined codes of all candidate features at once, so a ranking costs one
pass over the data per selected feature and no Python loop over rows.

With S the features selected so far and f a candidate (Brown et al., JMLR 2012):

- MRMR  J(f) = I(f;y) - 1/|S| sum_j I(f;f_j)
- CIFE  J(f) = I(f;y) - sum_j I(f;f_j) + sum_j I(f;f_j|y)
- JMI   J(f) = I(f;y) - 1/|S| sum_j (I(f;f_j) - I(f;f_j|y))
- CMIM  J(f) = min_j I(f;y|f_j)
- DISR  J(f) = sum_j I(f,f_j;y) / H(f,f_j,y)

With S empty every criterion is I(f;y). Ties go to the feature listed first.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

Method = Literal["cife", "disr", "cmim", "mrmr", "jmi"]
METHODS: tuple[str, ...] = ("cife", "disr", "cmim", "mrmr", "jmi")
Bins = int | Literal["raw"]

# Dense bincount while all candidates' joint cells fit in this many counters; beyond it
# (raw mode on continuous features) the symbols are counted by sorting instead.
_DENSE_CELLS = 1 << 24


@dataclass(frozen=True)
class Discretized:
    """One feature as dense symbol codes over the pooled rows (expert rows first)."""

    codes: NDArray[np.int64]
    """Shape (n_rows,), values 0..cardinality-1."""
    cardinality: int
    how: str
    """How the symbols were made, e.g. `10 equal-frequency bins`, `raw values`, `+ null`."""


def discretize(values: NDArray[Any], null: NDArray[np.bool_] | None, bins: Bins) -> Discretized:
    """Symbol codes of one feature.

    Nulls (absent values) get a symbol of their own. Booleans and strings keep one symbol per
    value. Numbers keep one symbol per distinct value with `bins="raw"` or when they have at
    most `bins` distinct values; otherwise they are cut into `bins` equal-frequency bins at the
    pooled sample quantiles (a value equal to an edge goes to the upper bin, so equal values
    always share a bin and bins may hold unequal counts when values repeat).
    """
    vals = np.asarray(values)
    n = vals.shape[0]
    present = np.ones(n, dtype=bool) if null is None else ~np.asarray(null, dtype=bool)
    codes = np.zeros(n, dtype=np.int64)
    kept = vals[present]
    how: str
    if kept.size == 0:
        card, how = 0, "all null"
    elif vals.dtype.kind in "fiu" and bins != "raw":
        distinct = np.unique(kept)
        if distinct.size <= int(bins):
            codes[present] = np.searchsorted(distinct, kept)
            card, how = int(distinct.size), f"{distinct.size} distinct values"
        else:
            ordered = np.sort(kept)
            cut = ordered[(np.arange(1, int(bins)) * ordered.size) // int(bins)]
            edges = np.unique(cut)
            raw = np.searchsorted(edges, kept, side="right")
            used, dense = np.unique(raw, return_inverse=True)
            codes[present] = dense
            card, how = int(used.size), f"{bins} equal-frequency bins ({used.size} non-empty)"
    else:
        distinct, inverse = np.unique(kept, return_inverse=True)
        codes[present] = inverse.reshape(-1)
        card, how = int(distinct.size), f"{distinct.size} raw values"
    if not present.all():
        codes[~present] = card
        card += 1
        how += " + null symbol"
    return Discretized(codes, max(card, 1), how)


@dataclass(frozen=True)
class SymbolData:
    """Discretized features and the label: expert rows y = 0, nominal rows y = 1."""

    codes: NDArray[np.int64]
    """Shape (n_features, n_rows)."""
    cards: NDArray[np.int64]
    """Shape (n_features,): number of symbols of each feature."""
    y: NDArray[np.int64]
    """Shape (n_rows,), 0 or 1."""

    def __post_init__(self) -> None:
        if self.codes.ndim != 2 or self.codes.shape[1] != self.y.shape[0]:
            raise ValueError(
                f"codes have shape {self.codes.shape} but y has {self.y.shape[0]} rows"
            )
        if self.cards.shape != (self.codes.shape[0],):
            raise ValueError(f"cards has shape {self.cards.shape}, codes {self.codes.shape}")

    @classmethod
    def from_columns(cls, columns: Sequence[NDArray[Any]], y: NDArray[Any]) -> SymbolData:
        """Already-discrete columns (any integer values) recoded densely."""
        codes, cards = [], []
        for col in columns:
            d = discretize(np.asarray(col), None, "raw")
            codes.append(d.codes)
            cards.append(d.cardinality)
        return cls(np.vstack(codes), np.array(cards, dtype=np.int64), np.asarray(y, dtype=np.int64))

    @property
    def n_features(self) -> int:
        return int(self.codes.shape[0])


def _xlogx_sum(counts: NDArray[np.int64]) -> NDArray[np.float64]:
    c = counts.astype(np.float64)
    return np.asarray(c * np.log(np.where(c > 0, c, 1.0)))


def entropy_rows(codes: NDArray[np.int64], cards: NDArray[np.int64]) -> NDArray[np.float64]:
    """Plug-in entropy (nats) of each row of `codes` (R, N), row r having symbols 0..cards[r]-1."""
    r, n = codes.shape
    if r == 0:
        return np.zeros(0)
    cards = np.asarray(cards, dtype=np.int64)
    total = int(cards.sum())
    if total <= _DENSE_CELLS:
        offsets = np.concatenate(([0], np.cumsum(cards)[:-1]))
        counts = np.bincount((codes + offsets[:, None]).ravel(), minlength=total)
        sums = np.add.reduceat(_xlogx_sum(counts), offsets)
    else:
        # Count runs of equal codes in each sorted row.
        ordered = np.sort(codes, axis=1)
        start = np.ones((r, n), dtype=bool)
        np.not_equal(ordered[:, 1:], ordered[:, :-1], out=start[:, 1:])
        flat = np.flatnonzero(start.ravel())
        lengths = np.diff(np.append(flat, r * n))
        sums = np.bincount(flat // n, weights=_xlogx_sum(lengths), minlength=r)
    return np.asarray(np.log(n) - sums / n)


def _combine(
    a: NDArray[np.int64], card_a: NDArray[np.int64], b: NDArray[np.int64], card_b: int
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Joint symbol codes of each row of `a` with the one variable `b`."""
    return a * card_b + b, card_a * card_b


@dataclass(frozen=True)
class _Pairwise:
    """Entropies of every candidate f jointly with one selected feature j."""

    h_fj: NDArray[np.float64]
    h_fjy: NDArray[np.float64]


class MiTerms:
    """Precomputed single-feature entropies and the pairwise terms with a selected feature."""

    def __init__(self, data: SymbolData) -> None:
        self.data = data
        y = data.y
        self.n_y = int(y.max()) + 1 if y.size else 1
        self.h_y = float(entropy_rows(y[None, :], np.array([self.n_y]))[0])
        self.h_f = entropy_rows(data.codes, data.cards)
        fy, fy_cards = _combine(data.codes, data.cards, y, self.n_y)
        self.h_fy = entropy_rows(fy, fy_cards)
        self.relevance = self.h_f + self.h_y - self.h_fy
        """I(f;y) of every feature."""

    def pairwise(
        self,
        candidates: NDArray[np.int64],
        j: int,
        perm: NDArray[np.intp] | None = None,
        codes: NDArray[np.int64] | None = None,
    ) -> _Pairwise:
        """H(f,f_j) and H(f,f_j,y); with `perm`, f_j and y are taken in that row order.
        `codes`: the candidates' codes when the caller already has them."""
        d = self.data
        c_j, y = (d.codes[j], d.y) if perm is None else (d.codes[j][perm], d.y[perm])
        own = d.codes[candidates] if codes is None else codes
        fj, fj_cards = _combine(own, d.cards[candidates], c_j, int(d.cards[j]))
        fjy, fjy_cards = _combine(fj, fj_cards, y, self.n_y)
        return _Pairwise(entropy_rows(fj, fj_cards), entropy_rows(fjy, fjy_cards))

    def terms(
        self,
        candidates: NDArray[np.int64],
        j: int,
        perm: NDArray[np.intp] | None = None,
        h_fy: NDArray[np.float64] | None = None,
        codes: NDArray[np.int64] | None = None,
    ) -> dict[str, NDArray[np.float64]]:
        """I(f;f_j), I(f;f_j|y), I(f,f_j;y), I(f;y|f_j) and H(f,f_j,y) for every candidate f.

        With `perm` (and `h_fy`, the candidates' H(f,y) for that order), the label and f_j
        are permuted together across the rows, the candidates are not (`permutation_test`).
        """
        pw = self.pairwise(candidates, j, perm, codes)
        if h_fy is None:
            h_fy = self.h_fy[candidates]
        return self.from_entropies(candidates, j, h_fy, pw.h_fj, pw.h_fjy)

    def from_entropies(
        self,
        candidates: NDArray[np.int64],
        j: int,
        h_fy: NDArray[np.float64],
        h_fj: NDArray[np.float64],
        h_fjy: NDArray[np.float64],
    ) -> dict[str, NDArray[np.float64]]:
        """The terms of `terms` from the candidates' joint entropies with y, f_j and both."""
        h_f = self.h_f[candidates]
        h_j, h_jy = float(self.h_f[j]), float(self.h_fy[j])
        return {
            "i_ff": h_f + h_j - h_fj,
            "i_ff_y": h_fy + h_jy - h_fjy - self.h_y,
            "i_pair_y": h_fj + self.h_y - h_fjy,
            "i_fy_j": h_fj + h_jy - h_fjy - h_j,
            "h_fjy": h_fjy,
        }


def _sr(i_pair_y: NDArray[np.float64], h_fjy: NDArray[np.float64]) -> NDArray[np.float64]:
    # H(f,f_j,y) = 0 only when all three are constant; then nothing is relevant.
    return np.divide(i_pair_y, h_fjy, out=np.zeros_like(i_pair_y), where=h_fjy > 0)


def _criterion(
    method: str, rel: NDArray[np.float64], per: Sequence[dict[str, NDArray[np.float64]]]
) -> NDArray[np.float64]:
    """The criterion from the relevance I(f;y) and the terms with each selected feature."""
    if not per:
        return rel
    s = len(per)
    red = np.sum([p["i_ff"] for p in per], axis=0)
    cred = np.sum([p["i_ff_y"] for p in per], axis=0)
    if method == "mrmr":
        return np.asarray(rel - red / s)
    if method == "cife":
        return np.asarray(rel - red + cred)
    if method == "jmi":
        return np.asarray(rel - (red - cred) / s)
    if method == "cmim":
        return np.asarray(np.min([p["i_fy_j"] for p in per], axis=0))
    if method == "disr":
        return np.asarray(np.sum([_sr(p["i_pair_y"], p["h_fjy"]) for p in per], axis=0))
    raise ValueError(f"unknown method {method!r}; use one of {', '.join(METHODS)}")


def _candidates(f: int, selected: Sequence[int]) -> NDArray[np.int64]:
    chosen = set(selected)
    return np.array([k for k in range(f) if k not in chosen], dtype=np.int64)


def score_candidates(terms: MiTerms, method: str, selected: Sequence[int]) -> NDArray[np.float64]:
    """The criterion of every feature given `selected` (NaN for the selected ones), from scratch."""
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; use one of {', '.join(METHODS)}")
    out = np.full(terms.data.n_features, np.nan)
    cand = _candidates(terms.data.n_features, selected)
    if cand.size:
        per = [terms.terms(cand, j) for j in selected]
        out[cand] = _criterion(method, terms.relevance[cand], per)
    return out


def _permuted_scores(
    terms: MiTerms,
    method: str,
    cand: NDArray[np.int64],
    codes: NDArray[np.int64],
    selected: Sequence[int],
    perm: NDArray[np.intp],
) -> NDArray[np.float64]:
    """The criterion of every candidate (`codes`: theirs) with the label and the selected
    features permuted together across the rows (the candidates keep their order)."""
    d = terms.data
    cards = d.cards[cand]
    y = d.y[perm]
    n_y = terms.n_y
    with_y = _joint_entropies(codes, cards, y, n_y, n_y)
    if with_y is None:  # too many cells to count densely: the general (sorting) path
        fy, fy_cards = _combine(codes, cards, y, n_y)
        h_fy = entropy_rows(fy, fy_cards)
    else:
        h_fy = with_y[0]
    rel = terms.h_f[cand] + terms.h_y - h_fy
    per = []
    for j in selected:
        card_z = int(d.cards[j]) * n_y
        both = _joint_entropies(codes, cards, d.codes[j][perm] * n_y + y, card_z, n_y)
        if both is None:
            per.append(terms.terms(cand, j, perm, h_fy, codes))
        else:
            per.append(terms.from_entropies(cand, j, h_fy, both[1], both[0]))
    return _criterion(method, rel, per)


def _joint_entropies(
    codes: NDArray[np.int64], cards: NDArray[np.int64], z: NDArray[np.int64], card_z: int, n_y: int
) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
    """H(f, z) and H(f, z // n_y) of every row f of `codes`, from one count of the joint cells
    (z's last factor is the label, z = u n_y + y); None when the cells are too many to count
    densely."""
    cells = cards * card_z
    total = int(cells.sum())
    if total > _DENSE_CELLS:
        return None
    n = z.shape[0]
    offsets = np.concatenate(([0], np.cumsum(cells)[:-1]))
    joint = codes * card_z
    joint += z
    joint += offsets[:, None]
    counts = np.bincount(joint.ravel(), minlength=total)
    h_full = np.log(n) - np.add.reduceat(_xlogx_sum(counts), offsets) / n
    # Cells of one candidate are f * card_z + u * n_y + y: summing runs of n_y drops y.
    marginal = counts.reshape(-1, n_y).sum(axis=1)
    h_marg = np.log(n) - np.add.reduceat(_xlogx_sum(marginal), offsets // n_y) / n
    return np.asarray(h_full), np.asarray(h_marg)


@dataclass(frozen=True)
class PermutationTest:
    """The stop rule of the greedy selection: a pick is selected only if it beats chance.

    What: the label and the selected features are permuted together across the rows
    (`permutations` times, seeded) and the best criterion among the remaining candidates is
    recomputed; p = (1 + g) / (1 + permutations), g the permutations whose best reaches the
    pick's criterion. Selected while p <= alpha; selection stops at the first pick that fails.
    Why the best candidate, not the pick's own permutations: the pick is the best of many, and
    the best of 100 noise features beats its own permutations at alpha 0.01 63% of the time.
    A pick that can no longer pass stops early, p then Besag and Clifford's g / (runs).
    """

    permutations: int = 99
    alpha: float = 0.01
    seed: int = 0

    def __post_init__(self) -> None:
        if self.permutations < 1 or self.allowed() < 0:
            raise ValueError(
                f"{self.permutations} permutations cannot give a p-value <= {self.alpha}; "
                f"use at least {min_permutations(self.alpha)}"
            )

    def allowed(self) -> int:
        """The most permutations that may reach the pick's criterion for it to be selected."""
        return math.floor(self.alpha * (self.permutations + 1) * (1 + 1e-12)) - 1


def min_permutations(alpha: float) -> int:
    """The fewest permutations whose smallest p-value, 1 / (1 + permutations), is <= alpha."""
    return max(1, math.ceil(1.0 / alpha - 1e-9) - 1)


@dataclass(frozen=True)
class PickTest:
    """The permutation test of one pick."""

    p_value: float
    permutations: int
    """Permutations run (fewer than asked when the pick failed early)."""
    exceeded: int
    """Permutations whose best candidate reached the pick's criterion."""
    selected: bool


def permutation_test(
    terms: MiTerms, method: str, selected: Sequence[int], test: PermutationTest, pick_no: int
) -> PickTest:
    """`PermutationTest` of the next pick given `selected` (the features picked before it)."""
    d = terms.data
    cand = _candidates(d.n_features, selected)
    codes = d.codes[cand]
    n = int(d.y.shape[0])
    identity = np.arange(n, dtype=np.intp)
    observed = float(np.max(_permuted_scores(terms, method, cand, codes, selected, identity)))
    tol = 1e-12 * max(1.0, abs(observed))
    rng = np.random.default_rng([test.seed % (1 << 64), pick_no])
    allowed = test.allowed()
    exceeded = 0
    for run in range(1, test.permutations + 1):
        perm = rng.permutation(n)
        best = float(np.max(_permuted_scores(terms, method, cand, codes, selected, perm)))
        if best >= observed - tol:
            exceeded += 1
            if exceeded > allowed:
                # Besag-Clifford's p, at least the full test's (1 + g) / (1 + B) > alpha.
                p = max(exceeded / run, (1 + exceeded) / (1 + test.permutations))
                return PickTest(p, run, exceeded, False)
    p = (1 + exceeded) / (1 + test.permutations)
    return PickTest(p, test.permutations, exceeded, p <= test.alpha)


@dataclass(frozen=True)
class MiRanking:
    order: list[int]
    """Feature indices in selection order (all features)."""
    scores: list[float]
    """The criterion value of each feature when it was picked."""
    n_selected: int = 0
    """How many of the first picks are selected (see `rank_mi`)."""
    tests: list[PickTest] = field(default_factory=list)
    """The permutation test of each tested pick, in order (the last may be the failed one)."""


def rank_mi(
    data: SymbolData,
    method: str,
    *,
    limit: int | None = None,
    test: PermutationTest | None = None,
    select_at_most: int | None = None,
) -> MiRanking:
    """Greedy forward selection by `method`, keeping running sums so each pick costs one pass.

    Selection: with `test`, the picks are tested in order and selected while they pass
    (`PermutationTest`); without, while their criterion is > 0 (scikit-feature's rule, which
    never stops JMI, CMIM or DISR: their criteria are never negative). At most
    `select_at_most` are selected (and tested). The order always covers `limit` picks.
    """
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; use one of {', '.join(METHODS)}")
    terms = MiTerms(data)
    f = data.n_features
    limit = f if limit is None else min(limit, f)
    cap = limit if select_at_most is None else min(select_at_most, limit)
    red, cred, disr = np.zeros(f), np.zeros(f), np.zeros(f)
    cmim = np.full(f, np.inf)
    remaining = np.ones(f, dtype=bool)
    order: list[int] = []
    scores: list[float] = []
    tests: list[PickTest] = []
    n_selected = 0
    selecting = cap > 0
    while len(order) < limit:
        s = len(order)
        if s == 0:
            score = terms.relevance.copy()
        elif method == "mrmr":
            score = terms.relevance - red / s
        elif method == "cife":
            score = terms.relevance - red + cred
        elif method == "jmi":
            score = terms.relevance - (red - cred) / s
        elif method == "cmim":
            score = cmim.copy()
        else:
            score = disr.copy()
        score[~remaining] = -np.inf
        pick = int(np.argmax(score))
        if selecting:
            if test is None:
                passed = bool(score[pick] > 0)
            else:
                tests.append(permutation_test(terms, method, order, test, len(order)))
                passed = tests[-1].selected
            n_selected += passed
            selecting = passed and n_selected < cap
        order.append(pick)
        scores.append(float(score[pick]))
        remaining[pick] = False
        if len(order) == limit:
            break
        cand = np.flatnonzero(remaining)
        t = terms.terms(cand, pick)
        red[cand] += t["i_ff"]
        cred[cand] += t["i_ff_y"]
        cmim[cand] = np.minimum(cmim[cand], t["i_fy_j"])
        disr[cand] += _sr(t["i_pair_y"], t["h_fjy"])
    return MiRanking(order, scores, n_selected, tests)
