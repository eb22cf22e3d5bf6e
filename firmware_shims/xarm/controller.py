"""The mock xArm 6 controller: state machine, registers, gripper RTU slave and physics (spec §2-§5).

`Controller.handle(request)` answers one command; `Controller.step(now_ns)` advances the physics;
`Controller.report_state()` snapshots what the report frames carry. Thread-safe (one lock).
"""

from __future__ import annotations

import collections
import logging
import math
import struct
import threading
from dataclasses import dataclass, field

import numpy as np

from firmware_shims.xarm import protocol
from firmware_shims.xarm.currents import CurrentModel, DefaultCurrentModel
from firmware_shims.xarm.kinematics import Matrix, XArm6Kinematics
from firmware_shims.xarm.protocol import Request

log = logging.getLogger(__name__)

DEFAULT_VERSION = "6,6,XI1304,AC1303,v2.3.0"  # fw 2.3.0: duration, protocol 3, reg 21 common form
INITIAL_ANGLES = (0.0, -0.3, -0.9, 0.0, 1.2, 0.0)  # flange pointing down, away from singularities
HOME_ANGLES = (0.0,) * 6  # move_gohome (reg 25): the SDK documents it as "Back to zero"
GRIPPER_SLAVE = 8
RS485_HOST_TOOL = 9
BAUD_INDEX_ADDR = 0x0A0B
BAUD_INDEX_2M = 11
TORQUE_CONSTANT_NM_A = 1.0  # the mock's stand-in kt for the estimated-torque field

STATE_MOVING, STATE_READY, STATE_PAUSED, STATE_STOPPED, STATE_CONFIG_CHANGED = 1, 2, 3, 4, 5


@dataclass
class GripperState:
    """The xArm Gripper as Modbus-RTU slave 8: registers by address, position moved by the physics."""

    enabled: bool = False
    mode: int = 0
    speed_rpm: int = 1500
    target: float = 850.0
    position: float = 850.0
    error: int = 0
    version: tuple[int, int, int] = (3, 4, 3)

    def read(self, addr: int) -> int:
        moving = abs(self.target - self.position) > 0.5 and self.enabled
        table = {
            0x0000: 1 if moving else 0,
            0x000F: self.error,
            0x0100: int(self.enabled),
            0x0101: self.mode,
            0x0303: self.speed_rpm,
            0x0700: (int(self.target) >> 16) & 0xFFFF,
            0x0701: int(self.target) & 0xFFFF,
            0x0702: (round(self.position) >> 16) & 0xFFFF,
            0x0703: round(self.position) & 0xFFFF,
            0x0801: self.version[0],
            0x0802: self.version[1],
            0x0803: self.version[2],
        }
        return table.get(addr, 0)

    def write(self, addr: int, values: list[int]) -> None:
        for offset, value in enumerate(values):
            a = addr + offset
            if a == 0x0100:
                self.enabled = bool(value)
            elif a == 0x0101:
                self.mode = value
            elif a == 0x0303:
                self.speed_rpm = max(1, value)
            elif a == 0x0109 and value == 1:
                self.error = 0
        if addr == 0x0700 and len(values) >= 2:
            pulses = struct.unpack(">i", struct.pack(">HH", values[0], values[1]))[0]
            self.target = float(max(-100, min(1000, pulses)))

    def rtu(self, frame: bytes) -> bytes:
        """Answer one RTU frame (without CRC): fc 0x03 read holding, fc 0x10 write multiple."""
        if len(frame) < 6 or frame[0] != GRIPPER_SLAVE:
            return bytes([frame[0] if frame else 0, 0x83, 0x0B])  # gateway target failed
        fc = frame[1]
        addr, count = struct.unpack_from(">HH", frame, 2)
        if fc == 0x03:
            words = [self.read(addr + i) for i in range(count)]
            return bytes([GRIPPER_SLAVE, 0x03, 2 * count]) + struct.pack(f">{count}H", *words)
        if fc == 0x10 and len(frame) >= 7 + 2 * count:
            values = list(struct.unpack_from(f">{count}H", frame, 7))
            self.write(addr, values)
            return bytes(frame[:6])
        return bytes([GRIPPER_SLAVE, fc | 0x80, 0x01])

    def step(self, dt: float) -> None:
        if not self.enabled:
            return
        rate = self.speed_rpm * 0.5  # pulses/s, UNCONFIRMED scale: full stroke in ~0.6 s at 3000 r/min
        delta = self.target - self.position
        self.position += math.copysign(min(abs(delta), rate * dt), delta)


