"""Pure encode/decode functions for the AgileX Ranger Mini 2 CAN protocol (V2), spec ranger-mini-2-can.md.

SI units at the API (m, m/s, rad, rad/s, V, A), integers only at the wire. Every decoder checks the
frame (standard ID, data length) and raises `RangerCodecError`, never IndexError or struct.error.
"""

from __future__ import annotations

import enum
import math
import struct
from collections.abc import Callable
from typing import NamedTuple, TypeVar

from agent.errors import ProtocolError

MAX_STANDARD_ID = 0x7FF
CLASSIC_CAN_MAX_DLC = 8

# Host -> base
ID_MOTION_COMMAND = 0x111
ID_LIGHT_COMMAND = 0x121
ID_MOTION_MODE_COMMAND = 0x141
ID_VERSION_REQUEST = 0x411
ID_CONTROL_MODE_COMMAND = 0x421
ID_CLEAR_ERRORS = 0x441
# Base -> host
ID_SYSTEM_STATE = 0x211
ID_MOTION_STATE = 0x221
ID_LIGHT_STATE = 0x231
ID_RC_STATE = 0x241
ID_ACTUATOR_HIGH_SPEED_FIRST = 0x251
ID_ACTUATOR_LOW_SPEED_FIRST = 0x261
ID_STEERING_ANGLES = 0x271
ID_WHEEL_SPEEDS = 0x281
ID_MOTION_MODE_STATE = 0x291
ID_ODOMETRY = 0x311
ID_BMS_BASIC = 0x361
ID_BMS_EXTENDED = 0x362
ID_VERSION_RESPONSE = 0x41A
# Both directions (ugv_sdk's ASCII version query: the request and each reply chunk share the ID)
ID_VERSION_ASCII = 0x4A1

NUM_ACTUATORS = 8

_INT16 = struct.Struct(">h")
_INT16X4 = struct.Struct(">hhhh")
_UINT16X4 = struct.Struct(">HHHH")
_INT32X2 = struct.Struct(">ii")


_E = TypeVar("_E", bound=enum.IntEnum)


class RangerCodecError(ProtocolError):
    """A Ranger CAN frame does not decode or a value does not fit its wire field."""


class VehicleState(enum.IntEnum):
    """0x211 B0."""

    NORMAL = 0x00
    ESTOP = 0x01
    FAULT = 0x02


class ControlMode(enum.IntEnum):
    """0x211 B1 and 0x421 B0."""

    STANDBY = 0x00
    CAN = 0x01
    UART = 0x02
    REMOTE = 0x03


class MotionMode(enum.IntEnum):
    """0x141 B0 and 0x291 B0, Ranger Mini 2 numbering (SDK `RangerInterface::MotionMode`)."""

    DUAL_ACKERMANN = 0
    PARALLEL = 1
    SPIN = 2
    PARK = 3
    SIDE_SLIP = 4


class ErrorFlags(enum.IntFlag):
    """0x211 B4-B5 error bits (generic V2 masks; their meaning on the RM2 is UNCONFIRMED)."""

    BATTERY_FAULT = 0x0001
    BATTERY_WARNING = 0x0002
    RC_SIGNAL_LOST = 0x0004
    MOTOR1_COMM = 0x0008
    MOTOR2_COMM = 0x0010
    MOTOR3_COMM = 0x0020
    MOTOR4_COMM = 0x0040
    STEERING_ENCODER = 0x0080
    MOTOR_DRIVER = 0x0100
    HOST_COMM = 0x0200


_ERROR_WORDS: dict[ErrorFlags, str] = {
    ErrorFlags.BATTERY_FAULT: "battery under-voltage fault",
    ErrorFlags.BATTERY_WARNING: "battery low warning",
    ErrorFlags.RC_SIGNAL_LOST: "RC signal lost",
    ErrorFlags.MOTOR1_COMM: "motor 1 communication fault",
    ErrorFlags.MOTOR2_COMM: "motor 2 communication fault",
    ErrorFlags.MOTOR3_COMM: "motor 3 communication fault",
    ErrorFlags.MOTOR4_COMM: "motor 4 communication fault",
    ErrorFlags.STEERING_ENCODER: "steering encoder fault",
    ErrorFlags.MOTOR_DRIVER: "motor driver fault",
    ErrorFlags.HOST_COMM: "host communication timeout",
}


