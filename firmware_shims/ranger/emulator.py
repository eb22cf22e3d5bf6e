"""The Ranger Mini 2 base emulator: publishes every feedback frame, reacts to host frames (spec §5).

One thread (`owmm-emu-ranger`) receives host frames and, on a fine tick, steps the motion model and
sends the periodic frames whose slot is due (slots are spread so the bus never goes quiet for 10 ms).
Fault switches are set in-process with `set_fault` or through the control channel (control.py).
"""

from __future__ import annotations

import errno
import logging
import math
import random
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import can

from firmware_shims.ranger import wire
from firmware_shims.ranger.model import (
    CORNERS,
    DUAL_ACKERMANN,
    PARK,
    STEERING_RATE,
    AchievedMotion,
    CommandedMotion,
    KinematicModel,
    MotionModel,
    wheel_angles,
)

log = logging.getLogger(__name__)

VEHICLE_NORMAL, VEHICLE_ESTOP, VEHICLE_FAULT = 0, 1, 2
CONTROL_STANDBY, CONTROL_CAN, CONTROL_REMOTE = 0, 1, 3
SWITCH_UP, SWITCH_MIDDLE, SWITCH_DOWN = 2, 1, 3
ERR_BATTERY_FAULT = 0x0001
ERR_BATTERY_WARNING = 0x0002
ERR_MOTOR1_COMM = 0x0008
ERR_HOST_COMM = 0x0200

WHEEL_RADIUS = 0.08  # m (UNCONFIRMED; only scales the reported RPM and pulses)
PULSES_PER_REV = 4096
LATE_TICK_S = 0.5  # s: a loop this late has missed the base's own 500 ms command timeout
ALIGNED_WITHIN = 1e-3  # rad (the 0x271 LSB): a re-orienting wheel has reached its mode's pattern
FAULT_NAMES = (
    "estop",
    "rc_override",
    "low_battery",
    "motor_fault",
    "drop_probability",
    "corrupt_probability",
    "silent",
)


@dataclass(frozen=True, kw_only=True)
class EmulatorConfig:
    """Timing and behaviour; rates are the spec §5 ones (several UNCONFIRMED for the RM2)."""

    tick: float = 0.002  # s, the slot granularity
    main_rate_hz: float = 50.0  # 0x211 0x221 0x231 0x241 0x271 0x281 0x291 0x311
    actuator_rate_hz: float = 50.0  # 0x251-0x258
    driver_rate_hz: float = 10.0  # 0x261-0x268
    bms_rate_hz: float = 5.0  # 0x361, 0x362
    watchdog: float = 0.5  # s without 0x111 -> zero command
    watchdog_sets_error: bool = False  # raise 0x0200 on expiry (UNCONFIRMED for the RM2)
    mode_change_time: float = 0.3  # s that 0x291 reports "changing" at least after a mode switch
    steering_rate: float = STEERING_RATE  # rad/s of each steering motor (a model should not steer faster)
    battery_voltage: float = 26.0  # V
    low_battery_voltage: float = 22.0  # V when the low-battery switch is on
    version_text: str = "owmm ranger emulator; ctrl fw V5.9.1 drv fw V1.2 (emulated)"
    seed: int = 0

    def __post_init__(self) -> None:
        rates = ("main_rate_hz", "actuator_rate_hz", "driver_rate_hz", "bms_rate_hz", "steering_rate")
        for name in ("tick", "watchdog", *rates):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} = {value!r}: expected a positive number")


@dataclass
class Faults:
    """Fault-injection switches. `motor_fault` = n latches a motor-n fault (cleared by 0x441)."""

    estop: bool = False
    rc_override: bool = False
    low_battery: bool = False
    motor_fault: int = 0
    drop_probability: float = 0.0
    corrupt_probability: float = 0.0
    silent: bool = False


@dataclass
class EmulatorStats:
    frames_sent: int = 0
    frames_dropped: int = 0  # by the drop switch
    frames_corrupted: int = 0
    send_errors: int = 0
    host_frames: int = 0
    motion_commands: int = 0
    ignored_motion_commands: int = 0
    watchdog_expiries: int = 0
    bus_reopens: int = 0
    # The loop's own lateness (monotonic s between ticks): a periodic frame cannot be fresher than
    # the tick that built it, so a stale-state refusal on the far side reads against these.
    max_tick_gap_s: float = 0.0
    late_ticks: int = 0  # ticks more than LATE_TICK_S after the one before


