"""The progress line `iclpipe learn` prints after each ICL/IPCL iteration."""

from __future__ import annotations

from iclpipe.cli.learn import iteration_line


def test_iteration_line_shows_metrics_and_the_forward_steps_diagnostics() -> None:
    ppo = {
        "iteration": 2,
        "cmse": 0.0125,
        "nad": None,
        "satisfaction": 0.5,
        "rl_final_mean_return": 12.5,
        "rl_final_mean_cost": 0.25,
        "rl_final_approx_kl": 0.0012,
        "rl_final_clip_fraction": 0.125,
        "rl_final_entropy": 0.5,
        "rl_final_explained_variance": None,
        "seconds": 4.4,
    }
    assert iteration_line(ppo) == (
        "iteration 2: cmse 0.0125 nad - sat 0.50 | rl ret 12.5 cost 0.25 kl 1.2e-03 "
        "clip 0.12 ent 0.5 ev - (4 s)"
    )
    # A tabular forward step (no PPO epochs): the metrics alone.
    tabular = {"iteration": 1, "cmse": 0.5, "nad": 1.0, "satisfaction": 1.0, "seconds": 0.6}
    assert iteration_line(tabular) == "iteration 1: cmse 0.5 nad 1 sat 1.00 (1 s)"
