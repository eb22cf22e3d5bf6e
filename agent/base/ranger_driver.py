"""`RangerBase`: the AgileX Ranger Mini 2 driven over CAN (SocketCAN on the robot, any python-can bus).

Two threads: `owmm-ranger-rx` decodes feedback and owns the bus (reopening it with backoff when it
fails); `owmm-ranger-tx` computes the current command at `stream_rate`, ramped by the acceleration
limits, switching motion mode only once 0x221 reports standstill, and streams zeros once the agent has not
refreshed its command for `hold_time` (the base's own 500 ms timeout is the second line of defence).
On SocketCAN the kernel's broadcast manager sends the 0x111 frames on its own timer, so their period does
not depend on this process getting the GIL; each period the thread refreshes the frame, and when it
stops refreshing the kernel stops sending after `kernel_stream_deadman` (`command_stream`, agent/base/bcm.py).
On other interfaces (python-can's virtual bus) the thread sends each frame itself.
"""

from __future__ import annotations

import dataclasses
import enum
import errno
import logging
import math
import os
import socket
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Generic, Literal, TypeVar

import can

from agent.base import ranger_codec as rc
from agent.base.bcm import KernelCyclicFrame
from agent.base.frame_time import StampVerdict, frame_time
from agent.base.interface import BaseLimits, MobileBase, WheelOdometry
from agent.base.odometer_check import OdometerWindow, close_window, int32_delta_m
from agent.base.ranger_kinematics import (
    SPIN_RIM_RADIUS,
    ParallelReverse,
    SpinField,
    WireMotion,
    ackermann_steering,
    ackermann_yaw_rate,
    feedback_to_twist,
    integrate_twist,
    twist_to_wire,
    wire_to_twist,
)
from agent.clock import Clock, WallClock
from agent.errors import DeviceConnectionError, DeviceError, DeviceTimeoutError, StaleDataError
from agent.lockfile import FileLock, default_lock_dir, device_lock
from agent.ranges import bounded, check_ranges, positive
from agent.safety import SafetyMonitor
from agent.types import ZERO_BODY_TWIST, BodyTwist, Pose2D

log = logging.getLogger(__name__)

_GRACE_SLICE_S = 0.05  # s: one wait on the receive thread inside stale_state_grace
TRACE = 5  # per-frame logs sit below DEBUG

T = TypeVar("T")
_FATAL_SEND_ERRNOS = frozenset({errno.ENETDOWN, errno.ENODEV, errno.EBADF, errno.ENXIO})
_NOTHING_TO_READ_ERRNOS = frozenset({errno.EAGAIN, errno.EWOULDBLOCK})
_CONSECUTIVE_SEND_FAILURES_FOR_DOWN = 10
_CAN_ERR_BUSOFF = 0x40  # error-frame class bit in the CAN ID (linux/can/error.h)
# m of 0x221 path (or spin rim travel) in the open 0x311 window below which nothing is left to check:
# the odometers count whole millimetres.
_UNCHECKED_M = 1e-3
_THREAD_JOIN_TIMEOUT_S = 5.0  # each loop wakes at least every 0.1 s, so only a hung bus call is slower


_WAIT = "a wait for the base or the bus; a loaded CI guest takes tens of seconds"
_PERIOD = "a resend period within a second"
_SEND = "a send that waits longer stalls the 50 Hz stream"


@dataclass(frozen=True, kw_only=True)
class RangerConfig:
    """How to reach and drive the base. Times in s, rates in Hz.

    UNCONFIRMED protocol readings are options with the vendor's choice as default:
    `spin_speed_field` (where the firmware reads the spin rate: "angular" = yaw rate in B2-B3 as ugv_sdk
    and ranger_ros2 send it; "lateral_rim_speed" = rim speed wz·r in B4-B5 as ugv_sdk PR #10 proposes;
    "both") and `parallel_reverse` (what a negative speed does in crab mode, used to command and to read
    0x221 alike: "geometric" = the spec's speed·(cosφ, sinφ), "negate" = the mirror image that
    ranger_ros2's negated heading assumes; see ranger_kinematics). The vendor's command mapping for
    reversing in crab mode contradicts the spec's and its own odometry, so "geometric" is the default.
    """

    interface: str = "socketcan"
    channel: str = "can0"
    # s without set_twist before the stream falls back to zeros: how long the base goes on moving on
    # the last command once the agent stops sending (the base's own timeout is 500 ms, spec §1.3)
    hold_time: float = positive(0.2, 1.0, "s", "a hold time: a second or less")
    # Hz of 0x111 frames (ugv_sdk asks for >= 50 Hz); below 2 Hz the base's 500 ms timeout stops it
    stream_rate: float = bounded(50.0, 2.0, 500.0, "Hz", "the base times out after 500 ms without 0x111")
    limits: BaseLimits = field(default_factory=BaseLimits)
    enable_timeout: float = positive(3.0, 120.0, "s", _WAIT)  # for 0x211 to report CAN control after 0x421
    enable_resend_period: float = positive(0.1, 1.0, "s", _PERIOD)  # between 0x421 frames while waiting
    mode_timeout: float = positive(5.0, 120.0, "s", _WAIT)  # for 0x291 to confirm a motion mode
    # s: motion is refused when 0x211 is older than this
    state_max_age: float = positive(0.5, 10.0, "s", "staleness of the base's state; a loaded guest needs 5 s")
    # s of wall time a motion command waits, when 0x211 is older than state_max_age, for a newer one
    # before it is refused (the stream sends zero meanwhile): after a stall of the whole process (a
    # machine loaded for seconds) the caller can run before the receive thread has read what came in.
    # A silent bus is refused this much later. 0: refuse at once.
    stale_state_grace: float = bounded(0.5, 0.0, 2.0, "s", "a wait on the receive thread, not a timeout")
    # m/s and rad/s: a motion-mode change (0x141) goes out only once the newest 0x221 is below this in
    # every field, so the wheels never re-orient while the base still rolls after its zero command.
    standstill_speed: float = positive(0.02, 0.2, "m/s", '"at rest": a walking pace is not')
    spin_speed_field: SpinField = "angular"
    parallel_reverse: ParallelReverse = "geometric"
    send_timeout: float = positive(0.005, 0.1, "s", _SEND)  # a send may wait for the transmit queue
    send_retries: int = 3  # extra tries on ENOBUFS / a full queue
    send_retry_delay: float = positive(0.002, 0.1, "s", _SEND)
    reconnect_backoff: float = positive(0.1, 10.0, "s", _WAIT)  # first wait after the bus fails; doubles
    reconnect_backoff_max: float = positive(2.0, 60.0, "s", _WAIT)
    # s: a longer gap between 0x221 frames is integrated over this
    max_integration_gap: float = positive(0.5, 1.0, "s", "dead reckoning over a gap: at 1.5 m/s, 1.5 m")
    # The 0x311 cross-check of the dead-reckoned pose (agent/base/odometer_check.py): "off"; "flag" =
    # count and log windows where the two paths disagree; "correct" = also rescale each window's motion
    # to the odometers' length, which holds across dropped, late or gapped 0x221 frames. What 0x311
    # counts on the RM2 is UNCONFIRMED, so "flag" is the default: confirm it on the base first
    # (docs/unconfirmed.md). odometer_window: m of travel per compared window; a window disagrees
    # beyond odometer_tolerance (m) or odometer_tolerance_ratio of its length, whichever is larger.
    odometer_check: Literal["off", "flag", "correct"] = "flag"
    odometer_window: float = positive(0.1, 10.0, "m", "a window of one trial's travel")
    odometer_tolerance: float = positive(0.005, 0.5, "m", "an error this big is a fault, not a check")
    odometer_tolerance_ratio: float = positive(0.03, 1.0, "", "a fraction of the window")
    # Odometry dt: "bus" = the interface's frame timestamps where it gives them (kernel receive time on
    # SocketCAN), "receive" = this driver's receive stamps on its Clock.
    integration_time: Literal["bus", "receive"] = "bus"
    # Each frame's stamp (its age for state_max_age): "bus" = the interface's stamp (wall clock, as
    # SocketCAN and python-can's virtual bus give it) mapped onto the Clock, so a socket backlog ages
    # the frame; "receive" = the Clock when this driver read it (for an interface whose stamps are not
    # on the wall clock, e.g. a hardware timer).
    stamp_time: Literal["bus", "receive"] = "bus"
    # s: a bus stamp older than this when read is implausible (counted, logged once; it keeps its age,
    # so it only ever looks stale). Must not be below state_max_age.
    max_bus_stamp_age: float = positive(5.0, 60.0, "s", "a receive backlog; older stamps are implausible")
    take_control: bool = True  # False: listen only (diagnostics); nothing is sent, motion is refused
    # Where the driver locks its channel while it has control (`owmm-can-<channel>.lock`): a second
    # controller of the same base, another `owmm` or a shell's `owmm base drive`, is refused
    # (`LockedError`, exit 2); by default /run/lock, or $OWMM_LOCK_DIR. None: no lock. The in-process
    # "virtual" bus is never locked.
    lock_dir: Path | None = field(default_factory=default_lock_dir)
    # Receive filter (python-can `can_filters`; in the kernel on SocketCAN): True = only the feedback IDs
    # the driver acts on (`RECEIVED_IDS`; no lights, steering, wheel speed or per-actuator frames, no
    # foreign IDs); False = every frame (all feedback, unknown-ID counts); None = False when listening
    # only (diagnostics), True otherwise.
    receive_filter: bool | None = None
    # SO_RCVBUF asked for the SocketCAN socket (bytes; Linux doubles it and charges each frame several
    # hundred bytes of buffer). A reader that falls behind the bus then reads feedback a fraction of a
    # second old while the kernel drops what does not fit, where the default buffer (rmem_default, about
    # 200 KiB) held seconds of it and every frame read was that old: the vcan tier under its CPU hog
    # stopped on "newest 0x211 system state is 5.5 s old" again and again. The 0x311 odometers cover
    # dropped 0x221 frames (`OdometerWindow`). None: the kernel's default. Other interfaces ignore it.
    receive_buffer_bytes: int | None = bounded(
        8192, 1024, 1 << 20, "B", "a few dozen frames to seconds of them"
    )
    # While open, lower the interpreter's GIL switch interval to this (s) so the stream thread gets the
    # GIL within about this bound after its timer fires; Python's default 5 ms otherwise dominates the
    # 50 Hz jitter when other threads are busy. Process-wide; restored on close. None leaves it alone.
    gil_switch_interval: float | None = positive(0.0005, 0.005, "s", "Python's default is 5 ms")
    # SCHED_FIFO priority (1..99) for the stream thread, for a loaded robot computer; needs CAP_SYS_NICE
    # (a failure is logged and the thread runs at normal priority). None: normal scheduling.
    stream_priority: int | None = None
    # Who times the 0x111 frames: "kernel" = SocketCAN's broadcast manager (CAN_BCM; needs the can-bcm
    # module), "thread" = the stream thread sends each one, "auto" = kernel on socketcan where the
    # can-bcm module answers (else thread, with a warning), thread elsewhere.
    command_stream: Literal["auto", "kernel", "thread"] = "auto"
    # s the kernel keeps sending the last command once the stream thread stops refreshing it (a hung
    # process); then the base's own 500 ms timeout stops it. At least one period, at most 0.5 s.
    kernel_stream_deadman: float = positive(0.1, 0.5, "s", "within the base's own 500 ms timeout")

    def __post_init__(self) -> None:
        check_ranges(self)
        if self.stream_priority is not None and not 1 <= self.stream_priority <= 99:
            raise ValueError(f"stream_priority = {self.stream_priority!r}: expected 1..99 or none")
        if self.send_retries < 0:
            raise ValueError(f"send_retries = {self.send_retries!r}: expected >= 0")
        if self.integration_time not in ("bus", "receive"):
            raise ValueError(f"integration_time = {self.integration_time!r}: expected bus or receive")
        if self.stamp_time not in ("bus", "receive"):
            raise ValueError(f"stamp_time = {self.stamp_time!r}: expected bus or receive")
        if self.max_bus_stamp_age < self.state_max_age:
            raise ValueError(
                f"max_bus_stamp_age = {self.max_bus_stamp_age!r}: expected >= state_max_age "
                f"({self.state_max_age!r})"
            )
        if self.spin_speed_field not in ("angular", "lateral_rim_speed", "both"):
            raise ValueError(f"spin_speed_field = {self.spin_speed_field!r}")
        if self.parallel_reverse not in ("negate", "geometric"):
            raise ValueError(f"parallel_reverse = {self.parallel_reverse!r}")
        if not self.interface or not self.channel:
            raise ValueError("interface and channel must be non-empty")
        if self.odometer_check not in ("off", "flag", "correct"):
            raise ValueError(f"odometer_check = {self.odometer_check!r}: expected off, flag or correct")
        if self.command_stream not in ("auto", "kernel", "thread"):
            raise ValueError(f"command_stream = {self.command_stream!r}: expected auto, kernel or thread")
        if self.command_stream == "kernel" and self.interface != "socketcan":
            raise ValueError(
                f'command_stream = "kernel" needs interface = "socketcan", not {self.interface!r}'
            )
        deadman = self.kernel_stream_deadman
        if deadman < 1.0 / self.stream_rate:
            raise ValueError(
                f"kernel_stream_deadman = {deadman!r}: expected one stream period "
                f"({1.0 / self.stream_rate:g} s) to 0.5 s"
            )


