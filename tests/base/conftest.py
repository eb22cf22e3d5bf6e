"""Fixtures for the base tests: the shared vcan0 fixtures (tests/vcan/fixtures.py) and the emulator on it."""

from __future__ import annotations

import socket
from collections.abc import Iterator

import pytest

from tests.base.rig import EmulatorProcess
from tests.vcan.fixtures import VCAN_CHANNEL, vcan_channel, vcan_link

# About 250 frames/s instead of the full 890: in a guest kernel (user code about 5x slower under QEMU
# TCG) the driver's receive loop otherwise falls behind and the socket backlog delays odometry.
GUEST_RATES = [
    "--main-rate-hz",
    "25",
    "--actuator-rate-hz",
    "5",
    "--driver-rate-hz",
    "1",
    "--bms-rate-hz",
    "1",
]


@pytest.fixture(scope="module")
def vcan_emulator_process() -> Iterator[EmulatorProcess]:
    """The Ranger emulator as a process of its own on vcan0, one per test module (reset it per test)."""
    # Module-scoped, so it cannot take the function-scoped `vcan_channel`: check the channel here too.
    try:
        socket.if_nametoindex(VCAN_CHANNEL)
    except OSError:
        pytest.fail(f"no {VCAN_CHANNEL} on this kernel: run the vcan tier with tests/vcan/run.py")
    emu = EmulatorProcess.start(["--interface", "socketcan", "--channel", VCAN_CHANNEL, *GUEST_RATES])
    yield emu
    emu.close()


__all__ = ["GUEST_RATES", "vcan_channel", "vcan_emulator_process", "vcan_link"]