@dataclass
class _Periodic:
    can_id: int
    period: float
    next_due: float
    build: Callable[[], bytes]


@dataclass
class _BaseState:
    control_mode: int = CONTROL_STANDBY
    mode: int = DUAL_ACKERMANN
    mode_changing_until: float = 0.0
    reorienting: bool = False  # since a mode switch, until every wheel stands in the new mode's pattern
    wheels_parked: bool = False  # in the park pattern since park or an e-stop, until a 0x111 outside park
    latched_errors: int = 0
    command: CommandedMotion = field(default_factory=lambda: CommandedMotion(DUAL_ACKERMANN, 0, 0, 0, 0))
    last_command_at: float = -math.inf
    watchdog_tripped: bool = True
    achieved: AchievedMotion = field(default_factory=lambda: AchievedMotion(0, 0, 0, 0, 0, 0, 0))
    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0
    odometer_left_mm: float = 0.0
    odometer_right_mm: float = 0.0
    wheel_speeds: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)
    steer_angles: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)
    steer_rates: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)  # rad/s
    drive_pulses: list[float] = field(default_factory=lambda: [0.0] * 4)
    steer_pulses: list[float] = field(default_factory=lambda: [0.0] * 4)
    lights: wire.HostLights = field(default_factory=lambda: wire.HostLights(0, 0, 0, 0, 0))
    counts: dict[int, int] = field(default_factory=dict)