class RangerRefusedError(DeviceError):
    """The base will not move now; the message says why."""


class RangerEStopError(RangerRefusedError):
    """The base reports an emergency stop (0x211 vehicle state 1)."""


class RangerFaultError(RangerRefusedError):
    """The base reports a fault (0x211 vehicle state 2); `error_code` holds the 0x211 bits."""

    def __init__(self, message: str, error_code: int) -> None:
        super().__init__(message)
        self.error_code = error_code


class RangerRcOverrideError(RangerRefusedError):
    """The RC transmitter has control (control mode 3, SWB not up)."""


class RangerEnableError(DeviceTimeoutError):
    """0x211 never reported CAN control after 0x421; the message says why."""


class RangerLinkDownError(DeviceConnectionError):
    """The CAN bus is down (interface down, bus error); the driver is reconnecting."""


class RangerCommandError(DeviceError, ValueError):
    """A commanded twist is not finite; zero is commanded instead.

    A NaN would pass the speed limits (every comparison with NaN is False): as vx it makes each ramp
    step accelerate without bound, as wz `BaseLimits.clamp_speed` turns it into the full yaw rate.
    """


class LinkState(enum.Enum):
    UP = "up"
    RECOVERING = "recovering"  # bus reopened, no feedback yet
    DOWN = "down"


@dataclass(frozen=True)
class Stamped(Generic[T]):
    """A decoded frame with its receive time on the driver's Clock (`RangerConfig.stamp_time`)."""

    stamp_ns: int
    value: T


@dataclass(frozen=True, kw_only=True)
class Odometer:
    """0x311 odometers relative to the first frame after `open()`, m; `distance` = mean of the two."""

    stamp_ns: int
    left: float
    right: float

    @property
    def distance(self) -> float:
        return 0.5 * (self.left + self.right)


@dataclass(frozen=True, kw_only=True)
class RangerStats:
    frames_received: int = 0
    frames_decoded: int = 0
    unknown_ids: int = 0
    # frames outside the receive filter that still reached the driver: SocketCAN applies the filter
    # only once the socket is bound, so the first frames after an open can slip past it
    outside_filter: int = 0
    codec_errors: int = 0
    error_frames: int = 0
    frames_sent: int = 0
    send_retries: int = 0
    send_failures: int = 0
    hold_expiries: int = 0
    bus_failures: int = 0
    reconnects: int = 0
    integration_gaps: int = 0
    future_stamps: int = 0  # bus stamps after the frame was read: stamped with the read time instead
    old_stamps: int = 0  # bus stamps older than max_bus_stamp_age when read: kept, so they look stale
    thread_errors: int = 0  # unexpected exceptions in the stream or receive thread (logged, survived)
    kernel_stream_restarts: int = 0  # times the kernel's 0x111 stream was (re)started: 1 per bus, + stalls
    odometer_windows: int = 0  # 0x311 cross-check windows closed
    odometer_disagreements: int = 0  # of which the 0x221 path and the odometers' disagreed
    odometer_corrections: int = 0  # of which "correct" moved the pose (`WheelOdometry.corrections`)
    stale_state_waits: int = 0  # motion commands that found 0x211 stale and got a fresh one in the grace


