"""Type-check the package as it installs: mypy over `iclpipe`, `iclpipe.cli`, `iclpipe.schemas`.

The source folders are named for the product's layout (pipeline/, cli/, schemas/) and installed
under one import name through setuptools' package-dir, which mypy cannot follow. So this builds
a tree of symbolic links shaped like the installed package (iclpipe/ holding pipeline/'s
entries, iclpipe/cli -> cli/, iclpipe/schemas -> schemas/) and runs mypy on it with the
project's configuration. Usage: python .ci/typecheck.py [extra mypy arguments].
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MAPPING = {"cli": ROOT / "cli", "schemas": ROOT / "schemas"}


def build_tree(dest: Path) -> Path:
    package = dest / "iclpipe"
    package.mkdir()
    for entry in sorted((ROOT / "pipeline").iterdir()):
        if entry.name == "__pycache__":
            continue
        (package / entry.name).symlink_to(entry)
    for name, target in MAPPING.items():
        (package / name).symlink_to(target)
    return package


def main() -> int:
    with tempfile.TemporaryDirectory(prefix="iclpipe-typecheck-") as tmp:
        build_tree(Path(tmp))
        cmd = [
            sys.executable,
            "-m",
            "mypy",
            "--config-file",
            str(ROOT / "pyproject.toml"),
            "-p",
            "iclpipe",
            *sys.argv[1:],
        ]
        return subprocess.run(cmd, cwd=tmp, check=False).returncode


if __name__ == "__main__":
    sys.exit(main())
