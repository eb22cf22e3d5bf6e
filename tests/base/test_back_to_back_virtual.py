"""Driver against the in-process emulator on python-can's `virtual` bus."""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Iterator

import can
import pytest

from agent.base.interface import BaseLimits
from agent.base.ranger_driver import RangerBase, RangerConfig
from firmware_shims.ranger.emulator import EmulatorConfig, RangerEmulator
from tests.base.scenarios import BackToBackScenarios, MakeBase

pytestmark = pytest.mark.slow

_channels = itertools.count()


@pytest.fixture
def channel() -> str:
    return f"ranger-test-{next(_channels)}"


@pytest.fixture
def emulator(channel: str) -> Iterator[RangerEmulator]:
    emu = RangerEmulator(lambda: can.Bus(interface="virtual", channel=channel), config=EmulatorConfig(seed=1))
    with emu:
        yield emu


@pytest.fixture
def make_base(channel: str) -> MakeBase:
    config = RangerConfig(
        interface="virtual",
        channel=channel,
        limits=BaseLimits(max_linear_speed=0.5, max_angular_speed=1.0),
        state_max_age=2.0,  # a loaded machine can stall the receive thread past the 0.5 s default
    )
    return lambda **overrides: RangerBase(dataclasses.replace(config, **overrides))


class TestVirtualBus(BackToBackScenarios):
    REFUSED_ENABLE_TIMEOUT = 2.0  # the refusal waits all of it; the reason needs one 0x211 within it
    TIMEOUT = 30.0