def describe_errors(code: int) -> list[str]:
    """The 0x211 error word in words, lowest bit first; unknown bits as hex."""
    words = [text for flag, text in _ERROR_WORDS.items() if code & flag]
    unknown = code & ~sum(_ERROR_WORDS) & 0xFFFF
    if unknown:
        words.append(f"unknown error bits 0x{unknown:04X}")
    return words


class DriverStatus(enum.IntFlag):
    """0x261-0x268 B5 (bit 6 polarity is contradictory between documents)."""

    SUPPLY_LOW = 0x01
    MOTOR_OVER_TEMPERATURE = 0x02
    OVER_CURRENT = 0x04
    DRIVER_OVER_TEMPERATURE = 0x08
    SENSOR_FAULT = 0x10
    DRIVER_ERROR = 0x20
    DRIVER_ENABLED = 0x40
    RESET = 0x80


class SwitchPosition(enum.IntEnum):
    """One 2-bit RC switch field in 0x241 B0; NOT_REPORTED when no transmitter fills it."""

    NOT_REPORTED = 0
    MIDDLE = 1
    UP = 2
    DOWN = 3


class LightMode(enum.IntEnum):
    OFF = 0
    ON = 1
    BREATHING = 2
    CUSTOM = 3


class CanFrame(NamedTuple):
    """A classic CAN frame with a standard ID; the DLC is `len(data)`."""

    can_id: int
    data: bytes


# ---------------------------------------------------------------------------------------------------
# Decoded feedback (base -> host)


class SystemState(NamedTuple):
    vehicle_state: VehicleState
    control_mode: ControlMode
    battery_voltage: float  # V
    error_code: int  # ErrorFlags bits
    rolling_count: int


class MotionState(NamedTuple):
    """0x221 (same layout as 0x111): the base's measured motion."""

    linear: float  # m/s
    angular: float  # rad/s
    lateral: float  # m/s
    steering: float  # rad


class LightState(NamedTuple):
    host_control: bool
    front_mode: LightMode
    front_brightness: int  # 0..100 %
    rear_mode: LightMode
    rear_brightness: int
    rolling_count: int


class RcState(NamedTuple):
    swa: SwitchPosition
    swb: SwitchPosition
    swc: SwitchPosition
    swd: SwitchPosition
    right_horizontal: int  # stick, int8 (range UNCONFIRMED, probably -100..100)
    right_vertical: int
    left_vertical: int
    left_horizontal: int
    knob_vra: int
    rolling_count: int


class ActuatorHighSpeed(NamedTuple):
    actuator: int  # 1..8 (1-4 drive, 5-8 steer)
    motor_speed_rpm: int
    current: float  # A
    position_pulses: int


class ActuatorLowSpeed(NamedTuple):
    actuator: int
    driver_voltage: float  # V
    driver_temperature_c: int
    motor_temperature_c: int
    status: DriverStatus


class SteeringAngles(NamedTuple):
    """0x271: steering motors 5..8, rad (which corner is which is UNCONFIRMED)."""

    angles: tuple[float, float, float, float]


class WheelSpeeds(NamedTuple):
    """0x281: drive motors 1..4, m/s (the SDK's reading; the unit is UNCONFIRMED)."""

    speeds: tuple[float, float, float, float]


class MotionModeState(NamedTuple):
    mode: MotionMode
    changing: bool


class Odometers(NamedTuple):
    """0x311 cumulative left/right odometers, m (wire: int32 mm)."""

    left: float
    right: float
    left_mm: int
    right_mm: int


class BmsBasic(NamedTuple):
    soc_percent: int
    soh_percent: int
    voltage: float  # V
    current: float  # A (sign convention UNCONFIRMED)
    temperature_c: float


class BmsExtended(NamedTuple):
    alarm_status_1: int
    alarm_status_2: int
    warning_status_1: int
    warning_status_2: int


class VersionInfo(NamedTuple):
    """0x41A: (major, minor) of each component."""

    controller_hw: tuple[int, int]
    driver_hw: tuple[int, int]
    controller_sw: tuple[int, int]
    driver_sw: tuple[int, int]


class VersionTextChunk(NamedTuple):
    """One 0x4A1 reply frame: up to 8 characters, non-printable bytes as spaces (as ugv_sdk does)."""

    text: str


class VersionQuery(NamedTuple):
    """A 0x4A1 request (DLC 1, B0 = 1) from some host on the bus."""


class UnknownFrame(NamedTuple):
    """A standard-ID frame this codec does not decode (host commands, IMU, ...): counted, ignored."""

    can_id: int
    data: bytes


