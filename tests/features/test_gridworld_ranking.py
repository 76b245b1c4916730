"""The chapter 6 gridworld check on data from `ingest rollouts` (soft expert vs soft nominal).

Without ICL (the full ICL rounds take minutes and run in benchmarks/reproduce_features.py):
KS2ST puts the two position features before the action, as thesis Table 6.4 does.
"""

from __future__ import annotations

from pathlib import Path

from iclpipe.demos.rollouts import RolloutsParams, ingest_rollouts
from iclpipe.features.selection import FeatureSelectionParams, select_features


def test_ks2st_ranks_row_and_col_before_the_action(tmp_path: Path) -> None:
    expert, nominal = tmp_path / "expert", tmp_path / "nominal"
    ingest_rollouts(
        RolloutsParams("GridworldA", policy="expert", episodes=400, seed=0, solver="soft"), expert
    )
    ingest_rollouts(
        RolloutsParams("GridworldA", policy="unconstrained", episodes=400, seed=1, solver="soft"),
        nominal,
    )
    result = select_features(FeatureSelectionParams(str(expert), str(nominal), method="ks2st"))
    order = [r["feature"] for r in result["ranking"]]
    assert set(order[:2]) == {"row", "col"} and order[2] == "action"
    assert result["ranking"][2]["p_value"] > result["ranking"][1]["p_value"]
