"""KS2ST with ICL (thesis Algorithm 7): rank features conditioned on the ones already selected.

Each round pools expert rows (label 0) and the current nominal rows (label 1) and splits them
into cells by the selected features: a continuous feature into 5 equal-width bins over the
range of its unique values, a discrete one (integer, boolean, string) into one group per
value, a null into a group of its own. A candidate is scored by the cell where its expert and
nominal values differ most (the largest KS statistic, with that cell's p-value); a cell that
lacks expert or nominal rows scores (0, 1). The candidate with the smallest p-value (ties: the
largest statistic, then the one listed first) is selected, and a callback produces new nominal
rows for the enlarged selection (in the thesis: ICL retrained on the selected features, then
its agent rolled out). With nothing selected this is plain KS2ST on the given nominal rows.

Stopping (Algorithm 7, line 13): a round whose pick has a p-value above alpha ends the rounds
(`stop_above`); its pick and the features still unranked are ordered by that round's scores and
none of them is selected. The rounds also end when every feature is ranked, after `limit`
picks, or once every feature of `until` is picked; `run_rounds` says which and how many rounds
(nominal data sets) it scored, one ICL training fewer than that.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from iclpipe import progress
from iclpipe.errors import IclpipeError
from iclpipe.features.ks import KsResult, ks_2samp_many, order_codes

CONTINUOUS_BINS = 5


@dataclass(frozen=True)
class Column:
    """One feature's values in one data set; `null` marks absent values (None: none absent)."""

    values: NDArray[Any]
    null: NDArray[np.bool_] | None = None

    def __post_init__(self) -> None:
        if self.null is not None and self.null.shape != self.values.shape:
            raise ValueError(
                f"null mask {self.null.shape} does not match values {self.values.shape}"
            )

    def __len__(self) -> int:
        return int(self.values.shape[0])

    def present(self) -> NDArray[np.bool_]:
        return np.ones(len(self), dtype=bool) if self.null is None else ~self.null


Table = Mapping[str, Column]
"""Feature name -> column, all columns of one data set with the same number of rows."""

NominalSampler = Callable[[tuple[str, ...]], Table]
"""Selected features -> new nominal rows (every feature) from an agent constrained on them."""


@dataclass(frozen=True)
class Pick:
    feature: str
    statistic: float
    p_value: float
    n_cells: int
    """Cells the pooled rows were split into for this pick."""
    round: int = 1
    """The round whose nominal data scored it (after an alpha stop, several picks share one)."""
    n_expert: int = 0
    """Expert rows in the cell that scored it (0: no cell held both classes)."""
    n_nominal: int = 0
    """Nominal rows in that cell."""
    exact: bool = True
    """Whether its p-value is the exact one (else the asymptotic one)."""

    @property
    def ks(self) -> KsResult:
        """The pick's score as a KS result (for `ks.log10_p_value`)."""
        return KsResult(self.statistic, self.p_value, self.n_expert, self.n_nominal, self.exact)


StopReason = Literal["insignificant", "limit", "until", "all ranked"]


@dataclass(frozen=True)
class Rounds:
    """What `run_rounds` did."""

    picks: list[Pick]
    rounds: int
    """Rounds run, i.e. nominal data sets scored (the given one, then one per ICL training)."""
    stopped: StopReason
    """insignificant: a pick's p-value exceeded alpha (Algorithm 7's stopping criterion);
    limit: `limit` picks; until: every feature of `until` picked; all ranked: none left."""

    @property
    def trainings(self) -> int:
        """Calls of the nominal sampler (ICL trainings): one per round after the first."""
        return max(self.rounds - 1, 0)


def rows(table: Table) -> int:
    lengths = {len(c) for c in table.values()}
    if len(lengths) > 1:
        raise ValueError(f"columns of one table differ in length: {sorted(lengths)}")
    return lengths.pop() if lengths else 0


def _pooled(expert: Column, nominal: Column, discrete: bool) -> NDArray[Any]:
    """Expert then nominal values; integers of two dtypes that numpy would pool as float64
    (int64 with uint64), which merges distinct large values, as order-preserving codes."""
    a, b = expert.values, nominal.values
    if discrete and a.dtype.kind in "iu" and b.dtype.kind in "iu" and a.dtype != b.dtype:
        a, b = order_codes(a, b)
    return np.concatenate((a, b))


