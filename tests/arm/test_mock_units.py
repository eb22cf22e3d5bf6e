"""In-process unit tests of the mock's pieces: codecs, kinematics, state machine, gripper, currents."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from firmware_shims.xarm import protocol
from firmware_shims.xarm.controller import INITIAL_ANGLES, Controller, GripperState
from firmware_shims.xarm.currents import DefaultCurrentModel, TorqueCurrentModel
from firmware_shims.xarm.kinematics import XArm6Kinematics, matrix_rpy, rpy_matrix
from firmware_shims.xarm.protocol import Request

pytestmark = pytest.mark.unit

KIN = XArm6Kinematics()


def _req(register: int, params: bytes = b"", tid: int = 1) -> Request:
    return Request(tid, 3, register, params)


def test_split_requests_cuts_frames_by_header_length_and_keeps_the_rest() -> None:
    frame = struct.pack(">HHH", 1, 2, 3) + bytes([11, 8, 1])
    requests, rest = protocol.split_requests(frame + frame[:4])
    assert requests == [Request(1, 2, 11, bytes([8, 1]))]
    assert rest == frame[:4]


def test_encode_response_echoes_ids_and_counts_register_and_status() -> None:
    out = protocol.encode_response(_req(41, tid=7), 0x10, b"\x01\x02")
    assert out == struct.pack(">HHH", 7, 3, 4) + bytes([41, 0x10, 1, 2])


def test_report_frames_have_the_spec_sizes() -> None:
    state = Controller().report_state()
    assert len(protocol.real_frame(state)) == protocol.REAL_FRAME_SIZE
    assert len(protocol.normal_frame(state)) == protocol.NORMAL_FRAME_SIZE
    assert len(protocol.rich_frame(state)) == protocol.RICH_FRAME_SIZE


def test_rich_frame_carries_currents_at_offset_355() -> None:
    controller = Controller()
    controller.currents_a = (1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
    frame = protocol.rich_frame(controller.report_state())
    assert protocol.read_f32s(frame, 6, 355) == (1.0, 2.0, 3.0, 4.0, 5.0, 6.0)


def test_fk_at_zero_angles_is_the_xarm6_flange_home() -> None:
    x, y, z, roll, pitch, yaw = KIN.pose(np.zeros(6))
    assert (x, y, z) == pytest.approx((0.207, 0.0, 0.112), abs=1e-5)
    assert abs(abs(roll) - math.pi) < 1e-4
    assert (pitch, yaw) == pytest.approx((0.0, 0.0), abs=1e-6)


def test_rpy_round_trips_through_the_rotation_matrix() -> None:
    assert matrix_rpy(rpy_matrix(0.3, -0.4, 1.2)) == pytest.approx((0.3, -0.4, 1.2))


def test_dls_step_moves_the_flange_along_the_commanded_twist() -> None:
    q = np.array([0.0, -0.3, -0.9, 0.0, 1.2, 0.0])
    twist = np.array([0.0, 0.02, 0.01, 0.0, 0.0, 0.0])
    before = np.array(KIN.pose(q)[:3])
    after = np.array(KIN.pose(q + KIN.joint_rates(q, twist) * 0.01)[:3])
    assert after - before == pytest.approx(twist[:3] * 0.01, abs=2e-6)


def _ready_controller() -> Controller:
    c = Controller()
    for reg, params in ((11, bytes([8, 1])), (19, bytes([5, 0])), (12, bytes([0]))):
        c.handle(_req(reg, params), 0)
    return c


def test_enable_mode_and_state_zero_make_the_arm_ready_with_a_clear_status() -> None:
    c = _ready_controller()
    status, payload = c.handle(_req(13), 0)
    assert (status, payload) == (0, bytes([2]))


def test_status_sets_not_ready_until_enabled() -> None:
    status, _ = Controller().handle(_req(13), 0)
    assert status & protocol.STATUS_NOT_READY


def test_velocity_with_duration_moves_then_stops_by_itself() -> None:
    c = _ready_controller()
    c.step(0)
    c.handle(_req(82, protocol.f32s([20.0, 0, 0, 0, 0, 0]) + b"\x00" + protocol.f32s([0.1])), 0)
    x0 = c.kinematics.pose(c.q)[0]
    for t_ms in range(10, 300, 10):
        c.step(t_ms * 1_000_000)
    assert c.kinematics.pose(c.q)[0] - x0 == pytest.approx(0.002, abs=2e-4)
    assert c.state == 2
    assert not np.any(c.qd)


def test_velocity_is_ignored_in_the_wrong_mode() -> None:
    c = _ready_controller()
    c.handle(_req(19, bytes([4, 0])), 0)
    c.handle(_req(12, bytes([0])), 0)
    c.handle(_req(82, protocol.f32s([20.0, 0, 0, 0, 0, 0]) + b"\x00"), 0)
    assert not np.any(c.twist)


def test_an_injected_error_stops_the_arm_and_sets_the_error_bit() -> None:
    c = _ready_controller()
    c.handle(_req(82, protocol.f32s([20.0, 0, 0, 0, 0, 0]) + b"\x00"), 0)
    c.inject_error(31)
    status, payload = c.handle(_req(15), 0)
    assert status & protocol.STATUS_ERROR
    assert payload == bytes([31, 0])
    assert c.state == 4
    assert not np.any(c.twist)


def test_gripper_answers_rtu_reads_and_writes_of_slave_8() -> None:
    g = GripperState()
    write = bytes([8, 0x10, 0x07, 0x00, 0, 2, 4, 0, 0, 0x01, 0x90])
    assert g.rtu(write) == write[:6]
    assert g.target == 400.0
    g.enabled = True
    for _ in range(100):
        g.step(0.01)
    assert g.rtu(bytes([8, 0x03, 0x07, 0x02, 0, 2])) == bytes([8, 3, 4, 0, 0, 0x01, 0x90])


def test_default_current_model_adds_a_spike_for_its_duration() -> None:
    model = DefaultCurrentModel()
    q, qd = (0.0, -0.3, -0.9, 0.0, 1.2, 0.0), (0.0,) * 6
    base = model.currents(q, qd, 0)
    model.inject_spike(2, 10.0, start_ns=0, duration_s=0.1)
    assert model.currents(q, qd, 50_000_000)[2] == pytest.approx(base[2] + 10.0)
    assert model.currents(q, qd, 150_000_000)[2] == pytest.approx(base[2])


def test_torque_current_model_divides_by_the_torque_constant() -> None:
    model = TorqueCurrentModel([2.0] * 6)
    model.set_torques([4.0, 2.0, 0.0, 0.0, 0.0, -2.0])
    assert model.currents((0.0,) * 6, (0.0,) * 6, 0) == (2.0, 1.0, 0.0, 0.0, 0.0, -1.0)


def test_control_set_torques_feeds_the_torque_current_model() -> None:
    from firmware_shims.xarm.server import MockServer

    server = MockServer("127.0.0.1", controller=Controller(current_model=TorqueCurrentModel([0.1] * 6)))
    assert server.control('{"op": "set_torques", "torques_nm": [0.1, 0.2, 0, 0, 0, 0.05]}') == {
        "ok": True,
        "result": None,
    }
    server.controller.step(0)
    assert server.controller.currents_a == pytest.approx((1.0, 2.0, 0.0, 0.0, 0.0, 0.5))


def test_control_reports_a_bad_request_instead_of_raising() -> None:
    from firmware_shims.xarm.server import MockServer

    reply = MockServer("127.0.0.1").control('{"op": "malform_replies", "kind": "nonsense"}')
    assert reply["ok"] is False
    assert "kind must be one of" in reply["error"]


def test_the_mock_refuses_a_non_loopback_address() -> None:
    from firmware_shims.xarm.server import MockServer

    with pytest.raises(ValueError, match="loopback"):
        MockServer("192.168.1.185")


def test_control_reset_also_ends_an_injected_spike() -> None:
    from firmware_shims.xarm.server import MockServer

    server = MockServer("127.0.0.1")
    server.controller.step(0)
    calm = server.controller.currents_a
    assert server.control('{"op": "spike", "joint": 1, "amps": 20.0, "duration_s": 60.0}')["ok"]
    assert server.control('{"op": "reset"}')["ok"]
    server.controller.step(0)
    assert server.controller.currents_a == pytest.approx(calm)


def _position_mode_controller() -> Controller:
    c = Controller()
    for reg, params in ((11, bytes([8, 1])), (19, bytes([0, 0])), (12, bytes([0]))):
        c.handle(_req(reg, params), 0)
    c.step(0)
    return c


def _go_home(speed: float) -> Request:
    """Reg 25 as the SDK's move_gohome sends it: speed rad/s, acc rad/s², mvtime."""
    return _req(25, protocol.f32s([speed, 8.726646, 0.0]))


