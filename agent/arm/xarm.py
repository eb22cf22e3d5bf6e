"""The xArm 6 backend of `Arm`: the vendor SDK (`XArmAPI`) as the wire, safety and faults around it.

What this driver owns that the SDK leaves out:
- Cartesian velocity (mode 5) in SI units, every command with the firmware `duration` auto-stop
  (fw >= 1.8.0) and the agent's own hold-time watchdog (thread `owmm-xarm-watchdog`);
- joint currents at 100 Hz from the real-time report (`report_type='real'` + `set_report_tau_or_i(1)`)
  into `Arm._on_currents` -> `SafetyMonitor`; a trip zeroes the arm from the report thread itself;
- faults: command-socket loss (the SDK then returns -1 for ever and never reconnects) -> reconnect
  with backoff from the watchdog thread; report loss -> stop and refuse motion; a report loss longer
  than `report_link_timeout_s` is a link failure (the SDK's report thread may be dead or blocked for
  ever, and the SDK never heals that itself) -> the SDK instance is dropped and a fresh one connected
  by the same reconnect path; no SDK thread or call is ever waited on without a time limit;
  controller errors decoded to words, latched, cleared only by `recover()` (which never touches
  the collision sensitivity);
- the SDK's process-wide side effects (see `agent.arm.sdk`).
"""

from __future__ import annotations

import functools
import ipaddress
import logging
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from agent.arm.interface import Arm, ArmLimits, Frame
from agent.arm.sdk import (
    api_code_words,
    controller_error_words,
    controller_warn_words,
    disconnect_quickly,
    guard_default_timeout,
    xarm_api_class,
)
from agent.clock import Clock, WallClock
from agent.errors import (
    DeviceConnectionError,
    DeviceError,
    DeviceTimeoutError,
    ProtocolError,
    SafetyTripError,
    StaleDataError,
)
from agent.lockfile import FileLock, default_lock_dir, device_lock
from agent.ranges import check_ranges, positive
from agent.safety import JointCurrents, SafetyEvent, SafetyMonitor
from agent.stop_signal import reraise_swallowed_stop, stop_raised_count
from agent.types import Pose3D, Twist3D

log = logging.getLogger(__name__)

ReportType = Literal["real", "rich"]
CARTESIAN_VELOCITY_MODE = 5
DURATION_FIRMWARE = (1, 8, 0)  # reg 82 carries the auto-stop `duration` from this firmware on
NOT_READY_STATES = (4, 5)
REPORT_PERIOD_S = {"real": 0.01, "rich": 0.2}  # 30003 at 100 Hz, 30002 at 5 Hz (spec §1.1)
# SDK codes that mean the byte stream itself is bad: timeout, length, transaction id, protocol, register.
STREAM_ERROR_CODES = frozenset({3, 4, 5, 6, 7})
# A desynchronised stream (e.g. after a truncated frame) only heals on a new socket.
STREAM_ERRORS_BEFORE_RECONNECT = 3


class XArmError(DeviceError):
    """The xArm refused or failed a request; `code` is the SDK API code."""

    def __init__(self, message: str, code: int | None = None) -> None:
        super().__init__(message)
        self.code = code


class XArmControllerError(XArmError):
    """The controller reports an error (e.g. 31, collision); latched until `XArm.recover()`."""

    def __init__(self, controller_code: int) -> None:
        self.controller_code = controller_code
        self.words = controller_error_words(controller_code)
        super().__init__(f"xArm controller error {controller_code}: {self.words}", code=1)


_WAIT = "a wait for the controller; a loaded CI guest takes tens of seconds"
_BLIND = "the arm moves without current reports this long at most (a loaded guest needs 2 s)"


