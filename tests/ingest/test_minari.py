"""`iclpipe ingest minari` and `iclpipe export minari`, round-tripped through Minari itself."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

minari = pytest.importorskip("minari")
pytest.importorskip("jax")  # Minari's DataCollector needs it (minari[create], in the dev extra)

from iclpipe.cli.app import run  # noqa: E402
from iclpipe.store import Store  # noqa: E402


@pytest.fixture
def root(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A Minari datasets root of the test's own, so nothing is written under ~."""
    path = tmp_path / "minari"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(path))
    return path


@pytest.fixture
def cartpole(root: Path) -> str:
    """Three episodes of random CartPole-v1 actions recorded by Minari's DataCollector."""
    env = minari.DataCollector(gym.make("CartPole-v1"))
    env.action_space.seed(0)
    env.reset(seed=0)
    done = 0
    while done < 3:
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            done += 1
            env.reset(seed=done)
    with pytest.warns(UserWarning):  # Minari asks for author, e-mail, ... when left unset
        env.create_dataset(dataset_id="cartpole/random-v0", algorithm_name="random")
    env.close()
    return "cartpole/random-v0"


def _ok(capsys: pytest.CaptureFixture[str], *args: str) -> dict[str, object]:
    code = run([*args, "--json"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    out: dict[str, object] = json.loads(captured.out)
    return out


def test_round_trip_gives_back_the_same_episodes(
    cartpole: str, root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    store = tmp_path / "store"
    summary = _ok(capsys, "ingest", "minari", cartpole, "--out", str(store))
    assert summary["features"] == ["obs_0", "obs_1", "obs_2", "obs_3", "action"]
    original = minari.load_dataset(cartpole)
    s = Store(store)
    assert (s.info.episodes, s.info.steps) == (3, original.total_steps)
    steps = s.steps()
    first = original[0]
    # Step k is observation k and action k; the last observation is the episode's final_*.
    np.testing.assert_array_equal(
        steps.filter(episode=0).select("obs_0", "obs_1", "obs_2", "obs_3").to_numpy(),
        first.observations[:-1],
    )
    assert str(steps["obs_0"].dtype) == "Float32"  # the space's dtype, exactly
    finals = s.episodes().filter(episode=0).select("final_obs_0", "final_obs_3").row(0)
    assert finals == (first.observations[-1][0], first.observations[-1][3])
    exported = _ok(capsys, "export", "minari", str(store), "--dataset-id", "iclpipe/cartpole-rt-v0")
    assert exported["path"] == str(root / "iclpipe/cartpole-rt-v0")
    assert exported["episodes_cut"] == 0
    back = minari.load_dataset("iclpipe/cartpole-rt-v0")
    assert back.observation_space == original.observation_space
    assert back.action_space == original.action_space
    assert back.spec.env_spec.id == "CartPole-v1"
    assert back.total_episodes == original.total_episodes == 3
    assert back.total_steps == original.total_steps
    for a, b in zip(original.iterate_episodes(), back.iterate_episodes(), strict=True):
        assert a.id == b.id
        for name in ("observations", "actions", "rewards", "terminations", "truncations"):
            x, y = getattr(a, name), getattr(b, name)
            assert x.dtype == y.dtype and x.shape == y.shape, name
            np.testing.assert_array_equal(x, y, err_msg=name)
    seeds = [m.get("seed") for m in original.storage.get_episode_metadata(range(3))]
    assert [m.get("seed") for m in back.storage.get_episode_metadata(range(3))] == seeds
    meta = json.loads((root / "iclpipe/cartpole-rt-v0/data/metadata.json").read_text())
    assert meta["algorithm_name"] == "random" and meta["iclpipe_export"]["episode_ids"] == [0, 1, 2]


def test_a_mapping_names_the_components(
    cartpole: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    mapping = tmp_path / "cartpole.toml"
    mapping.write_text(
        "dt = 0.02\n"
        '[[features]]\nname = "x"\nrole = "state"\nindex = 0\nunit = "m"\n'
        'description = "cart position"\n'
        '[[features]]\nname = "theta"\nrole = "state"\nindex = 2\nunit = "rad"\n'
        'description = "pole angle"\n'
        '[[features]]\nname = "push"\nrole = "action"\nindex = 0\nunit = ""\n'
        'description = "push left (0) or right (1)"\n',
        encoding="utf-8",
    )
    store = tmp_path / "store"
    summary = _ok(
        capsys, "ingest", "minari", cartpole, "--out", str(store), "--mapping", str(mapping)
    )
    assert summary["features"] == ["x", "theta", "push"]
    s = Store(store)
    units = {f.name: f.unit for f in s.info.features}
    assert units == {"x": "m", "theta": "rad", "push": ""}
    original = minari.load_dataset(cartpole)[1]
    ep = s.steps().filter(episode=1)
    np.testing.assert_array_equal(ep["theta"].to_numpy(), original.observations[:-1, 2])
    np.testing.assert_array_equal(ep["push"].to_numpy(), original.actions)
    np.testing.assert_allclose(ep["t"].to_numpy(), np.arange(len(original)) * 0.02)
    # Left-out components: the export's observation is the mapped features only.
    exported = _ok(capsys, "export", "minari", str(store), "--dataset-id", "cp/partial-v0")
    assert exported["observation"] == ["x", "theta"]
    back = minari.load_dataset("cp/partial-v0")[1]
    np.testing.assert_array_equal(back.observations, original.observations[:, [0, 2]])


def test_bad_mappings_name_the_key(
    cartpole: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    base = 'name = "x"\nrole = "state"\nunit = "m"\ndescription = "cart position"\n'
    cases = {
        f"[[features]]\n{base}index = 4\n": ("features[0].index` is 4", "from 0 to 3"),
        f"[[features]]\n{base}index = 0\nscale = 2\n": ("features[0].scale", "use only"),
        f"dt = -1\n[[features]]\n{base}index = 0\n": ("`dt`", "positive"),
        f"[[features]]\n{base}index = 0\n[[features]]\n{base}index = 1\n": (
            "repeats 'x'",
            "rename",
        ),
        "[[features]]\nname = 'x'\n": ("features[0].role` is missing", "every feature"),
        "features = [": ("not valid TOML", "syntax"),
    }
    for i, (text, (what, fix)) in enumerate(cases.items()):
        mapping = tmp_path / f"m{i}.toml"
        mapping.write_text(text, encoding="utf-8")
        args = ["ingest", "minari", cartpole, "--out", str(tmp_path / f"s{i}")]
        assert run([*args, "--mapping", str(mapping)]) == 1, text
        err = capsys.readouterr().err
        assert what in err and fix in err, (text, err)
        assert not (tmp_path / f"s{i}").exists()


def test_an_iclpipe_store_exports_with_its_own_spaces(
    root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    store = tmp_path / "grid"
    _ok(
        capsys, "ingest", "rollouts", "--env", "GridworldA", "--policy", "random",
        "--episodes", "3", "--seed", "1", "--out", str(store),
    )  # fmt: skip
    s = Store(store)
    exported = _ok(capsys, "export", "minari", str(store), "--dataset-id", "grid-random-v0")
    # A rollouts store has no observation after the last step: each episode gives up its
    # last transition, whose state becomes the final observation.
    assert exported["episodes_cut"] == 3 and exported["steps"] == s.info.steps - 3
    back = minari.load_dataset("grid-random-v0")
    assert back.observation_space == gym.spaces.Box(-np.inf, np.inf, (2,), np.float64)
    assert back.action_space == gym.spaces.Discrete(int(s.steps()["action"].max()) + 1)
    steps = s.steps()
    for ep, (_, rows) in zip(
        back.iterate_episodes(), steps.group_by("episode", maintain_order=True), strict=True
    ):
        np.testing.assert_array_equal(ep.observations, rows.select("row", "col").to_numpy())
        np.testing.assert_array_equal(ep.actions, rows["action"].to_numpy()[:-1])
        assert ep.truncations[-1] != ep.terminations[-1]
    # Replacing: only a dataset iclpipe exported, and only with --force.
    args = ["export", "minari", str(store), "--dataset-id", "grid-random-v0"]
    assert run(args) == 1 and "already exists" in capsys.readouterr().err
    _ok(capsys, *args, "--force")
    foreign = root / "mine-v0" / "data"
    foreign.mkdir(parents=True)
    (foreign / "metadata.json").write_text("{}", encoding="utf-8")
    assert run(["export", "minari", str(store), "--dataset-id", "mine-v0", "--force"]) == 1
    assert "replaces only a Minari dataset exported by iclpipe" in capsys.readouterr().err
    assert (foreign / "metadata.json").read_text() == "{}"


def test_unknown_dataset_and_bad_ids(
    root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert run(["ingest", "minari", "nope/none-v0", "--out", str(tmp_path / "s")]) == 1
    err = capsys.readouterr().err
    assert "no Minari dataset 'nope/none-v0'" in err and "MINARI_DATASETS_PATH" in err
    assert not (tmp_path / "s").exists()
