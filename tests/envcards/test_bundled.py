"""The built-in environments are env cards bundled with the package, read by the same code as a
user's card (`iclpipe.envs.spec.card_spec`)."""

from __future__ import annotations

import tomllib
from pathlib import Path

import gymnasium as gym
import jsonschema
import numpy as np
import pytest

from iclpipe import schemas
from iclpipe.envs.card import load_card
from iclpipe.envs.registry import BUILTIN, CARDS, get_spec, known_ids, make
from iclpipe.errors import IclpipeError

NEEDS_STORE = {"HighDCarFollowing-v0", "ExiDLaneChange-v0"}


def _data(name: str) -> dict[str, object]:
    return tomllib.loads((CARDS / f"{name}.toml").read_text(encoding="utf-8"))


def test_every_bundled_card_is_listed_and_valid() -> None:
    files = sorted(p.name for p in CARDS.iterdir() if p.name.endswith(".toml"))
    assert files == sorted(f"{n}.toml" for n in BUILTIN)
    assert known_ids() == [f"iclpipe/{n}" for n in BUILTIN]
    validator = jsonschema.Draft202012Validator(schemas.load("env-card.v1.json"))
    for name in BUILTIN:
        data = _data(name)
        assert [e.message for e in validator.iter_errors(data)] == [], name
        assert data["id"] == f"iclpipe/{name}"


@pytest.mark.parametrize("name", sorted(set(BUILTIN) - NEEDS_STORE))
def test_bundled_card_matches_its_env(name: str) -> None:
    """What `load_card` checks for a user's card, for the built-ins that need no store: the
    observation is the state features (one component each), the action space is the card's,
    and the env's own info["cost"] is the card's true cost on the step's (state, action)."""
    spec = get_spec(f"iclpipe/{name}")
    env = make(spec.id)
    try:
        obs, _ = env.reset(seed=3)
        assert np.asarray(obs).shape == (len(spec.state_features),)
        space = env.action_space
        if spec.action_kind == "discrete":
            assert isinstance(space, gym.spaces.Discrete) and space.n == spec.num_actions
        else:
            assert isinstance(space, gym.spaces.Box)
            assert space.shape == (len(spec.action_features),)
        space.seed(3)
        for _ in range(5):
            action = space.sample()
            nxt, _, terminated, truncated, info = env.step(action)
            if spec.has_true_cost:
                a = np.asarray(action, dtype=np.float64).reshape(1, -1)
                truth = spec.true_cost(np.asarray(obs)[None], a)
                assert info["cost"] == pytest.approx(float(truth[0])), name
            obs = env.reset()[0] if terminated or truncated else nxt
    finally:
        env.close()


def test_a_user_card_cannot_claim_a_family(tmp_path: Path) -> None:
    card = tmp_path / "mine.toml"
    text = (CARDS / "CartPoleMR-v0.toml").read_text(encoding="utf-8")
    card.write_text(text.replace('id = "iclpipe/CartPoleMR-v0"', 'id = "me/Mine-v0"'))
    with pytest.raises(IclpipeError) as info:
        load_card(card, register=False)
    assert "`family`" in info.value.what and "bundled" in info.value.what
    assert "remove it" in info.value.fix


def test_stage_code_versions_cover_the_cards_and_their_modules(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The registry reads its envs from data and imports their modules by name: a stage's
    code version still covers both, so editing a card or an env module reruns cached steps."""
    from iclpipe.dag import stages

    sources = stages.module_sources("iclpipe.demos.rollouts")
    assert {"card:GridworldA-v0.toml", "iclpipe.envs.gridworld", "iclpipe.envs.mujoco"} <= set(
        sources
    )
    stages.module_code_version.cache_clear()
    before = stages.module_code_version("iclpipe.demos.rollouts")
    real = stages._bundled_cards

    def edited() -> dict[str, bytes]:
        cards = real()
        cards["card:GridworldA-v0.toml"] = cards["card:GridworldA-v0.toml"].replace(
            b'"beta": 0.99', b'"beta": 0.5'
        )
        return cards

    monkeypatch.setattr(stages, "_bundled_cards", edited)
    stages.module_code_version.cache_clear()
    try:
        assert stages.module_code_version("iclpipe.demos.rollouts") != before
    finally:
        stages.module_code_version.cache_clear()
