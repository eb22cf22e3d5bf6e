"""Fixtures of the end-to-end tier: both shims as separate processes, and the hardware robot opened on them.

The shims start once for this folder (a start costs seconds inside User-Mode Linux) and are reset to
power-on before each test; each test opens its own robot from `hardware_shims.toml`.
"""

from __future__ import annotations

import socket
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest

from agent.config.loader import from_mapping, load_toml
from agent.hardware import HardwareConfig, open_hardware_robot
from agent.robot import Robot
from firmware_shims.xarm.process import MockProcess
from tests.e2e.shims import RangerEmulatorProcess, close_within, start_xarm_mock
from tests.vcan.fixtures import VCAN_CHANNEL

CONFIG_PATH = Path(__file__).resolve().parent / "hardware_shims.toml"
# Inside User-Mode Linux syscalls are slow: the emulator publishes at low rates. At 50 Hz main frames
# (about 490 frames/s in all) the driver read only about 320/s in the whole vcan tier: its socket
# backlog grew to seconds, so each 0x221 it read carried the base's motion of seconds before while its
# receive stamp said fresh, and the reset drove on that (truth 0.4 m past the goal). 20 Hz main frames
# and 2 Hz per-wheel frames make about 180 frames/s.
UML_EMULATOR_RATES = (
    "--main-rate-hz",
    "20",
    "--actuator-rate-hz",
    "2",
    "--driver-rate-hz",
    "1",
    "--bms-rate-hz",
    "1",
)


def _loopback_is_up() -> bool:
    return bool(int(Path("/sys/class/net/lo/flags").read_text(), 16) & 0x1)  # IFF_UP


@pytest.fixture(scope="session")
def loopback() -> None:
    """Loopback TCP for the xArm mock; a freshly booted User-Mode Linux has `lo` down, so bring it up."""
    if not _loopback_is_up():
        done = subprocess.run(["ip", "link", "set", "lo", "up"], capture_output=True, text=True, check=False)
        if done.returncode != 0:
            pytest.fail(f"loopback is down and `ip link set lo up` failed: {done.stderr.strip()}")


# Package scope, not session: in the whole vcan tier the emulator must stop publishing on vcan0
# before the tests of other folders (tests/vcan reads every frame on the bus) run.
@pytest.fixture(scope="package")
def ranger_process() -> Iterator[RangerEmulatorProcess]:
    try:
        socket.if_nametoindex(VCAN_CHANNEL)
    except OSError:
        pytest.fail(
            f"no {VCAN_CHANNEL} on this kernel: run this tier with"
            " `.venv/bin/python tests/vcan/run.py tests/e2e`"
        )
    emulator = RangerEmulatorProcess.on_channel(VCAN_CHANNEL, UML_EMULATOR_RATES)
    yield emulator
    emulator.close()


@pytest.fixture(scope="package")
def xarm_process(loopback: None) -> Iterator[MockProcess]:
    mock = start_xarm_mock()
    yield mock
    mock.stop()


@pytest.fixture
def ranger(ranger_process: RangerEmulatorProcess) -> RangerEmulatorProcess:
    """The emulator at power-on (standby, pose and odometers zero, no fault)."""
    ranger_process.reset()
    return ranger_process


@pytest.fixture
def xarm(xarm_process: MockProcess) -> MockProcess:
    """The mock at power-on (disabled, no error, initial pose, faults off, no current spike)."""
    xarm_process.control.call("reset")  # the control op ends an injected spike too
    return xarm_process


@pytest.fixture
def hardware_config(xarm: MockProcess) -> HardwareConfig:
    """`hardware_shims.toml` through the strict loader, pointed at this session's mock address."""
    data = load_toml(CONFIG_PATH)
    data["arm"]["ip"] = xarm.ip
    return from_mapping(HardwareConfig, data).resolved(CONFIG_PATH.parent)


@pytest.fixture
def robot(ranger: RangerEmulatorProcess, hardware_config: HardwareConfig) -> Iterator[Robot]:
    """The whole hardware robot, opened against both shims; closed after the test."""
    robot = open_hardware_robot(hardware_config)
    robot.open()
    yield robot
    close_within(robot, "the hardware robot")
