"""`owmm experiment sweep`: the grid, its resume, the option files, and one real cell through Ray."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from agent.config import AgentConfig
from harness.experiments.sweep import (
    CellScale,
    CellSpec,
    SweepError,
    grid,
    load_option,
    run_cells,
    summarise_folder,
)

TINY = CellScale(
    train_per_category=1,
    test_per_category=1,
    max_test_objects=1,
    demos_per_object=1,
    iterations=1,
    rollouts=1,
    eval_trials=1,
)


def fake_cell(spec: CellSpec) -> dict[str, Any]:
    """A cell's result without a simulation: success depends on the seed and option only."""
    wins = (spec.seed + len(spec.option.name)) % 2
    marker = spec.sweep_dir / "calls" / f"{spec.cell_id}-{len(list((spec.sweep_dir / 'calls').glob('*')))}"
    marker.parent.mkdir(parents=True, exist_ok=True)
    marker.touch()
    return {
        "cell": spec.cell_id,
        "seed": spec.seed,
        "object_set": spec.object_set,
        "option": spec.option.name,
        "option_digest": spec.option.digest,
        "objects": [{"object_id": "A1", "category": "A", "evals": {"bc": [wins, 1]}, "error": None}],
    }


def _cells(out: Path, seeds: list[int], names: tuple[str, ...] = ("base", "other")) -> list[CellSpec]:
    options = [load_option(n, base={}, methods=["bc"]) for n in names]
    return grid(out, seeds=seeds, object_sets=["catalogue"], options=options, scale=TINY)


@pytest.mark.unit
def test_a_finished_cell_is_never_run_again(tmp_path: Path) -> None:
    cells = _cells(tmp_path, [0, 1])
    first = run_cells(cells[:3], backend="serial", cell=fake_cell, say=lambda _: None)
    assert (first.ran, first.reused) == (3, 0)
    # the same grid, resumed after a stop with three of its four cells done
    claim = tmp_path / "sweep.json"
    claim.unlink()
    again = run_cells(cells, backend="serial", cell=fake_cell, say=lambda _: None)
    assert (again.ran, again.reused, again.failed) == (1, 3, ())
    assert sorted(p.name for p in (tmp_path / "calls").iterdir()) == sorted(
        [f"{c.cell_id}-{i}" for i, c in enumerate(cells[:3])] + [f"{cells[3].cell_id}-3"]
    )
    assert len(list((tmp_path / "cells").glob("*.json"))) == 4


@pytest.mark.unit
def test_a_folder_of_another_grid_is_refused(tmp_path: Path) -> None:
    run_cells(_cells(tmp_path, [0]), backend="serial", cell=fake_cell, say=lambda _: None)
    with pytest.raises(SweepError, match=r"holds another sweep .*options"):
        run_cells(
            _cells(tmp_path, [0], ("base", "third")), backend="serial", cell=fake_cell, say=lambda _: None
        )


@pytest.mark.unit
def test_seeds_added_to_a_sweep_run_only_their_cells(tmp_path: Path) -> None:
    run_cells(_cells(tmp_path, [0]), backend="serial", cell=fake_cell, say=lambda _: None)
    more = run_cells(_cells(tmp_path, [0, 1]), backend="serial", cell=fake_cell, say=lambda _: None)
    assert (more.ran, more.reused) == (2, 2)
    assert json.loads((tmp_path / "sweep.json").read_text())["seeds"] == [0, 1]


@pytest.mark.unit
@pytest.mark.slow  # spawns two processes that import torch and pybullet
def test_the_pool_runs_the_same_grid_as_one_process(tmp_path: Path) -> None:
    run_cells(_cells(tmp_path / "serial", [0, 1, 2]), backend="serial", cell=fake_cell, say=lambda _: None)
    run = run_cells(
        _cells(tmp_path / "pool", [0, 1, 2]), backend="pool", workers=2, cell=fake_cell, say=print
    )
    assert run.backend == "pool"
    assert run.ran == 6
    texts = [summarise_folder(_cells(tmp_path / n, [0, 1, 2]))[1] for n in ("serial", "pool")]
    assert texts[0] == texts[1]
    assert "other - base [bc]" in texts[0]


