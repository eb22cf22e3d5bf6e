"""Frames sent and received over a real kernel vcan0 through python-can's `socketcan` interface."""

from __future__ import annotations

import errno
from collections.abc import Iterator

import can
import pytest

from tests.vcan.fixtures import VcanLink

pytestmark = pytest.mark.vcan

# Generous: syscalls under User-Mode Linux are slow, and recv returns as soon as the frame arrives.
RECV_TIMEOUT_S = 10.0


@pytest.fixture
def sender(vcan_channel: str) -> Iterator[can.BusABC]:
    bus = can.Bus(interface="socketcan", channel=vcan_channel)
    yield bus
    bus.shutdown()


@pytest.fixture
def receiver(vcan_channel: str) -> Iterator[can.BusABC]:
    bus = can.Bus(interface="socketcan", channel=vcan_channel)
    yield bus
    bus.shutdown()


def test_standard_frame_sent_on_one_bus_arrives_on_the_other(
    sender: can.BusABC, receiver: can.BusABC
) -> None:
    sender.send(can.Message(arbitration_id=0x123, data=[1, 2, 3, 4], is_extended_id=False))

    received = receiver.recv(timeout=RECV_TIMEOUT_S)

    assert received is not None, "no frame arrived on vcan0"
    assert received.arbitration_id == 0x123
    assert not received.is_extended_id
    assert bytes(received.data) == b"\x01\x02\x03\x04"


def test_extended_id_frame_keeps_its_29_bit_id(sender: can.BusABC, receiver: can.BusABC) -> None:
    sender.send(can.Message(arbitration_id=0x18FF50E5, data=b"\xde\xad\xbe\xef\x00\x11", is_extended_id=True))

    received = receiver.recv(timeout=RECV_TIMEOUT_S)

    assert received is not None, "no frame arrived on vcan0"
    assert received.arbitration_id == 0x18FF50E5
    assert received.is_extended_id
    assert bytes(received.data) == b"\xde\xad\xbe\xef\x00\x11"


def test_kernel_filter_passes_only_the_matching_id(vcan_channel: str, sender: can.BusABC) -> None:
    filters: list[can.typechecking.CanFilter] = [{"can_id": 0x211, "can_mask": 0x7FF, "extended": False}]
    with can.Bus(interface="socketcan", channel=vcan_channel, can_filters=filters) as filtered:
        # vcan keeps order, so the first frame received after these two proves the 0x100 one was dropped.
        sender.send(can.Message(arbitration_id=0x100, data=[0xAA], is_extended_id=False))
        sender.send(can.Message(arbitration_id=0x211, data=[0xBB], is_extended_id=False))

        received = filtered.recv(timeout=RECV_TIMEOUT_S)

    assert received is not None, "the matching frame did not arrive"
    assert received.arbitration_id == 0x211
    assert bytes(received.data) == b"\xbb"


def test_send_on_a_downed_link_raises_can_operation_error(vcan_link: VcanLink, sender: can.BusABC) -> None:
    vcan_link.down()

    with pytest.raises(can.CanOperationError):
        sender.send(can.Message(arbitration_id=0x42, data=[1], is_extended_id=False))


def test_fresh_buses_exchange_frames_once_the_link_is_back_up(vcan_link: VcanLink) -> None:
    vcan_link.down()
    vcan_link.up()

    with (
        can.Bus(interface="socketcan", channel=vcan_link.channel) as sender,
        can.Bus(interface="socketcan", channel=vcan_link.channel) as receiver,
    ):
        sender.send(can.Message(arbitration_id=0x43, data=[2], is_extended_id=False))
        received = receiver.recv(timeout=RECV_TIMEOUT_S)

    assert received is not None, "no frame after the link came back up"
    assert received.arbitration_id == 0x43


def test_a_bus_open_across_an_outage_reports_it_once_then_sends_again(
    vcan_link: VcanLink, sender: can.BusABC
) -> None:
    # The kernel leaves ENETDOWN pending on sockets bound to a link that went down; the next call gets it.
    vcan_link.down()
    vcan_link.up()

    with can.Bus(interface="socketcan", channel=vcan_link.channel) as receiver:
        with pytest.raises(can.CanOperationError) as stale:
            sender.send(can.Message(arbitration_id=0x44, data=[3], is_extended_id=False))
        sender.send(can.Message(arbitration_id=0x45, data=[4], is_extended_id=False))
        received = receiver.recv(timeout=RECV_TIMEOUT_S)

    assert stale.value.error_code == errno.ENETDOWN
    assert received is not None, "the bus did not send again after reporting the outage"
    assert received.arbitration_id == 0x45
