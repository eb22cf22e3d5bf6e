"""`owmm sim show` and `owmm demos --sim` end to end."""

from __future__ import annotations

from pathlib import Path

import cv2
import pytest

from agent.cli import main
from agent.episodes import load_episodes
from agent.types import PrimitiveType

pytestmark = pytest.mark.sim


def test_sim_show_writes_a_picture_and_an_animation(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "trial.png"
    assert main(["sim", "show", "--object", "train-D1", "--out", str(out), "--gif"]) == 0
    image = cv2.imread(str(out))
    assert image is not None
    assert image.shape[0] == 240
    assert out.with_suffix(".gif").stat().st_size > 0
    assert "success" in capsys.readouterr().out


def test_demos_writes_loadable_expert_episodes(tmp_path: Path) -> None:
    assert main(["demos", "--sim", "--out", str(tmp_path), "--per-object", "1", "--objects", "train-C2"]) == 0
    (episode,) = load_episodes(tmp_path)
    assert episode.object_id == "train-C2"
    assert episode.source == "sim-expert"
    assert episode.types == (PrimitiveType.OPEN, PrimitiveType.OPEN)
    assert episode.success is True
    assert episode.image_rgb.shape == (128, 128, 3)


def test_sim_show_refuses_an_unknown_object(tmp_path: Path) -> None:
    assert main(["sim", "show", "--object", "nope", "--out", str(tmp_path / "x.png")]) == 2


@pytest.mark.slow
def test_sim_openworld_prints_the_names_the_expert_opened_and_every_candidate(
    capsys: pytest.CaptureFixture[str],
) -> None:
    args = ["sim", "openworld", "--seed", "5", "--per-category", "1", "--expert-trials", "1"]
    assert main(args) == 0
    out, err = capsys.readouterr()
    names = out.split()
    assert [n.split(":")[1] for n in names] == ["A", "B", "C", "D"]
    for name in names:  # each kept object's expert line says it opened
        (line,) = [x for x in err.splitlines() if x.strip().startswith(f"{name}:")]
        assert "expert 1/1" in line
        assert "kept" in line
