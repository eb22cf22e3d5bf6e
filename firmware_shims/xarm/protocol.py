"""Byte layouts of the xArm private Modbus-TCP protocol and report frames (spec xarm-tcp.md §2, §4).

Pure functions: header big-endian, 32-bit values little-endian f32, u16/u32 big-endian.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from typing import NamedTuple

HEADER = struct.Struct(">HHH")  # transaction id, protocol id, length
HEARTBEAT_PROTOCOL = 1

REAL_FRAME_SIZE = 87
NORMAL_FRAME_SIZE = 145
RICH_FRAME_SIZE = 587

STATUS_INVALID = 0x08
STATUS_NOT_READY = 0x10
STATUS_WARN = 0x20
STATUS_ERROR = 0x40


class Request(NamedTuple):
    transaction_id: int
    protocol_id: int
    register: int
    params: bytes


def split_requests(buffer: bytes) -> tuple[list[Request], bytes]:
    """Cut complete frames off the front of `buffer`; length = 1 + len(params) counts the register."""
    out = []
    while len(buffer) >= HEADER.size:
        tid, pid, length = HEADER.unpack_from(buffer)
        if len(buffer) < HEADER.size + length:
            break
        body = buffer[HEADER.size : HEADER.size + length]
        buffer = buffer[HEADER.size + length :]
        if length == 0:  # nothing to answer; heartbeats (protocol id 1) are dropped by the caller
            continue
        out.append(Request(tid, pid, body[0], bytes(body[1:])))
    return out, buffer


def encode_response(request: Request, status: int, payload: bytes) -> bytes:
    """Echo tid, pid and register; length = 2 + len(payload) counts register and status."""
    return (
        HEADER.pack(request.transaction_id, request.protocol_id, 2 + len(payload))
        + bytes([request.register, status & 0xFF])
        + payload
    )


def f32s(values: Sequence[float]) -> bytes:
    return struct.pack(f"<{len(values)}f", *values)


def read_f32s(data: bytes, count: int, offset: int = 0) -> tuple[float, ...]:
    return struct.unpack_from(f"<{count}f", data, offset)


class ReportState(NamedTuple):
    """Everything a report frame carries, in wire units (rad, mm, A)."""

    state: int
    mode: int
    cmdnum: int
    angles_rad: tuple[float, ...]  # 7
    pose_mm_rad: tuple[float, ...]  # 6
    torque_field: tuple[float, ...]  # 7: torque N·m, or current A after reg 70 = 1
    currents_a: tuple[float, ...]  # 7
    joint_speeds_rad_s: tuple[float, ...]  # 7
    motors_enabled: bool
    error_code: int
    warn_code: int
    collision_sensitivity: int
    teach_sensitivity: int
    report_current: bool
    counter: int
    version: str


def _prefix(size: int, s: ReportState) -> bytes:
    return (
        struct.pack(">IBH", size, (s.state & 0x0F) | ((s.mode & 0x0F) << 4), s.cmdnum & 0xFFFF)
        + f32s(s.angles_rad)
        + f32s(s.pose_mm_rad)
        + f32s(s.torque_field)
    )


def real_frame(s: ReportState) -> bytes:
    """Port 30003, 100 Hz: the 87-byte common prefix only."""
    return _prefix(REAL_FRAME_SIZE, s)


def _normal_body(s: ReportState) -> bytes:
    bits = 0x3F if s.motors_enabled else 0x00
    return (
        bytes([bits, bits, s.error_code & 0xFF, s.warn_code & 0xFF])
        + f32s((0.0,) * 6)  # TCP offset
        + f32s((0.0,) * 4)  # TCP load
        + bytes([s.collision_sensitivity, s.teach_sensitivity])
        + f32s((0.0, 0.0, -1.0))  # gravity direction
    )


def normal_frame(s: ReportState) -> bytes:
    """Port 30001, 5 Hz, 145 bytes."""
    frame = _prefix(NORMAL_FRAME_SIZE, s) + _normal_body(s)
    assert len(frame) == NORMAL_FRAME_SIZE
    return frame


def rich_frame(s: ReportState) -> bytes:
    """Port 30002, 5 Hz, 587 bytes: the normal layout plus limits, speeds, currents (offset 355)."""
    head = _prefix(RICH_FRAME_SIZE, s) + _normal_body(s)
    version = s.version.encode("ascii")[:30].ljust(30, b"\0")
    rich = (
        bytes([6, 6, 0xAA, 0x55, 0, 0])  # robot type, axis, master id, slave id, motor tid, fid
        + version
        + f32s((1000.0, 1.0, 50000.0, 0.1, 1000.0))  # TCP jerk, min acc, max acc, min speed, max speed
        + f32s((20.0, 0.01, 20.0, 0.0001, 3.14))  # joint jerk, min acc, max acc, min speed, max speed
        + f32s((2.3, 2.7))  # rotation jerk, max acc
        + bytes(16)  # servo (status, code) x7, tool IO codes
        + bytes([30] * 7)  # temperatures °C
        + f32s((0.0, *s.joint_speeds_rad_s))
        + struct.pack(">I", s.counter & 0xFFFFFFFF)
        + f32s((0.0,) * 6)  # world offset
        + bytes([0, 0, 0, 0, 0])  # cgpio/tgpio reset, simulation robot (must be 0), self-collision, tool
        + f32s((0.0,) * 6)  # tool params
        + struct.pack(">7H", *([4800] * 7))  # voltages x100
        + f32s(s.currents_a)
        + bytes(50)  # CGPIO block 383..432
        + f32s((0.0,) * 12)  # FT ext / raw
        + bytes([0])  # identification progress
        + f32s((0.0, 0.0, 0.0))  # axis-angle orientation
        + bytes([0x04 if s.report_current else 0x00])  # config bits: bit 2 reporting current
    )
    frame = head + rich
    frame += bytes(RICH_FRAME_SIZE - len(frame))
    assert len(frame) == RICH_FRAME_SIZE, len(frame)
    return frame