class RangerEmulator:
    """A Ranger Mini 2 on a python-can bus; `start()` / `stop()` (also a context manager)."""

    def __init__(
        self,
        bus_factory: Callable[[], can.BusABC],
        *,
        config: EmulatorConfig | None = None,
        model: MotionModel | None = None,
    ) -> None:
        self.config = config or EmulatorConfig()
        self.model: MotionModel = model or KinematicModel()
        self.faults = Faults()
        self.stats = EmulatorStats()
        self._bus_factory = bus_factory
        self._bus: can.BusABC | None = None
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._rng = random.Random(self.config.seed)
        self._state = _BaseState()
        self._periodic: list[_Periodic] = []
        self._last_step = 0.0

    # --- lifecycle -----------------------------------------------------------------------------

    def start(self) -> RangerEmulator:
        """Open the bus and start publishing at once (ugv_sdk sends 0x421 only once at start-up)."""
        if self._thread is not None:
            return self
        self._bus = self._bus_factory()
        self._stop.clear()
        now = time.monotonic()
        self._last_step = now
        self._periodic = self._schedule(now)
        self._thread = threading.Thread(target=self._run, name="owmm-emu-ranger", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        if self._bus is not None:
            self._bus.shutdown()
            self._bus = None

    def __enter__(self) -> RangerEmulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # --- in-process control API ------------------------------------------------------------------

    def set_fault(self, name: str, value: Any) -> None:
        """Set one switch of `Faults` (names in FAULT_NAMES)."""
        if name not in FAULT_NAMES:
            raise ValueError(f"unknown fault {name!r}; expected one of {', '.join(FAULT_NAMES)}")
        with self._lock:
            if name == "motor_fault":
                motor = int(value)
                if not 0 <= motor <= 4:
                    raise ValueError(f"motor_fault = {value!r}: expected 0 (none) or 1..4")
                self.faults.motor_fault = motor
                if motor:
                    self._state.latched_errors |= ERR_MOTOR1_COMM << (motor - 1)
                return
            if name in ("drop_probability", "corrupt_probability"):
                probability = float(value)
                if not 0.0 <= probability <= 1.0:
                    raise ValueError(f"{name} = {value!r}: expected 0..1")
                setattr(self.faults, name, probability)
                return
            previous = getattr(self.faults, name)
            setattr(self.faults, name, bool(value))
            if name == "rc_override":
                if value:
                    self._state.control_mode = CONTROL_REMOTE
                elif previous:
                    # Back to command position: the host must send 0x421 again [V2-MAN].
                    self._state.control_mode = CONTROL_STANDBY

    def reset(self) -> None:
        """Power-cycle: standby, Ackermann, pose and odometers zero, every fault off."""
        with self._lock:
            self.faults = Faults()
            self._state = _BaseState()
            self.model.reset()

    def snapshot(self) -> dict[str, Any]:
        """The emulator's ground truth and counters, JSON-friendly."""
        with self._lock:
            s = self._state
            now = time.monotonic()
            return {
                "x": s.x,
                "y": s.y,
                "yaw": s.yaw,
                "vx": s.achieved.vx,
                "vy": s.achieved.vy,
                "wz": s.achieved.wz,
                "mode": s.mode,
                "mode_changing": self._mode_changing(now),
                "control_mode": s.control_mode,
                "vehicle_state": self._vehicle_state(),
                "error_code": self._error_code(),
                "odometer_left_mm": s.odometer_left_mm,
                "odometer_right_mm": s.odometer_right_mm,
                "lights": list(s.lights),
                "faults": asdict(self.faults),
                "stats": asdict(self.stats),
            }

    # --- the loop ----------------------------------------------------------------------------------

    def _schedule(self, now: float) -> list[_Periodic]:
        c = self.config
        main: list[tuple[int, Callable[[], bytes]]] = [
            (0x211, self._system_state),
            (0x221, self._motion_state),
            (0x231, self._light_state),
            (0x241, self._rc_state),
            (0x271, self._steering_angles),
            (0x281, self._wheel_speeds),
            (0x291, self._motion_mode_state),
            (0x311, self._odometry),
        ]
        groups: list[tuple[float, list[tuple[int, Callable[[], bytes]]]]] = [
            (c.main_rate_hz, main),
            (c.actuator_rate_hz, [(0x251 + i, self._actuator_high(i)) for i in range(8)]),
            (c.driver_rate_hz, [(0x261 + i, self._actuator_low(i)) for i in range(8)]),
            (c.bms_rate_hz, [(0x361, self._bms_basic), (0x362, self._bms_extended)]),
        ]
        periodic = []
        for rate, frames in groups:
            period = 1.0 / rate
            for slot, (can_id, build) in enumerate(frames):
                # Interleave the groups: slot k of n sits at k/n of the period, offset per group.
                phase = period * (slot + 0.5 * (len(periodic) % 2)) / len(frames)
                periodic.append(_Periodic(can_id, period, now + phase, build))
        return periodic

    def _run(self) -> None:
        next_tick = time.monotonic()
        last_tick: float | None = None
        reopen_at = 0.0
        while not self._stop.is_set():
            if self._bus is None:
                if time.monotonic() >= reopen_at:
                    reopen_at = time.monotonic() + 0.2
                    self._reopen()
                self._stop.wait(0.02)
                with self._lock:
                    self._step(time.monotonic())
                continue
            timeout = max(0.0, next_tick - time.monotonic())
            try:
                msg = self._bus.recv(timeout=timeout)
            except (can.CanError, OSError) as err:
                self._bus_failed(err)
                continue
            if msg is not None:
                self._handle(msg)
                continue
            now = time.monotonic()
            if now >= next_tick:
                next_tick = max(next_tick + self.config.tick, now)
                if last_tick is not None:
                    self._count_tick_gap(now - last_tick)
                last_tick = now
                self._tick(now)

    def _count_tick_gap(self, gap_s: float) -> None:
        stats = self.stats
        stats.max_tick_gap_s = max(stats.max_tick_gap_s, gap_s)
        if gap_s > LATE_TICK_S:
            stats.late_ticks += 1

    def _reopen(self) -> None:
        try:
            self._bus = self._bus_factory()
            self.stats.bus_reopens += 1
            log.info("emulator bus reopened")
        except (can.CanError, OSError) as err:
            log.debug("emulator bus still unavailable: %s", err)

    def _bus_failed(self, err: Exception) -> None:
        log.warning("emulator bus failed (%s); reopening", err)
        if self._bus is not None:
            try:
                self._bus.shutdown()
            except (can.CanError, OSError):
                log.debug("shutdown of a failed bus raised", exc_info=True)
        self._bus = None

    def _tick(self, now: float) -> None:
        with self._lock:
            self._step(now)
            due = []
            for item in self._periodic:
                if now >= item.next_due:
                    item.next_due += item.period
                    if item.next_due < now:  # fell far behind: do not burst
                        item.next_due = now + item.period
                    due.append((item.can_id, item.build()))
            silent = self.faults.silent
        if not silent:
            for can_id, data in due:
                self._send_periodic(can_id, data)

    def _send_periodic(self, can_id: int, data: bytes) -> None:
        faults = self.faults
        if faults.drop_probability and self._rng.random() < faults.drop_probability:
            self.stats.frames_dropped += 1
            return
        extended = False
        if faults.corrupt_probability and self._rng.random() < faults.corrupt_probability:
            self.stats.frames_corrupted += 1
            if self._rng.random() < 0.5:
                data = data[: self._rng.randrange(0, 8)]  # wrong DLC
            else:
                extended = True
        self._send(can.Message(arbitration_id=can_id, data=data, is_extended_id=extended))

    def _send(self, msg: can.Message) -> None:
        bus = self._bus
        if bus is None:
            return
        try:
            bus.send(msg, timeout=0.005)
            self.stats.frames_sent += 1
        except (can.CanError, OSError) as err:
            self.stats.send_errors += 1
            code = getattr(err, "error_code", None) or getattr(err, "errno", None)
            if code in (errno.ENETDOWN, errno.ENODEV, errno.EBADF):
                self._bus_failed(err)

    # --- state and motion ------------------------------------------------------------------------

    def _vehicle_state(self) -> int:
        if self.faults.estop:
            return VEHICLE_ESTOP
        if self._state.latched_errors & ~ERR_HOST_COMM:
            return VEHICLE_FAULT
        return VEHICLE_NORMAL

    def _error_code(self) -> int:
        code = self._state.latched_errors
        if self.faults.low_battery:
            code |= ERR_BATTERY_WARNING
        return code

    def _mode_changing(self, now: float) -> bool:
        # Spec §5: 0x291 says "changing" while the wheels re-orient, for mode_change_time at least.
        return now < self._state.mode_changing_until or self._state.reorienting

    def _step(self, now: float) -> None:
        s = self._state
        start = self._last_step
        if now <= start:  # a tick that read its time before a command's step took the lock
            return
        elapsed = now - start
        self._last_step = now
        was_tripped = s.watchdog_tripped
        expires_at = s.last_command_at + self.config.watchdog
        if now > expires_at and not s.watchdog_tripped:
            s.watchdog_tripped = True
            self.stats.watchdog_expiries += 1
            log.info("emulator: no 0x111 for %.0f ms, stopping", self.config.watchdog * 1e3)
            if self.config.watchdog_sets_error:
                s.latched_errors |= ERR_HOST_COMM
        blocked = (
            was_tripped
            or self._vehicle_state() != VEHICLE_NORMAL
            or s.control_mode != CONTROL_CAN
            or self._mode_changing(now)
        )
        # A blocked base stops (spec §1.3: the timeout "commands zero speed") and keeps its steering
        # where it is; nothing on the wire says it re-centres the wheels.
        hold = CommandedMotion(s.mode, 0.0, 0.0, 0.0, s.achieved.steering)
        # A starved loop still integrates all of the elapsed time (in short steps, so the ramps hold),
        # so the reported speeds and the ground truth agree over wall time; but the command drives only
        # until the watchdog expires within it, as the base's firmware, which never stalls with the
        # host, would stop there (issue 24: after a 2 s stall of the guest, the whole 2 s were driven).
        driving_s = 0.0 if blocked else min(elapsed, max(0.0, expires_at - start))
        for command, span_s in ((s.command._replace(mode=s.mode), driving_s), (hold, elapsed - driving_s)):
            left_s = span_s
            while left_s > 1e-12:
                dt = min(left_s, 0.01)
                left_s -= dt
                self._advance(command, dt)

    def _advance(self, command: CommandedMotion, dt: float) -> None:
        s = self._state
        s.achieved = achieved = self.model.step(command, dt)
        # Pose: midpoint-heading integration of the body twist over dt.
        dth = achieved.wz * dt
        c, sn = math.cos(s.yaw + dth / 2.0), math.sin(s.yaw + dth / 2.0)
        s.x += (c * achieved.vx - sn * achieved.vy) * dt
        s.y += (sn * achieved.vx + c * achieved.vy) * dt
        s.yaw = (s.yaw + dth + math.pi) % (2.0 * math.pi) - math.pi
        self._steer_wheels(dt)
        # Each wheel rolls with the part of its corner's velocity along its heading (all of it once
        # the wheels stand in the mode's pattern, which is the geometry the model's twist follows).
        speeds = []
        for (x, y), angle in zip(CORNERS, s.steer_angles, strict=True):
            wx, wy = achieved.vx - achieved.wz * y, achieved.vy + achieved.wz * x  # v + ω × r
            speeds.append(wx * math.cos(angle) + wy * math.sin(angle))
        s.wheel_speeds = tuple(speeds)
        # Odometers: left = mean of the left wheels' signed travel (FL, RL), right = (FR, RR); mm.
        s.odometer_left_mm += (s.wheel_speeds[0] + s.wheel_speeds[2]) / 2.0 * dt * 1000.0
        s.odometer_right_mm += (s.wheel_speeds[1] + s.wheel_speeds[3]) / 2.0 * dt * 1000.0
        for i in range(4):
            s.drive_pulses[i] += s.wheel_speeds[i] * dt / (2 * math.pi * WHEEL_RADIUS) * PULSES_PER_REV
            s.steer_pulses[i] = s.steer_angles[i] / (2 * math.pi) * PULSES_PER_REV

    def _steer_wheels(self, dt: float) -> None:
        """Turn every wheel towards the current mode's pattern for the reported (0x221) steering.

        The wheels follow the steering whether or not they roll, at the motors' finite rate, so 0x221,
        0x271 and the steering actuators' positions agree and a new mode's pattern is reached gradually.
        """
        s = self._state
        if s.mode == PARK or self.faults.estop:
            # Spec §1.5: park locks the wheels in a pattern, and fw V5.9.1 notes "E-stop parks the wheels".
            s.wheels_parked = True
        mode, steering = (PARK, 0.0) if s.wheels_parked else (s.mode, s.achieved.steering)
        targets = wheel_angles(mode, steering)
        # A faulted base holds its wheels where they are (spec §2.7: nothing moves; which motor failed
        # is not known, so none steers).
        powered = self._vehicle_state() != VEHICLE_FAULT
        max_step = self.config.steering_rate * dt if powered else 0.0
        before = s.steer_angles
        s.steer_angles = tuple(
            a + max(-max_step, min(max_step, t - a)) for a, t in zip(before, targets, strict=True)
        )
        s.steer_rates = tuple((a - b) / dt for a, b in zip(s.steer_angles, before, strict=True))
        if s.reorienting and all(
            abs(a - t) <= ALIGNED_WITHIN for a, t in zip(s.steer_angles, targets, strict=True)
        ):
            s.reorienting = False

    def _handle(self, msg: can.Message) -> None:
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            return
        self.stats.host_frames += 1
        can_id, data = msg.arbitration_id, bytes(msg.data)
        reply: list[can.Message] = []
        with self._lock:
            s = self._state
            now = time.monotonic()
            if can_id == 0x421:
                if self.faults.rc_override:
                    s.control_mode = CONTROL_REMOTE
                else:
                    s.control_mode = CONTROL_CAN if wire.pad8(data)[0] == 1 else CONTROL_STANDBY
            elif s.control_mode == CONTROL_STANDBY:
                pass  # in standby the base answers only 0x421 [V2-MAN]
            elif can_id == 0x111:
                self.stats.motion_commands += 1
                if s.control_mode != CONTROL_CAN or self._vehicle_state() != VEHICLE_NORMAL:
                    self.stats.ignored_motion_commands += 1
                else:
                    # The time up to this frame ran on the command before it (and its watchdog): a
                    # command read late must not drive the base through the stall that delayed it.
                    self._step(now)
                    m = wire.read_motion_command(data)
                    s.command = CommandedMotion(s.mode, m.linear, m.angular, m.lateral, m.steering)
                    if s.wheels_parked and s.mode != PARK:
                        # Spec §1.5: out of park the wheels stay until a motion command, then turn
                        # to the mode's pattern (and 0x291 says "changing" while they do).
                        s.wheels_parked = False
                        s.reorienting = True
                    s.last_command_at = now
                    s.watchdog_tripped = False
            elif can_id == 0x141:
                mode = wire.pad8(data)[0]
                if mode <= 4 and self._vehicle_state() == VEHICLE_NORMAL and mode != s.mode:
                    s.mode = mode
                    s.mode_changing_until = now + self.config.mode_change_time
                    s.reorienting = True
            elif can_id == 0x121:
                s.lights = wire.read_light_command(data)
            elif can_id == 0x441:
                code = wire.pad8(data)[0]
                if code == 0:
                    s.latched_errors = 0
                elif 1 <= code <= 4:
                    s.latched_errors &= ~(ERR_MOTOR1_COMM << (code - 1))
                if self.faults.motor_fault and (code in (0, self.faults.motor_fault)):
                    self.faults.motor_fault = 0
            elif can_id == 0x4A1 and len(data) == 1 and data[0] == 1:
                reply = [
                    can.Message(arbitration_id=0x4A1, data=chunk, is_extended_id=False)
                    for chunk in wire.version_ascii_frames(self.config.version_text)
                ]
            elif can_id == 0x411 and wire.pad8(data)[0] == 1:
                payload = wire.version_response((1, 0), (1, 1), (5, 9), (1, 2))
                reply = [can.Message(arbitration_id=0x41A, data=payload, is_extended_id=False)]
        for message in reply:
            self._send(message)

    # --- frame builders (called under the lock) ------------------------------------------------------

    def _count(self, can_id: int) -> int:
        value = (self._state.counts.get(can_id, -1) + 1) & 0xFF
        self._state.counts[can_id] = value
        return value

    def _system_state(self) -> bytes:
        voltage = self.config.low_battery_voltage if self.faults.low_battery else self.config.battery_voltage
        return wire.system_state(
            self._vehicle_state(), self._state.control_mode, voltage, self._error_code(), self._count(0x211)
        )

    def _motion_state(self) -> bytes:
        a = self._state.achieved
        return wire.motion_state(a.linear, a.angular, a.lateral, a.steering)

    def _light_state(self) -> bytes:
        return wire.light_state(self._state.lights, self._count(0x231))

    def _rc_state(self) -> bytes:
        swb = SWITCH_MIDDLE if self.faults.rc_override else SWITCH_UP
        swa = SWITCH_DOWN if self.faults.estop else SWITCH_UP
        return wire.rc_state((swa, swb, SWITCH_UP, SWITCH_UP), (0, 0, 0, 0), 0, self._count(0x241))

    def _steering_angles(self) -> bytes:
        a = self._state.steer_angles
        return wire.four_int16_milli((a[0], a[1], a[2], a[3]))

    def _wheel_speeds(self) -> bytes:
        v = self._state.wheel_speeds
        return wire.four_int16_milli((v[0], v[1], v[2], v[3]))

    def _motion_mode_state(self) -> bytes:
        return wire.motion_mode_state(self._state.mode, self._mode_changing(time.monotonic()))

    def _odometry(self) -> bytes:
        s = self._state
        return wire.odometry(int(s.odometer_left_mm), int(s.odometer_right_mm))

    def _actuator_high(self, index: int) -> Callable[[], bytes]:
        def build() -> bytes:
            s = self._state
            if index < 4:
                rpm = s.wheel_speeds[index] / (2 * math.pi * WHEEL_RADIUS) * 60.0
                current = 0.5 + 2.0 * abs(s.wheel_speeds[index])
                return wire.actuator_high_speed(rpm, current, int(s.drive_pulses[index]))
            # A steering motor's speed is its wheel's steering rate (the encoder sits on the wheel's
            # steering axis here: 0x271 angle = position / PULSES_PER_REV turns).
            steer_rpm = s.steer_rates[index - 4] / (2 * math.pi) * 60.0
            return wire.actuator_high_speed(steer_rpm, 0.2, int(s.steer_pulses[index - 4]))

        return build

    def _actuator_low(self, index: int) -> Callable[[], bytes]:
        def build() -> bytes:
            motor = index + 1
            status = 0x40  # bit 6 "driver enabled" (polarity contradictory between documents)
            if index < 4 and self._state.latched_errors & (ERR_MOTOR1_COMM << index):
                status |= 0x20
            return wire.actuator_low_speed(self.config.battery_voltage, 30 + motor % 3, 32, status)

        return build

    def _bms_basic(self) -> bytes:
        voltage = self.config.low_battery_voltage if self.faults.low_battery else self.config.battery_voltage
        soc = 12 if self.faults.low_battery else 87
        return wire.bms_basic(soc, 98, voltage, -1.5, 27.5)

    def _bms_extended(self) -> bytes:
        return wire.bms_extended(0, 0, 0x01 if self.faults.low_battery else 0, 0)


__all__ = ["CORNERS", "FAULT_NAMES", "EmulatorConfig", "EmulatorStats", "Faults", "RangerEmulator"]