Feedback = (
    SystemState
    | MotionState
    | LightState
    | RcState
    | ActuatorHighSpeed
    | ActuatorLowSpeed
    | SteeringAngles
    | WheelSpeeds
    | MotionModeState
    | Odometers
    | BmsBasic
    | BmsExtended
    | VersionInfo
    | VersionTextChunk
    | VersionQuery
    | UnknownFrame
)


# ---------------------------------------------------------------------------------------------------
# Encoders (host -> base)


def _to_wire(value: float, scale: float, name: str, low: int, high: int) -> int:
    """Round `value / scale` to the nearest integer (ugv_sdk truncates: within 1 LSB) and range-check."""
    if not math.isfinite(value):
        raise RangerCodecError(f"{name} = {value!r} is not a finite number")
    raw = round(value / scale)
    if not low <= raw <= high:
        raise RangerCodecError(f"{name} = {value!r} does not fit the wire field ({low}..{high} x {scale})")
    return raw


def _int16(value: float, scale: float, name: str) -> int:
    return _to_wire(value, scale, name, -0x8000, 0x7FFF)


def encode_motion_command(linear: float, angular: float, lateral: float, steering: float) -> CanFrame:
    """0x111: linear m/s, angular rad/s, lateral m/s, steering rad; each int16 BE at 0.001."""
    data = _INT16X4.pack(
        _int16(linear, 0.001, "linear"),
        _int16(angular, 0.001, "angular"),
        _int16(lateral, 0.001, "lateral"),
        _int16(steering, 0.001, "steering"),
    )
    return CanFrame(ID_MOTION_COMMAND, data)


def encode_control_mode(mode: ControlMode = ControlMode.CAN) -> CanFrame:
    """0x421 "take control": B0 = requested mode, DLC 8 as ugv_sdk sends it."""
    return CanFrame(ID_CONTROL_MODE_COMMAND, bytes([int(ControlMode(mode)), 0, 0, 0, 0, 0, 0, 0]))


def encode_motion_mode(mode: MotionMode) -> CanFrame:
    """0x141: B0 = motion mode, DLC 8."""
    return CanFrame(ID_MOTION_MODE_COMMAND, bytes([int(MotionMode(mode)), 0, 0, 0, 0, 0, 0, 0]))


class LightCommand(NamedTuple):
    host_control: bool = False
    front_mode: LightMode = LightMode.OFF
    front_brightness: int = 0
    rear_mode: LightMode = LightMode.OFF
    rear_brightness: int = 0


def encode_light_command(command: LightCommand, count: int = 0) -> CanFrame:
    """0x121; B7 is a rolling count the SDK increments per command."""
    for name in ("front_brightness", "rear_brightness"):
        value = getattr(command, name)
        if not 0 <= value <= 100:
            raise RangerCodecError(f"{name} = {value!r}: expected 0..100 %")
    data = bytes(
        [
            1 if command.host_control else 0,
            int(LightMode(command.front_mode)),
            command.front_brightness,
            int(LightMode(command.rear_mode)),
            command.rear_brightness,
            0,
            0,
            count & 0xFF,
        ]
    )
    return CanFrame(ID_LIGHT_COMMAND, data)


def encode_clear_errors(code: int = 0x00) -> CanFrame:
    """0x441: B0 = 0 clears all, 1..4 motor 1..4 (codes on the RM2 UNCONFIRMED); padded with zeros."""
    if not 0 <= code <= 0xFF:
        raise RangerCodecError(f"error-clear code {code!r}: expected 0..255")
    return CanFrame(ID_CLEAR_ERRORS, bytes([code, 0, 0, 0, 0, 0, 0, 0]))


def encode_version_request() -> CanFrame:
    """0x411 manual-style version request, DLC 1 (answered by 0x41A)."""
    return CanFrame(ID_VERSION_REQUEST, b"\x01")


def encode_version_request_ascii() -> CanFrame:
    """0x4A1 ugv_sdk-style version request, DLC 1 (answered by >= 10 ASCII 0x4A1 frames)."""
    return CanFrame(ID_VERSION_ASCII, b"\x01")


# ---------------------------------------------------------------------------------------------------
# Decoders (base -> host)


def _need(data: bytes, length: int, name: str) -> None:
    if len(data) != length:
        raise RangerCodecError(f"{name}: DLC {len(data)}, expected {length}")


def _enum(kind: type[_E], value: int, name: str) -> _E:
    try:
        return kind(value)
    except ValueError as err:
        raise RangerCodecError(f"{name}: unknown value {value}") from err


