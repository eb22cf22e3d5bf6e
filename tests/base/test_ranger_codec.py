"""The Ranger codec against the spec's test vectors (ugv_sdk's own encoder output) and properties."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.base import ranger_codec as rc
from agent.errors import ProtocolError
from firmware_shims.ranger import wire

pytestmark = pytest.mark.unit


def _hex(frame: rc.CanFrame) -> str:
    return f"{frame.can_id:03X}#{frame.data.hex().upper()}"


# --- encoders against the spec's vectors -------------------------------------------------------


@pytest.mark.parametrize(
    ("call", "expected"),
    [
        ((0.5, 0.0, 0.0, 0.4), "111#01F4000000000190"),
        ((-0.2, -1.0, 0.0, -1.54), "111#FF38FC180000F9FC"),
        ((0.0, 0.0, 0.0, 0.4), "111#0000000000000190"),
    ],
)
def test_motion_command_matches_sdk_vector(call: tuple[float, float, float, float], expected: str) -> None:
    assert _hex(rc.encode_motion_command(*call)) == expected


def test_enable_can_control_matches_sdk_frame() -> None:
    assert _hex(rc.encode_control_mode(rc.ControlMode.CAN)) == "421#0100000000000000"


def test_motion_mode_frame_is_mode_then_zeros() -> None:
    assert _hex(rc.encode_motion_mode(rc.MotionMode.SPIN)) == "141#0200000000000000"


def test_light_command_matches_sdk_example() -> None:
    command = rc.LightCommand(True, rc.LightMode.CUSTOM, 50, rc.LightMode.ON, 0)
    assert rc.encode_light_command(command).data == bytes.fromhex("0103320100000000")


def test_clear_errors_is_padded_zero_code() -> None:
    assert _hex(rc.encode_clear_errors()) == "441#0000000000000000"


def test_version_requests_are_dlc_one() -> None:
    assert _hex(rc.encode_version_request()) == "411#01"
    assert _hex(rc.encode_version_request_ascii()) == "4A1#01"


def test_motion_command_out_of_range_raises_codec_error() -> None:
    with pytest.raises(rc.RangerCodecError):
        rc.encode_motion_command(40.0, 0.0, 0.0, 0.0)


def test_motion_command_nan_raises_codec_error() -> None:
    with pytest.raises(rc.RangerCodecError):
        rc.encode_motion_command(0.0, 0.0, 0.0, math.nan)


# --- decoders against the spec's vectors -------------------------------------------------------


def _decode(text: str) -> rc.Feedback:
    can_id, data = text.split("#")
    return rc.decode_frame(int(can_id, 16), bytes.fromhex(data))


def test_system_state_vector_decodes_normal_can_26v_no_error() -> None:
    state = _decode("211#0001010400000005")
    assert isinstance(state, rc.SystemState)
    assert state.vehicle_state is rc.VehicleState.NORMAL
    assert state.control_mode is rc.ControlMode.CAN
    assert state.battery_voltage == pytest.approx(26.0)
    assert state.error_code == 0
    assert state.rolling_count == 5


def test_motion_state_vector_decodes_si_units() -> None:
    assert _decode("221#01F4FF3800000190") == pytest.approx(rc.MotionState(0.5, -0.2, 0.0, 0.4))


def test_actuator_vector_decodes_rpm_current_pulses() -> None:
    state = _decode("251#FF9C000F00010000")
    assert isinstance(state, rc.ActuatorHighSpeed)
    assert (state.actuator, state.motor_speed_rpm, state.position_pulses) == (1, -100, 65536)
    assert state.current == pytest.approx(1.5)


def test_steering_angle_vector_decodes_radians() -> None:
    state = _decode("271#030DFCF300000000")
    assert isinstance(state, rc.SteeringAngles)
    assert state.angles == pytest.approx((0.781, -0.781, 0.0, 0.0))


def test_motion_mode_vector_decodes_spin_changing() -> None:
    assert _decode("291#0201000000000000") == rc.MotionModeState(rc.MotionMode.SPIN, True)


def test_motion_mode_accepts_westons_dlc_two() -> None:
    assert _decode("291#0100") == rc.MotionModeState(rc.MotionMode.PARALLEL, False)


def test_odometry_vector_decodes_signed_millimetres() -> None:
    state = _decode("311#00003039FFFFCFC7")
    assert isinstance(state, rc.Odometers)
    assert (state.left_mm, state.right_mm) == (12345, -12345)
    assert state.left == pytest.approx(12.345)


def test_rc_all_switches_up_byte() -> None:
    state = _decode("241#AA00000000000000")
    assert isinstance(state, rc.RcState)
    assert {state.swa, state.swb, state.swc, state.swd} == {rc.SwitchPosition.UP}


def test_bms_voltage_uses_rm2_centivolt_scale() -> None:
    state = _decode("361#5A6409D8FFF600FA")
    assert isinstance(state, rc.BmsBasic)
    assert (state.soc_percent, state.soh_percent) == (90, 100)
    assert state.voltage == pytest.approx(25.20)
    assert state.current == pytest.approx(-1.0)
    assert state.temperature_c == pytest.approx(25.0)


def test_version_response_decodes_major_minor_pairs() -> None:
    assert _decode("41A#0102030405060708") == rc.VersionInfo((1, 2), (3, 4), (5, 6), (7, 8))


def test_ascii_version_chunk_replaces_non_printables_with_spaces() -> None:
    assert _decode("4A1#56352E39000A2E31") == rc.VersionTextChunk("V5.9  .1")


def test_ascii_version_request_is_recognised_as_a_query() -> None:
    assert _decode("4A1#01") == rc.VersionQuery()


def test_error_bits_decode_to_words() -> None:
    assert rc.describe_errors(0x0108) == ["motor 1 communication fault", "motor driver fault"]
    assert rc.describe_errors(0x8000) == ["unknown error bits 0x8000"]


def test_unknown_standard_id_is_returned_not_raised() -> None:
    assert _decode("321#0102") == rc.UnknownFrame(0x321, b"\x01\x02")


def test_short_feedback_frame_raises_codec_error() -> None:
    with pytest.raises(rc.RangerCodecError, match="DLC 7"):
        _decode("221#01F4FF38000001")


def test_extended_id_raises_codec_error() -> None:
    with pytest.raises(rc.RangerCodecError, match="extended"):
        rc.decode_frame(0x221, bytes(8), is_extended_id=True)


def test_codec_error_is_a_protocol_error() -> None:
    assert issubclass(rc.RangerCodecError, ProtocolError)


# --- properties ---------------------------------------------------------------------------------

milli = st.integers(min_value=-32768, max_value=32767).map(lambda raw: raw / 1000.0)


@settings(deadline=None, derandomize=True)
@given(milli, milli, milli, milli)
def test_motion_command_round_trips_through_the_emulator_reader(
    linear: float, angular: float, lateral: float, steering: float
) -> None:
    frame = rc.encode_motion_command(linear, angular, lateral, steering)
    assert wire.read_motion_command(frame.data) == pytest.approx(
        (linear, angular, lateral, steering), abs=1e-9
    )


@settings(deadline=None, derandomize=True)
@given(milli, milli, milli, milli)
def test_motion_state_round_trips_from_the_emulator_writer(
    linear: float, angular: float, lateral: float, steering: float
) -> None:
    decoded = rc.decode_frame(rc.ID_MOTION_STATE, wire.motion_state(linear, angular, lateral, steering))
    assert decoded == pytest.approx((linear, angular, lateral, steering), abs=1e-9)


@settings(deadline=None, derandomize=True)
@given(
    st.sampled_from(rc.VehicleState),
    st.sampled_from(rc.ControlMode),
    st.integers(0, 3276).map(lambda dv: dv / 10.0),
    st.integers(0, 0xFFFF),
    st.integers(0, 255),
)
def test_system_state_round_trips(
    vehicle: rc.VehicleState, control: rc.ControlMode, volts: float, errors: int, count: int
) -> None:
    decoded = rc.decode_frame(rc.ID_SYSTEM_STATE, wire.system_state(vehicle, control, volts, errors, count))
    assert decoded == rc.SystemState(vehicle, control, pytest.approx(volts), errors, count)


@settings(deadline=None, derandomize=True)
@given(st.integers(-(2**31), 2**31 - 1), st.integers(-(2**31), 2**31 - 1))
def test_odometry_round_trips_int32(left_mm: int, right_mm: int) -> None:
    decoded = rc.decode_frame(rc.ID_ODOMETRY, wire.odometry(left_mm, right_mm))
    assert isinstance(decoded, rc.Odometers)
    assert (decoded.left_mm, decoded.right_mm) == (left_mm, right_mm)


@settings(deadline=None, derandomize=True)
@given(st.sampled_from(rc.MotionMode), st.booleans())
def test_motion_mode_round_trips(mode: rc.MotionMode, changing: bool) -> None:
    assert rc.decode_frame(rc.ID_MOTION_MODE_STATE, wire.motion_mode_state(mode, changing)) == (
        mode,
        changing,
    )


@settings(deadline=None, derandomize=True)
@given(
    st.integers(1, 8),
    st.integers(-32768, 32767),
    st.integers(-32768, 32767),
    st.integers(-(2**31), 2**31 - 1),
)
def test_actuator_state_round_trips(actuator: int, rpm: int, current_da: int, pulses: int) -> None:
    decoded = rc.decode_frame(0x250 + actuator, wire.actuator_high_speed(rpm, current_da / 10.0, pulses))
    assert decoded == rc.ActuatorHighSpeed(actuator, rpm, pytest.approx(current_da / 10.0), pulses)


@settings(deadline=None, derandomize=True)
@given(st.sampled_from(rc.MotionMode))
def test_motion_mode_command_round_trips_as_feedback(mode: rc.MotionMode) -> None:
    frame = rc.encode_motion_mode(mode)
    assert rc.decode_frame(rc.ID_MOTION_MODE_STATE, frame.data) == (mode, False)


@settings(deadline=None, derandomize=True)
@given(st.text(alphabet=st.characters(min_codepoint=0x21, max_codepoint=0x7E), max_size=120))
def test_ascii_version_text_round_trips(text: str) -> None:
    chunks = [rc.decode_frame(rc.ID_VERSION_ASCII, f) for f in wire.version_ascii_frames(text)]
    assert all(isinstance(c, rc.VersionTextChunk) for c in chunks)
    assert rc.assemble_version_text(chunks) == text


@settings(max_examples=400, deadline=None, derandomize=True)
@given(
    st.integers(min_value=-10, max_value=2**29 + 10),
    st.binary(max_size=70),
    st.booleans(),
    st.booleans(),
)
def test_random_frames_never_raise_anything_but_the_codec_error(
    can_id: int, data: bytes, extended: bool, remote: bool
) -> None:
    try:
        decoded = rc.decode_frame(can_id, data, is_extended_id=extended, is_remote_frame=remote)
    except rc.RangerCodecError:
        return
    assert not extended
    assert not remote
    assert len(data) <= 8
    assert isinstance(decoded, tuple)


@settings(max_examples=400, deadline=None, derandomize=True)
@given(st.sampled_from(sorted(rc.DECODED_IDS)), st.binary(max_size=8))
def test_random_payloads_of_known_ids_never_raise_anything_but_the_codec_error(
    can_id: int, data: bytes
) -> None:
    try:
        decoded = rc.decode_frame(can_id, data)
    except rc.RangerCodecError:
        return
    assert not isinstance(decoded, rc.UnknownFrame)