@dataclass(frozen=True, kw_only=True)
class XArmConfig:
    """How to reach and drive one xArm 6. Times in s, gripper in its own pulses and r/min."""

    ip: str = "192.168.1.185"
    limits: ArmLimits = field(default_factory=ArmLimits)
    report_type: ReportType = "real"  # 'real' = 30003 at 100 Hz; 'rich' = 30002 at 5 Hz (currents at 355)
    command_timeout_s: float = positive(2.0, 30.0, "s", _WAIT)  # the SDK's default reply timeout
    # the SDK's constructor retries get_version up to 100 times
    connect_timeout_s: float = positive(10.0, 120.0, "s", _WAIT)
    connect_report_timeout_s: float = positive(3.0, 120.0, "s", _WAIT)  # for the first report at open
    # no report this long -> stop and refuse motion (100 Hz: 10 periods)
    report_timeout_s: float = positive(0.1, 2.0, "s", _BLIND)
    # no report this long -> link failure: a fresh SDK instance
    report_link_timeout_s: float = positive(1.0, 30.0, "s", _WAIT)
    # the SDK's disconnect() can block for ever; abandoned after
    sdk_disconnect_timeout_s: float = positive(2.0, 30.0, "s", _WAIT)
    # close() waits at most this long for the watchdog and the send lock
    close_timeout_s: float = positive(5.0, 30.0, "s", _WAIT)
    # stop() (a safety trip's hook) waits at most this long for a call holding the send lock (up to
    # command_timeout_s on a slow controller), then sends its zero without the lock.
    stop_lock_wait_s: float = positive(0.05, 0.5, "s", "a stop waits no longer for a call in flight")
    watchdog_period_s: float = positive(0.01, 0.1, "s", "the hold watchdog's tick, well inside a hold")
    # reg 15; the real-time report carries no error code
    error_poll_period_s: float = positive(0.1, 1.0, "s", "a controller error is seen within a second")
    reconnect_initial_s: float = positive(0.2, 10.0, "s", _WAIT)
    reconnect_max_s: float = positive(5.0, 60.0, "s", _WAIT)
    collision_sensitivity: int = 3  # 1..5, set at open; recovery never lowers it
    gripper: bool = True
    gripper_open_pulses: int = 850  # UNCONFIRMED range (spec §3.6); typical xArm Gripper stroke
    gripper_closed_pulses: int = 0
    gripper_speed_rpm: int = 3000
    forbid_uds: bool = True  # never use /tmp/xarmcontroller_uds_* (a stale file hijacks the session)
    # Where the driver locks the arm's address while it is open (`owmm-xarm-<ip>.lock`): a second client
    # of this arm in another process, an `owmm arm` command during a run, is refused (`LockedError`,
    # exit 2); by default /run/lock, or $OWMM_LOCK_DIR. None: no lock (the controller itself takes any
    # number of clients).
    lock_dir: Path | None = field(default_factory=default_lock_dir)

    def __post_init__(self) -> None:
        check_ranges(self)
        if self.ip != "localhost":
            try:
                ipaddress.IPv4Address(self.ip)
            except ValueError as err:  # anything else sends the SDK down its serial-port path
                raise ValueError(f"ip = {self.ip!r}: expected a dotted IPv4 address or 'localhost'") from err
        if self.report_type not in REPORT_PERIOD_S:
            raise ValueError(f"report_type = {self.report_type!r}: expected one of {sorted(REPORT_PERIOD_S)}")
        period = REPORT_PERIOD_S[self.report_type]
        if self.report_timeout_s < 2.0 * period:  # else every frame gap would read as a report loss
            raise ValueError(
                f"report_timeout_s = {self.report_timeout_s}: the {self.report_type!r} report comes every "
                f"{period} s; expected at least {2.0 * period} s"
            )
        if self.report_link_timeout_s < self.report_timeout_s:
            raise ValueError(
                f"report_link_timeout_s = {self.report_link_timeout_s}: expected at least "
                f"report_timeout_s = {self.report_timeout_s}"
            )
        if self.reconnect_max_s < self.reconnect_initial_s:
            raise ValueError("reconnect_max_s must be >= reconnect_initial_s")
        if not 1 <= self.collision_sensitivity <= 5:
            raise ValueError(
                f"collision_sensitivity = {self.collision_sensitivity}: expected 1..5 (0 turns detection off)"
            )
        if not 1000 <= self.gripper_speed_rpm <= 5000:
            raise ValueError(f"gripper_speed_rpm = {self.gripper_speed_rpm}: expected 1000..5000")
        if self.gripper_open_pulses == self.gripper_closed_pulses:
            raise ValueError("gripper_open_pulses and gripper_closed_pulses must differ")


