"""The `owmm` command: help lists commands, config errors are clear and exit non-zero."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import pytest

from agent import cli
from agent.cli import EXIT_BAD_INPUT, EXIT_FAILED, main
from agent.errors import ConfigError, DataError, DeviceConnectionError, SafetyTripError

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


@pytest.mark.parametrize(
    ("error", "status"),
    [
        (ConfigError("wrong value"), EXIT_BAD_INPUT),
        (DataError("damaged file"), EXIT_BAD_INPUT),
        (DeviceConnectionError("no CAN"), EXIT_FAILED),
        (SafetyTripError("current over threshold"), EXIT_FAILED),
    ],
)
def test_the_exit_status_says_whether_running_again_can_help(
    monkeypatch: pytest.MonkeyPatch, error: Exception, status: int
) -> None:
    # systemd restarts the agent on EXIT_FAILED and not on EXIT_BAD_INPUT (RestartPreventExitStatus).
    def register(sub: Any) -> None:
        def fail(args: argparse.Namespace) -> int:
            raise error

        sub.add_parser("fail").set_defaults(func=fail)

    monkeypatch.setattr(cli, "_own_registrars", lambda: [register])
    assert main(["fail"]) == status