@dataclass(frozen=True, kw_only=True)
class RangerState:
    """The newest decoded feedback, each with its receive time; None where no such frame arrived yet."""

    link: LinkState
    link_error: str | None
    system: Stamped[rc.SystemState] | None = None
    motion: Stamped[rc.MotionState] | None = None
    motion_mode: Stamped[rc.MotionModeState] | None = None
    lights: Stamped[rc.LightState] | None = None
    radio: Stamped[rc.RcState] | None = None
    steering: Stamped[rc.SteeringAngles] | None = None
    wheels: Stamped[rc.WheelSpeeds] | None = None
    odometers: Stamped[rc.Odometers] | None = None
    bms: Stamped[rc.BmsBasic] | None = None
    bms_status: Stamped[rc.BmsExtended] | None = None
    actuators: tuple[Stamped[rc.ActuatorHighSpeed] | None, ...] = (None,) * 8
    drivers: tuple[Stamped[rc.ActuatorLowSpeed] | None, ...] = (None,) * 8
    version: Stamped[rc.VersionInfo] | None = None
    version_text: str = ""
    sent_twist: BodyTwist = ZERO_BODY_TWIST
    command_stream: Literal["kernel", "thread"] = "thread"  # who times the 0x111 frames now
    stats: RangerStats = field(default_factory=RangerStats)


_ZERO_WIRE = WireMotion(rc.MotionMode.DUAL_ACKERMANN, 0.0, 0.0, 0.0, 0.0)

# The IDs a filtered driver receives: what its control and refusal logic reads (0x211 system state,
# 0x221 motion, 0x241 RC for the override reason, 0x291 mode, 0x311 odometers), the BMS and the version
# replies. Lights, steering angles, wheel speeds and per-actuator feedback serve diagnostics only
# (`owmm base status` listens unfiltered); at 50 Hz they are over half of the bus's frames.
RECEIVED_IDS: frozenset[int] = frozenset(
    {
        rc.ID_SYSTEM_STATE,
        rc.ID_MOTION_STATE,
        rc.ID_RC_STATE,
        rc.ID_MOTION_MODE_STATE,
        rc.ID_ODOMETRY,
        rc.ID_BMS_BASIC,
        rc.ID_BMS_EXTENDED,
        rc.ID_VERSION_RESPONSE,
        rc.ID_VERSION_ASCII,
    }
)


def receive_filters(config: RangerConfig) -> list[can.typechecking.CanFilter] | None:
    """python-can `can_filters` for `config.receive_filter`: one exact 11-bit ID each, or None (all).

    On SocketCAN the kernel applies them (error frames pass by their own error mask, so bus-off is
    still seen); an interface without hardware filtering applies them in python-can, where error
    frames match no ID and are dropped.
    """
    filtered = config.receive_filter if config.receive_filter is not None else config.take_control
    if not filtered:
        return None
    return [
        {"can_id": can_id, "can_mask": rc.MAX_STANDARD_ID, "extended": False}
        for can_id in sorted(RECEIVED_IDS)
    ]


def _error_code(err: BaseException) -> int | None:
    """The errno of a python-can error (`error_code`) or of an OSError (`errno`)."""
    code: int | None = getattr(err, "error_code", None) or getattr(err, "errno", None)
    return code


def _prepare_read_socket(bus: can.BusABC, receive_buffer_bytes: int | None) -> can.BusABC:
    """Make the socket of a bus that reads one (python-can's SocketcanBus) non-blocking and give it
    `receive_buffer_bytes` of receive buffer (`RangerConfig.receive_buffer_bytes`); returns `bus`.

    SocketcanBus.recv is select() then a blocking recvmsg(). At link down the kernel leaves one ENETDOWN
    pending on the socket, which a send takes as well as a recvmsg: when the stream thread sends between
    the receive thread's select and its recvmsg, that recvmsg waits for a frame, none comes on a down
    link, and the one thread that marks the link down is stuck (5 of 200 bus-down runs on vcan0 in UML).
    Non-blocking, that recvmsg fails with EAGAIN and the loop goes on to the failure the send flagged;
    a send on a full queue then fails with EAGAIN, retried like ENOBUFS, where it could have blocked.
    """
    sock = getattr(bus, "socket", None)
    if isinstance(sock, socket.socket):
        sock.setblocking(False)
        if receive_buffer_bytes is not None:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, receive_buffer_bytes)
            log.debug("CAN receive buffer: %d B", sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF))
    return bus


def _approach(current: float, target: float, max_step: float) -> float:
    return current + max(-max_step, min(max_step, target - current))


def _describe_state(state: RangerState) -> str:
    """Why a base is not in CAN control, in words."""
    sys_state = state.system
    if sys_state is None:
        return "no 0x211 system state received (bus silent, wrong channel, or base off)"
    s = sys_state.value
    reasons = []
    if s.control_mode is rc.ControlMode.REMOTE:
        swb = state.radio.value.swb.name if state.radio is not None else "unknown"
        reasons.append(f"RC override: control mode 3 (remote control), SWB is {swb}, put it up")
    elif s.control_mode is not rc.ControlMode.CAN:
        reasons.append(f"control mode is {s.control_mode.name}")
    if s.vehicle_state is rc.VehicleState.ESTOP:
        reasons.append("emergency stop engaged")
    if s.error_code:
        reasons.append("errors: " + ", ".join(rc.describe_errors(s.error_code)))
    return "; ".join(reasons) or "base is in CAN control"