def rpy_to_quaternion(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """q = qz(yaw) * qy(pitch) * qx(roll), as (x, y, z, w): the xArm's fixed-axis roll-pitch-yaw."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    )


def twist_to_wire(twist: Twist3D) -> list[float]:
    """SI -> reg 82: [vx, vy, vz] m/s -> mm/s; [wx, wy, wz] stay rad/s (the SDK is used with is_radian)."""
    return [twist.vx * 1e3, twist.vy * 1e3, twist.vz * 1e3, twist.wx, twist.wy, twist.wz]


class XArm(Arm):
    """An xArm 6 behind `XArmAPI`. Open it, command twists, close it; see the module docstring."""

    def __init__(
        self,
        config: XArmConfig,
        *,
        safety: SafetyMonitor,
        clock: Clock | None = None,
        api_factory: Callable[..., Any] | None = None,
    ) -> None:
        super().__init__(limits=config.limits, safety=safety)
        self.config = config
        self._clock = clock or WallClock()
        self._api_factory = api_factory
        self._api: Any = None
        self._reporting_api: Any = None  # the SDK instance whose reports count (old ones may linger)
        self._send_lock = threading.RLock()  # one command at a time; a stop never interleaves a send
        self._stop_event = threading.Event()
        self._watchdog: threading.Thread | None = None
        self._device_lock: FileLock | None = None
        self._latest: JointCurrents | None = None
        self._first_report = threading.Event()
        self._moving = False
        self._hold_until_ns = 0
        self._fault: XArmControllerError | None = None
        self._link_up = False
        self._report_ok = False
        self._stream_errors = 0  # consecutive; reset by any good reply
        self.counters = {
            "abandoned_sdk": 0,  # SDK instances whose disconnect() did not finish in time
            "malformed": 0,
            "reconnects": 0,
            "report_link_failures": 0,
            "report_losses": 0,
            "reports": 0,
            "watchdog_stops": 0,
            "watchdog_errors": 0,  # unexpected exceptions in the watchdog thread (link dropped for them)
            "unlocked_stops": 0,  # stops sent without the send lock, which a slow call held too long
        }

    # ------------------------------------------------------------------ lifecycle
    def _open(self) -> None:
        self._stop_event.clear()
        if self.config.lock_dir is not None:
            self._device_lock = device_lock(self.config.lock_dir, "xarm", self.config.ip).open()
        try:
            api = self._connect()
        except BaseException:
            self._release_device_lock()
            raise
        try:
            self._prepare(api)
        except BaseException:
            self._reporting_api = None
            self._disconnect(api)
            self._release_device_lock()
            raise
        self._api = api
        self._link_up = True
        self._watchdog = threading.Thread(target=self._watchdog_loop, name="owmm-xarm-watchdog", daemon=True)
        self._watchdog.start()

    def _close(self) -> None:
        self._stop_event.set()  # also ends a reconnect's wait for the first report
        watchdog, self._watchdog = self._watchdog, None
        if watchdog is not None:
            watchdog.join(self.config.close_timeout_s)
            if watchdog.is_alive():  # inside an SDK call; it installs nothing once the stop is set
                log.error("xArm watchdog busy after %s s; closing without it", self.config.close_timeout_s)
        locked = self._send_lock.acquire(timeout=self.config.close_timeout_s)
        try:
            api, self._api = self._api, None
            self._reporting_api = None
            self._link_up = False
            if api is not None:
                self._zero_now(api)  # the stop goes out even if a stuck call holds the send lock
        finally:
            if locked:
                self._send_lock.release()
        if api is not None:
            self._disconnect(api)
        self._release_device_lock()  # last: the zero went out and the SDK is gone

    def _release_device_lock(self) -> None:
        lock, self._device_lock = self._device_lock, None
        if lock is not None:
            lock.close()

    def _disconnect(self, api: Any) -> None:
        if not disconnect_quickly(api, self.config.sdk_disconnect_timeout_s):
            self.counters["abandoned_sdk"] += 1

    def _connect(self) -> Any:
        """A connected `XArmAPI`, within `connect_timeout_s`; `DeviceConnectionError` says why not.

        The constructor runs in a daemon thread (`owmm-xarm-connect`): a controller that accepts the
        socket but never answers keeps it in the SDK's version retries for minutes. An instance that
        arrives after the caller gave up is disconnected by that thread.
        """
        factory = self._api_factory or xarm_api_class()
        outcome: list[Any] = []
        given_up = threading.Event()
        lock = threading.Lock()

        def construct() -> None:
            try:
                with guard_default_timeout():
                    api = factory(
                        self.config.ip,
                        is_radian=True,
                        report_type=self.config.report_type,
                        forbid_uds=self.config.forbid_uds,
                        check_joint_limit=False,
                    )
            except Exception as err:  # the SDK raises a bare Exception('connect socket failed')
                outcome.append(err)
                return
            with lock:
                late = given_up.is_set()
                if not late:
                    outcome.append(api)
            if late:
                self._disconnect(api)

        helper = threading.Thread(target=construct, name="owmm-xarm-connect", daemon=True)
        helper.start()
        helper.join(self.config.connect_timeout_s)
        with lock:
            if not outcome:
                given_up.set()
                raise DeviceConnectionError(
                    f"xArm at {self.config.ip}: no connection within {self.config.connect_timeout_s} s"
                )
        result = outcome[0]
        if isinstance(result, Exception):
            raise DeviceConnectionError(f"xArm at {self.config.ip}: {result}") from result
        if not result.connected:
            self._disconnect(result)
            raise DeviceConnectionError(f"xArm at {self.config.ip}: command socket not connected")
        xarm_api_class()  # rebind prints of modules the SDK imported while connecting
        return result

    def _prepare(self, api: Any) -> None:
        """Report currents, collision sensitivity, enable, mode 5, state 0; wait for the first report.

        A controller error present at connect is latched (see `fault`) instead of failing the open.
        """
        self._first_report.clear()
        self._call(api, "set_timeout", api.set_timeout, self.config.command_timeout_s)  # returns the timeout
        firmware = tuple(api.version_number)
        if firmware < DURATION_FIRMWARE:  # the SDK then drops `duration` silently (spec §1.5)
            log.warning(
                "xArm firmware %s < 1.8.0: no firmware auto-stop; only the agent's watchdog stops the arm",
                ".".join(str(v) for v in firmware),
            )
        code, err_warn = self._call(api, "get_err_warn_code", api.get_err_warn_code)
        if code not in (0, 1, 2):
            raise XArmError(f"get_err_warn_code failed: {api_code_words(code)}", code)
        if err_warn[0]:  # open anyway, faulted, so that `recover()` can be called
            self._latch_fault(int(err_warn[0]))
        if self.config.report_type == "real":
            self._check(api, "set_report_tau_or_i", api.set_report_tau_or_i, 1)
        if self._fault is None:
            self._configure_motion(api)
        self._reporting_api = api
        api.register_report_callback(
            functools.partial(self._on_report, api),
            report_cartesian=False,
            report_joints=False,
            report_state=True,
            report_error_code=False,
            report_warn_code=False,
            report_mtable=False,
            report_mtbrake=False,
            report_cmd_num=False,
        )
        if not self._wait_first_report():
            raise DeviceTimeoutError(
                f"xArm at {self.config.ip}: no report stream ({self.config.report_type}) within "
                f"{self.config.connect_report_timeout_s} s"
            )
        self._report_ok = True

    def _wait_first_report(self) -> bool:
        """Wait for the first report, at most `connect_report_timeout_s`; a close ends the wait early."""
        deadline_ns = self._clock.now_ns() + round(self.config.connect_report_timeout_s * 1e9)
        while not self._first_report.wait(min(0.05, self.config.connect_report_timeout_s)):
            if self._stop_event.is_set() or self._clock.now_ns() >= deadline_ns:
                return self._first_report.is_set()
        return True

    def _configure_motion(self, api: Any) -> None:
        """Collision sensitivity as configured, enable, mode 5, state 0, and the gripper."""
        self._check(
            api, "set_collision_sensitivity", api.set_collision_sensitivity, self.config.collision_sensitivity
        )
        self._enable_velocity_mode(api)
        if self.config.gripper:
            self._check(api, "set_gripper_mode", api.set_gripper_mode, 0)
            self._check(api, "set_gripper_enable", api.set_gripper_enable, True)
            self._check(api, "set_gripper_speed", api.set_gripper_speed, self.config.gripper_speed_rpm)

    def _enable_velocity_mode(self, api: Any) -> None:
        self._check(api, "motion_enable", api.motion_enable, True)
        self._check(api, "set_mode", api.set_mode, CARTESIAN_VELOCITY_MODE)
        self._check(api, "set_state", api.set_state, 0)
        code, state = self._call(api, "get_state", api.get_state)
        if code != 0 or state in NOT_READY_STATES:
            raise XArmError(
                f"xArm not ready after enable/mode 5/state 0: state {state}, {api_code_words(code)}", code
            )

    # ------------------------------------------------------------------ SDK calls, contained
    def _call(self, api: Any, name: str, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
        """Run one SDK call; any exception (e.g. a reply too short to decode) becomes `ProtocolError`.

        A close ends a reconnect between calls (each call is bounded by `command_timeout_s`).
        """
        if api is not self._api and self._stop_event.is_set():
            raise DeviceConnectionError(f"xArm {name}: closing, the reconnect is abandoned")
        stops = stop_raised_count()
        try:
            result = fn(*args, **kwargs)
        except Exception as err:
            self.counters["malformed"] += 1
            self._stream_errors += 1
            raise ProtocolError(
                f"xArm {name}: the SDK failed on the reply ({type(err).__name__}: {err})"
            ) from err
        # The SDK waits for its reply under a bare `except:`: a stop signal landing there is lost.
        reraise_swallowed_stop(stops)
        self._note_code(result[0] if isinstance(result, tuple | list) and result else result)
        return result

    def _note_code(self, code: Any) -> None:
        if code in STREAM_ERROR_CODES:
            self._stream_errors += 1
        elif code == 0:
            self._stream_errors = 0

    def _check(self, api: Any, name: str, fn: Callable[..., Any], *args: Any) -> None:
        result = self._call(api, name, fn, *args)
        code = result[0] if isinstance(result, tuple | list) else result
        if code == 1:
            self._poll_errors(api)
        if code != 0:
            raise XArmError(f"xArm {name} returned {code}: {api_code_words(code)}", code)

    # ------------------------------------------------------------------ Arm hooks
    def _set_ee_twist(self, twist: Twist3D, frame: Frame, duration_s: float) -> Twist3D:
        with self._send_lock:
            api = self._api
            self.safety.require_clear()  # re-checked under the lock: a trip's zero is always the last word
            if self._fault is not None:
                raise self._fault
            if api is None or not self._link_up:
                raise DeviceConnectionError("xArm command link is down (reconnecting)")
            if not self._report_ok:
                raise StaleDataError("xArm report stream lost: motion refused until it returns")
            if duration_s <= 0.0:
                return self._send_zero_checked(api)
            code = self._call(
                api,
                "vc_set_cartesian_velocity",
                api.vc_set_cartesian_velocity,
                twist_to_wire(twist),
                is_radian=True,
                is_tool_coord=frame == "tool",
                duration=duration_s,
            )
            if code != 0:
                self._moving = False
                self._on_command_failure(api, code)
            self._moving = not twist.is_zero()
            self._hold_until_ns = self._clock.now_ns() + round(duration_s * 1e9)
            return twist

    def _send_zero_checked(self, api: Any) -> Twist3D:
        code = self._send_zero(api)
        if code != 0:
            self._on_command_failure(api, code)
        return Twist3D()

    def _on_command_failure(self, api: Any, code: int) -> None:
        if code == -1:
            self._link_up = False
            raise DeviceConnectionError("xArm command socket closed (SDK returns -1); reconnecting")
        if code == 1:
            self._poll_errors(api)
            if self._fault is not None:
                raise self._fault
        raise XArmError(f"xArm vc_set_cartesian_velocity returned {code}: {api_code_words(code)}", code)

    def _send_zero(self, api: Any) -> int:
        """Zero the Cartesian velocity; returns the SDK code, never raises."""
        with self._send_lock:
            return self._zero_now(api)

    def _zero_now(self, api: Any) -> int:
        """`_send_zero` for a caller that holds the send lock (or must stop without it)."""
        self._moving = False
        try:
            code: int = api.vc_set_cartesian_velocity([0.0] * 6, is_radian=True, duration=0)
            self._note_code(code)
        except Exception:
            self.counters["malformed"] += 1
            self._stream_errors += 1
            log.warning("xArm stop command failed on a malformed reply", exc_info=True)
            return -3
        if code not in (0, 1, 9):  # 1/9: the controller is already stopped (error or not ready)
            log.warning("xArm stop command returned %s: %s", code, api_code_words(code))
        return code

    def _stop(self) -> None:
        api = self._api
        if api is None:
            return
        locked = self._send_lock.acquire(timeout=self.config.stop_lock_wait_s)
        try:
            if not locked:
                self.counters["unlocked_stops"] += 1
            self._zero_now(api)  # never raises
        finally:
            if locked:
                self._send_lock.release()

    def _ee_pose(self) -> Pose3D:
        api = self._require_api()
        code, pose = self._call(api, "get_position", api.get_position, is_radian=True)
        if code != 0:
            raise XArmError(f"xArm get_position returned {code}: {api_code_words(code)}", code)
        x, y, z, roll, pitch, yaw = (float(v) for v in pose[:6])
        return Pose3D(x * 1e-3, y * 1e-3, z * 1e-3, *rpy_to_quaternion(roll, pitch, yaw))

    def joint_angles(self) -> tuple[float, ...]:
        """The six joint angles in rad (reg 42)."""
        self._require_open()
        api = self._require_api()
        code, angles = self._call(api, "get_servo_angle", api.get_servo_angle, is_radian=True)
        if code != 0:
            raise XArmError(f"xArm get_servo_angle returned {code}: {api_code_words(code)}", code)
        return tuple(float(a) for a in angles[:6])

    def _joint_currents(self, max_age_s: float | None) -> JointCurrents:
        sample = self._latest
        if sample is None:
            raise StaleDataError("no joint-current sample from the xArm yet")
        if max_age_s is not None:
            age = (self._clock.now_ns() - sample.stamp_ns) * 1e-9
            if age > max_age_s:
                raise StaleDataError(f"newest xArm current sample is {age:.3f} s old (> {max_age_s} s)")
        return sample

    def _set_gripper(self, opening: float) -> None:
        if not self.config.gripper:
            raise XArmError("this xArm is configured without a gripper")
        api = self._require_api()
        closed, opened = self.config.gripper_closed_pulses, self.config.gripper_open_pulses
        pulses = closed + opening * (opened - closed)
        with self._send_lock:
            self._check(api, "set_gripper_position", api.set_gripper_position, pulses)

    def gripper_opening(self) -> float:
        """0.0 closed .. 1.0 open, read back from the gripper."""
        self._require_open()
        api = self._require_api()
        code, pulses = self._call(api, "get_gripper_position", api.get_gripper_position)
        if code != 0:
            raise XArmError(f"xArm get_gripper_position returned {code}: {api_code_words(code)}", code)
        closed, opened = self.config.gripper_closed_pulses, self.config.gripper_open_pulses
        return min(1.0, max(0.0, (float(pulses) - closed) / (opened - closed)))

    def _require_api(self) -> Any:
        api = self._api
        if api is None or not self._link_up:
            raise DeviceConnectionError("xArm command link is down (reconnecting)")
        return api

    # ------------------------------------------------------------------ faults and recovery
    @property
    def fault(self) -> XArmControllerError | None:
        """The latched controller error, or None."""
        return self._fault

    @property
    def link_up(self) -> bool:
        return self._link_up

    @property
    def reports_ok(self) -> bool:
        return self._report_ok

    def _latch_fault(self, code: int) -> None:
        if self._fault is not None and self._fault.controller_code == code:
            return
        fault = XArmControllerError(code)
        log.error("%s", fault)
        self._moving = False
        # A controller error is a safety event for the trial (reward -1) and stops the base too. The
        # trip is latched before the fault is published, so whoever sees `fault` also sees the trip.
        self.safety.trip(SafetyEvent(self._clock.now_ns(), f"xArm controller error {code}: {fault.words}"))
        self._fault = fault

    def _poll_errors(self, api: Any) -> None:
        try:
            code, err_warn = api.get_err_warn_code()
            self._note_code(code)
        except Exception:
            self.counters["malformed"] += 1
            self._stream_errors += 1
            return
        if code not in (0, 1, 2):
            return
        error, warn = int(err_warn[0]), int(err_warn[1])
        if error:
            self._latch_fault(error)
        if warn:
            log.debug("xArm warning %s: %s", warn, controller_warn_words(warn))

    def recover(self) -> None:
        """Clear a controller error: clean error/warn, enable, mode 5, state 0. Raises if it persists.

        The collision sensitivity is set to the configured value again (never lowered). The safety
        monitor's latch is separate (it also stops the base): the trial resets it with `safety.reset()`.
        """
        self._require_open()
        api = self._require_api()
        with self._send_lock:
            self._check(api, "clean_error", api.clean_error)
            self._check(api, "clean_warn", api.clean_warn)
            code, err_warn = self._call(api, "get_err_warn_code", api.get_err_warn_code)
            if code in (0, 1, 2) and err_warn[0]:
                raise XArmControllerError(int(err_warn[0]))
            self._configure_motion(api)  # the configured sensitivity again: never a weaker one
            self._fault = None
        log.info("xArm recovered; collision sensitivity stays %s", self.config.collision_sensitivity)

    # ------------------------------------------------------------------ threads
    def _on_report(self, api: Any, _msg: dict[str, Any]) -> None:
        """SDK report thread, once per frame (100 Hz on 'real'): currents into the safety monitor.

        Only the current SDK instance counts: the report thread of a dropped one may still be running.
        """
        if api is not self._reporting_api:
            return
        try:
            raw = api.joints_torque if self.config.report_type == "real" else api.currents
            amps = tuple(float(a) for a in raw[:6])
        except Exception:
            self.counters["malformed"] += 1
            return
        if len(amps) != 6 or not all(math.isfinite(a) for a in amps):
            # NaN never exceeds a threshold: such a sample must not count as fresh, or the monitor would
            # be blind while the report watchdog is satisfied. Dropped, it lets the watchdog stop the arm.
            self.counters["malformed"] += 1
            return
        sample = JointCurrents(self._clock.now_ns(), amps)
        self.counters["reports"] += 1
        self._latest = sample
        self._first_report.set()
        self._on_currents(sample)  # a trip calls self.stop() right here, in the report thread

    def _watchdog_loop(self) -> None:
        # Everything that stops the arm on a lost report stream or an expired hold runs here: an
        # unexpected error must not end the thread, so it is counted, the link is dropped (motion is
        # refused until a fresh SDK instance is up) and the loop goes on.
        while not self._stop_event.is_set():
            try:
                self._watchdog_run()
            except Exception:
                self.counters["watchdog_errors"] += 1
                log.exception("xArm watchdog: unexpected error; dropping the link and reconnecting")
                api = self._api
                if api is not None:
                    self._zero_now(api)  # never raises; without the lock, as a stop must not wait
                self._link_up = False
                self._report_ok = False
                self._stop_event.wait(self.config.watchdog_period_s)

    def _watchdog_run(self) -> None:
        backoff = self.config.reconnect_initial_s
        next_error_poll_ns = 0
        next_reconnect_ns = 0
        while not self._stop_event.wait(self.config.watchdog_period_s):
            now = self._clock.now_ns()
            api = self._api
            if api is not None and self._link_up:
                self._check_link(api, now)
            if api is None or not self._link_up:
                if now >= next_reconnect_ns:
                    if self._reconnect():
                        backoff = self.config.reconnect_initial_s
                    else:
                        next_reconnect_ns = self._clock.now_ns() + round(backoff * 1e9)
                        backoff = min(backoff * 2.0, self.config.reconnect_max_s)
                continue
            sample = self._latest
            fresh = sample is not None and now - sample.stamp_ns <= self.config.report_timeout_s * 1e9
            if self._report_ok and not fresh:
                self.counters["report_losses"] += 1
                log.warning("xArm report stream lost (> %s s): stopping", self.config.report_timeout_s)
                self._send_zero(api)
            self._report_ok = fresh
            if self._moving and now >= self._hold_until_ns:
                self._stop_if_hold_over(api)
            if now >= next_error_poll_ns:
                next_error_poll_ns = now + round(self.config.error_poll_period_s * 1e9)
                with self._send_lock:
                    self._poll_errors(api)

    def _check_link(self, api: Any, now_ns: int) -> None:
        """Mark the link down on a closed socket, an unreadable stream, or reports gone too long."""
        if self._stream_errors >= STREAM_ERRORS_BEFORE_RECONNECT:
            log.warning("xArm command stream unreadable (%d bad replies in a row)", self._stream_errors)
        elif not api.connected:
            log.warning("xArm command socket lost; reconnecting with backoff")
        else:
            sample = self._latest
            age_s = math.inf if sample is None else (now_ns - sample.stamp_ns) * 1e-9
            if age_s <= self.config.report_link_timeout_s:
                return
            # The SDK's report thread may be blocked for ever (or dead); it never heals that itself.
            log.warning(
                "no xArm report for %.2f s (> %s s): stopping; the SDK instance is dropped for a fresh one",
                age_s,
                self.config.report_link_timeout_s,
            )
            self.counters["report_link_failures"] += 1
            self._send_zero(api)  # the command socket still works: stop before dropping it
        self._link_up = False
        self._report_ok = False
        self._moving = False

    def _stop_if_hold_over(self, api: Any) -> None:
        # Checked again under the send lock: a command sent since the unlocked check renewed the hold.
        with self._send_lock:
            if self._moving and self._clock.now_ns() >= self._hold_until_ns:
                self.counters["watchdog_stops"] += 1
                log.debug("hold time over without a new command: zeroing the arm")
                self._send_zero(api)

    def _reconnect(self) -> bool:
        """One attempt: drop the SDK instance, connect a fresh `XArmAPI`, prepare it as at open.

        True on success. Nothing is installed once a close has begun.
        """
        with self._send_lock:
            old, self._api = self._api, None
            self._reporting_api = None
        if old is not None:
            self._disconnect(old)
        if self._stop_event.is_set():
            return False
        try:
            api = self._connect()
        except DeviceConnectionError as err:
            log.info("xArm reconnect failed: %s", err)
            return False
        self._stream_errors = 0
        try:
            self._prepare(api)
        except (DeviceError, SafetyTripError) as err:
            log.warning("xArm reconnected but not ready: %s", err)
            self._reporting_api = None
            self._disconnect(api)
            return False
        with self._send_lock:
            if self._stop_event.is_set():
                self._reporting_api = None
                installed = False
            else:
                self._api = api
                self._stream_errors = 0
                self._link_up = True
                installed = True
        if not installed:
            self._disconnect(api)
            return False
        self.counters["reconnects"] += 1
        log.info("xArm reconnected")
        return True
