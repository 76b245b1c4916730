"""MkDocs hook: let mkdocstrings find the `iclpipe` package, whose source folder is pipeline/.

griffe (mkdocstrings' Python loader) finds a package statically by looking for a folder named
after it on its search paths; setuptools' editable install maps `iclpipe` to pipeline/ through
an import hook that griffe cannot follow by name. So before the build this hook lays out
`build/docs-src/iclpipe` as a link to pipeline/ (a copy where links are not allowed), and
mkdocs.yml puts `build/docs-src` first on the handler's `paths`. Nothing is imported: the API
pages are made from the source alone.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Any

from mkdocs.plugins import event_priority

ROOT = Path(__file__).resolve().parent.parent
SOURCE = ROOT / "pipeline"
TREE = ROOT / "build" / "docs-src"
LINK = TREE / "iclpipe"


def _points_at_source(path: Path) -> bool:
    return path.is_symlink() and path.resolve() == SOURCE.resolve()


def lay_out_source() -> Path:
    """Make `build/docs-src/iclpipe` show pipeline/; return build/docs-src."""
    TREE.mkdir(parents=True, exist_ok=True)
    if _points_at_source(LINK):
        return TREE
    tmp = TREE / f".iclpipe.tmp-{os.getpid()}"
    if tmp.is_symlink() or tmp.is_file():
        tmp.unlink()
    elif tmp.exists():
        shutil.rmtree(tmp)
    try:
        tmp.symlink_to(os.path.relpath(SOURCE, TREE), target_is_directory=True)
    except OSError:
        # No symlinks (e.g. Windows without the privilege): a copy of the sources.
        shutil.copytree(SOURCE, tmp, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    if LINK.is_symlink() or LINK.is_file():
        LINK.unlink()
    elif LINK.exists():
        shutil.rmtree(LINK)
    os.replace(tmp, LINK)
    return TREE


@event_priority(100)  # before mkdocstrings sets up its handlers
def on_config(config: Any) -> Any:
    lay_out_source()
    return config
