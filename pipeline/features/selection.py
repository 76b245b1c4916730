"""The feature-selection stage: rank the state-action features a learned constraint needs.

Expert rows are labelled 0 and nominal rows 1 (thesis 6.4.2, one example per state-action
pair). `ks2st` ranks features by the two-sample KS p-value of their expert vs nominal values
(ascending, ties by statistic descending) and selects the prefix whose p-values are <= alpha;
with ICL it follows Algorithm 7 (`iclpipe.features.conditional`). The MI baselines rank by
their criterion on discretized features and select the prefix with a positive criterion value
(the stopping rule of scikit-feature). `max_features` caps the selection in every case; the
ranking always lists every feature (with ICL: every round run).

Nulls (absent values): KS drops a feature's null rows in each data set separately; the MI
methods give null its own symbol. A feature that is null in every row of one data set is an
error.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import polars as pl

from iclpipe.errors import IclpipeError
from iclpipe.features.conditional import Column, NominalSampler, Pick, Table, rank_with_resampling
from iclpipe.features.information import METHODS as MI_METHODS
from iclpipe.features.information import SymbolData, discretize, rank_mi
from iclpipe.features.ks import default_workers, ks_2samp_many, rejection_threshold
from iclpipe.store import Store
from iclpipe.store.atomic import atomic_dir, check_target, input_paths

METHODS: tuple[str, ...] = ("ks2st", *MI_METHODS)
DEPENDENCE_NOTE = (
    "rows of one trajectory are not independent: p-values rank features, they are not "
    "calibrated error probabilities"
)
KS_NULLS = "KS2ST drops each feature's null rows in each store separately"
MI_NULLS = "null (absent) values form a symbol of their own"
TOP_FIGURE = 6
RESULT_KEYS = ("method", "alpha", "bins", "n_expert", "n_nominal", "ranking", "selected")
"""The keys of the ranking object (the CLI's --json); ranking.json adds "details"."""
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
    """KS2ST stopping level: selection stops at the first feature with p-value > alpha."""
    bins: int | str = 10
    """MI methods: equal-frequency bins per numeric feature, or `raw` (one symbol per value)."""
    max_features: int | None = None
    """Select at most this many features (with ICL: run at most this many rounds)."""
    with_icl: bool = False
    """KS2ST with ICL (Algorithm 7): new nominal data from ICL on the selected features."""
    env: str | None = None
    """Environment id the ICL rounds train in (needed with `with_icl`)."""
    seed: int = 0
    """Seed of the ICL rounds."""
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


def _trainer_sampler(params: FeatureSelectionParams, features: list[str]) -> NominalSampler:
    trainer = _icl()

    def sample(selected: tuple[str, ...]) -> Table:
        return table_from_frame(trainer(params, selected), features)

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


def load_table(store: Store, features: list[str], role: str) -> Table:
    if store.info.steps == 0:
        raise IclpipeError(
            f"the {role} store {store.path} has no steps", "ingest data into it first"
        )
    df = store.steps(columns=features)
    if df.height == 0:
        raise IclpipeError(
            f"the {role} store {store.path} has no steps", "ingest data into it first"
        )
    nulls = [n for n in features if df[n].null_count() == df.height]
    if nulls:
        raise IclpipeError(
            f"feature(s) {', '.join(nulls)} are null in every row of the {role} store {store.path}",
            "leave them out with --features, or fix the store",
        )
    return _table(df)


def table_from_frame(df: pl.DataFrame, features: list[str]) -> Table:
    """A table of the given features of a steps frame (nominal data from a trainer)."""
    missing = [f for f in features if f not in df.columns]
    if missing:
        raise IclpipeError(
            f"nominal rollouts lack feature(s) {', '.join(missing)}",
            "the ICL trainer must return every ranked feature",
        )
    return _table(df.select(features))


@dataclass(frozen=True)
class RankEntry:
    rank: int
    feature: str
    score: float | None
    statistic: float | None
    p_value: float | None


def _ks_entries(
    expert: Table, nominal: Table, features: list[str]
) -> tuple[list[RankEntry], dict[str, Any]]:
    xs = [expert[f].values[expert[f].present()] for f in features]
    ys = [nominal[f].values[nominal[f].present()] for f in features]
    results = ks_2samp_many(xs, ys, workers=default_workers())
    order = sorted(
        range(len(features)), key=lambda k: (results[k].p_value, -results[k].statistic, k)
    )
    entries = [
        RankEntry(r + 1, features[k], None, results[k].statistic, results[k].p_value)
        for r, k in enumerate(order)
    ]
    details = {
        features[k]: {
            "n_expert": results[k].n_x,
            "n_nominal": results[k].n_y,
            "p_value_method": "exact" if results[k].exact else "asymptotic",
        }
        for k in range(len(features))
    }
    return entries, details


def _mi_entries(
    expert: Table, nominal: Table, features: list[str], method: str, bins: int | str
) -> tuple[list[RankEntry], dict[str, Any]]:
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
    n_e = len(next(iter(expert.values())))
    y = np.concatenate(
        (np.zeros(n_e, dtype=np.int64), np.ones(len(next(iter(nominal.values()))), dtype=np.int64))
    )
    ranking = rank_mi(SymbolData(np.vstack(codes), np.array(cards, dtype=np.int64), y), method)
    entries = [
        RankEntry(r + 1, features[k], s, None, None)
        for r, (k, s) in enumerate(zip(ranking.order, ranking.scores, strict=True))
    ]
    return entries, details


def _selected(entries: list[RankEntry], method: str, alpha: float, cap: int | None) -> list[str]:
    out: list[str] = []
    for e in entries:
        if cap is not None and len(out) >= cap:
            break
        if method == "ks2st" and e.p_value is not None and e.p_value > alpha:
            break
        if method != "ks2st" and e.score is not None and e.score <= 0:
            break
        out.append(e.feature)
    return out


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
    expert = load_table(expert_store, features, "expert")
    nominal = load_table(nominal_store, features, "nominal")
    details: dict[str, Any]
    if params.method == "ks2st" and params.with_icl:
        picks: list[Pick] = rank_with_resampling(
            expert,
            nominal,
            features,
            _discrete(expert_store, features),
            sampler if sampler is not None else _trainer_sampler(params, features),
            limit=params.max_features,
            workers=default_workers(),
            until=params.until,
            stop_above=None if params.full_order else params.alpha,
        )
        entries = [
            RankEntry(r + 1, p.feature, None, p.statistic, p.p_value) for r, p in enumerate(picks)
        ]
        details = {p.feature: {"cells": p.n_cells, "round": p.round} for p in picks}
        notes.append(
            "with ICL: each statistic is the candidate's worst cell given the features picked before it"
        )
    elif params.method == "ks2st":
        entries, details = _ks_entries(expert, nominal, features)
    else:
        entries, details = _mi_entries(expert, nominal, features, params.method, params.bins)
    ks = params.method == "ks2st"
    n_e, n_n = expert_store.info.steps, nominal_store.info.steps
    if ks:
        notes.append(
            f"standard rejection threshold at alpha={params.alpha}: D > {rejection_threshold(params.alpha, n_e, n_n):.6g} for all rows"
        )
        notes.append(DEPENDENCE_NOTE)
    result: dict[str, Any] = {
        "method": params.method,
        "alpha": params.alpha if ks else None,
        "bins": None if ks else params.bins,
        "n_expert": n_e,
        "n_nominal": n_n,
        "ranking": [asdict(e) for e in entries],
        "selected": _selected(entries, params.method, params.alpha, params.max_features),
    }
    extra = {
        "params": asdict(params),
        "with_icl": params.with_icl,
        "nulls": KS_NULLS if ks else MI_NULLS,
        "stop_rule": (
            f"selection stops at the first feature with p-value > {params.alpha}"
            if ks
            else "selection stops at the first feature whose criterion value is <= 0"
        )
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
        ),
        "notes": notes,
        "features": details,
    }
    return {**result, "details": extra}, expert, nominal


def select_features(
    params: FeatureSelectionParams,
    out: Path | None = None,
    *,
    force: bool = False,
    sampler: NominalSampler | None = None,
) -> dict[str, Any]:
    """Rank the features; with `out`, also write out/ranking.json and out/ecdf.png atomically.

    Returns {"method", "alpha", "bins", "n_expert", "n_nominal", "ranking": [{"rank",
    "feature", "score", "statistic", "p_value"}], "selected", "details"}; ranking.json holds
    the same object.
    """
    if out is not None:
        # Refused before the ranking runs (an ICL round can take hours).
        check_target(out, replace=force, kind="ranking", inputs=input_paths(params))
    result, expert, nominal = rank_features(params, sampler=sampler)
    if out is not None:
        from iclpipe.report.ecdf import plot_ecdfs

        top = [e["feature"] for e in result["ranking"][:TOP_FIGURE]]
        with atomic_dir(out, replace=force, kind="ranking", inputs=input_paths(params)) as tmp:
            (tmp / "ranking.json").write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
            plot_ecdfs(
                tmp / "ecdf.png", expert, nominal, top, title=f"{params.method}: expert vs nominal"
            )
    return result
