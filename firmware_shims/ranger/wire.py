"""The emulator's own byte layouts (base side of ranger-mini-2-can.md), written apart from the agent codec.

Kept independent on purpose: the back-to-back tests then check two readings of the spec against each
other instead of one codec against itself. Receivers ignore the DLC as the firmware does (short frames
are zero-padded); every transmitted frame has DLC 8.
"""

from __future__ import annotations

import math
import struct
from typing import NamedTuple

_H4 = struct.Struct(">hhhh")


def _i16(value: float, scale: float) -> int:
    """SI value -> int16 at `scale`, saturating (the firmware never sends an out-of-range value)."""
    if not math.isfinite(value):
        return 0
    return max(-0x8000, min(0x7FFF, round(value / scale)))


def pad8(data: bytes) -> bytes:
    return (bytes(data) + bytes(8))[:8]


class HostMotion(NamedTuple):
    linear: float  # m/s
    angular: float  # rad/s
    lateral: float  # m/s
    steering: float  # rad


def read_motion_command(data: bytes) -> HostMotion:
    """0x111, four int16 BE at 0.001 (m/s, rad/s, m/s, rad)."""
    linear, angular, lateral, steering = _H4.unpack(pad8(data))
    return HostMotion(linear / 1000.0, angular / 1000.0, lateral / 1000.0, steering / 1000.0)


class HostLights(NamedTuple):
    enabled: int
    front_mode: int
    front_brightness: int
    rear_mode: int
    rear_brightness: int


def read_light_command(data: bytes) -> HostLights:
    b = pad8(data)
    return HostLights(b[0], b[1], b[2], b[3], b[4])


def system_state(
    vehicle_state: int, control_mode: int, battery_v: float, error_code: int, count: int
) -> bytes:
    return struct.pack(
        ">BBhHBB", vehicle_state, control_mode, _i16(battery_v, 0.1), error_code & 0xFFFF, 0, count & 0xFF
    )


def motion_state(linear: float, angular: float, lateral: float, steering: float) -> bytes:
    return _H4.pack(_i16(linear, 0.001), _i16(angular, 0.001), _i16(lateral, 0.001), _i16(steering, 0.001))


def light_state(lights: HostLights, count: int) -> bytes:
    return bytes(
        [
            lights.enabled,
            lights.front_mode,
            lights.front_brightness,
            lights.rear_mode,
            lights.rear_brightness,
            0,
            0,
            count & 0xFF,
        ]
    )


def rc_state(
    switches: tuple[int, int, int, int], sticks: tuple[int, int, int, int], vra: int, count: int
) -> bytes:
    """0x241; `switches` = (SWA, SWB, SWC, SWD), each 2 up, 1 middle, 3 down."""
    swa, swb, swc, swd = switches
    packed = (swa & 3) | (swb & 3) << 2 | (swc & 3) << 4 | (swd & 3) << 6
    return struct.pack(">BbbbbbBB", packed, *sticks, vra, 0, count & 0xFF)


def actuator_high_speed(rpm: float, current_a: float, pulses: int) -> bytes:
    wrapped = (pulses + 2**31) % 2**32 - 2**31  # int32 two's-complement wrap
    return struct.pack(">hhi", _i16(rpm, 1.0), _i16(current_a, 0.1), wrapped)


def actuator_low_speed(voltage_v: float, driver_temp_c: int, motor_temp_c: int, status: int) -> bytes:
    voltage_dv = max(0, min(0xFFFF, round(voltage_v * 10)))
    return struct.pack(">HhbBH", voltage_dv, driver_temp_c, motor_temp_c, status & 0xFF, 0)


def four_int16_milli(values: tuple[float, float, float, float]) -> bytes:
    """0x271 (rad) and 0x281 (m/s): four int16 BE at 0.001."""
    return _H4.pack(*(_i16(v, 0.001) for v in values))


def motion_mode_state(mode: int, changing: bool) -> bytes:
    return bytes([mode & 0xFF, 1 if changing else 0, 0, 0, 0, 0, 0, 0])


def odometry(left_mm: int, right_mm: int) -> bytes:
    def wrap(v: int) -> int:
        return (v + 2**31) % 2**32 - 2**31

    return struct.pack(">ii", wrap(left_mm), wrap(right_mm))


def bms_basic(soc: int, soh: int, voltage_v: float, current_a: float, temperature_c: float) -> bytes:
    return struct.pack(
        ">BBhhh", soc, soh, _i16(voltage_v, 0.01), _i16(current_a, 0.1), _i16(temperature_c, 0.1)
    )


def bms_extended(alarm1: int, alarm2: int, warn1: int, warn2: int) -> bytes:
    return bytes([alarm1, alarm2, warn1, warn2, 0, 0, 0, 0])


def version_response(
    ctrl_hw: tuple[int, int], drv_hw: tuple[int, int], ctrl_sw: tuple[int, int], drv_sw: tuple[int, int]
) -> bytes:
    return b"".join(bytes(v) for v in (ctrl_hw, drv_hw, ctrl_sw, drv_sw))


def version_ascii_frames(text: str, min_frames: int = 10) -> list[bytes]:
    """`text` as space-padded 8-byte frames, at least `min_frames` (ugv_sdk wants >= 80 chars)."""
    raw = text.encode("ascii", "replace")
    length = max(min_frames * 8, -(-len(raw) // 8) * 8)
    raw = raw.ljust(length, b" ")
    return [raw[i : i + 8] for i in range(0, length, 8)]