def _groups(
    expert: Column, nominal: Column, discrete: bool
) -> tuple[NDArray[np.int64], NDArray[np.int64], int]:
    """Group codes of one selected feature for expert and nominal rows, and how many groups."""
    n_e = len(expert)
    values = _pooled(expert, nominal, discrete)
    present = np.concatenate((expert.present(), nominal.present()))
    codes = np.zeros(values.shape[0], dtype=np.int64)
    kept = values[present]
    n_groups = 0
    if kept.size:
        uniq = np.unique(kept)
        if discrete:
            codes[present] = np.searchsorted(uniq, kept)
            n_groups = int(uniq.size)
        elif uniq.size == 1:
            n_groups = 1
        else:
            edges = np.linspace(float(uniq[0]), float(uniq[-1]), CONTINUOUS_BINS + 1)
            # Interior edges only: the top value lands in the last bin (np.histogram's rule).
            codes[present] = np.searchsorted(edges[1:-1], kept.astype(np.float64), side="right")
            n_groups = CONTINUOUS_BINS
    if not present.all():
        codes[~present] = n_groups
        n_groups += 1
    return codes[:n_e], codes[n_e:], max(n_groups, 1)


def cell_ids(
    expert: Table, nominal: Table, selected: Sequence[str], discrete: Mapping[str, bool]
) -> tuple[NDArray[np.int64], NDArray[np.int64], int]:
    """Dense cell index of every expert and nominal row under the selected features."""
    ids_e = np.zeros(rows(expert), dtype=np.int64)
    ids_n = np.zeros(rows(nominal), dtype=np.int64)
    for name in selected:
        g_e, g_n, k = _groups(expert[name], nominal[name], discrete[name])
        ids_e = ids_e * k + g_e
        ids_n = ids_n * k + g_n
        # Re-densify so the combined index never overflows with many selected features.
        _, inverse = np.unique(np.concatenate((ids_e, ids_n)), return_inverse=True)
        inverse = inverse.reshape(-1)
        ids_e, ids_n = inverse[: ids_e.size], inverse[ids_e.size :]
    n_cells = int(max(ids_e.max(initial=-1), ids_n.max(initial=-1))) + 1
    return ids_e, ids_n, max(n_cells, 1)


