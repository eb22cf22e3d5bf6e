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
