"""The broadcast manager's message layout (linux/can/bcm.h) and the dead-man count: pure functions."""

from __future__ import annotations

import struct

import pytest

from agent.base import bcm

pytestmark = pytest.mark.unit


def test_tx_setup_is_the_kernels_head_then_one_can_frame() -> None:
    message = bcm.encode_tx_setup(
        0x111, bytes.fromhex("00fa000000000000"), flags=bcm.SETTIMER | bcm.TX_COUNTEVT, count=5, period_s=0.02
    )
    # x86_64 and aarch64: 3 u32, pad, 2 timevals of 2 longs, can_id, nframes = 56 bytes; can_frame 16.
    assert len(message) == 56 + 16
    opcode, flags, count, pad = struct.unpack_from("=4I", message)
    assert (opcode, flags, count, pad) == (bcm.TX_SETUP, bcm.SETTIMER | bcm.TX_COUNTEVT, 5, 0)
    assert struct.unpack_from("=4q", message, 16) == (0, 20_000, 0, 0)  # ival1 = 20 ms, ival2 = 0
    assert struct.unpack_from("=2I", message, 48) == (0x111, 1)
    can_id, dlc = struct.unpack_from("=IB", message, 56)
    assert (can_id, dlc) == (0x111, 8)
    assert message[64:72] == bytes.fromhex("00fa000000000000")


def test_a_period_of_a_second_or_more_splits_into_seconds_and_microseconds() -> None:
    message = bcm.encode_tx_setup(0x111, b"", flags=0, count=1, period_s=1.25)
    assert struct.unpack_from("=2q", message, 16) == (1, 250_000)


def test_short_data_is_padded_and_its_length_kept() -> None:
    message = bcm.encode_tx_setup(0x421, b"\x01", flags=0, count=1, period_s=0.1)
    assert message[60] == 1
    assert message[64:72] == b"\x01" + bytes(7)


@pytest.mark.parametrize(("can_id", "data"), [(0x800, b""), (-1, b""), (0x111, bytes(9))])
def test_what_a_classic_standard_frame_cannot_hold_is_refused(can_id: int, data: bytes) -> None:
    with pytest.raises(ValueError, match=r"can_id|data bytes"):
        bcm.encode_tx_setup(can_id, data, flags=0, count=1, period_s=0.02)


def test_a_head_sent_by_the_kernel_decodes() -> None:
    head = bcm.decode_head(bcm.encode_tx_delete(0x111))
    assert head == bcm.BcmHead(opcode=bcm.TX_DELETE, flags=0, count=0, can_id=0x111, nframes=0)
    expired = bcm.BCM_MSG_HEAD.pack(bcm.TX_EXPIRED, 0, 0, 0, 0, 0, 0, 0x111, 0)
    assert bcm.decode_head(expired).opcode == bcm.TX_EXPIRED


def test_a_truncated_head_is_a_value_error() -> None:
    with pytest.raises(ValueError, match="shorter"):
        bcm.decode_head(bytes(20))


@pytest.mark.parametrize(
    ("deadman_s", "period_s", "frames"), [(0.1, 0.02, 5), (0.02, 0.02, 1), (0.11, 0.02, 6), (0.5, 0.02, 25)]
)
def test_the_dead_man_is_a_whole_number_of_periods_rounded_up(
    deadman_s: float, period_s: float, frames: int
) -> None:
    assert bcm.deadman_count(deadman_s, period_s) == frames


def test_a_dead_man_shorter_than_a_period_is_refused() -> None:
    with pytest.raises(ValueError, match="deadman_s"):
        bcm.KernelCyclicFrame("vcan0", 0x111, period_s=0.02, deadman_s=0.01)


def test_refreshing_an_unopened_stream_is_a_bcm_error() -> None:
    stream = bcm.KernelCyclicFrame("vcan0", 0x111, period_s=0.02, deadman_s=0.1)
    with pytest.raises(bcm.BcmError, match="not open"):
        stream.refresh(bytes(8))