def _split(ids: NDArray[np.int64], n_cells: int) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Row order grouped by cell and the start of each cell in it (length n_cells + 1)."""
    order = np.argsort(ids, kind="stable")
    bounds = np.searchsorted(ids[order], np.arange(n_cells + 1))
    return order, bounds


def conditional_scores(
    expert: Table,
    nominal: Table,
    candidates: Sequence[str],
    selected: Sequence[str],
    discrete: Mapping[str, bool],
    *,
    workers: int = 1,
) -> tuple[dict[str, KsResult], int]:
    """Worst-cell KS result of every candidate given the selected features, and the cell count."""
    ids_e, ids_n, n_cells = cell_ids(expert, nominal, selected, discrete)
    order_e, bounds_e = _split(ids_e, n_cells)
    order_n, bounds_n = _split(ids_n, n_cells)
    xs: list[NDArray[Any]] = []
    ys: list[NDArray[Any]] = []
    owner: list[tuple[str, int]] = []
    empty: dict[str, bool] = {}
    for name in candidates:
        col_e, col_n = expert[name], nominal[name]
        pres_e, pres_n = col_e.present(), col_n.present()
        empty[name] = True
        for cell in range(n_cells):
            rows_e = order_e[bounds_e[cell] : bounds_e[cell + 1]]
            rows_n = order_n[bounds_n[cell] : bounds_n[cell + 1]]
            rows_e = rows_e[pres_e[rows_e]]
            rows_n = rows_n[pres_n[rows_n]]
            if rows_e.size == 0 or rows_n.size == 0:
                continue  # a cell missing one class scores (0, 1)
            xs.append(col_e.values[rows_e])
            ys.append(col_n.values[rows_n])
            owner.append((name, cell))
    results = ks_2samp_many(xs, ys, workers=workers)
    best: dict[str, KsResult] = {}
    for (name, _cell), res in zip(owner, results, strict=True):
        empty[name] = False
        cur = best.get(name)
        if cur is None or (res.statistic, -res.p_value) > (cur.statistic, -cur.p_value):
            best[name] = res
    for name in candidates:
        if empty[name]:
            best[name] = KsResult(0.0, 1.0, 0, 0, True)
    return best, n_cells


def nonfinite_rows(table: Table, features: Sequence[str]) -> dict[str, int]:
    """Feature -> rows holding NaN or an infinity (nulls excluded), for features that have any."""
    out: dict[str, int] = {}
    for name in features:
        col = table[name]
        if col.values.dtype.kind != "f":
            continue
        bad = ~np.isfinite(col.values)
        if col.null is not None:
            bad &= ~col.null
        count = int(np.count_nonzero(bad))
        if count:
            out[name] = count
    return out


def nonfinite_error(counts: Mapping[str, int], n_rows: int, where: str) -> IclpipeError:
    """The two-part error for NaN or infinite feature values (see `nonfinite_rows`)."""
    listed = ", ".join(
        f"{name!r} in {k:,} row{'s' if k != 1 else ''}" for name, k in counts.items()
    )
    return IclpipeError(
        f"NaN or infinite values in {where} ({n_rows:,} rows): feature {listed}",
        "the rankings need finite values: fix the data (`iclpipe store validate` lists them in a "
        "store), write absent values as null (nulls are ranked as absent values), or drop those "
        "rows with --drop-nonfinite (drop_nonfinite=True)",
    )


def _check_table(table: Table, features: Sequence[str], what: str) -> None:
    missing = [f for f in features if f not in table]
    if missing:
        raise IclpipeError(
            f"{what} lacks feature(s) {', '.join(missing)}",
            "the nominal sampler must return every feature being ranked",
        )
    if rows(table) == 0:
        raise IclpipeError(f"{what} has no rows", "the nominal sampler must return rollout rows")
    bad = nonfinite_rows(table, features)
    if bad:
        raise nonfinite_error(bad, rows(table), what)


def run_rounds(
    expert: Table,
    nominal: Table,
    features: Sequence[str],
    discrete: Mapping[str, bool],
    sample_nominal: NominalSampler,
    *,
    limit: int | None = None,
    workers: int = 1,
    on_pick: Callable[[int, Pick], None] | None = None,
    until: Sequence[str] | None = None,
    stop_above: float | None = None,
) -> Rounds:
    """Algorithm 7: pick features one by one, new nominal rows from `sample_nominal` each round.

    Runs until every feature is ranked, or `limit` picks, or every feature of `until` is picked
    (each round after the first costs a call of `sample_nominal`, in the thesis an ICL training
    run). With `stop_above` (Algorithm 7's stopping criterion, the thesis's alpha): once a
    round's best p-value exceeds it, the rounds stop and that round's scores order the features
    still unranked, so the full order is reported without a training run per feature.
    """
    _check_table(expert, features, "the expert data")
    _check_table(nominal, features, "the nominal data")
    remaining = list(features)
    selected: list[str] = []
    picks: list[Pick] = []
    limit = len(features) if limit is None else min(limit, len(features))
    current = nominal
    wanted = set(until or ())
    unknown = sorted(wanted - set(features))
    if unknown:
        raise IclpipeError(
            f"until names features that are not ranked: {', '.join(unknown)}",
            f"name features among: {', '.join(features)}",
        )
    round_no = 0
    stopped: StopReason = "all ranked"
    with progress.task("KS2ST rounds", total=limit, unit="features") as bar:
        while remaining:
            if len(picks) >= limit:
                stopped = "limit"
                break
            if wanted and wanted <= set(selected):
                stopped = "until"
                break
            if selected:
                current = sample_nominal(tuple(selected))
                _check_table(current, features, f"the nominal data for {', '.join(selected)}")
            scores, n_cells = conditional_scores(
                expert, current, remaining, selected, discrete, workers=workers
            )
            # Smallest p-value, then largest statistic, then listed first.
            ordered = sorted(
                remaining,
                key=lambda f: (scores[f].p_value, -scores[f].statistic, remaining.index(f)),
            )
            round_no = len(selected) + 1
            insignificant = stop_above is not None and scores[ordered[0]].p_value > stop_above
            for name in ordered if insignificant else ordered[:1]:
                if len(picks) >= limit:
                    break
                res = scores[name]
                pick = Pick(
                    name, res.statistic, res.p_value, n_cells, round_no, res.n_x, res.n_y, res.exact
                )
                picks.append(pick)
                bar.advance(info=f"round {round_no}: {name} (p {res.p_value:.2g})")
                if on_pick is not None:
                    on_pick(len(picks), pick)
                selected.append(name)
                remaining.remove(name)
            if insignificant:
                stopped = "insignificant"
                break
    return Rounds(picks, round_no, stopped)
