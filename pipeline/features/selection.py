"""The feature-selection stage: rank the state-action features a learned constraint needs.

Expert rows are labelled 0 and nominal rows 1 (thesis 6.4.2, one example per state-action
pair). `ks2st` ranks features by the two-sample KS p-value of their expert vs nominal values
(ascending, ties by statistic descending) and selects the prefix whose p-values are <= alpha;
with ICL it follows Algorithm 7 (`iclpipe.features.conditional`). The MI baselines rank by
their criterion on discretized features and select the picks, in order, while each passes a
permutation test at level alpha (`iclpipe.features.information.PermutationTest`; with
`permutations=0`, while the criterion is > 0, scikit-feature's rule). `max_features` caps the
selection in every case; the ranking always lists every feature (with ICL: every round run).

Nulls (absent values, e.g. no car in front): KS drops a feature's null rows in each data set
separately; the MI methods give null its own symbol; the ICL rounds' cells put null in a group
of its own. A feature that is null in every row of one data set is an error. NaN and infinite
values are not absent values but bad ones: an error naming the feature, or with
`drop_nonfinite` those rows are dropped and counted.

The ranking object (ranking.json, the CLI's --json) is described by
`schemas/ranking.v1.json` (`format` "iclpipe.ranking", `format_version` 1).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import polars as pl

from iclpipe.errors import IclpipeError
from iclpipe.features.conditional import (
    CONTINUOUS_BINS,
    Column,
    NominalSampler,
    Rounds,
    Table,
    nonfinite_error,
    rows,
    run_rounds,
)
from iclpipe.features.information import METHODS as MI_METHODS
from iclpipe.features.information import (
    PermutationTest,
    SymbolData,
    discretize,
    min_permutations,
    rank_mi,
)
from iclpipe.features.ks import (
    KsResult,
    default_workers,
    ks_2samp_many,
    log10_p_value,
    rejection_threshold,
)
from iclpipe.store import Store
from iclpipe.store.atomic import atomic_dir, check_target, input_paths

METHODS: tuple[str, ...] = ("ks2st", *MI_METHODS)
DEPENDENCE_NOTE = (
    "rows of one trajectory are not independent: p-values rank features, they are not "
    "calibrated error probabilities"
)
KS_NULLS = "KS2ST drops each feature's null rows in each store separately"
ICL_NULLS = KS_NULLS + "; in the ICL rounds' cells a null is a group of its own"
MI_NULLS = "null (absent) values form a symbol of their own"
TOP_FIGURE = 6
FORMAT = "iclpipe.ranking"
FORMAT_VERSION = 1
SCHEMA_FILE = "ranking.v1.json"
"""The JSON Schema of the ranking object, in `iclpipe.schemas`."""
RESULT_KEYS = (
    "format",
    "format_version",
    "method",
    "alpha",
    "bins",
    "n_expert",
    "n_nominal",
    "ranking",
    "selected",
    "details",
)
"""The keys of the ranking object (ranking.json and the CLI's --json), in order."""
DISCRETE_DTYPES = frozenset({"int32", "int64", "bool", "string"})


@dataclass(frozen=True)
class FeatureSelectionParams:
    """Parameters of `select_features` (JSON-able; the DAG hashes them)."""

    expert: str = field(metadata={"input": True})
    """Trajectory store of expert demonstrations (label 0)."""
    nominal: str = field(metadata={"input": True})
    """Trajectory store of nominal behaviour, e.g. an unconstrained policy (label 1)."""
    features: tuple[str, ...] | None = None
    """Features to rank; None: every state and action feature both stores share."""
    method: str = "ks2st"
    """`ks2st`, `cife`, `disr`, `cmim`, `mrmr` or `jmi`."""
    alpha: float = 0.01
    """Level of the stop rule: KS2ST selection stops at the first feature with p-value > alpha,
    MI selection at the first pick whose permutation p-value is > alpha."""
    bins: int | str = 10
    """MI methods: equal-frequency bins per numeric feature, or `raw` (one symbol per value)."""
    max_features: int | None = None
    """Select at most this many features (with ICL: run at most this many rounds)."""
    with_icl: bool = False
    """KS2ST with ICL (Algorithm 7): new nominal data from ICL on the selected features."""
    env: str | None = None
    """Environment id the ICL rounds train in (needed with `with_icl`)."""
    seed: int = 0
    """Seed of the ICL rounds and of the MI permutation test."""
    icl_iterations: int | None = None
    """ICL iterations per round (None: the env family's thesis setting)."""
    icl_rl_epochs: int | None = None
    """PPO epochs per ICL iteration (None: the env family's thesis setting)."""
    icl_episodes: int | None = None
    """Rollouts of each round's ICL agent (None: as many episodes as the nominal store has)."""
    icl_mixture_trajectories: int | None = None
    """Mixture trajectories drawn per adjustment step of each round's ICL (None: ICL's 50).
    On MuJoCo these rollouts are most of a round's cost (25 x 50 trajectories of 500 steps
    per iteration against 80k steps of PPO)."""
    until: tuple[str, ...] | None = None
    """With ICL: stop the rounds once all these features are picked (the thesis's protocol for
    Ant and HalfCheetah, where ranking all 121 features would cost 120 ICL runs)."""
    env_store: str | None = field(default=None, metadata={"input": True})
    """Driving envs: the highD/exiD store the rounds' env is built from (None: the one the
    expert store's rollouts were driven in, from its provenance)."""
    full_order: bool = False
    """With ICL: keep running rounds after a pick's p-value exceeds alpha. By default the
    rounds stop there (Algorithm 7's stopping criterion) and that round's scores order the
    rest: the selection is the same and the rounds after it would each cost an ICL run."""
    permutations: int = 99
    """MI methods: permutations in the test that stops the selection (`PermutationTest`);
    at least 1/alpha - 1. 0: no test, select while the criterion is > 0 (scikit-feature's
    rule, which never stops JMI, CMIM or DISR: their criteria are never negative)."""
    drop_nonfinite: bool = False
    """Drop the rows where a ranked feature is NaN or infinite (counted in the output) instead
    of refusing the data."""

    def __post_init__(self) -> None:
        if self.features is not None:
            object.__setattr__(self, "features", tuple(self.features))
            if not self.features:
                raise IclpipeError(
                    "features is an empty list",
                    "name at least one feature, or leave it out to use all shared ones",
                )
        if self.method not in METHODS:
            raise IclpipeError(
                f"method {self.method!r} is not known", f"use one of {', '.join(METHODS)}"
            )
        if not (isinstance(self.alpha, int | float) and 0.0 < float(self.alpha) < 1.0):
            raise IclpipeError(
                f"alpha = {self.alpha!r} is outside (0, 1)", "use a level such as 0.01 or 0.05"
            )
        if isinstance(self.bins, str):
            if self.bins != "raw":
                raise IclpipeError(f"bins = {self.bins!r}", "use a whole number >= 2 or `raw`")
        elif isinstance(self.bins, bool) or not isinstance(self.bins, int) or self.bins < 2:
            raise IclpipeError(f"bins = {self.bins!r}", "use a whole number >= 2 or `raw`")
        if self.max_features is not None and self.max_features < 1:
            raise IclpipeError(f"max_features = {self.max_features}", "use a whole number >= 1")
        if self.with_icl and self.method != "ks2st":
            raise IclpipeError(
                f"with_icl is defined for ks2st only, not {self.method}",
                "use --method ks2st with --with-icl",
            )
        if self.with_icl and not self.env:
            raise IclpipeError(
                "with_icl needs the environment the ICL rounds train in", "pass --env ENV"
            )
        if self.until is not None:
            object.__setattr__(self, "until", tuple(self.until))
            if not self.until:
                raise IclpipeError(
                    "until is an empty list", "name the features to stop at, or leave it out"
                )
            if not self.with_icl:
                raise IclpipeError(
                    "until applies to the ICL rounds only", "add --with-icl, or leave --until out"
                )
        if self.full_order and not self.with_icl:
            raise IclpipeError(
                "full_order applies to the ICL rounds only",
                "add --with-icl, or leave --full-order out",
            )
        if (
            isinstance(self.permutations, bool)
            or not isinstance(self.permutations, int)
            or self.permutations < 0
        ):
            raise IclpipeError(
                f"permutations = {self.permutations!r}",
                "use a whole number >= 0 (0: no permutation test)",
            )
        if self.method in MI_METHODS and 0 < self.permutations < min_permutations(self.alpha):
            raise IclpipeError(
                f"{self.permutations} permutations cannot show significance at alpha = "
                f"{self.alpha}: the smallest permutation p-value is 1/{self.permutations + 1}",
                f"use at least {min_permutations(self.alpha)} permutations, or a larger alpha",
            )
        for name in ("icl_iterations", "icl_rl_epochs", "icl_episodes", "icl_mixture_trajectories"):
            value = getattr(self, name)
            if value is not None and (
                isinstance(value, bool) or not isinstance(value, int) or value < 1
            ):
                raise IclpipeError(
                    f"{name} = {value!r}", "use a whole number >= 1, or leave it out"
                )


class IclTrainer(Protocol):
    """Trains ICL on `selected` features and returns rollouts of the constrained agent."""

    def __call__(
        self, params: FeatureSelectionParams, selected: tuple[str, ...]
    ) -> pl.DataFrame: ...


_icl_trainer: IclTrainer | None = None


def register_icl_trainer(trainer: IclTrainer | None) -> None:
    """Install a trainer that `with_icl` uses for new nominal data instead of the default
    (`iclpipe.features.icl_rounds.icl_nominal_rollouts`: ICL, then rollouts of its agent);
    None restores the default."""
    global _icl_trainer
    _icl_trainer = trainer


def _icl() -> IclTrainer:
    if _icl_trainer is None:
        from iclpipe.features.icl_rounds import icl_nominal_rollouts

        return icl_nominal_rollouts
    return _icl_trainer


def _trainer_sampler(
    params: FeatureSelectionParams, features: list[str], dropped: dict[str, Any]
) -> NominalSampler:
    """New nominal rows from the ICL trainer; rows dropped for NaN/inf go to `dropped` by round."""
    trainer = _icl()

    def sample(selected: tuple[str, ...]) -> Table:
        round_no = len(selected) + 1
        table, bad = table_from_frame(
            trainer(params, selected),
            features,
            where=f"the nominal rollouts of ICL round {round_no}",
            drop_nonfinite=params.drop_nonfinite,
        )
        if bad.rows:
            dropped[str(round_no)] = bad.as_json()
        return table

    return sample


def resolve_features(
    expert: Store, nominal: Store, requested: tuple[str, ...] | None, method: str
) -> tuple[list[str], list[str]]:
    """The features to rank and a list of notes (e.g. features left out and why)."""
    ex = {f.name: f for f in expert.features}
    no = {f.name: f for f in nominal.features}
    has = (
        f"expert store {expert.path} has: {', '.join(ex) or 'no features'}; "
        f"nominal store {nominal.path} has: {', '.join(no) or 'no features'}"
    )
    notes: list[str] = []
    if requested is None:
        names = [
            n
            for n in expert.feature_names(("state", "action"))
            if n in no and no[n].role in ("state", "action")
        ]
        if not names:
            raise IclpipeError(
                "the expert and nominal stores share no state or action feature", has
            )
        if method == "ks2st":
            strings = [n for n in names if ex[n].dtype == "string" or no[n].dtype == "string"]
            names = [n for n in names if n not in strings]
            if strings:
                notes.append(f"left out string features (no order for KS): {', '.join(strings)}")
            if not names:
                raise IclpipeError(
                    "the shared features are all strings, which KS2ST cannot rank",
                    "use an MI method, e.g. --method cmim",
                )
    else:
        names = list(dict.fromkeys(requested))
        missing = [n for n in names if n not in ex or n not in no]
        if missing:
            raise IclpipeError(f"feature(s) {', '.join(missing)} are not in both stores", has)
        if method == "ks2st":
            strings = [n for n in names if ex[n].dtype == "string" or no[n].dtype == "string"]
            if strings:
                raise IclpipeError(
                    f"feature(s) {', '.join(strings)} are strings, which KS2ST cannot rank",
                    "leave them out or use an MI method",
                )
    for n in names:
        if (ex[n].dtype == "string") != (no[n].dtype == "string"):
            raise IclpipeError(
                f"feature {n!r} is {ex[n].dtype} in the expert store but {no[n].dtype} in the nominal store",
                "make both stores write it with the same dtype",
            )
    return names, notes


def _table(df: pl.DataFrame) -> Table:
    out: dict[str, Column] = {}
    for name in df.columns:
        s = df[name]
        null = s.is_null().to_numpy() if s.null_count() else None
        filled = (
            s
            if null is None
            else s.fill_null(False if s.dtype == pl.Boolean else "" if s.dtype == pl.String else 0)
        )
        out[name] = Column(filled.to_numpy(), null)
    return out


@dataclass(frozen=True)
class Dropped:
    """Rows dropped for NaN or infinite values (`drop_nonfinite`)."""

    rows: int = 0
    features: dict[str, int] = field(default_factory=dict)
    """Feature -> rows where it was NaN or infinite (a row may count for several)."""

    def as_json(self) -> dict[str, Any]:
        return {"rows": self.rows, "features": dict(self.features)}


def _nonfinite_counts(df: pl.DataFrame, features: list[str]) -> dict[str, int]:
    out: dict[str, int] = {}
    for name in features:
        s = df[name]
        if not s.dtype.is_float():
            continue
        total = s.sum()
        # NaN and inf propagate through a sum (nulls are skipped): a finite sum proves the
        # column finite in one pass; only a sum that is not (or overflowed) is counted.
        if isinstance(total, int | float) and math.isfinite(total):
            continue
        count = int((~s.is_finite()).fill_null(False).sum())
        if count:
            out[name] = count
    return out


def _finite(
    df: pl.DataFrame, features: list[str], where: str, drop: bool
) -> tuple[pl.DataFrame, Dropped]:
    """`df` without NaN or infinite feature values: an error, or with `drop` without those rows."""
    counts = _nonfinite_counts(df, features)
    if not counts:
        return df, Dropped()
    if not drop:
        raise nonfinite_error(counts, df.height, where)
    bad = pl.any_horizontal([(~pl.col(c).is_finite()).fill_null(False) for c in counts])
    kept = df.filter(~bad)
    if kept.height == 0:
        raise IclpipeError(
            f"every row of {where} has a NaN or infinite value (in {', '.join(counts)})",
            "fix the data, or leave those features out with --features",
        )
    return kept, Dropped(df.height - kept.height, counts)


def load_table(
    store: Store, features: list[str], role: str, *, drop_nonfinite: bool = False
) -> tuple[Table, Dropped]:
    """The features of a store as a table, and the rows dropped for NaN/inf (`_finite`)."""
    if store.info.steps == 0:
        raise IclpipeError(
            f"the {role} store {store.path} has no steps", "ingest data into it first"
        )
    df = store.steps(columns=features)
    if df.height == 0:
        raise IclpipeError(
            f"the {role} store {store.path} has no steps", "ingest data into it first"
        )
    df, dropped = _finite(df, features, f"the {role} store {store.path}", drop_nonfinite)
    nulls = [n for n in features if df[n].null_count() == df.height]
    if nulls:
        raise IclpipeError(
            f"feature(s) {', '.join(nulls)} are null in every row of the {role} store {store.path}",
            "leave them out with --features, or fix the store",
        )
    return _table(df), dropped


def table_from_frame(
    df: pl.DataFrame,
    features: list[str],
    *,
    where: str = "the nominal rollouts",
    drop_nonfinite: bool = False,
) -> tuple[Table, Dropped]:
    """A table of the given features of a steps frame (nominal data from a trainer)."""
    missing = [f for f in features if f not in df.columns]
    if missing:
        raise IclpipeError(
            f"nominal rollouts lack feature(s) {', '.join(missing)}",
            "the ICL trainer must return every ranked feature",
        )
    kept, dropped = _finite(df.select(features), features, where, drop_nonfinite)
    return _table(kept), dropped


@dataclass(frozen=True)
class RankEntry:
    rank: int
    feature: str
    score: float | None
    """MI methods: the criterion value when picked (nats; DISR: a sum of ratios)."""
    statistic: float | None
    """KS2ST: the KS statistic (with ICL: of the candidate's worst cell)."""
    p_value: float | None
    """KS2ST: the KS p-value; MI methods: the permutation p-value of a tested pick."""
    log10_p_value: float | None = None
    """log10 of the p-value, computed in logs where the p-value is below the double range."""
    p_value_underflow: bool = False
    """True when the p-value is below the smallest normal double (then p_value is 0 or a
    subnormal number, and log10_p_value is the value to read)."""
    selected: bool = False


def _ks_fields(res: KsResult) -> tuple[dict[str, Any], dict[str, Any]]:
    """The entry fields (p-value and its log10) and the details of one KS result."""
    log = log10_p_value(res)
    fields = {
        "p_value": res.p_value,
        "log10_p_value": log.log10_p_value if math.isfinite(log.log10_p_value) else None,
        "p_value_underflow": log.underflow,
    }
    details: dict[str, Any] = {
        "n_expert": res.n_x,
        "n_nominal": res.n_y,
        "p_value_method": "exact" if res.exact else "asymptotic",
    }
    if log.method is not None:
        details["log10_p_value_method"] = log.method
    return fields, details


def _ks_entries(
    expert: Table, nominal: Table, features: list[str]
) -> tuple[list[RankEntry], dict[str, Any]]:
    xs = [expert[f].values[expert[f].present()] for f in features]
    ys = [nominal[f].values[nominal[f].present()] for f in features]
    results = ks_2samp_many(xs, ys, workers=default_workers())
    order = sorted(
        range(len(features)), key=lambda k: (results[k].p_value, -results[k].statistic, k)
    )
    entries: list[RankEntry] = []
    details: dict[str, Any] = {}
    for r, k in enumerate(order):
        fields, details[features[k]] = _ks_fields(results[k])
        entries.append(RankEntry(r + 1, features[k], None, results[k].statistic, **fields))
    return entries, {f: details[f] for f in features}


def _icl_entries(
    rounds: Rounds, discrete: dict[str, bool]
) -> tuple[list[RankEntry], dict[str, Any]]:
    entries: list[RankEntry] = []
    details: dict[str, Any] = {}
    for r, p in enumerate(rounds.picks):
        fields, extra = _ks_fields(p.ks)
        entries.append(RankEntry(r + 1, p.feature, None, p.statistic, **fields))
        details[p.feature] = {
            "cells": p.n_cells,
            "round": p.round,
            **extra,
            "conditioning": "one group per value"
            if discrete[p.feature]
            else f"{CONTINUOUS_BINS} equal-width bins",
        }
    return entries, details


def _mi_entries(
    expert: Table, nominal: Table, features: list[str], params: FeatureSelectionParams
) -> tuple[list[RankEntry], dict[str, Any], int]:
    """Entries, details and how many of the first entries are selected."""
    bins = params.bins
    codes, cards, details = [], [], {}
    for f in features:
        e, n = expert[f], nominal[f]
        values = np.concatenate((e.values, n.values))
        null = np.concatenate((~e.present(), ~n.present()))
        d = discretize(
            values, null if null.any() else None, bins if isinstance(bins, int) else "raw"
        )
        codes.append(d.codes)
        cards.append(d.cardinality)
        details[f] = {"symbols": d.cardinality, "discretization": d.how}
    y = np.concatenate(
        (np.zeros(rows(expert), dtype=np.int64), np.ones(rows(nominal), dtype=np.int64))
    )
    test = (
        PermutationTest(params.permutations, float(params.alpha), params.seed)
        if params.permutations
        else None
    )
    ranking = rank_mi(
        SymbolData(np.vstack(codes), np.array(cards, dtype=np.int64), y),
        params.method,
        test=test,
        select_at_most=params.max_features,
    )
    entries = []
    for r, (k, s) in enumerate(zip(ranking.order, ranking.scores, strict=True)):
        if r < len(ranking.tests):
            t = ranking.tests[r]
            entries.append(RankEntry(r + 1, features[k], s, None, t.p_value, math.log10(t.p_value)))
            details[features[k]].update(
                {
                    "p_value_method": "permutation",
                    "permutations": t.permutations,
                    "permutations_reaching_score": t.exceeded,
                }
            )
        else:
            entries.append(RankEntry(r + 1, features[k], s, None, None))
    return entries, details, ranking.n_selected


def _selected_ks(entries: list[RankEntry], alpha: float, cap: int | None) -> int:
    """How many of the first entries KS2ST selects: while p-value <= alpha, at most `cap`."""
    count = 0
    for e in entries:
        if (cap is not None and count >= cap) or e.p_value is None or e.p_value > alpha:
            break
        count += 1
    return count


def _discrete(expert: Store, features: list[str]) -> dict[str, bool]:
    kinds = {f.name: f.dtype for f in expert.features}
    return {f: kinds[f] in DISCRETE_DTYPES for f in features}


def _check_env_features(env: str, features: list[str]) -> None:
    """ICL's rollouts must hold every ranked feature: fail before any training if they cannot."""
    from iclpipe.envs.registry import get_spec, resolve_env_id

    spec = get_spec(resolve_env_id(env))
    missing = [f for f in features if f not in spec.feature_names]
    if missing:
        raise IclpipeError(
            f"feature(s) {', '.join(missing)} are not features of {spec.id}, so ICL's rollouts in it "
            "cannot supply them",
            f"rank only features of {spec.id} ({', '.join(spec.feature_names)}) with --features, "
            "or pass the env the stores were recorded in",
        )


def _stop_rule(params: FeatureSelectionParams) -> str:
    ks = params.method == "ks2st"
    if ks:
        rule = f"selection stops at the first feature with p-value > {params.alpha}"
    elif params.permutations:
        rule = (
            "a pick is selected while its criterion beats the best candidate's criterion with "
            f"the label and the selected features permuted together, in {params.permutations} "
            f"seeded permutations (seed {params.seed}; permutation p-value <= {params.alpha}); "
            "selection stops at the first pick that does not"
        )
    else:
        rule = (
            "selection stops at the first feature whose criterion value is <= 0 (no permutation "
            "test: JMI, CMIM and DISR never stop this way)"
        )
    return (
        rule
        + (f", and after {params.max_features} features" if params.max_features else "")
        + (
            f"; the ICL rounds stop once {', '.join(params.until)} are picked"
            if params.until
            else ""
        )
        + (
            "; the ICL rounds stop at the first pick with p-value > alpha, whose round orders the rest"
            if params.with_icl and not params.full_order
            else ""
        )
    )


def _dropped_note(role: str, dropped: Dropped) -> str:
    per = ", ".join(f"{f}: {k:,}" for f, k in dropped.features.items())
    return f"dropped {dropped.rows:,} {role} row(s) with NaN or infinite values ({per})"


def rank_features(
    params: FeatureSelectionParams, *, sampler: NominalSampler | None = None
) -> tuple[dict[str, Any], Table, Table]:
    """The ranking object (see `select_features`) and the expert and nominal tables it used.

    `sampler` replaces the registered ICL trainer for `with_icl` (tests, custom pipelines).
    """
    default_icl = params.with_icl and sampler is None and _icl_trainer is None and bool(params.env)
    if default_icl:
        from iclpipe.envs.registry import resolve_env_id

        resolve_env_id(str(params.env))  # an unknown env fails before any data is read
    expert_store, nominal_store = Store(params.expert), Store(params.nominal)
    features, notes = resolve_features(expert_store, nominal_store, params.features, params.method)
    if default_icl:
        _check_env_features(str(params.env), features)
    drop = params.drop_nonfinite
    expert, dropped_e = load_table(expert_store, features, "expert", drop_nonfinite=drop)
    nominal, dropped_n = load_table(nominal_store, features, "nominal", drop_nonfinite=drop)
    for role, dropped in (("expert", dropped_e), ("nominal", dropped_n)):
        if dropped.rows:
            notes.append(_dropped_note(role, dropped))
    dropped_rounds: dict[str, Any] = {}
    extra: dict[str, Any] = {}
    ks = params.method == "ks2st"
    if ks and params.with_icl:
        discrete = _discrete(expert_store, features)
        rounds = run_rounds(
            expert,
            nominal,
            features,
            discrete,
            sampler if sampler is not None else _trainer_sampler(params, features, dropped_rounds),
            limit=params.max_features,
            workers=default_workers(),
            until=params.until,
            stop_above=None if params.full_order else params.alpha,
        )
        entries, details = _icl_entries(rounds, discrete)
        extra["rounds"] = {
            "run": rounds.rounds,
            "icl_trainings": rounds.trainings,
            "stopped": rounds.stopped,
        }
        notes.append(
            "with ICL: each statistic is the candidate's worst cell given the features picked before it"
        )
        for r, dropped_round in dropped_rounds.items():
            notes.append(
                f"dropped {dropped_round['rows']:,} row(s) with NaN or infinite values from the "
                f"nominal rollouts of ICL round {r}"
            )
    elif ks:
        entries, details = _ks_entries(expert, nominal, features)
    else:
        entries, details, n_selected = _mi_entries(expert, nominal, features, params)
    if ks:
        n_selected = _selected_ks(entries, float(params.alpha), params.max_features)
    entries = [
        RankEntry(**{**asdict(e), "selected": k < n_selected}) for k, e in enumerate(entries)
    ]
    n_e, n_n = rows(expert), rows(nominal)
    if ks:
        notes.append(
            f"standard rejection threshold at alpha={params.alpha}: D > {rejection_threshold(params.alpha, n_e, n_n):.6g} for all rows"
        )
        notes.append(DEPENDENCE_NOTE)
    if any(e.p_value_underflow for e in entries):
        notes.append(
            "a p-value below the double range (p_value_underflow) is reported as p_value 0 (or "
            "a subnormal number) with its log10 in log10_p_value; the ranking orders by p_value "
            "and then by statistic"
        )
    result: dict[str, Any] = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "method": params.method,
        "alpha": params.alpha if ks or params.permutations else None,
        "bins": None if ks else params.bins,
        "n_expert": n_e,
        "n_nominal": n_n,
        "ranking": [asdict(e) for e in entries],
        "selected": [e.feature for e in entries[:n_selected]],
    }
    if drop:
        extra["dropped_nonfinite"] = {
            "expert": dropped_e.as_json(),
            "nominal": dropped_n.as_json(),
            **({"rounds": dropped_rounds} if params.with_icl else {}),
        }
    info = {
        "params": asdict(params),
        "with_icl": params.with_icl,
        "nulls": (ICL_NULLS if params.with_icl else KS_NULLS) if ks else MI_NULLS,
        "stop_rule": _stop_rule(params),
        **extra,
        "notes": notes,
        "features": details,
    }
    return {**result, "details": info}, expert, nominal