def _decode_system_state(data: bytes) -> SystemState:
    _need(data, 8, "0x211 system state")
    return SystemState(
        vehicle_state=_enum(VehicleState, data[0], "0x211 vehicle state"),
        control_mode=_enum(ControlMode, data[1], "0x211 control mode"),
        battery_voltage=_INT16.unpack_from(data, 2)[0] * 0.1,  # the SDK decodes through a signed cast
        error_code=(data[4] << 8) | data[5],
        rolling_count=data[7],
    )


def _decode_motion_state(data: bytes) -> MotionState:
    _need(data, 8, "0x221 motion state")
    linear, angular, lateral, steering = _INT16X4.unpack(data)
    return MotionState(linear * 0.001, angular * 0.001, lateral * 0.001, steering * 0.001)


def _decode_light_state(data: bytes) -> LightState:
    _need(data, 8, "0x231 light state")
    return LightState(
        host_control=data[0] != 0,
        front_mode=_enum(LightMode, data[1], "0x231 front light mode"),
        front_brightness=data[2],
        rear_mode=_enum(LightMode, data[3], "0x231 rear light mode"),
        rear_brightness=data[4],
        rolling_count=data[7],
    )


def _int8(byte: int) -> int:
    return byte - 0x100 if byte & 0x80 else byte


def _decode_rc_state(data: bytes) -> RcState:
    _need(data, 8, "0x241 RC state")
    switches = data[0]
    return RcState(
        swa=SwitchPosition(switches & 0x3),
        swb=SwitchPosition((switches >> 2) & 0x3),
        swc=SwitchPosition((switches >> 4) & 0x3),
        swd=SwitchPosition((switches >> 6) & 0x3),
        right_horizontal=_int8(data[1]),
        right_vertical=_int8(data[2]),
        left_vertical=_int8(data[3]),
        left_horizontal=_int8(data[4]),
        knob_vra=_int8(data[5]),
        rolling_count=data[7],
    )


def _decode_actuator_high_speed(can_id: int, data: bytes) -> ActuatorHighSpeed:
    _need(data, 8, f"0x{can_id:03X} actuator state")
    rpm, current_da, pulses = struct.unpack(">hhi", data)
    return ActuatorHighSpeed(can_id - 0x250, rpm, current_da * 0.1, pulses)


def _decode_actuator_low_speed(can_id: int, data: bytes) -> ActuatorLowSpeed:
    _need(data, 8, f"0x{can_id:03X} actuator driver state")
    voltage_dv, driver_temp = struct.unpack_from(">Hh", data)
    return ActuatorLowSpeed(
        can_id - 0x260, voltage_dv * 0.1, driver_temp, _int8(data[4]), DriverStatus(data[5])
    )


def _decode_steering_angles(data: bytes) -> SteeringAngles:
    _need(data, 8, "0x271 steering angles")
    a, b, c, d = _INT16X4.unpack(data)
    return SteeringAngles((a * 0.001, b * 0.001, c * 0.001, d * 0.001))


def _decode_wheel_speeds(data: bytes) -> WheelSpeeds:
    _need(data, 8, "0x281 wheel speeds")
    a, b, c, d = _INT16X4.unpack(data)
    return WheelSpeeds((a * 0.001, b * 0.001, c * 0.001, d * 0.001))


def _decode_motion_mode_state(data: bytes) -> MotionModeState:
    # Weston's encoder sends DLC 2 (B2-B7 unused); the firmware and our emulator send 8.
    if not 2 <= len(data) <= 8:
        raise RangerCodecError(f"0x291 motion mode: DLC {len(data)}, expected 2..8")
    return MotionModeState(_enum(MotionMode, data[0], "0x291 motion mode"), data[1] != 0)


def _decode_odometry(data: bytes) -> Odometers:
    _need(data, 8, "0x311 odometry")
    left_mm, right_mm = _INT32X2.unpack(data)
    return Odometers(left_mm * 0.001, right_mm * 0.001, left_mm, right_mm)


def _decode_bms_basic(data: bytes) -> BmsBasic:
    _need(data, 8, "0x361 BMS")
    voltage_cv, current_da, temperature_dc = struct.unpack_from(">hhh", data, 2)
    # RM2 sends 0.01 V (RangerMiniV2Base applies a further 0.1 to the generic 0.1 V scale).
    return BmsBasic(data[0], data[1], voltage_cv * 0.01, current_da * 0.1, temperature_dc * 0.1)


