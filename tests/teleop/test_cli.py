"""`owmm demos record` and `owmm train-bc` with several demo folders, end to end on the command line."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from agent.cli import main
from agent.episodes import Episode, load_episodes, save_episode
from agent.teleop.config import TeleopConfig
from agent.teleop.controls import events_for
from agent.teleop.input import write_events
from agent.types import PrimitiveType
from harness.teleop import commands_for, expert_demo_action

pytestmark = pytest.mark.sim


def test_demos_record_replays_a_stream_file_into_an_episode(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    stream = tmp_path / "gamepad.jsonl"
    write_events(stream, events_for(commands_for(expert_demo_action("train-B1", 0), TeleopConfig())))
    argv = ["demos", "record", "--object", "train-B1", "--events", str(stream), "--out", str(tmp_path / "d")]
    assert main([*argv, "--count", "1", "--operator", "ana"]) == 0
    (episode,) = load_episodes(tmp_path / "d")
    assert (episode.source, episode.operator) == ("teleop", "ana")
    out = capsys.readouterr().out
    assert "1 of 1 demonstrations saved (saved 1)" in out
    assert "per saved demonstration" in out


def test_demos_record_without_a_device_or_a_stream_exits_2(tmp_path: Path) -> None:
    assert main(["demos", "record", "--object", "train-B1", "--out", str(tmp_path)]) == 2


def test_demos_without_a_subcommand_or_sim_exits_2() -> None:
    assert main(["demos"]) == 2


def _episodes(folder: Path, source: str, objects: list[str]) -> None:
    rng = np.random.default_rng(0)
    for k, object_id in enumerate(objects):
        episode = Episode(
            image_rgb=rng.integers(0, 255, (128, 128, 3), dtype=np.uint8),
            image_depth_m=None,
            grasp_offset=(0.0, 0.1, 0.0),
            types=(PrimitiveType.OPEN, PrimitiveType.OPEN),
            params=(-0.6, -0.2),
            object_id=object_id,
            source=source,
            stamp_ns=k,
            success=True,
        )
        save_episode(folder / f"{source}-{k}", episode)


def test_train_bc_takes_several_folders_and_counts_per_source_and_object(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    _episodes(tmp_path / "teleop", "teleop", ["train-A1", "train-B1"])
    _episodes(tmp_path / "expert", "sim-expert", ["train-A1", "train-A1", "train-C1"])
    config = tmp_path / "quick.toml"
    config.write_text("[trainer]\nbc_max_epochs = 2\n")
    argv = ["--config", str(config), "train-bc", "--demos", str(tmp_path / "teleop")]
    assert main([*argv, "--demos", str(tmp_path / "expert"), "--out", str(tmp_path / "bc")]) == 0
    out = capsys.readouterr().out
    assert "behaviour cloning on 5 demonstrations" in out
    assert "per source: sim-expert 3, teleop 2" in out
    assert "train-A1 3 (sim-expert 2, teleop 1), train-B1 1 (teleop 1), train-C1 1 (sim-expert 1)" in out
    assert (tmp_path / "bc" / "checkpoints" / "policy-v00000.pt").exists()
