"""The base's raw CAN frames in the bag: the Ranger driver against the in-process emulator on
python-can's `virtual` bus, a sniffer on the same channel as the witness of what the wire carried;
and the kernel stream's content recorded when it changes (the virtual bus has no CAN_BCM, so that
part is the recorder's call alone)."""

from __future__ import annotations

import itertools
from pathlib import Path

import can
import pytest
from rosbags.rosbag2 import Reader

from agent.base import ranger_codec as rc
from agent.base.interface import BaseLimits
from agent.base.ranger_driver import RangerBase, RangerConfig, receive_filters
from agent.recorder.config import RecorderConfig
from agent.recorder.messages import typestore
from agent.recorder.recorder import FlightRecorder
from agent.taps import TapHub
from agent.types import BodyTwist
from firmware_shims.ranger.emulator import EmulatorConfig, RangerEmulator
from tests.trials.factory import make_record

pytestmark = pytest.mark.unit

_channels = itertools.count()
_SENT_IDS = {
    rc.ID_MOTION_COMMAND,
    rc.ID_LIGHT_COMMAND,
    rc.ID_MOTION_MODE_COMMAND,
    rc.ID_VERSION_REQUEST,
    rc.ID_CONTROL_MODE_COMMAND,
    rc.ID_CLEAR_ERRORS,
}

Frame = tuple[int, bytes, bool]  # id, data, is_tx


def _frames(bag: Path) -> list[tuple[int, Frame, str]]:
    """(/can/frames stamp, (id, data, is_tx), header.frame_id) in bag order."""
    store = typestore()
    out = []
    with Reader(bag) as reader:
        for connection, stamp_ns, raw in reader.messages():
            if connection.topic == "/can/frames":
                msg = store.deserialize_cdr(raw, connection.msgtype)
                stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
                assert stamp == stamp_ns
                out.append((stamp, (int(msg.id), bytes(msg.data), bool(msg.is_tx)), msg.header.frame_id))
    return out


def test_the_driver_s_frames_both_ways_are_recorded_as_the_wire_carried_them(tmp_path: Path) -> None:
    channel = f"recorder-can-{next(_channels)}"
    emulator = RangerEmulator(
        lambda: can.Bus(interface="virtual", channel=channel), config=EmulatorConfig(seed=1)
    )
    base = RangerBase(
        RangerConfig(
            interface="virtual",
            channel=channel,
            limits=BaseLimits(max_linear_speed=0.5, max_angular_speed=1.0),
            state_max_age=2.0,
        )
    )
    hub = TapHub(base.clock)
    recorder = FlightRecorder(RecorderConfig(record="on", queue_messages=100_000))
    hub.add(recorder)
    base.tap = hub
    sniffer = can.Bus(interface="virtual", channel=channel)
    wire: list[can.Message] = []
    with emulator, recorder:
        recorder.trial_started(run_dir=tmp_path, run_id="can", trial_index=0, stamp_ns=base.clock.now_ns())
        started_ns = base.clock.now_ns()
        with base:
            base.set_twist(BodyTwist(0.2, 0.0, 0.0))
            base.clock.sleep(0.3)
            base.set_twist(BodyTwist(0.0, 0.0, 0.0))
            base.clock.sleep(0.1)
        ended_ns = base.clock.now_ns()
        (bag,) = recorder.trial_ended(make_record(0))
        while (msg := sniffer.recv(timeout=0.0)) is not None:
            wire.append(msg)
    sniffer.shutdown()
    recorded = _frames(tmp_path / bag)

    sent = [f for _, f, _ in recorded if f[2]]
    received = [f for _, f, _ in recorded if not f[2]]
    wire_sent = [(m.arbitration_id, bytes(m.data), True) for m in wire if m.arbitration_id in _SENT_IDS]
    filters = receive_filters(base.config) or [{"can_id": 0, "can_mask": 0}]  # what the bus lets through
    wire_received = [
        (m.arbitration_id, bytes(m.data), False)
        for m in wire
        if m.arbitration_id not in _SENT_IDS
        and any(m.arbitration_id & f["can_mask"] == f["can_id"] & f["can_mask"] for f in filters)
    ]
    assert sent == wire_sent  # every frame the driver put on the bus, in order, and nothing else
    assert any(f[0] == rc.ID_MOTION_COMMAND and f[1] != bytes(8) for f in sent)  # the 0.2 m/s command
    # The driver reads only while open: what it read is one unbroken run of what the emulator sent
    # through the driver's receive filter.
    assert len(received) > 10
    n = len(received)
    assert any(wire_received[k : k + n] == received for k in range(len(wire_received) - n + 1))
    assert {f[0] for f in received} >= {rc.ID_SYSTEM_STATE, rc.ID_MOTION_STATE}
    # Stamps on the driver's clock, inside the trial; a received frame's is the bus stamp, read later.
    assert all(started_ns <= stamp <= ended_ns for stamp, _, _ in recorded)
    assert {frame_id for _, _, frame_id in recorded} == {"can"}
    assert recorder.stats.dropped == 0


def test_the_kernel_stream_s_content_is_recorded_when_it_changes_and_again_in_each_bag(
    tmp_path: Path,
) -> None:
    go, stop = (
        rc.encode_motion_command(0.2, 0.0, 0.0, 0.0).data,
        rc.encode_motion_command(0.0, 0.0, 0.0, 0.0).data,
    )
    with FlightRecorder(RecorderConfig(record="on")) as recorder:
        bags = []
        for index in range(2):
            recorder.trial_started(run_dir=tmp_path, run_id="bcm", trial_index=index, stamp_ns=0)
            for k, data in enumerate([stop] * 3 + [go] * 5 + [stop] * 2):  # a refresh every period
                recorder.kernel_stream_frame(100 + 20 * k, rc.ID_MOTION_COMMAND, data)
            bags += recorder.trial_ended(make_record(index))
    for bag in bags:
        recorded = _frames(tmp_path / bag)
        assert [(s, f[1], fid) for s, f, fid in recorded] == [
            (100, stop, "can_bcm"),
            (160, go, "can_bcm"),
            (260, stop, "can_bcm"),
        ]
        assert all(f[2] and f[0] == rc.ID_MOTION_COMMAND for _, f, _ in recorded)
