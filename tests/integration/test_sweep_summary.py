"""The sweep's summary maths (harness/experiments/sweep_summary.py): pure functions, no simulation."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from harness.experiments.sweep import progress_line
from harness.experiments.sweep_summary import (
    CellResult,
    ObjectOutcome,
    estimate,
    format_summary,
    iteration_curve,
    paired,
    summarise,
    unit_success,
)

pytestmark = pytest.mark.unit


def _cell(seed: int, option: str, evals: dict[str, list[tuple[str, int, int]]], iters=()) -> CellResult:
    """evals: method -> [(category, successes, trials)] one object per entry, in order."""
    n = max(len(v) for v in evals.values())
    objects = []
    for j in range(n):
        category = next(v[j][0] for v in evals.values() if len(v) > j)
        got = {m: (v[j][1], v[j][2]) for m, v in evals.items() if len(v) > j}
        objects.append(
            ObjectOutcome(object_id=f"o{j}", category=category, evals=got, per_iteration=tuple(iters))
        )
    return CellResult(seed=seed, object_set="catalogue", option=option, objects=tuple(objects))


def test_estimate_matches_the_student_t_interval_of_scipy() -> None:
    values = [0.2, 0.5, 0.4, 0.9, 0.1]
    got = estimate(values, 0.9)
    low, high = stats.t.interval(0.9, len(values) - 1, loc=np.mean(values), scale=stats.sem(values))
    assert got.n == 5
    assert got.mean == pytest.approx(np.mean(values))
    assert got.se == pytest.approx(stats.sem(values))
    assert (got.low, got.high) == (pytest.approx(low), pytest.approx(high))


def test_a_single_value_has_no_interval() -> None:
    got = estimate([0.4])
    assert (got.n, got.mean, got.se, got.low, got.high) == (1, 0.4, None, None, None)


def test_unit_success_pools_the_objects_of_a_category() -> None:
    cell = _cell(0, "base", {"bc": [("A", 1, 2), ("A", 2, 2), ("B", 0, 2)]})
    assert unit_success(cell, "bc") == (3, 6)
    assert unit_success(cell, "bc", "A") == (3, 4)
    assert unit_success(cell, "bc", "C") is None
    assert unit_success(cell, "adapted") is None


def test_paired_differences_use_only_units_both_sides_ran() -> None:
    a = {(0, "s"): (1, 2), (1, "s"): (0, 2), (2, "s"): (2, 2)}
    b = {(0, "s"): (2, 2), (1, "s"): (1, 2), (3, "s"): (0, 2)}
    got = paired(a, b, 0.95)
    assert got is not None
    est, diffs = got
    assert [d[:2] for d in diffs] == [(0, "s"), (1, "s")]
    assert [d[2] for d in diffs] == [0.5, 0.5]
    assert est.n == 2
    assert est.mean == 0.5
    assert est.se == 0.0
    assert paired(a, {(9, "s"): (1, 1)}, 0.95) is None


def test_summary_compares_options_per_method_and_methods_per_option() -> None:
    cells = [
        _cell(s, "base", {"bc": [("A", 0, 2)], "adapted": [("A", w, 2)]}, iters=[(0, 2), (w, 2)])
        for s, w in ((0, 1), (1, 2), (2, 1))
    ] + [_cell(s, "noise", {"adapted": [("A", w, 2)]}) for s, w in ((0, 0), (1, 1), (2, 1))]
    summary = summarise(cells, options=["base", "noise"])
    arms = {(r.option, r.method, r.category): r for r in summary.arms}
    assert arms[("base", "adapted", "all")].estimate.mean == pytest.approx(4 / 6)
    assert arms[("base", "adapted", "all")].pooled == (4, 6)
    assert ("noise", "bc", "all") not in arms
    contrasts = {(c.kind, c.a, c.b, c.of, c.category): c for c in summary.contrasts}
    noise = contrasts[("option", "base", "noise", "adapted", "all")].estimate
    assert noise.n == 3
    assert noise.mean == pytest.approx(-1 / 3)
    gain = contrasts[("method", "bc", "adapted", "base", "A")].estimate
    assert gain.mean == pytest.approx(4 / 6)
    assert ("option", "base", "noise", "bc", "all") not in contrasts  # noise never ran BC
    curve = summary.per_iteration["base"]
    assert [e.mean for e in curve] == [0.0, pytest.approx(4 / 6)]
    assert summary.per_iteration["noise"] == ()


def test_the_text_summary_names_every_arm_and_contrast_with_its_interval() -> None:
    cells = [_cell(s, "base", {"bc": [("A", s % 2, 1)], "adapted": [("A", 1, 1)]}) for s in range(4)]
    text = format_summary(summarise(cells, options=["base"]))
    assert "base          bc          all       4    50.0   28.9  [-41.9, 141.9]    2/4" in text
    assert "adapted - bc [base]" in text
    assert "95% CI (t)" in text


def test_iteration_curve_skips_cells_without_adaptation() -> None:
    cells = [_cell(0, "o", {"bc": [("A", 0, 1)]}), _cell(1, "o", {"bc": [("A", 0, 1)]}, iters=[(1, 2)])]
    curve = iteration_curve(cells, "o")
    assert len(curve) == 1
    assert curve[0].n == 1
    assert curve[0].mean == 0.5


def test_progress_line_says_cells_done_and_time_left_from_this_runs_pace() -> None:
    assert (
        progress_line(0, 4, 0.0, 0)
        == "[------------------------] 0/4 cells, 0m00s elapsed, time left unknown"
    )
    line = progress_line(3, 4, 120.0, 2, width=8)
    assert line == "[######--] 3/4 cells, 2m00s elapsed, ~1m00s left"
    assert progress_line(4, 4, 3700.0, 4, width=4).endswith("1h01m elapsed, done")
