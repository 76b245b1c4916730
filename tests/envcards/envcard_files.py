"""Env card TOML for the tests: the point on a line of point_line.py, with parts to change."""

from __future__ import annotations

from pathlib import Path

STATE = """
[[state]]
name = "x"
unit = "m"
description = "position on the line"
index = 0

[[state]]
name = "dx"
unit = "m"
description = "displacement of the last step"
index = 1
"""

ACTION = """
[[action]]
name = "move"
unit = "index"
description = "0 left, 1 stay, 2 right"
index = 0
"""

TRUE_COST = """
[true_cost]
function = "point_line:forbidden"
features = ["x"]
description = "cost 1 when x > 1"
"""

GRID = """
[grid.x]
low = -2.0
high = 2.0
bins = 41
"""


def card_text(
    *,
    head: str = 'entry = "point_line:PointLineEnv"',
    state: str = STATE,
    action: str = ACTION,
    true_cost: str = TRUE_COST,
    grid: str = GRID,
    horizon: int = 25,
) -> str:
    """The card, with any part replaced (an empty string drops it)."""
    return (
        f'id = "tests/PointLine-v0"\n{head}\nbeta = 0.5\ndelta = 0.7\nhorizon = {horizon}\n'
        f"discount = 0.99\n{state}{action}{true_cost}{grid}"
    )


def write_card(folder: Path, text: str | None = None, name: str = "point-line.toml") -> Path:
    path = folder / name
    path.write_text(card_text() if text is None else text, encoding="utf-8")
    return path
