"""The Ranger emulator as a process of its own (`firmware_shims.ranger.process`), on the host: its control
channel answers, refusals and exits are typed errors, and it closes. The bus side runs in the vcan tier."""

from __future__ import annotations

import pytest

from firmware_shims.ranger.process import EmulatorProcess, EmulatorProcessError

# python-can's virtual bus: nothing else hears the frames, which is all the control channel needs.
VIRTUAL = ["--interface", "virtual", "--channel", "emulator-process-test"]


def test_the_control_channel_sets_a_fault_resets_and_closes() -> None:
    emulator = EmulatorProcess.start(VIRTUAL)
    try:
        assert emulator.snapshot()["faults"]["estop"] is False
        emulator.set_fault("estop", True)
        assert emulator.snapshot()["faults"]["estop"] is True
        emulator.reset()
        assert emulator.snapshot()["faults"]["estop"] is False
    finally:
        emulator.close()
    assert emulator.process.returncode == 0  # it quit when asked, nothing killed it


def test_a_refused_request_is_a_typed_error_naming_the_request() -> None:
    emulator = EmulatorProcess.start(VIRTUAL)
    try:
        with pytest.raises(EmulatorProcessError, match="no-such-fault"):
            emulator.set_fault("no-such-fault", True)
        assert "x" in emulator.snapshot()  # and the channel still answers
    finally:
        emulator.close()


def test_an_emulator_that_exits_before_its_ready_line_is_a_typed_error() -> None:
    with pytest.raises(EmulatorProcessError, match="exited with status"):
        EmulatorProcess.start([*VIRTUAL, "--tick-ms", "not-a-number"])
