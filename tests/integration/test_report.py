"""The reproduction's table and plot from per-object results, and its reuse of finished steps (no
simulation)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from agent.config import AgentConfig
from agent.perception.geometry import PerceptionError
from harness.experiments.openworld_report import report
from harness.experiments.plot import plot_curves
from harness.experiments.reproduce import (
    ObjectResult,
    ReproductionSettings,
    adapt_run_dir,
    evaluate_in_turn,
    format_table,
    start_over_if_settings_changed,
)
from harness.openworld import draw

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
        adapted_version=5,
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
    assert "handed on ([adapt] deploy): A1 v5, A2 v5, D1 v5" in table


def test_an_object_whose_run_stopped_counts_as_failing_its_evaluation() -> None:
    stopped = dataclasses.replace(
        _result("A2", "A", (1, 1, 0, 0, 0)), adapted_eval=(0, 0), error="LoopError: could not be made ready"
    )
    table = format_table([RESULTS[0], stopped], ReproductionSettings())
    category_a = next(line for line in table.splitlines() if line.startswith("A lever"))
    # A1 5 of 5, A2 0 of 5 (not left out of the pool); 2 trips; no close recorded in these results
    assert category_a.split()[-3:] == ["50%*", "2", "0/0"]
    assert "* A2 stopped early, counted as failing its evaluation" in table


def test_an_evaluation_that_stops_keeps_the_ones_before_it() -> None:
    def evaluate(version: int) -> tuple[int, int]:
        if version == 5:
            raise PerceptionError("no door in the frame")
        return (2, 5)

    evals, error = evaluate_in_turn(evaluate, [("bc", 0), ("adapted", 5)], "A1")
    assert evals == {"bc": (2, 5)}  # BC's result survives the adapted policy's failure
    assert error == "eval of adapted: PerceptionError: no door in the frame"
    assert evaluate_in_turn(evaluate, [("bc", 0)], "A1") == ({"bc": (2, 5)}, "")


def test_the_plot_is_written_as_a_png(tmp_path: Path) -> None:
    path = plot_curves(RESULTS, tmp_path / "curves.png", iterations=5)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _finished_folder(out: Path) -> None:
    for name in ("demos", "bc", "adapt/A1/run"):
        (out / name).mkdir(parents=True)
    (out / "results.json").write_text("{}")


def test_a_folder_made_under_the_same_settings_is_reused(tmp_path: Path) -> None:
    settings = ReproductionSettings(out_dir=tmp_path)
    start_over_if_settings_changed(settings)
    _finished_folder(tmp_path)
    start_over_if_settings_changed(dataclasses.replace(settings, workers=1))  # workers change nothing
    assert all((tmp_path / name).exists() for name in ("demos", "bc", "adapt", "results.json"))


def test_another_grasp_source_starts_the_adaptation_over_and_keeps_bc(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    settings = ReproductionSettings(out_dir=tmp_path)
    start_over_if_settings_changed(settings)
    _finished_folder(tmp_path)
    agent = AgentConfig()
    perception = dataclasses.replace(agent, grasp=dataclasses.replace(agent.grasp, source="perception"))
    start_over_if_settings_changed(dataclasses.replace(settings, agent=perception))
    assert [(tmp_path / n).exists() for n in ("demos", "bc", "adapt", "results.json")] == [
        True,
        True,
        False,
        False,
    ]
    assert "(agent.grasp)" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("change", "bc_kept"), [({"online_clip_low": 0.2}, True), ({"bc_learning_rate": 3e-4}, False)]
)
def test_a_trainer_change_retrains_bc_only_if_it_is_a_bc_setting(
    tmp_path: Path, change: dict[str, float], bc_kept: bool
) -> None:
    settings = ReproductionSettings(out_dir=tmp_path)
    start_over_if_settings_changed(settings)
    _finished_folder(tmp_path)
    agent = AgentConfig()
    trainer = dataclasses.replace(agent.trainer, **change)
    start_over_if_settings_changed(
        dataclasses.replace(settings, agent=dataclasses.replace(agent, trainer=trainer))
    )
    assert [(tmp_path / n).exists() for n in ("demos", "bc", "adapt")] == [True, bc_kept, False]


def test_a_folder_from_before_settings_were_recorded_is_started_over(tmp_path: Path) -> None:
    _finished_folder(tmp_path)
    start_over_if_settings_changed(ReproductionSettings(out_dir=tmp_path))
    assert [(tmp_path / n).exists() for n in ("demos", "bc", "adapt")] == [True, False, False]
    assert (tmp_path / "settings.json").exists()


def test_the_close_column_pools_the_scripted_closes_of_each_category() -> None:
    a1 = dataclasses.replace(RESULTS[0], closes=10, closes_scripted=7)
    a2 = dataclasses.replace(_result("A2", "A", (1, 1, 0, 0, 0)), closes=4, closes_scripted=4)
    table = format_table([a1, a2], ReproductionSettings())
    category_a = next(line for line in table.splitlines() if line.startswith("A lever"))
    assert category_a.split()[-1] == "11/14"
    assert "the rest were closed by the simulated operator" in table


def test_the_open_world_report_groups_push_doors_and_reversed_turns(tmp_path: Path) -> None:
    push = next(s for s in range(50) if draw("A", s).opens == "push" and draw("A", s).turn == "cw")
    ccw = next(s for s in range(50) if draw("B", s).opens == "pull" and draw("B", s).turn == "ccw")
    objects = [
        dataclasses.asdict(_result(f"world:A:{push}", "A", (0, 0, 1, 3, 4))),
        dataclasses.asdict(_result(f"world:B:{ccw}", "B", (2, 0, 0, 0, 1))),
    ]
    out = tmp_path / "seed-1"
    out.mkdir()
    (out / "results.json").write_text(json.dumps({"objects": objects}))
    text = report([out])
    assert f"{out}: BC 2/10 (20 %) -> adapted 5/10 (50 %)" in text
    assert "push doors: BC 0/5 (0 %) -> adapted 4/5 (80 %)" in text
    assert "reversed (ccw) turns: BC 2/5 (40 %) -> adapted 1/5 (20 %)" in text
    assert "trials to the first success: median inf" in text  # no trial records: never seen
    assert "runs that stopped: 0" in text


def test_the_open_world_report_counts_a_stopped_run_as_failing_its_evaluation(tmp_path: Path) -> None:
    stopped = dataclasses.replace(_result("world:C:1", "C", (1, 0)), adapted_eval=(0, 0), error="stopped")
    in_bc = dataclasses.replace(
        _result("world:D:1", "D", (1, 0)), bc_eval=(0, 0), adapted_eval=(0, 0), error="stopped in BC's"
    )
    out = tmp_path / "seed-2"
    out.mkdir()
    objects = [dataclasses.asdict(stopped), dataclasses.asdict(in_bc)]
    (out / "results.json").write_text(json.dumps({"settings": {"eval_trials": 5}, "objects": objects}))
    text = report([out])
    assert "C: BC 1/5 (20 %) -> adapted 0/5 (0 %)" in text
    assert "D: BC 0/5 (0 %) -> adapted 0/5 (0 %)" in text  # its BC evaluation stopped too
    assert "runs that stopped: 2" in text


def test_each_test_objects_run_is_one_folder_under_adapt_whatever_its_name(tmp_path: Path) -> None:
    assert adapt_run_dir(tmp_path, "A1") == tmp_path / "adapt" / "A1" / "run"
    # A PartNet object's name is a path: one folder, not a tree of its parts.
    run = adapt_run_dir(tmp_path, "partnet:/data/pm/Door/8867:link_0")
    assert run == tmp_path / "adapt" / "partnet_data_pm_Door_8867_link_0" / "run"
    assert adapt_run_dir(tmp_path, "world:C:101").parent.name == "world_C_101"
