"""`learn --force` replaces only a run directory, and never its own expert store.

The run directory is checked when it is published (after training), so each case trains the
tiny GridworldA configuration once.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from killtools import gridworld_expert, tree

from iclpipe.cli.app import run

TINY = ["--iterations", "1", "--rl-epochs", "2", "--adjust-steps", "2"]


@pytest.fixture(scope="module")
def expert(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return gridworld_expert(tmp_path_factory.mktemp("expert") / "store")


def _refused(
    args: list[str], root: Path, capsys: pytest.CaptureFixture[str], *needles: str
) -> None:
    before = tree(root)
    assert run(args) == 1
    err = " ".join(capsys.readouterr().err.split())
    assert "Traceback" not in err and "what to do" in err
    for n in needles:
        assert n in err, (n, err)
    assert tree(root) == before


def test_learn_onto_its_own_expert_store(expert: Path, capsys: pytest.CaptureFixture[str]) -> None:
    args = ["learn", "--expert", str(expert), "--out", str(expert), "--force", *TINY]
    _refused(args, expert.parent, capsys, f"the output {expert} is the input")


@pytest.mark.slow
def test_learn_onto_a_documents_folder(
    expert: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    docs = tmp_path / "docs"
    docs.mkdir()
    (docs / "draft.md").write_text("# draft\n")
    args = ["learn", "--expert", str(expert), "--out", str(docs), "--force", *TINY]
    _refused(
        args,
        tmp_path,
        capsys,
        f"{docs} holds a folder of 1 entry (draft.md)",
        "replaces only a run directory",
    )
