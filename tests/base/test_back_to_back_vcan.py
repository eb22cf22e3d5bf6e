"""The same scenarios on a real kernel vcan0 (socketcan), the emulator as a separate process.

Runs in a guest kernel through tests/vcan/run.py where the host kernel has no CAN. User code is slower
there, so the emulator publishes at lower rates (tests/base/conftest.py) and every wait is generous;
these tests check behaviour, not speed.
"""

from __future__ import annotations

import dataclasses

import pytest

from agent.base.interface import BaseLimits
from agent.base.ranger_codec import ControlMode
from agent.base.ranger_driver import LinkState, RangerBase, RangerConfig, RangerLinkDownError
from agent.types import BodyTwist
from tests.base.rig import EmulatorProcess, wait_until
from tests.base.scenarios import BackToBackScenarios, MakeBase
from tests.vcan.fixtures import VcanLink

pytestmark = pytest.mark.vcan


@pytest.fixture
def emulator(vcan_channel: str, vcan_emulator_process: EmulatorProcess) -> EmulatorProcess:
    vcan_emulator_process.reset()
    return vcan_emulator_process


@pytest.fixture
def make_base(vcan_channel: str) -> MakeBase:
    config = RangerConfig(
        interface="socketcan",
        channel=vcan_channel,
        limits=BaseLimits(max_linear_speed=0.5, max_angular_speed=1.0),
        enable_timeout=20.0,
        mode_timeout=20.0,
        state_max_age=2.0,
        # The emulator's odometers count as spec §3 models them: hold the pose to them, since a loaded
        # guest drops and delays 0x221 frames (the default, "flag", is tested on the virtual bus).
        odometer_check="correct",
    )
    return lambda **overrides: RangerBase(dataclasses.replace(config, **overrides))


class TestVcan(BackToBackScenarios):
    REFUSED_ENABLE_TIMEOUT = 3.0
    TIMEOUT = 30.0

    def test_bus_down_and_up_recovers_automatically(
        self, emulator: EmulatorProcess, make_base: MakeBase, vcan_link: VcanLink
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
