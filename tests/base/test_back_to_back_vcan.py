"""The same scenarios on a real kernel vcan0 (socketcan), the emulator as a separate process.

Runs inside User-Mode Linux through tests/vcan/run.py where the host kernel has no CAN. Syscalls are
slow there (about 1,400 frames/s between two buses), so the emulator publishes the actuator and driver
frames at lower rates and every wait is generous; these tests check behaviour, not speed.
"""

from __future__ import annotations

import dataclasses
import socket
from collections.abc import Iterator

import pytest

from agent.base.interface import BaseLimits
from agent.base.ranger_codec import ControlMode
from agent.base.ranger_driver import LinkState, RangerBase, RangerConfig, RangerLinkDownError
from agent.types import BodyTwist
from tests.base.rig import ProcessEmulator, wait_until
from tests.base.scenarios import BackToBackScenarios, MakeBase
from tests.vcan.fixtures import VCAN_CHANNEL, VcanLink

pytestmark = pytest.mark.vcan

# About 250 frames/s instead of the full 890: under a loaded UML the driver's receive loop otherwise
# falls behind, the socket backlog delays odometry by up to a second and the 1 m drive overshoots.
UML_RATES = ["--main-rate-hz", "25", "--actuator-rate-hz", "5", "--driver-rate-hz", "1", "--bms-rate-hz", "1"]


@pytest.fixture(scope="module")
def emulator_process() -> Iterator[ProcessEmulator]:
    # Module-scoped (one process for the class); `vcan_channel` is function-scoped, so check here too.
    try:
        socket.if_nametoindex(VCAN_CHANNEL)
    except OSError:
        pytest.fail(f"no {VCAN_CHANNEL} on this kernel: run the vcan tier with tests/vcan/run.py")
    emu = ProcessEmulator(["--interface", "socketcan", "--channel", VCAN_CHANNEL, *UML_RATES])
    yield emu
    emu.close()


@pytest.fixture
def emulator(vcan_channel: str, emulator_process: ProcessEmulator) -> ProcessEmulator:
    emulator_process.reset()
    return emulator_process


@pytest.fixture
def make_base(vcan_channel: str) -> MakeBase:
    config = RangerConfig(
        interface="socketcan",
        channel=vcan_channel,
        limits=BaseLimits(max_linear_speed=0.5, max_angular_speed=1.0),
        enable_timeout=20.0,
        mode_timeout=20.0,
        state_max_age=2.0,
    )
    return lambda **overrides: RangerBase(dataclasses.replace(config, **overrides))


class TestVcan(BackToBackScenarios):
    REFUSED_ENABLE_TIMEOUT = 3.0
    TIMEOUT = 30.0

    def test_bus_down_and_up_recovers_automatically(
        self, emulator: ProcessEmulator, make_base: MakeBase, vcan_link: VcanLink
    ) -> None:
        with make_base() as base:
            vcan_link.down()
            base.wait_for(
                lambda s: s.link is not LinkState.UP, self.TIMEOUT, "the driver to see the bus down"
            )
            with pytest.raises(RangerLinkDownError):
                base.set_twist(BodyTwist(0.2, 0.0, 0.0))
            vcan_link.up()
            base.wait_for(
                lambda s: (
                    s.link is LinkState.UP
                    and s.system is not None
                    and s.system.value.control_mode is ControlMode.CAN
                ),
                self.TIMEOUT,
                "the driver to reconnect and hold CAN control",
            )
            assert base.state().stats.reconnects >= 1

            def moving() -> bool:
                base.set_twist(BodyTwist(0.2, 0.0, 0.0))
                return bool(emulator.snapshot()["vx"] > 0.0)

            wait_until(moving, self.TIMEOUT, "the base to move again after recovery", poll=0.05)
            base.set_twist(BodyTwist())