def select_features(
    params: FeatureSelectionParams,
    out: Path | None = None,
    *,
    force: bool = False,
    sampler: NominalSampler | None = None,
) -> dict[str, Any]:
    """Rank the features; with `out`, also write out/ranking.json and out/ecdf.png atomically.

    Returns the ranking object of `schemas/ranking.v1.json`: {"format": "iclpipe.ranking",
    "format_version": 1, "method", "alpha", "bins", "n_expert", "n_nominal", "ranking":
    [{"rank", "feature", "score", "statistic", "p_value", "log10_p_value",
    "p_value_underflow", "selected"}], "selected", "details"}; ranking.json holds the same
    object.
    """
    if out is not None:
        # Refused before the ranking runs (an ICL round can take hours).
        check_target(out, replace=force, kind="ranking", inputs=input_paths(params))
    result, expert, nominal = rank_features(params, sampler=sampler)
    if out is not None:
        from iclpipe.report.ecdf import plot_ecdfs

        top = [e["feature"] for e in result["ranking"][:TOP_FIGURE]]
        with atomic_dir(out, replace=force, kind="ranking", inputs=input_paths(params)) as tmp:
            (tmp / "ranking.json").write_text(
                json.dumps(result, indent=2, allow_nan=False) + "\n", encoding="utf-8"
            )
            plot_ecdfs(
                tmp / "ecdf.png", expert, nominal, top, title=f"{params.method}: expert vs nominal"
            )
    return result