def _joint_states(c: Controller) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Positions and velocities of joints 1-6 as get_joint_states reads them (reg 42, num 3)."""
    _, payload = c.handle(_req(42, bytes([3])), 0)
    values = protocol.read_f32s(payload, 21)
    return values[:6], values[7:13]


def _run(c: Controller, from_ms: int, to_ms: int) -> None:
    for t_ms in range(from_ms + 10, to_ms + 1, 10):  # the server's 100 Hz physics tick
        c.step(t_ms * 1_000_000)


def test_go_home_moves_the_joints_together_at_the_commanded_speed() -> None:
    c = _position_mode_controller()
    start = np.array(_joint_states(c)[0])
    furthest = float(np.max(np.abs(start)))
    c.handle(_go_home(0.5), 0)
    _run(c, 0, 100)
    positions, velocities = _joint_states(c)
    # The furthest joint moves at 0.5 rad/s and the others in proportion, so all arrive together.
    assert positions == pytest.approx(start * (1.0 - 0.5 * 0.1 / furthest), abs=1e-6)
    assert velocities == pytest.approx(-start * 0.5 / furthest, abs=1e-6)
    assert c.handle(_req(13), 0)[1] == bytes([1])  # moving


def test_go_home_ends_with_every_joint_at_zero_and_the_arm_ready() -> None:
    c = _position_mode_controller()
    c.handle(_go_home(0.5), 0)
    _run(c, 0, 3000)  # 1.2 rad at 0.5 rad/s: 2.4 s
    assert _joint_states(c) == ((0.0,) * 6, (0.0,) * 6)
    assert c.handle(_req(13), 0)[1] == bytes([2])


def test_go_home_is_ignored_outside_position_mode() -> None:
    c = _ready_controller()  # mode 5
    c.handle(_go_home(0.5), 0)
    _run(c, 0, 100)
    assert _joint_states(c)[0] == pytest.approx(INITIAL_ANGLES, abs=1e-6)


def test_a_paused_go_home_goes_on_after_set_state_0() -> None:
    c = _position_mode_controller()
    c.handle(_go_home(0.5), 0)
    c.handle(_req(12, bytes([3])), 0)
    _run(c, 0, 3000)
    assert _joint_states(c)[0] == pytest.approx(INITIAL_ANGLES, abs=1e-6)
    c.handle(_req(12, bytes([0])), 3_000_000_000)
    _run(c, 3000, 6000)
    assert _joint_states(c)[0] == (0.0,) * 6
