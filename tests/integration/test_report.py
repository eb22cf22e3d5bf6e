"""The reproduction's table and plot from per-object results (no simulation)."""

from __future__ import annotations

from pathlib import Path

import pytest

from harness.experiments.plot import plot_curves
from harness.experiments.reproduce import ObjectResult, ReproductionSettings, format_table

pytestmark = pytest.mark.unit


def _result(object_id: str, category: str, wins: tuple[int, ...]) -> ObjectResult:
    return ObjectResult(
        object_id=object_id,
        category=category,
        per_iteration=tuple((w, 5) for w in wins),
        bc_eval=(wins[0], 5),
        adapted_eval=(wins[-1], 5),
        safety_trips=1,
        wall_s=1.0,
    )


RESULTS = [
    _result("A1", "A", (0, 1, 2, 4, 5)),
    _result("A2", "A", (1, 1, 3, 3, 4)),
    _result("D1", "D", (3, 4, 5, 5, 5)),
]


def test_the_table_pools_each_category_and_shows_the_paper_beside_it() -> None:
    table = format_table(RESULTS, ReproductionSettings())
    lines = table.splitlines()
    category_a = next(line for line in lines if line.startswith("A lever"))
    assert category_a.split()[2:7] == ["10%", "20%", "50%", "70%", "90%"]  # (0+1)/10, (1+1)/10, ...
    assert any(line.startswith("all") for line in lines)
    assert "BC 50% -> adapted 95%" in lines[-1]


def test_the_plot_is_written_as_a_png(tmp_path: Path) -> None:
    path = plot_curves(RESULTS, tmp_path / "curves.png", iterations=5)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
