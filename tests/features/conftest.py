from __future__ import annotations

import json
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from feature_stores import MakeStore, store_maker

from iclpipe import schemas
from iclpipe.features import selection


@pytest.fixture
def make_store(tmp_path: Path) -> MakeStore:
    return store_maker(tmp_path)


def assert_valid_ranking(obj: Any) -> None:
    """The ranking object against schemas/ranking.v1.json, and the rules no schema states."""
    problems = schemas.errors(selection.SCHEMA_FILE, obj)
    assert not problems, "\n".join(problems)
    ranking = obj["ranking"]
    assert [e["rank"] for e in ranking] == list(range(1, len(ranking) + 1))
    assert obj["selected"] == [e["feature"] for e in ranking if e["selected"]]
    # The selection is a prefix of the ranking.
    assert obj["selected"] == [e["feature"] for e in ranking[: len(obj["selected"])]]
    for e in ranking:
        assert (e["log10_p_value"] is None) == (e["p_value"] is None)
        if e["p_value"] is not None and not e["p_value_underflow"]:
            assert e["log10_p_value"] == pytest.approx(math.log10(e["p_value"]))


@pytest.fixture(autouse=True)
def _every_ranking_is_valid(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> Iterator[None]:
    """Every ranking a test computes (API or CLI) and every ranking.json it writes under its
    tmp_path is checked against the schema."""
    real = selection.rank_features

    def checked(*args: Any, **kwargs: Any) -> Any:
        out = real(*args, **kwargs)
        assert_valid_ranking(out[0])
        return out

    monkeypatch.setattr(selection, "rank_features", checked)
    yield
    for path in tmp_path.rglob("ranking.json"):
        assert_valid_ranking(json.loads(path.read_text(encoding="utf-8")))