class RangerBase(MobileBase):
    """The Ranger Mini 2 on a python-can bus. `open()` takes control; `close()` stops and releases it.

    `bus_factory` replaces `can.Bus(interface, channel, can_filters=receive_filters(config))` (tests);
    it owns the receive filter of the bus it makes.
    """

    def __init__(
        self,
        config: RangerConfig,
        *,
        clock: Clock | None = None,
        safety: SafetyMonitor | None = None,
        bus_factory: Callable[[], can.BusABC] | None = None,
    ) -> None:
        super().__init__(limits=config.limits, safety=safety)
        self.config = config
        self.clock = clock or WallClock()
        self._bus_factory = bus_factory or (
            lambda: can.Bus(
                interface=config.interface, channel=config.channel, can_filters=receive_filters(config)
            )
        )
        self._bus: can.BusABC | None = None
        self._lock = threading.Lock()
        self._changed = threading.Condition(self._lock)
        self._send_lock = threading.Lock()
        self._stop_event = threading.Event()
        self._rx_thread: threading.Thread | None = None
        self._tx_thread: threading.Thread | None = None
        self._period = 1.0 / config.stream_rate
        self._max_bus_stamp_age_ns = round(config.max_bus_stamp_age * 1e9)
        self._accepted_ids = RECEIVED_IDS if receive_filters(config) is not None else None
        self._saved_switch_interval: float | None = None
        self._kernel_stream: KernelCyclicFrame | None = None  # guarded by the send lock
        self._reset_state()

    def _reset_state(self) -> None:
        # The newest value of each RangerState field; a snapshot is built on demand (cheap per frame).
        self._fields: dict[str, Any] = {"link": LinkState.DOWN, "link_error": None}
        self._actuators: list[Stamped[rc.ActuatorHighSpeed] | None] = [None] * rc.NUM_ACTUATORS
        self._drivers: list[Stamped[rc.ActuatorLowSpeed] | None] = [None] * rc.NUM_ACTUATORS
        self._stats: dict[str, int] = {f.name: 0 for f in dataclasses.fields(RangerStats)}
        self._target = ZERO_BODY_TWIST
        self._target_ns = 0
        self._commanded = _ZERO_WIRE
        self._requested_mode: rc.MotionMode | None = None
        self._last_vx_sign = 1.0
        self._hold_expired = True
        self._bus_failed: str | None = None
        self._consecutive_send_failures = 0
        self._pose = Pose2D(0.0, 0.0, 0.0)
        self._last_motion: tuple[int, BodyTwist] | None = None  # (frame stamp, measured twist)
        self._last_motion_time_ns: int | None = None  # the time base the integration uses
        self._odometer_origin: rc.Odometers | None = None
        self._odometer_window: OdometerWindow | None = None
        self._odometers_checked_ns: int | None = None  # stamp of the newest 0x311 that checked the pose
        # Unit direction of travel for a positive 0x221 linear speed, in the pose's frame, from the newest
        # 0x221 that moved: where odometers that rolled while every 0x221 was lost are applied.
        self._travel_direction: tuple[float, float] | None = None
        self._device_lock: FileLock | None = None
        self._last_motion_wire: rc.MotionState | None = None
        self._version_chunks: list[rc.VersionTextChunk] = []
        self._last_enable_ns = 0
        self._light_count = 0
        c = self.config
        self._wants_kernel_stream = c.command_stream == "kernel" or (
            c.command_stream == "auto" and c.interface == "socketcan"
        )

    # --- lifecycle ------------------------------------------------------------------------------

    def _open(self) -> None:
        self._reset_state()
        self._stop_event.clear()
        c = self.config
        if c.take_control and c.lock_dir is not None and c.interface != "virtual":
            self._device_lock = device_lock(c.lock_dir, "can", str(c.channel)).open()
        try:
            self._bus = _prepare_read_socket(self._bus_factory(), self.config.receive_buffer_bytes)
        except (can.CanError, OSError, ValueError) as err:
            self._release_device_lock()
            raise DeviceConnectionError(
                f"cannot open CAN {self.config.interface}:{self.config.channel}: {err}"
            ) from err
        if self.config.take_control:
            with self._send_lock:
                try:
                    self._attach_kernel_stream()
                except DeviceConnectionError:
                    self._bus.shutdown()
                    self._bus = None
                    self._release_device_lock()
                    raise
        self._update(link=LinkState.RECOVERING)
        wanted_interval = self.config.gil_switch_interval
        if wanted_interval is not None and sys.getswitchinterval() > wanted_interval:
            self._saved_switch_interval = sys.getswitchinterval()
            sys.setswitchinterval(wanted_interval)
        self._rx_thread = threading.Thread(target=self._rx_loop, name="owmm-ranger-rx", daemon=True)
        self._rx_thread.start()
        if not self.config.take_control:
            log.info("Ranger base: listening only on %s:%s", self.config.interface, self.config.channel)
            return
        try:
            self._enable()
        except BaseException:
            self._shutdown_threads()
            raise
        self._tx_thread = threading.Thread(target=self._tx_loop, name="owmm-ranger-tx", daemon=True)
        self._tx_thread.start()
        log.info("Ranger base in CAN control on %s:%s", self.config.interface, self.config.channel)

    def _enable(self) -> None:
        """Send 0x421 until 0x211 reports CAN control and 0x291 + 0x221 give odometry, or raise why not."""
        deadline = self.clock.now_ns() + round(self.config.enable_timeout * 1e9)
        while True:
            self._send(rc.encode_control_mode(rc.ControlMode.CAN))
            resend_at = self.clock.now_ns() + round(self.config.enable_resend_period * 1e9)
            with self._changed:
                while True:
                    state = self._snapshot()
                    if self._in_can_control(state) and self._last_motion is not None:
                        return
                    now = self.clock.now_ns()
                    if now >= deadline:
                        reason = _describe_state(state)
                        if self._in_can_control(state):
                            reason = "no 0x291 motion mode with 0x221 motion state feedback"
                        raise RangerEnableError(
                            f"Ranger not in CAN control after {self.config.enable_timeout} s: {reason}"
                        )
                    if now >= resend_at:
                        break
                    self._changed.wait(min(0.02, (min(deadline, resend_at) - now) * 1e-9))

    @staticmethod
    def _in_can_control(state: RangerState) -> bool:
        return state.system is not None and state.system.value.control_mode is rc.ControlMode.CAN

    def _close(self) -> None:
        with self._lock:
            self._target = ZERO_BODY_TWIST
            self._requested_mode = None
        self._shutdown_threads()
        log.info("Ranger base released")

    def _shutdown_threads(self) -> None:
        self._stop_event.set()
        for thread in (self._tx_thread, self._rx_thread):
            if thread is not None:
                thread.join(timeout=_THREAD_JOIN_TIMEOUT_S)
                if thread.is_alive():
                    log.error("%s did not stop within %s s", thread.name, _THREAD_JOIN_TIMEOUT_S)
        self._tx_thread = self._rx_thread = None
        with self._send_lock:
            self._detach_kernel_stream()
            if self._bus is not None:
                try:
                    self._bus.shutdown()
                except (can.CanError, OSError):
                    log.debug("bus shutdown raised", exc_info=True)
                self._bus = None
        self._update(link=LinkState.DOWN)
        if self._saved_switch_interval is not None:
            sys.setswitchinterval(self._saved_switch_interval)
            self._saved_switch_interval = None
        self._release_device_lock()  # last: the zero stream and the bus are gone

    def _release_device_lock(self) -> None:
        lock, self._device_lock = self._device_lock, None
        if lock is not None:
            lock.close()

    # --- public API beyond MobileBase ----------------------------------------------------------------

    def state(self) -> RangerState:
        """A snapshot of everything decoded so far, with the counters."""
        with self._lock:
            return self._snapshot()

    def _snapshot(self) -> RangerState:
        """Called under the lock."""
        return RangerState(
            **self._fields,
            actuators=tuple(self._actuators),
            drivers=tuple(self._drivers),
            stats=RangerStats(**self._stats),
        )

    def system_state(self, max_age_s: float | None = None) -> Stamped[rc.SystemState]:
        return self._fresh(self._awaited("system", max_age_s), max_age_s, "0x211 system state")

    def motion_mode(self, max_age_s: float | None = None) -> Stamped[rc.MotionModeState]:
        return self._fresh(self._awaited("motion_mode", max_age_s), max_age_s, "0x291 motion mode")

    def odometer(self, max_age_s: float | None = None) -> Odometer:
        """The 0x311 odometers since `open()` (int32 wrap handled)."""
        self._require_open()
        frame = self._fresh(self._awaited("odometers", max_age_s), max_age_s, "0x311 odometry")
        with self._lock:
            origin = self._odometer_origin
        assert origin is not None  # set with the first frame
        return Odometer(
            stamp_ns=frame.stamp_ns,
            left=int32_delta_m(frame.value.left_mm, origin.left_mm),
            right=int32_delta_m(frame.value.right_mm, origin.right_mm),
        )

    def wait_for(self, predicate: Callable[[RangerState], bool], timeout: float, what: str) -> RangerState:
        """Block until `predicate(state())` holds; raise `DeviceTimeoutError` naming `what` otherwise."""
        deadline = self.clock.now_ns() + round(timeout * 1e9)
        with self._changed:
            while True:
                snapshot = self._snapshot()
                if predicate(snapshot):
                    return snapshot
                now = self.clock.now_ns()
                if now >= deadline:
                    raise DeviceTimeoutError(f"timed out after {timeout} s waiting for {what}")
                self._changed.wait(min(0.05, (deadline - now) * 1e-9))

    def set_motion_mode(self, mode: rc.MotionMode, timeout: float | None = None) -> None:
        """Stop, send 0x141 and wait until 0x291 reports `mode` with the changing flag clear."""
        self._require_open()
        mode = rc.MotionMode(mode)
        self._check_can_move()
        with self._lock:
            self._target = ZERO_BODY_TWIST
            self._requested_mode = mode
        try:
            self.wait_for(
                lambda s: (
                    s.motion_mode is not None
                    and s.motion_mode.value.mode is mode
                    and not s.motion_mode.value.changing
                ),
                self.config.mode_timeout if timeout is None else timeout,
                f"0x291 to confirm {mode.name}",
            )
        finally:
            with self._lock:
                if self._requested_mode is mode:
                    self._requested_mode = None

    def clear_errors(self, code: int = 0, timeout: float = 2.0) -> None:
        """Send 0x441 until 0x211 reports no fault (the cause must be gone: protective faults latch)."""
        self._require_open()
        frame = rc.encode_clear_errors(code)
        deadline_ns = self.clock.now_ns() + round(timeout * 1e9)
        while True:
            self._send(frame)
            left_s = max(0.0, (deadline_ns - self.clock.now_ns()) * 1e-9)
            try:
                self.wait_for(_no_fault, min(0.2, left_s), "errors to clear")
            except DeviceTimeoutError:
                if self.clock.now_ns() >= deadline_ns:
                    state = self.state()
                    raise DeviceTimeoutError(
                        f"errors did not clear within {timeout} s: {_describe_state(state)}"
                    ) from None
            else:
                return

    def set_lights(self, command: rc.LightCommand) -> None:
        self._require_open()
        with self._lock:
            self._light_count = (self._light_count + 1) & 0xFF
            count = self._light_count
        self._send(rc.encode_light_command(command, count))

    def query_version(self, timeout: float = 1.0) -> str:
        """Ask both version variants (0x4A1 ASCII, then 0x411 -> 0x41A); the first answer wins."""
        self._require_open()
        with self._lock:
            self._version_chunks = []
        self._send(rc.encode_version_request_ascii())
        self._send(rc.encode_version_request())
        state = self.wait_for(
            lambda s: len(s.version_text) >= 80 or s.version is not None, timeout, "a version reply"
        )
        if len(state.version_text) >= 80:
            return state.version_text.strip()
        assert state.version is not None
        v = state.version.value
        return (
            f"controller hw {v.controller_hw[0]}.{v.controller_hw[1]} sw {v.controller_sw[0]}."
            f"{v.controller_sw[1]}, driver hw {v.driver_hw[0]}.{v.driver_hw[1]} sw {v.driver_sw[0]}."
            f"{v.driver_sw[1]}"
        )

    # --- MobileBase hooks ------------------------------------------------------------------------

    def set_twist(self, twist: BodyTwist) -> BodyTwist:
        """`MobileBase.set_twist`, refusing a non-finite twist with `RangerCommandError` (zero is sent).

        Checked before the limits: `BaseLimits.clamp_speed` turns a NaN yaw rate into the full limit.
        """
        self._require_open()
        if not all(math.isfinite(v) for v in twist):
            self._set_twist(ZERO_BODY_TWIST)
            raise RangerCommandError(f"motion refused: {twist} is not finite; commanding zero")
        return super().set_twist(twist)

    def _set_twist(self, twist: BodyTwist) -> BodyTwist:
        now = self.clock.now_ns()
        if not twist.is_zero():
            try:
                self._check_can_move()
            except DeviceError:
                with self._lock:
                    self._target = ZERO_BODY_TWIST
                    self._target_ns = now
                raise
        with self._lock:
            if not twist.is_zero() and self.safety is not None and self.safety.tripped:
                # Re-checked under the lock: a trip that landed after `set_twist`'s check has had its
                # stop hook store zero here, and this command must not replace it.
                self._target = ZERO_BODY_TWIST
                self._target_ns = now
                self.safety.require_clear()
            self._target = twist
            self._target_ns = now
            self._hold_expired = False
            if twist.vx != 0.0:
                self._last_vx_sign = 1.0 if twist.vx > 0.0 else -1.0
            wire = self._next_wire(twist, self._snapshot())
        return self._wire_to_twist(wire)

    def _wheel_odometry(self, max_age_s: float | None) -> WheelOdometry:
        """The newest dead-reckoned pose. With `max_age_s`, a 0x221 older than that is waited on for
        up to `stale_state_grace` of wall time (the receive thread may not have run yet after a stall
        of the whole process) before `StaleDataError`."""
        with self._changed:
            if self._last_motion is None:
                raise StaleDataError("no 0x221 motion state received yet")
            if max_age_s is not None:
                self._wait_until_fresh(
                    lambda: None if self._last_motion is None else self._last_motion[0], max_age_s
                )
            last = self._last_motion
            assert last is not None  # never cleared once set
            pose = self._pose
            corrections = self._stats["odometer_corrections"]
        stamp_ns, twist = last
        self._check_age(stamp_ns, max_age_s, "0x221 motion state")
        return WheelOdometry(stamp_ns, pose, twist, corrections)

    def odometry_settled(self, since_ns: int | None = None) -> bool:
        """False while `odometer_check = "correct"` holds 0x221 motion that no 0x311 has checked yet:
        the pose may still be rescaled when the window closes (the next 0x311 once the base stands);
        with `since_ns`, also until a 0x311 stamped at or after it has checked the pose (a stall can
        drop every 0x221 of a short motion, which then shows in the odometers only)."""
        if self.config.odometer_check != "correct":
            return True
        with self._lock:
            window, checked_ns = self._odometer_window, self._odometers_checked_ns
        if since_ns is not None and (checked_ns is None or checked_ns < since_ns):
            return False
        if window is None:
            return True
        return abs(window.path_m) < _UNCHECKED_M and abs(window.spin_rad) * SPIN_RIM_RADIUS < _UNCHECKED_M

    # --- refusal ---------------------------------------------------------------------------------

    def _check_can_move(self) -> None:
        if not self.config.take_control:
            raise RangerRefusedError(
                "motion refused: the driver was opened listen-only (take_control = false)"
            )
        state = self.state()
        if state.link is not LinkState.UP:
            raise RangerLinkDownError(
                f"motion refused: CAN bus {state.link.value} ({state.link_error or 'no feedback yet'})"
            )
        system = self._fresh_system(state.system).value
        if system.vehicle_state is rc.VehicleState.ESTOP:
            raise RangerEStopError("motion refused: the base reports an emergency stop")
        if system.vehicle_state is rc.VehicleState.FAULT:
            words = ", ".join(rc.describe_errors(system.error_code)) or "no error bits set"
            raise RangerFaultError(
                f"motion refused: base fault ({words}); clear it with clear_errors()", system.error_code
            )
        if system.control_mode is rc.ControlMode.REMOTE:
            raise RangerRcOverrideError(f"motion refused: {_describe_state(state)}")
        if system.control_mode is not rc.ControlMode.CAN:
            raise RangerRefusedError(
                f"motion refused: control mode {system.control_mode.name} (re-enabling CAN control)"
            )

    def _fresh_system(self, item: Stamped[rc.SystemState] | None) -> Stamped[rc.SystemState]:
        """The newest 0x211 within `state_max_age`, waiting up to `stale_state_grace` of wall time for
        the receive thread to decode a newer one when it is not; else `StaleDataError`."""
        cfg, name = self.config, "0x211 system state"
        try:
            return self._fresh(item, cfg.state_max_age, name)
        except StaleDataError:
            if item is None or cfg.stale_state_grace <= 0.0:
                raise
        with self._changed:
            # Stale is stale: the stream sends zero while it waits, as it would on a refusal.
            self._target = ZERO_BODY_TWIST
            self._target_ns = self.clock.now_ns()
            decoded_before = self._stats["frames_decoded"]
            fresh = self._wait_until_fresh(lambda: self._field_stamp_ns("system"), cfg.state_max_age)
            newest: Stamped[rc.SystemState] | None = self._fields.get("system")
            if fresh and newest is not None:
                self._stats["stale_state_waits"] += 1
                return newest
            now_ns = self.clock.now_ns()
            age_s = (now_ns - newest.stamp_ns) * 1e-9 if newest is not None else math.inf
            # What else came in tells a silent base (nothing newer of any ID) from a reader that is
            # behind (old frames still being read) or a bus that lost only this ID.
            stamps = [item.stamp_ns for item in self._fields.values() if isinstance(item, Stamped)]
            any_age_s = (now_ns - max(stamps)) * 1e-9 if stamps else math.inf
            raise StaleDataError(
                f"newest {name} is {age_s:.3f} s old (max {cfg.state_max_age} s; waited"
                f" {cfg.stale_state_grace} s for a newer one, in which"
                f" {self._stats['frames_decoded'] - decoded_before} frames were decoded; the newest"
                f" frame of any ID is {any_age_s:.3f} s old)"
            )

    def _awaited(self, field: str, max_age_s: float | None) -> Any:
        """The newest decoded `field`; with `max_age_s`, one older than that is waited on first
        (`_wait_until_fresh`). The caller's `_fresh` then refuses what is still stale."""
        with self._changed:
            if max_age_s is not None:
                self._wait_until_fresh(lambda: self._field_stamp_ns(field), max_age_s)
            return self._fields.get(field)

    def _field_stamp_ns(self, field: str) -> int | None:
        item = self._fields.get(field)
        return None if item is None else int(item.stamp_ns)

    def _wait_until_fresh(self, stamp_ns: Callable[[], int | None], max_age_s: float) -> bool:
        """Under `_changed`: wait up to `stale_state_grace` of wall time for `stamp_ns()` to be within
        `max_age_s` of now (the receive thread may not have run yet after a stall of the whole process);
        whether it is. Wall time, not the driver's clock: this waits on the receive thread's scheduling.
        A slice counts at most its own length, so a stall of the process inside the wait does not use
        the grace up before the receive thread has run after it."""
        waited_s = 0.0
        while True:
            stamp = stamp_ns()
            if stamp is not None and (self.clock.now_ns() - stamp) * 1e-9 <= max_age_s:
                return True
            left_s = self.config.stale_state_grace - waited_s
            if left_s <= 0.0:
                return False
            slice_s = min(_GRACE_SLICE_S, left_s)
            began = time.monotonic()
            self._changed.wait(slice_s)
            waited_s += min(time.monotonic() - began, slice_s)

    def _fresh(self, item: Stamped[T] | None, max_age_s: float | None, name: str) -> Stamped[T]:
        if item is None:
            raise StaleDataError(f"no {name} received yet")
        self._check_age(item.stamp_ns, max_age_s, name)
        return item

    def _check_age(self, stamp_ns: int, max_age_s: float | None, name: str) -> None:
        if max_age_s is None:
            return
        age = (self.clock.now_ns() - stamp_ns) * 1e-9
        if age > max_age_s:
            raise StaleDataError(f"newest {name} is {age:.3f} s old (max {max_age_s} s)")

    # --- command stream ----------------------------------------------------------------------------

    def _wanted(self, target: BodyTwist, state: RangerState) -> tuple[rc.MotionMode, WireMotion]:
        confirmed = state.motion_mode.value.mode if state.motion_mode else rc.MotionMode.DUAL_ACKERMANN
        if self._requested_mode is not None:
            return self._requested_mode, WireMotion(self._requested_mode, 0.0, 0.0, 0.0, 0.0)
        wire = twist_to_wire(
            target,
            current_mode=confirmed,
            last_nonzero_vx_sign=self._last_vx_sign,
            spin_field=self.config.spin_speed_field,
            parallel_reverse=self.config.parallel_reverse,
        )
        return wire.mode, wire

    def _wire_to_twist(self, wire: WireMotion) -> BodyTwist:
        c = self.config
        return wire_to_twist(wire, spin_field=c.spin_speed_field, parallel_reverse=c.parallel_reverse)

    def _next_wire(self, target: BodyTwist, state: RangerState) -> WireMotion:
        """One period of the ramp from the last sent command towards `target` (called under the lock)."""
        mode_state = state.motion_mode.value if state.motion_mode else None
        current = self._commanded
        wanted_mode, wanted = self._wanted(target, state)
        ready = mode_state is not None and mode_state.mode is wanted_mode and not mode_state.changing
        if not ready or current.mode is not wanted_mode:
            # Stop in the mode we are in, keeping the steering, before the wheels re-orient.
            wanted = current._replace(linear=0.0, angular=0.0, lateral=0.0)
        if wanted.linear == 0.0 and wanted.angular == 0.0 and wanted.lateral == 0.0:
            # Stopping is never ramped: zeros go out in the next frame and the firmware decelerates.
            return current._replace(mode=wanted.mode, linear=0.0, angular=0.0, lateral=0.0)
        limits = self.limits
        dl, da = limits.max_linear_accel * self._period, limits.max_angular_accel * self._period
        if wanted.mode is rc.MotionMode.DUAL_ACKERMANN:
            # The yaw rate lives in the steering angle here: ramp it as a yaw rate, then steer for it,
            # or a change of curvature at speed would step wz within one frame.
            linear = _approach(current.linear, wanted.linear, dl)
            yaw_rate = _approach(
                ackermann_yaw_rate(current.linear, current.steering),
                ackermann_yaw_rate(linear, wanted.steering),
                da,
            )
            return WireMotion(wanted.mode, linear, 0.0, 0.0, ackermann_steering(linear, yaw_rate))
        return WireMotion(
            wanted.mode,
            _approach(current.linear, wanted.linear, dl),
            _approach(current.angular, wanted.angular, da),
            _approach(current.lateral, wanted.lateral, da * SPIN_RIM_RADIUS),
            wanted.steering,
        )

    def _at_rest(self, state: RangerState) -> bool:
        """Whether the newest 0x221 says the base stands still (commanded zero is not enough)."""
        if state.motion is None:
            return False
        m, eps = state.motion.value, self.config.standstill_speed
        return abs(m.linear) < eps and abs(m.angular) < eps and abs(m.lateral) < eps

    def _tx_loop(self) -> None:
        if self.config.stream_priority is not None:
            try:  # pid 0: the calling thread
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.config.stream_priority))
            except (OSError, AttributeError) as err:
                log.warning("cannot give the command stream real-time priority: %s", err)
        period_ns = round(self._period * 1e9)
        next_at = time.monotonic_ns()
        while not self._stop_event.is_set():
            try:
                self._tx_once()
            except Exception:  # the stream must outlive a bug: count it, send zero, keep streaming
                self._count("thread_errors")
                log.exception("Ranger command stream: unexpected error; sending zero")
                with self._lock:
                    self._target = ZERO_BODY_TWIST
                    self._commanded = self._commanded._replace(linear=0.0, angular=0.0, lateral=0.0)
                self._send(rc.encode_motion_command(0.0, 0.0, 0.0, 0.0))
            next_at += period_ns
            delay = next_at - time.monotonic_ns()
            if delay < -period_ns:  # fell behind (stalled machine): restart the schedule, do not burst
                next_at = time.monotonic_ns()
                continue
            if delay > 0:
                self._stop_event.wait(delay * 1e-9)
        # Leaving control: a last zero command so the base does not wait for its own timeout. The
        # kernel's stream gets it first, so no later frame of its carries the old command, then the
        # bus at once (the stream is deleted when the bus closes).
        zero = rc.encode_motion_command(0.0, 0.0, 0.0, 0.0)
        self._send(zero)
        if self._kernel_stream is not None:
            self._send(zero, immediate=True)

    def _tx_once(self) -> None:
        now = self.clock.now_ns()
        frames: list[rc.CanFrame] = []
        with self._lock:
            state = self._snapshot()
            if state.link is LinkState.DOWN:
                self._commanded = self._commanded._replace(linear=0.0, angular=0.0, lateral=0.0)
                return
            target = self._target
            if now - self._target_ns > round(self.config.hold_time * 1e9) and not target.is_zero():
                target = self._target = ZERO_BODY_TWIST
                if not self._hold_expired:
                    self._hold_expired = True
                    self._stats["hold_expiries"] += 1
                    log.info("no base command for %.0f ms: streaming zeros", self.config.hold_time * 1e3)
            system = state.system.value if state.system else None
            if (
                state.link is not LinkState.UP
                or system is None
                or system.vehicle_state is not rc.VehicleState.NORMAL
                or system.control_mode is not rc.ControlMode.CAN
            ):
                # The base cannot or will not move: drop the command, so none resumes afterwards.
                target = self._target = ZERO_BODY_TWIST
            resend_due = now - self._last_enable_ns > round(self.config.enable_resend_period * 1e9)
            if system is not None and system.control_mode is rc.ControlMode.STANDBY and resend_due:
                self._last_enable_ns = now  # back to command position after RC: re-take control
                frames.append(rc.encode_control_mode(rc.ControlMode.CAN))
            wanted_mode, _ = self._wanted(target, state)
            mode_state = state.motion_mode.value if state.motion_mode else None
            c = self._commanded
            stopped = c.linear == 0.0 and c.angular == 0.0 and c.lateral == 0.0
            wire = self._next_wire(target, state)
            if (
                mode_state is not None
                and mode_state.mode is not wanted_mode
                and stopped
                and self._at_rest(state)
            ):
                frames.append(rc.encode_motion_mode(wanted_mode))
                wire = WireMotion(wanted_mode, 0.0, 0.0, 0.0, 0.0)
            elif stopped and mode_state is not None and self._commanded.mode is not mode_state.mode:
                wire = WireMotion(mode_state.mode, 0.0, 0.0, 0.0, 0.0)
            self._commanded = wire
            self._fields["sent_twist"] = self._wire_to_twist(wire)
        try:
            frames.append(rc.encode_motion_command(wire.linear, wire.angular, wire.lateral, wire.steering))
        except rc.RangerCodecError:
            log.exception("command does not fit the wire; sending zeros")
            frames.append(rc.encode_motion_command(0.0, 0.0, 0.0, 0.0))
        for frame in frames:
            self._send(frame)

    # --- bus I/O -----------------------------------------------------------------------------------

    def _attach_kernel_stream(self) -> None:
        """Open the broadcast manager's 0x111 stream beside a newly opened bus (under the send lock).

        Raises DeviceConnectionError where `command_stream = "kernel"` and the BCM cannot be opened;
        under "auto" the thread streams instead, with a warning.
        """
        if not self._wants_kernel_stream:
            return
        c = self.config
        stream = KernelCyclicFrame(
            c.channel, rc.ID_MOTION_COMMAND, period_s=self._period, deadman_s=c.kernel_stream_deadman
        )
        try:
            stream.open()
        except OSError as err:
            if c.command_stream == "kernel":
                raise DeviceConnectionError(
                    f"cannot open SocketCAN's broadcast manager on {c.channel} ({err}); "
                    'load the can-bcm module or set command_stream = "thread"'
                ) from err
            log.warning("no CAN broadcast manager on %s (%s): the stream thread sends 0x111", c.channel, err)
            self._wants_kernel_stream = False
            return
        self._kernel_stream = stream
        self._update(command_stream="kernel")

    def _detach_kernel_stream(self) -> None:
        """Delete the kernel's 0x111 stream (under the send lock); the kernel stops sending at once."""
        stream, self._kernel_stream = self._kernel_stream, None
        if stream is not None:
            stream.close()
            self._update(command_stream="thread")

    def _refresh_kernel_stream(self, stream: KernelCyclicFrame, frame: rc.CanFrame) -> bool:
        """Hand the kernel the next 0x111 data (under the send lock); a failure is handled like a send's."""
        restarts = stream.restarts
        try:
            stream.refresh(frame.data)
        except OSError as err:
            if err.errno in _FATAL_SEND_ERRNOS:
                self._flag_bus_failure(f"command stream failed: {err}")
            else:
                self._count("send_failures")
                log.warning("kernel command stream refused a refresh: %s", err)
            return False
        if stream.restarts != restarts:
            self._count("kernel_stream_restarts")
        self._count("frames_sent")
        self.tap.kernel_stream_frame(self.clock.now_ns(), frame.can_id, frame.data)
        log.log(TRACE, "kernel stream %03X#%s", frame.can_id, frame.data.hex())
        return True

    def _send(self, frame: rc.CanFrame, *, immediate: bool = False) -> bool:
        """Send with bounded retries on ENOBUFS / a full queue; flag the bus as failed on a fatal error.

        0x111 goes to the kernel's stream where there is one, unless `immediate` (then on the bus now).
        """
        msg = can.Message(arbitration_id=frame.can_id, data=frame.data, is_extended_id=False)
        with self._send_lock:
            stream = self._kernel_stream
            if stream is not None and frame.can_id == rc.ID_MOTION_COMMAND and not immediate:
                return self._refresh_kernel_stream(stream, frame)
            bus = self._bus
            if bus is None:
                return False
            for attempt in range(self.config.send_retries + 1):
                try:
                    bus.send(msg, timeout=self.config.send_timeout)
                except (can.CanError, OSError) as err:
                    if _error_code(err) in _FATAL_SEND_ERRNOS or (
                        isinstance(err, can.CanOperationError) and "closed" in str(err)
                    ):
                        self._flag_bus_failure(f"send failed: {err}")
                        return False
                    if attempt < self.config.send_retries:
                        self._count("send_retries")
                        time.sleep(self.config.send_retry_delay)
                        continue
                    self._count("send_failures")
                    self._consecutive_send_failures += 1
                    if self._consecutive_send_failures >= _CONSECUTIVE_SEND_FAILURES_FOR_DOWN:
                        self._flag_bus_failure(
                            f"{self._consecutive_send_failures} sends failed in a row: {err}"
                        )
                    return False
                else:
                    self._consecutive_send_failures = 0
                    self._count("frames_sent")
                    self.tap.can_frame(self.clock.now_ns(), frame.can_id, frame.data, direction="tx")
                    log.log(TRACE, "sent %03X#%s", frame.can_id, frame.data.hex())
                    return True
        return False

    def _flag_bus_failure(self, reason: str) -> None:
        with self._lock:
            if self._bus_failed is None:
                self._bus_failed = reason

    def _count(self, name: str, n: int = 1) -> None:
        with self._lock:
            self._stats[name] += n

    def _rx_loop(self) -> None:
        backoff = self.config.reconnect_backoff
        reopen_at = 0.0
        while not self._stop_event.is_set():
            with self._lock:
                failed, self._bus_failed = self._bus_failed, None
            if failed is not None:
                self._on_bus_failure(failed)
                reopen_at = time.monotonic() + backoff
                backoff = min(backoff * 2.0, self.config.reconnect_backoff_max)
                continue
            bus = self._bus
            if bus is None:
                wait = reopen_at - time.monotonic()
                if wait > 0.0:
                    self._stop_event.wait(min(wait, 0.1))
                    continue
                try:
                    new_bus = _prepare_read_socket(self._bus_factory(), self.config.receive_buffer_bytes)
                except (can.CanError, OSError, ValueError) as err:
                    log.debug("CAN bus still unavailable: %s", err)
                    reopen_at = time.monotonic() + backoff
                    backoff = min(backoff * 2.0, self.config.reconnect_backoff_max)
                    continue
                with self._send_lock:
                    self._bus = new_bus
                    try:
                        if self.config.take_control:
                            self._attach_kernel_stream()
                    except DeviceConnectionError as err:
                        self._bus = None
                        new_bus.shutdown()
                        log.debug("CAN bus reopened but its command stream is not: %s", err)
                        reopen_at = time.monotonic() + backoff
                        backoff = min(backoff * 2.0, self.config.reconnect_backoff_max)
                        continue
                self._update(link=LinkState.RECOVERING)
                self._count("reconnects")
                log.info("CAN bus reopened; waiting for feedback")
                continue
            try:
                msg = bus.recv(timeout=0.05)
            except (can.CanError, OSError) as err:
                if _error_code(err) in _NOTHING_TO_READ_ERRNOS:
                    continue  # select woke for the pending link error and a send took it (and flagged it)
                self._on_bus_failure(f"receive failed: {err}")
                reopen_at = time.monotonic() + backoff
                backoff = min(backoff * 2.0, self.config.reconnect_backoff_max)
                continue
            if msg is None:
                continue
            read_ns = self.clock.now_ns()  # the Clock first: a preemption before the wall read ages it
            read_wall_ns = time.time_ns()
            try:
                if self._ingest(msg, read_ns, read_wall_ns):
                    backoff = self.config.reconnect_backoff
            except Exception:  # one frame that breaks the decoder's caller must not end reception
                self._count("thread_errors")
                log.exception("Ranger receive: unexpected error on frame 0x%03X; dropped", msg.arbitration_id)
            # After the frame is decoded, so the tap delays neither its reads nor its state; stamped by
            # the same reads and mapping as the decoder's (the kernel's receive time on the Clock).
            when = frame_time(
                msg.timestamp,
                read_clock_ns=read_ns,
                read_wall_ns=read_wall_ns,
                max_age_ns=self._max_bus_stamp_age_ns,
            )
            self.tap.can_frame(
                when.stamp_ns,
                msg.arbitration_id,
                bytes(msg.data),  # python-can's is a bytearray
                direction="rx",
                is_extended=msg.is_extended_id,
            )

    def _on_bus_failure(self, reason: str) -> None:
        log.warning("CAN bus failed (%s): command stream stopped, reconnecting", reason)
        with self._send_lock:
            self._detach_kernel_stream()
            bus, self._bus = self._bus, None
            if bus is not None:
                try:
                    bus.shutdown()
                except (can.CanError, OSError):
                    log.debug("shutdown of a failed bus raised", exc_info=True)
        with self._lock:
            self._stats["bus_failures"] += 1
            self._target = ZERO_BODY_TWIST
            self._fields.update(link=LinkState.DOWN, link_error=reason)
            self._changed.notify_all()

    def _update(self, **changes: object) -> None:
        with self._lock:
            self._fields.update(changes)
            self._changed.notify_all()

    def _ingest(self, msg: can.Message, read_ns: int, read_wall_ns: int | None = None) -> bool:
        """Decode one frame read at `read_ns` (Clock) / `read_wall_ns` (`time.time_ns`, default now).

        True when it was a Ranger feedback frame.
        """
        if read_wall_ns is None:
            read_wall_ns = time.time_ns()
        with self._lock:
            self._stats["frames_received"] += 1
            if msg.is_error_frame:
                self._stats["error_frames"] += 1
                if msg.arbitration_id & _CAN_ERR_BUSOFF and self._bus_failed is None:
                    self._bus_failed = "the controller reports bus-off"
                return False
            if self._accepted_ids is not None and (
                msg.is_extended_id or msg.arbitration_id not in self._accepted_ids
            ):
                self._stats["outside_filter"] += 1
                return False
            try:
                decoded = rc.decode_frame(
                    msg.arbitration_id,
                    msg.data,
                    is_extended_id=msg.is_extended_id,
                    is_remote_frame=msg.is_remote_frame,
                )
            except rc.RangerCodecError as err:
                self._stats["codec_errors"] += 1
                log.log(TRACE, "dropped frame: %s", err)
                return False
            if isinstance(decoded, rc.UnknownFrame | rc.VersionQuery):
                self._stats["unknown_ids"] += 1
                return False
            self._stats["frames_decoded"] += 1
            when = frame_time(
                msg.timestamp,
                read_clock_ns=read_ns,
                read_wall_ns=read_wall_ns,
                max_age_ns=self._max_bus_stamp_age_ns,
            )
            if when.verdict is StampVerdict.FUTURE or when.verdict is StampVerdict.TOO_OLD:
                self._count_implausible_stamp(msg, when.verdict, when.bus_ns, read_wall_ns)
            stamp_ns = when.stamp_ns if self.config.stamp_time == "bus" else read_ns
            # Odometry dt from the interface's own stamps where it gives them: their differences hold
            # whatever their time base; otherwise from the read times.
            integration_ns = read_ns
            if when.bus_ns is not None and self.config.integration_time == "bus":
                integration_ns = when.bus_ns
            self._apply(decoded, stamp_ns, integration_ns)
            self._changed.notify_all()
            return True

    def _count_implausible_stamp(
        self, msg: can.Message, verdict: StampVerdict, bus_ns: int | None, read_wall_ns: int
    ) -> None:
        """Count a bus stamp in the future or too old (called under the lock); log the first of each."""
        name = "future_stamps" if verdict is StampVerdict.FUTURE else "old_stamps"
        self._stats[name] += 1
        if self._stats[name] == 1 and bus_ns is not None:
            log.warning(
                "0x%03X bus stamp is %.3f s %s its read time (%s); if the interface's stamps are not "
                'on the wall clock, set stamp_time = "receive"',
                msg.arbitration_id,
                abs(read_wall_ns - bus_ns) * 1e-9,
                "after" if verdict is StampVerdict.FUTURE else "before",
                "stamped with the read time" if verdict is StampVerdict.FUTURE else "it looks stale",
            )

    def _apply(self, decoded: rc.Feedback, stamp_ns: int, integration_ns: int) -> None:
        """Store one decoded frame (called under the lock); `integration_ns` times the odometry."""
        f = self._fields
        if f["link"] is not LinkState.UP:
            if f["link_error"] is not None:
                log.info("CAN bus recovered after: %s", f["link_error"])
            f["link"] = LinkState.UP
            f["link_error"] = None
        stamped = Stamped(stamp_ns, decoded)
        match decoded:
            case rc.SystemState():
                f["system"] = stamped
            case rc.MotionState():
                f["motion"] = stamped
                self._integrate(decoded, stamp_ns, integration_ns, f.get("motion_mode"))
            case rc.MotionModeState():
                f["motion_mode"] = stamped
            case rc.LightState():
                f["lights"] = stamped
            case rc.RcState():
                f["radio"] = stamped
            case rc.SteeringAngles():
                f["steering"] = stamped
            case rc.WheelSpeeds():
                f["wheels"] = stamped
            case rc.Odometers():
                f["odometers"] = stamped
                if self._odometer_origin is None:
                    self._odometer_origin = decoded
                self._check_odometers(decoded, stamp_ns)
            case rc.BmsBasic():
                f["bms"] = stamped
            case rc.BmsExtended():
                f["bms_status"] = stamped
            case rc.ActuatorHighSpeed():
                self._actuators[decoded.actuator - 1] = Stamped(stamp_ns, decoded)
            case rc.ActuatorLowSpeed():
                self._drivers[decoded.actuator - 1] = Stamped(stamp_ns, decoded)
            case rc.VersionInfo():
                f["version"] = stamped
            case rc.VersionTextChunk():
                self._version_chunks.append(decoded)
                f["version_text"] = "".join(c.text for c in self._version_chunks)

    def _integrate(
        self,
        motion: rc.MotionState,
        stamp_ns: int,
        time_ns: int,
        mode: Stamped[rc.MotionModeState] | None,
    ) -> None:
        """Dead-reckon from 0x221 read in the 0x291 mode (§3): trapezoid of the twists over dt.

        dt comes from `time_ns`: the bus timestamps where the interface gives them (SocketCAN: the
        kernel's receive time), so a backlog in the socket while this process is busy does not stretch
        or squeeze time; otherwise the read times.
        """
        if mode is None:
            return
        twist = feedback_to_twist(motion, mode.value.mode, parallel_reverse=self.config.parallel_reverse)
        last_wire = self._last_motion_wire
        if self._last_motion is not None and self._last_motion_time_ns is not None:
            last_twist = self._last_motion[1]
            dt = (time_ns - self._last_motion_time_ns) * 1e-9
            if dt > self.config.max_integration_gap:
                self._stats["integration_gaps"] += 1
                dt = self.config.max_integration_gap
            if dt > 0.0:
                mean = BodyTwist(*((a + b) * 0.5 for a, b in zip(last_twist, twist, strict=True)))
                self._pose = integrate_twist(self._pose, mean, dt)
                if self._odometer_window is not None and last_wire is not None:
                    spinning = mode.value.mode is rc.MotionMode.SPIN
                    self._odometer_window = self._odometer_window.advanced(
                        path_m=0.0 if spinning else 0.5 * (last_wire.linear + motion.linear) * dt,
                        spin_rad=0.5 * (last_twist.wz + twist.wz) * dt if spinning else 0.0,
                    )
        if abs(motion.linear) > 1e-3 and mode.value.mode is not rc.MotionMode.SPIN:
            c, s = math.cos(self._pose.yaw), math.sin(self._pose.yaw)
            bx, by = twist.vx / motion.linear, twist.vy / motion.linear  # body direction of +linear
            self._travel_direction = (c * bx - s * by, s * bx + c * by)  # R(yaw) b
        self._last_motion = (stamp_ns, twist)
        self._last_motion_wire = motion
        self._last_motion_time_ns = time_ns

    def _check_odometers(self, odometers: rc.Odometers, stamp_ns: int) -> None:
        """Close the 0x311 window once the wheels rolled `odometer_window` or the base stopped (under
        the lock): count a disagreement, and in "correct" keep the rescaled pose."""
        c = self.config
        if c.odometer_check == "off":
            return
        window = self._odometer_window
        if window is None or self._last_motion is None:
            self._odometer_window = OdometerWindow(self._pose, odometers.left_mm, odometers.right_mm)
            self._odometers_checked_ns = stamp_ns
            return
        rolled = max(
            abs(int32_delta_m(odometers.left_mm, window.left_mm)),
            abs(int32_delta_m(odometers.right_mm, window.right_mm)),
            abs(window.path_m),
            abs(window.spin_rad) * SPIN_RIM_RADIUS,
        )
        standing = self._last_motion[1].is_zero()
        if standing and rolled == 0.0:
            self._odometers_checked_ns = stamp_ns  # nothing moved since the anchor: the pose stands
        if rolled < c.odometer_window and not (standing and rolled > 0.0):
            return
        verdict = close_window(
            window,
            self._pose,
            left_mm=odometers.left_mm,
            right_mm=odometers.right_mm,
            rim_radius_m=SPIN_RIM_RADIUS,
            tolerance_m=c.odometer_tolerance,
            tolerance_ratio=c.odometer_tolerance_ratio,
            correct=c.odometer_check == "correct",
            direction=self._travel_direction,
        )
        self._odometers_checked_ns = stamp_ns
        self._stats["odometer_windows"] += 1
        if verdict.disagrees:
            self._stats["odometer_disagreements"] += 1
            log.log(
                logging.WARNING if self._stats["odometer_disagreements"] == 1 else logging.DEBUG,
                "0x221 integrated %.3f m and %.3f rad of spin where the 0x311 odometers rolled %.3f m and "
                "%.3f rad (%s)",
                verdict.integrated_path_m,
                verdict.integrated_spin_rad,
                verdict.odometer_path_m,
                verdict.odometer_spin_rad,
                "rescaled to the odometers" if c.odometer_check == "correct" else "flagged only",
            )
        if verdict.pose != self._pose:
            self._stats["odometer_corrections"] += 1
        self._pose = verdict.pose
        self._odometer_window = OdometerWindow(self._pose, odometers.left_mm, odometers.right_mm)


def _no_fault(state: RangerState) -> bool:
    if state.system is None:
        return False
    s = state.system.value
    return s.vehicle_state is not rc.VehicleState.FAULT and not (
        s.error_code & ~rc.ErrorFlags.BATTERY_WARNING
    )


__all__ = [
    "RECEIVED_IDS",
    "LinkState",
    "Odometer",
    "RangerBase",
    "RangerCommandError",
    "RangerConfig",
    "RangerEStopError",
    "RangerEnableError",
    "RangerFaultError",
    "RangerLinkDownError",
    "RangerRcOverrideError",
    "RangerRefusedError",
    "RangerState",
    "RangerStats",
    "Stamped",
    "receive_filters",
]