@dataclass
class CommandRecord:
    """One velocity command as the mock received it (for stop-latency measurements)."""

    stamp_ns: int
    register: int
    speeds: tuple[float, ...]
    duration_s: float

    @property
    def nonzero(self) -> bool:
        return any(v != 0.0 for v in self.speeds)


@dataclass
class Controller:
    """State of the mock controller; the server calls `handle` per request and `step` per tick."""

    version: str = DEFAULT_VERSION
    current_model: CurrentModel = field(default_factory=DefaultCurrentModel)
    kinematics: XArm6Kinematics = field(default_factory=XArm6Kinematics)

    def __post_init__(self) -> None:
        if len(self.version) > 39:
            raise ValueError("the version string must fit 39 characters plus its NUL (spec §3.1)")
        self.lock = threading.RLock()
        self.reset()

    def reset(self) -> None:
        """Power-on state: motors disabled, state 4, mode 0, no error, initial angles."""
        with self.lock:
            self._reset()

    def _reset(self) -> None:
        self.enabled = False
        self.state = STATE_STOPPED
        self.mode = 0
        self.error_code = 0
        self.warn_code = 0
        self.collision_sensitivity = 3
        self.teach_sensitivity = 3
        self.report_current = False
        self.cmdnum = 0
        self.q = np.array(INITIAL_ANGLES, dtype=np.float64)
        self.qd = np.zeros(6)
        self.twist = np.zeros(6)  # base frame, m/s and rad/s
        self.joint_speed_cmd = np.zeros(6)
        self.deadline_ns: int | None = None
        self.joint_target: Matrix | None = None  # a position-mode joint move in progress (reg 25)
        self.joint_target_speed = 0.0  # rad/s of the joint that has furthest to go
        self.currents_a: tuple[float, ...] = (0.0,) * 6
        self.gripper = GripperState()
        self.commands: collections.deque[CommandRecord] = collections.deque(maxlen=4096)
        self.counter = 0
        self._last_step_ns: int | None = None

    # ------------------------------------------------------------------ state helpers
    def _status(self) -> int:
        status = 0
        if self.error_code:
            status |= protocol.STATUS_ERROR
        if self.warn_code:
            status |= protocol.STATUS_WARN
        if self.state in (STATE_STOPPED, STATE_CONFIG_CHANGED) or not self.enabled or self.error_code:
            status |= protocol.STATUS_NOT_READY
        return status

    def _halt(self) -> None:
        self.twist = np.zeros(6)
        self.joint_speed_cmd = np.zeros(6)
        self.qd = np.zeros(6)
        self.deadline_ns = None
        self.joint_target = None

    def _can_move(self) -> bool:
        return self.enabled and not self.error_code and self.state in (STATE_MOVING, STATE_READY)

    def inject_error(self, code: int) -> None:
        """A controller error: the arm stops (state 4) until clean_error + enable + set_state(0)."""
        with self.lock:
            self.error_code = code
            if code:
                self.state = STATE_STOPPED
                self._halt()

    def inject_warn(self, code: int) -> None:
        with self.lock:
            self.warn_code = code

    # ------------------------------------------------------------------ registers
    def handle(self, request: Request, now_ns: int) -> tuple[int, bytes]:
        """(status byte, payload) for one request."""
        with self.lock:
            payload = self._dispatch(request, now_ns)
            return self._status(), payload

    def _dispatch(self, request: Request, now_ns: int) -> bytes:
        reg, p = request.register, request.params
        if reg == 1:
            return self.version.encode("ascii").ljust(40, b"\0")
        if reg == 2:
            return b"XI1304\0AC1303\0".ljust(40, b"\0")
        if reg == 11 and len(p) >= 2:
            if p[0] == 8 or p[0] == 0:
                self.enabled = bool(p[1])
            self.state = STATE_STOPPED
            self._halt()
            return b""
        if reg == 12 and p:
            self._set_state(p[0])
            return b""
        if reg == 13:
            return bytes([self.state])
        if reg == 14:
            return struct.pack(">H", self.cmdnum)
        if reg == 15:
            return bytes([self.error_code, self.warn_code])
        if reg == 16:
            self.error_code = 0
            self.state = STATE_STOPPED
            self._halt()
            return b""
        if reg == 17:
            self.warn_code = 0
            return b""
        if reg == 19 and p:
            self.mode = p[0]
            self.state = STATE_CONFIG_CHANGED
            self._halt()
            return b""
        if reg == 37 and p:
            self.collision_sensitivity = min(5, p[0])
            self.state = STATE_CONFIG_CHANGED
            return b""
        if reg == 38 and p:
            self.teach_sensitivity = min(5, max(1, p[0]))
            return b""
        if reg == 41:
            return protocol.f32s(self._pose_wire())
        if reg == 42:
            num = p[0] if p else 1
            num = min(3, max(1, num))
            values = [*list(self.q), 0.0]
            if num >= 2:
                values += [*list(self.qd), 0.0]
            if num >= 3:
                values += [*list(self._torque_field()[:6]), 0.0]
            return protocol.f32s(values)
        if reg == 55:
            return protocol.f32s([c * TORQUE_CONSTANT_NM_A for c in self.currents_a] + [0.0])
        if reg == 5:
            return bytes([int(self.report_current)])
        if reg == 70 and p:
            self.report_current = bool(p[0])
            return b""
        if reg == 82 and len(p) >= 25:
            self._velocity_command(reg, p, now_ns)
            return b""
        if reg == 81 and len(p) >= 29:
            self._velocity_command(reg, p, now_ns)
            return b""
        if reg == 21 and len(p) >= 43:
            return bytes(3)
        if reg == 25 and len(p) >= 12:
            if len(p) >= 13 and p[12] > 0:
                return bytes(3)  # only_check_type: check the path for self-collision (none here), do not move
            self._go_home(protocol.read_f32s(p, 1)[0])
            return b""
        if reg == 128 and len(p) >= 3:
            addr = struct.unpack_from(">H", p, 1)[0]
            return struct.pack(">i", BAUD_INDEX_2M if addr == BAUD_INDEX_ADDR else 0)
        if reg == 130 and len(p) >= 3:
            return struct.pack(">i", 0)
        if reg == 125:
            return bytes(2)
        if reg in (124, 241) and p:
            if p[0] != RS485_HOST_TOOL:
                return bytes([p[0]])
            return bytes([p[0]]) + self.gripper.rtu(p[1:])
        return b""  # 21/22/23/24/83, 127/129, 253/254, settings: accepted (moves are not executed)

    def _set_state(self, requested: int) -> None:
        if requested == 0:
            if self.enabled and not self.error_code:
                self.state = STATE_READY if self.joint_target is None else STATE_MOVING
        elif requested == STATE_PAUSED:
            self.state = STATE_PAUSED
            target = self.joint_target
            self._halt()
            self.joint_target = target  # a paused joint move goes on after set_state(0); velocities do not
        elif requested in (STATE_STOPPED, 6):  # 6 = decelerate to stop
            self.state = STATE_STOPPED
            self._halt()

    def _velocity_command(self, reg: int, p: bytes, now_ns: int) -> None:
        cartesian = reg == 82
        n = 6 if cartesian else 7
        speeds = protocol.read_f32s(p, n)
        extra = 6 * 4 + 1 if cartesian else 7 * 4 + 1
        duration = protocol.read_f32s(p, 1, extra)[0] if len(p) >= extra + 4 else 0.0
        self.commands.append(CommandRecord(now_ns, reg, tuple(speeds), duration))
        wanted_mode = 5 if cartesian else 4
        if not self._can_move() or self.mode != wanted_mode:
            return
        values = np.array(speeds[:6], dtype=np.float64)
        if not np.all(np.isfinite(values)):
            return
        if cartesian:
            values[:3] *= 1e-3  # mm/s -> m/s
            if p[24] == 1:  # tool frame: rotate into the base frame
                rot = self.kinematics.flange(self.q)[:3, :3]
                values = np.concatenate([rot @ values[:3], rot @ values[3:]])
            self.twist = values
            self.joint_speed_cmd = np.zeros(6)
        else:
            self.joint_speed_cmd = values
            self.twist = np.zeros(6)
        self.deadline_ns = now_ns + round(duration * 1e9) if duration > 0.0 else None
        moving = bool(np.any(values != 0.0))
        self.state = STATE_MOVING if moving else STATE_READY

    def _go_home(self, speed: float) -> None:
        """Reg 25 [speed rad/s, acc rad/s², mvtime]: a joint move to HOME_ANGLES, executed by `step`.

        Executed only in position mode (0), as reg 81/82 only in modes 4/5; what the controller does
        with reg 25 in another mode is UNCONFIRMED, so there it is accepted and ignored. The
        acceleration is not modelled: at the SDK's default (500 °/s²) the ramp to its default 20 °/s
        takes 40 ms.
        """
        if not self._can_move() or self.mode != 0 or not (math.isfinite(speed) and speed > 0.0):
            return
        self._halt()
        self.joint_target = np.array(HOME_ANGLES, dtype=np.float64)
        self.joint_target_speed = speed
        self.state = STATE_MOVING

    def _joint_move_rates(self) -> Matrix:
        """A synchronised joint move: the furthest joint at the commanded speed, all arriving together."""
        assert self.joint_target is not None
        delta = self.joint_target - self.q
        furthest = float(np.max(np.abs(delta)))
        return np.zeros(6) if furthest == 0.0 else delta * (self.joint_target_speed / furthest)

    # ------------------------------------------------------------------ physics and reports
    def step(self, now_ns: int) -> None:
        """Integrate velocities over the time since the last step; apply the duration auto-stop."""
        with self.lock:
            dt = 0.0 if self._last_step_ns is None else (now_ns - self._last_step_ns) * 1e-9
            self._last_step_ns = now_ns
            dt = min(dt, 0.05)  # a stalled loop must not teleport the arm
            if self.deadline_ns is not None and now_ns >= self.deadline_ns:
                self._halt()
                if self.state == STATE_MOVING:
                    self.state = STATE_READY
            if self._can_move() and dt > 0.0:
                if self.joint_target is not None:
                    qd = self._joint_move_rates()
                elif self.mode == 5 and np.any(self.twist != 0.0):
                    qd = self.kinematics.joint_rates(self.q, self.twist)
                elif self.mode == 4 and np.any(self.joint_speed_cmd != 0.0):
                    qd = self.joint_speed_cmd.copy()
                else:
                    qd = np.zeros(6)
                limit = np.array([j.max_speed for j in self.kinematics.geometry])
                scale = float(np.max(np.abs(qd) / limit)) if np.any(qd) else 0.0
                if scale > 1.0:
                    qd /= scale  # keep direction, respect every joint's speed limit
                target = self.joint_target
                if target is not None and np.all(np.abs(target - self.q) <= np.abs(qd) * dt):
                    self.q = self.kinematics.clamp(target)  # arrives within this step
                    self.qd = np.zeros(6)
                    self.joint_target = None
                    self.state = STATE_READY
                else:
                    self.qd = qd
                    self.q = self.kinematics.clamp(self.q + qd * dt)
            else:
                self.qd = np.zeros(6)
            self.gripper.step(dt)
            self.currents_a = tuple(self.current_model.currents(tuple(self.q), tuple(self.qd), now_ns))
            self.counter += 1

    def _pose_wire(self) -> tuple[float, ...]:
        x, y, z, roll, pitch, yaw = self.kinematics.pose(self.q)
        return (x * 1e3, y * 1e3, z * 1e3, roll, pitch, yaw)

    def _torque_field(self) -> tuple[float, ...]:
        currents = (*self.currents_a, 0.0)
        if self.report_current:
            return currents
        return tuple(c * TORQUE_CONSTANT_NM_A for c in currents)

    def report_state(self) -> protocol.ReportState:
        with self.lock:
            return protocol.ReportState(
                state=self.state,
                mode=self.mode,
                cmdnum=self.cmdnum,
                angles_rad=(*(float(a) for a in self.q), 0.0),
                pose_mm_rad=self._pose_wire(),
                torque_field=self._torque_field(),
                currents_a=(*self.currents_a, 0.0),
                joint_speeds_rad_s=(*(float(v) for v in self.qd), 0.0),
                motors_enabled=self.enabled,
                error_code=self.error_code,
                warn_code=self.warn_code,
                collision_sensitivity=self.collision_sensitivity,
                teach_sensitivity=self.teach_sensitivity,
                report_current=self.report_current,
                counter=self.counter,
                version=self.version.rsplit(",", 1)[-1],
            )

    def snapshot(self) -> dict[str, object]:
        """A JSON-able view for the control socket and tests."""
        with self.lock:
            last = self.commands[-1] if self.commands else None
            return {
                "state": self.state,
                "mode": self.mode,
                "enabled": self.enabled,
                "error_code": self.error_code,
                "warn_code": self.warn_code,
                "collision_sensitivity": self.collision_sensitivity,
                "report_current": self.report_current,
                "angles_rad": [float(a) for a in self.q],
                "pose_m_rad": list(self.kinematics.pose(self.q)),
                "joint_speeds_rad_s": [float(v) for v in self.qd],
                "twist": [float(v) for v in self.twist],
                "currents_a": list(self.currents_a),
                "gripper_position": self.gripper.position,
                "gripper_enabled": self.gripper.enabled,
                "last_command": None
                if last is None
                else {"stamp_ns": last.stamp_ns, "speeds": list(last.speeds), "duration_s": last.duration_s},
                "moving": bool(np.any(self.qd != 0.0)),
                "counter": self.counter,  # physics ticks = real-time report frames sent
            }

    def command_log(self, since_ns: int) -> list[tuple[int, bool]]:
        """(receive time, nonzero?) of every velocity command since `since_ns`."""
        with self.lock:
            return [(c.stamp_ns, c.nonzero) for c in self.commands if c.stamp_ns >= since_ns]
