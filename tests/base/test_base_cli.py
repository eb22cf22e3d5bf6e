"""`owmm base status|drive` end to end against the in-process emulator on the virtual bus."""

from __future__ import annotations

import itertools
from collections.abc import Iterator

import can
import pytest

from agent.cli import main
from firmware_shims.ranger.emulator import RangerEmulator

pytestmark = pytest.mark.unit

_channels = itertools.count()


@pytest.fixture
def channel() -> Iterator[str]:
    name = f"ranger-cli-{next(_channels)}"
    with RangerEmulator(lambda: can.Bus(interface="virtual", channel=name)):
        yield name


def test_status_prints_decoded_state_without_taking_control(
    channel: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["base", "status", "--interface", "virtual", "--channel", channel, "--listen", "0.2"]) == 0
    out = capsys.readouterr().out
    assert "control STANDBY" in out  # listening sent no 0x421
    assert "mode [" in out


def test_drive_moves_and_reports_odometry(channel: str, capsys: pytest.CaptureFixture[str]) -> None:
    args = [
        "base",
        "drive",
        "--interface",
        "virtual",
        "--channel",
        channel,
        "--vx",
        "0.2",
        "--seconds",
        "0.6",
    ]
    assert main(args) == 0
    out = capsys.readouterr().out
    moved = float(out.split("odometry moved:  x ")[1].split(" m")[0])
    assert moved > 0.03
