"""KS2ST with real ICL rounds: `iclpipe select-features --with-icl --env GridworldA`, tiny effort."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from iclpipe.cli.app import run
from iclpipe.envs.registry import get_spec, make_batched
from iclpipe.features.icl_rounds import rollout_frame
from iclpipe.features.selection import FeatureSelectionParams, register_icl_trainer
from iclpipe.rl.buffers import collect_episodes

GRID = "iclpipe/GridworldA-v0"


@pytest.fixture(scope="module")
def gridworld_stores(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("icl_rounds")
    expert, nominal = root / "expert", root / "nominal"
    assert (
        run(
            [
                "ingest",
                "rollouts",
                "--env",
                "GridworldA",
                "--policy",
                "expert",
                "--episodes",
                "20",
                "--out",
                str(expert),
            ]
        )
        == 0
    )
    assert (
        run(
            [
                "ingest",
                "rollouts",
                "--env",
                "GridworldA",
                "--policy",
                "random",
                "--episodes",
                "20",
                "--out",
                str(nominal),
            ]
        )
        == 0
    )
    return expert, nominal


def test_rollout_frame_has_every_feature_of_every_real_step() -> None:
    spec = get_spec(GRID)
    venv = make_batched(GRID, 4, seed=3, autoreset_mode="Disabled")
    rng = np.random.default_rng(0)
    try:
        batch = collect_episodes(
            venv, lambda obs, t: rng.integers(0, 8, len(obs)), 4, spec.horizon, seed=3
        )
    finally:
        venv.close()
    frame = rollout_frame(spec, batch)
    assert frame.columns == ["episode", "step", *spec.feature_names]
    assert frame.height == int(batch.mask.sum())
    first = frame.filter(frame["episode"] == 0)
    assert first["step"].to_list() == list(range(int(batch.lengths[0])))
    np.testing.assert_array_equal(first["action"].to_numpy(), batch.actions[0, : batch.lengths[0]])
    np.testing.assert_array_equal(first["row"].to_numpy(), batch.obs[0, : batch.lengths[0], 0])


def test_cli_with_icl_trains_icl_on_the_selected_features(
    gridworld_stores: tuple[Path, Path],
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import iclpipe.constraints.icl as icl

    register_icl_trainer(None)  # the default: real ICL
    seen: list[tuple[str, ...]] = []
    real = icl.learn_icl

    def spy(params: icl.IclParams, steps: object, **kw: object) -> icl.IclResult:
        seen.append(tuple(params.input_features))
        result = real(params, steps, **kw)  # type: ignore[arg-type]
        assert callable(result.policy.act_fn)
        return result

    monkeypatch.setattr(icl, "learn_icl", spy)
    expert, nominal = gridworld_stores
    out_dir = tmp_path / "ranking"
    code = run(
        [
            "select-features",
            "--expert",
            str(expert),
            "--nominal",
            str(nominal),
            "--with-icl",
            "--env",
            "GridworldA",
            "--icl-iterations",
            "1",
            "--rl-epochs",
            "2",
            "--icl-episodes",
            "8",
            "--max-features",
            "2",
            "--json",
            "--out",
            str(out_dir),
        ]
    )
    obj = json.loads(capsys.readouterr().out)
    assert code == 0
    ranked = [e["feature"] for e in obj["ranking"]]
    assert len(ranked) == 2 and set(ranked) <= {"row", "col", "action"}
    assert seen == [(ranked[0],)]  # one ICL round, on the first pick only
    details = json.loads((out_dir / "ranking.json").read_text())["details"]
    assert details["with_icl"] is True
    assert details["features"][ranked[1]]["cells"] >= 2  # conditioned on the first pick
    # The rounds Algorithm 7 ran are reported, in --json too.
    assert obj["details"]["rounds"] == details["rounds"]
    assert details["rounds"]["run"] == 2 and details["rounds"]["icl_trainings"] == 1
    assert details["rounds"]["stopped"] in ("limit", "insignificant")
    assert [details["features"][f]["round"] for f in ranked] == [1, 2]


def test_icl_effort_params_reach_the_trainer(gridworld_stores: tuple[Path, Path]) -> None:
    from iclpipe.features import icl_rounds

    expert, nominal = gridworld_stores
    params = FeatureSelectionParams(
        str(expert),
        str(nominal),
        with_icl=True,
        env="GridworldA",
        icl_iterations=1,
        icl_rl_epochs=1,
        icl_episodes=3,
        seed=2,
        icl_mixture_trajectories=4,
    )
    assert icl_rounds._round_settings(params) == {"mixture_trajectories": 4}
    assert icl_rounds._round_settings(replace(params, icl_mixture_trajectories=None)) == {}
    torch.manual_seed(0)
    frame = icl_rounds.icl_nominal_rollouts(params, ("row",))
    assert frame["episode"].n_unique() == 3
    assert set(get_spec(GRID).feature_names) <= set(frame.columns)


def test_rounds_use_the_soft_solver_when_the_nominal_store_did(tmp_path: Path) -> None:
    from iclpipe.constraints.icl import IclParams
    from iclpipe.features.icl_rounds import _forward_like
    from iclpipe.store import Store

    soft, lp = tmp_path / "soft", tmp_path / "lp"
    assert (
        run(
            [
                "ingest",
                "rollouts",
                "--env",
                "GridworldA",
                "--policy",
                "unconstrained",
                "--solver",
                "soft",
                "--temperature",
                "0.07",
                "--episodes",
                "3",
                "--out",
                str(soft),
            ]
        )
        == 0
    )
    assert (
        run(
            [
                "ingest",
                "rollouts",
                "--env",
                "GridworldA",
                "--policy",
                "expert",
                "--solver",
                "lp",
                "--episodes",
                "3",
                "--out",
                str(lp),
            ]
        )
        == 0
    )
    like = _forward_like(Store(soft))
    assert like == {"rl_algorithm": "soft", "soft_temperature": 0.07, "soft_step_penalty": 0.01}
    assert _forward_like(Store(lp)) == {}
    # The soft forward step runs inside ICL (one tiny iteration).
    from iclpipe.constraints.icl import learn_icl

    steps = Store(lp).steps(columns=["episode", "step", "row", "col"])
    result = learn_icl(
        IclParams(
            GRID,
            seed=0,
            features=("row", "col"),
            iterations=1,
            adjust_outer=1,
            adjust_inner=1,
            flow_epochs=1,
            eval_episodes=5,
            **like,
        ),
        steps,
    )
    assert result.policy is not None
