"""The `owmm` command: help lists commands, config errors are clear and exit non-zero."""

from __future__ import annotations

from pathlib import Path

import pytest

from agent.cli import main

pytestmark = pytest.mark.unit


def test_help_lists_the_config_command(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(["--help"])
    assert exit_info.value.code == 0
    assert "config" in capsys.readouterr().out


def test_config_check_reports_a_misspelt_key(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    path = tmp_path / "agent.toml"
    path.write_text("[robot]\nsede = 3\n")
    assert main(["--config", str(path), "config", "check"]) == 2
    assert "unknown config key 'robot.sede'" in caplog.text


def test_config_show_round_trips_through_the_loader(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["config", "show"]) == 0
    shown = capsys.readouterr().out
    path = tmp_path / "shown.toml"
    path.write_text(shown)
    assert main(["--config", str(path), "config", "check"]) == 0