def _decode_bms_extended(data: bytes) -> BmsExtended:
    _need(data, 8, "0x362 BMS status")
    return BmsExtended(data[0], data[1], data[2], data[3])


def _decode_version_response(data: bytes) -> VersionInfo:
    _need(data, 8, "0x41A version")
    parts = [(word >> 8, word & 0xFF) for word in _UINT16X4.unpack(data)]
    return VersionInfo(parts[0], parts[1], parts[2], parts[3])


def _decode_version_ascii(data: bytes) -> VersionTextChunk | VersionQuery:
    if data == b"\x01":
        return VersionQuery()
    if not 1 <= len(data) <= 8:
        raise RangerCodecError(f"0x4A1 version text: DLC {len(data)}, expected 1..8")
    return VersionTextChunk("".join(chr(b) if 0x20 <= b < 0x7F else " " for b in data))


_DECODERS: dict[int, Callable[[bytes], Feedback]] = {
    ID_SYSTEM_STATE: _decode_system_state,
    ID_MOTION_STATE: _decode_motion_state,
    ID_LIGHT_STATE: _decode_light_state,
    ID_RC_STATE: _decode_rc_state,
    ID_STEERING_ANGLES: _decode_steering_angles,
    ID_WHEEL_SPEEDS: _decode_wheel_speeds,
    ID_MOTION_MODE_STATE: _decode_motion_mode_state,
    ID_ODOMETRY: _decode_odometry,
    ID_BMS_BASIC: _decode_bms_basic,
    ID_BMS_EXTENDED: _decode_bms_extended,
    ID_VERSION_RESPONSE: _decode_version_response,
    ID_VERSION_ASCII: _decode_version_ascii,
}


def _actuator_decoder(can_id: int, decode: Callable[[int, bytes], Feedback]) -> Callable[[bytes], Feedback]:
    def decode_one(data: bytes) -> Feedback:
        return decode(can_id, data)

    return decode_one


for _n in range(NUM_ACTUATORS):
    _DECODERS[ID_ACTUATOR_HIGH_SPEED_FIRST + _n] = _actuator_decoder(
        ID_ACTUATOR_HIGH_SPEED_FIRST + _n, _decode_actuator_high_speed
    )
    _DECODERS[ID_ACTUATOR_LOW_SPEED_FIRST + _n] = _actuator_decoder(
        ID_ACTUATOR_LOW_SPEED_FIRST + _n, _decode_actuator_low_speed
    )

DECODED_IDS: frozenset[int] = frozenset(_DECODERS)
# Per-motor feedback (0x251-0x258 speed, current, pulses; 0x261-0x268 driver state): diagnostics only.
ACTUATOR_IDS: frozenset[int] = frozenset(
    first + n
    for first in (ID_ACTUATOR_HIGH_SPEED_FIRST, ID_ACTUATOR_LOW_SPEED_FIRST)
    for n in range(NUM_ACTUATORS)
)


def decode_frame(
    can_id: int,
    data: bytes | bytearray,
    *,
    is_extended_id: bool = False,
    is_remote_frame: bool = False,
) -> Feedback:
    """Decode one received frame; `UnknownFrame` for a standard ID this codec does not know.

    Raises `RangerCodecError` for an extended or out-of-range ID, a remote frame, more than 8 data
    bytes, a DLC that does not match the ID's layout, or an enum byte with no defined meaning.
    """
    if is_extended_id:
        raise RangerCodecError(f"extended ID 0x{can_id:08X}: the Ranger uses 11-bit standard IDs only")
    if not 0 <= can_id <= MAX_STANDARD_ID:
        raise RangerCodecError(f"ID {can_id!r} is not an 11-bit standard ID")
    if is_remote_frame:
        raise RangerCodecError(f"remote frame for 0x{can_id:03X}: the Ranger sends data frames only")
    payload = bytes(data)
    if len(payload) > CLASSIC_CAN_MAX_DLC:
        raise RangerCodecError(f"0x{can_id:03X}: {len(payload)} data bytes; classic CAN carries at most 8")
    decoder = _DECODERS.get(can_id)
    if decoder is None:
        return UnknownFrame(can_id, payload)
    return decoder(payload)


def assemble_version_text(chunks: list[VersionTextChunk]) -> str:
    """Concatenate 0x4A1 reply chunks as ugv_sdk does (it waits for >= 80 characters)."""
    return "".join(c.text for c in chunks).strip()
