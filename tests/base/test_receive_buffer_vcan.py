"""The Ranger driver's receive buffer on a real vcan0: a reader that falls behind holds a few dozen
frames, not seconds of them (`RangerConfig.receive_buffer_bytes`). Counts what the kernel queued,
never how fast anything ran."""

from __future__ import annotations

import can
import pytest

from agent.base import ranger_codec as rc
from agent.base.ranger_driver import RangerConfig, _prepare_read_socket

pytestmark = pytest.mark.vcan

BURST = 150  # frames sent while nobody reads: under the kernel's default buffer (about 270 CAN frames)


def _drain(bus: can.BusABC) -> int:
    count = 0
    while bus.recv(timeout=0.5) is not None:
        count += 1
    return count


def test_a_reader_that_falls_behind_holds_a_few_dozen_frames_where_the_default_holds_them_all(
    vcan_channel: str,
) -> None:
    with (
        can.Bus(interface="socketcan", channel=vcan_channel) as sender,
        can.Bus(interface="socketcan", channel=vcan_channel) as driver_like,
        can.Bus(interface="socketcan", channel=vcan_channel) as default,
    ):
        _prepare_read_socket(driver_like, RangerConfig().receive_buffer_bytes)
        _prepare_read_socket(default, None)
        for i in range(BURST):  # nobody reads meanwhile: a reader stalled behind the bus
            sender.send(can.Message(arbitration_id=rc.ID_MOTION_STATE, data=i.to_bytes(2, "little")))
        held, held_by_default = _drain(driver_like), _drain(default)
    assert held_by_default == BURST
    # 8 KiB asked (16 KiB given) holds a few dozen frames; the kernel dropped the rest, not queued them.
    assert 0 < held <= 40, held