@pytest.mark.unit
def test_an_option_file_overrides_the_config_and_names_its_methods(tmp_path: Path) -> None:
    path = tmp_path / "noisy.toml"
    path.write_text('[sweep]\nmethods = ["adapted"]\nreward_flip_probability = 0.1\n[adapt]\nseed = 4\n')
    option = load_option(f"noisy={path}", base={"logging": {"level": "WARNING"}}, methods=["bc"])
    assert option.sweep.methods == ("adapted",)
    assert option.sweep.reward_flip_probability == 0.1
    config = option.agent_config()
    assert isinstance(config, AgentConfig)
    assert (config.adapt.seed, config.logging.level) == (4, "WARNING")
    assert load_option("base", base={}, methods=["bc"]).digest != option.digest
    path.write_text('[sweep]\nmethods = ["nearest"]\n')
    with pytest.raises(SweepError, match="methods"):
        load_option(f"bad={path}", base={}, methods=["bc"])
    path.write_text("[adapt]\nno_such_key = 1\n")
    with pytest.raises(SweepError, match="no_such_key"):
        load_option(f"bad={path}", base={}, methods=["bc"])


@pytest.mark.sim
@pytest.mark.slow
# 28 s alone; over pytest's 300 s once beside the vcan guest and a `make demo` (load 5 or more), in Ray's
# start-up and the cell's sim. The limit only bounds a hang: a busy machine is not a failure.
@pytest.mark.timeout(1200)
def test_a_real_cell_runs_through_ray_with_both_knn_baselines(tmp_path: Path) -> None:
    """One cell of the smallest size through a local Ray: demos, BC, the closed-loop step frames, and
    one greedy trial of BC and of each KNN replay; then a second run reuses it."""
    options = [load_option("paper", base={}, methods=["bc", "knn_open", "knn_closed"])]
    cells = grid(tmp_path, seeds=[0], object_sets=["catalogue"], options=options, scale=TINY)
    run = run_cells(cells, backend="ray", workers=1, say=lambda _: None)
    assert (run.backend, run.ran, run.failed) == ("ray", 1, ())
    body = json.loads((tmp_path / "cells" / f"{cells[0].cell_id}.json").read_text())
    (obj,) = body["objects"]
    assert obj["error"] is None
    assert set(obj["evals"]) == {"bc", "knn_open", "knn_closed"}
    assert all(n == 1 for _, n in obj["evals"].values())
    (open_trial,) = obj["trials"]["knn_open"]
    assert open_trial["policy_version"] == 0
    assert open_trial["types"]
    (closed_trial,) = obj["trials"]["knn_closed"]
    steps = closed_trial["knn_steps"]
    assert steps
    assert [s["step"] for s in steps] == list(range(len(steps)))
    assert closed_trial["reward"] in (-1, 0, 1)
    again = run_cells(cells, backend="ray", workers=1, say=lambda _: None)
    assert (again.ran, again.reused) == (0, 1)
    _summary, text = summarise_folder(cells)
    assert "knn_closed - bc [paper]" in text
    assert (tmp_path / "sweep.png").stat().st_size > 0


@pytest.mark.unit
def test_a_sweep_of_two_object_sets_is_summarised_over_both_and_for_each(tmp_path: Path) -> None:
    options = [load_option(n, base={}, methods=["bc"]) for n in ("base", "other")]
    cells = grid(tmp_path, seeds=[0, 1], object_sets=["catalogue", "openworld"], options=options, scale=TINY)
    run_cells(cells, backend="serial", cell=fake_cell, say=lambda _: None)
    _, text = summarise_folder(cells)
    overall, catalogue, openworld = text.split("\n\nobject set ")
    assert "base          bc          all       4" in overall
    assert catalogue.startswith("catalogue alone")
    assert openworld.startswith("openworld alone")
    assert "base          bc          all       2" in openworld
    body = json.loads((tmp_path / "summary.json").read_text())
    assert set(body["by_object_set"]) == {"catalogue", "openworld"}
