"""Taps: what the devices and the loop hand to an observer (the flight recorder) as they run.

A `Tap` has a no-op method per stream; an observer overrides the ones it wants. The devices call the
robot's one `TapHub`, which fans out to the attached taps and contains their failures: an observer
that raises is logged and counted, never allowed into a driver's send path or the trial. The camera and
the visual odometry have no shared base-class read path, so `Robot.attach_tap` wraps them in the small
proxies here, as `RecordingPoseSource` does (what the agent read is what gets recorded).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Literal

from agent.camera.interface import Camera, RGBDFrame
from agent.odometry.interface import PoseSource, VisualOdometrySample

if TYPE_CHECKING:
    from pathlib import Path

    from agent.base.interface import WheelOdometry
    from agent.clock import Clock
    from agent.odometry.ekf import PoseEstimate
    from agent.safety import JointCurrents
    from agent.trials.record import TrialRecord
    from agent.types import BodyTwist, Twist3D

log = logging.getLogger(__name__)

CanDirection = Literal["rx", "tx"]
ArmCommandKind = Literal["ee_twist", "gripper", "stop"]


class Tap:
    """An observer of the agent's streams. Every method is called from the thread that produced the
    value (a driver's receive thread included), so an override must return quickly and never block."""

    def now_ns(self) -> int:
        """The stamp for a command a device sends (the robot's clock on the hub; devices have none)."""
        return time.monotonic_ns()

    def safety_limits(self, thresholds_a: tuple[float, ...]) -> None:
        """The safety monitor's per-joint current limits in A; once, when the tap is attached."""

    def camera_frame(self, frame: RGBDFrame) -> None:
        """A frame the agent read from the D435 (colour, aligned depth, intrinsics)."""

    def visual_odometry(self, sample: VisualOdometrySample) -> None:
        """A T265 sample the agent read."""

    def wheel_odometry(self, odom: WheelOdometry) -> None:
        """A wheel-odometry sample the agent read from the base."""

    def fused_estimate(self, estimate: PoseEstimate) -> None:
        """The fusion filter's estimate after a poll."""

    def joint_currents(self, sample: JointCurrents) -> None:
        """A joint-current report of the arm (every one the safety monitor sees)."""

    def base_command(self, stamp_ns: int, twist: BodyTwist) -> None:
        """The body twist the base backend sends, after limits."""

    def arm_command(
        self,
        stamp_ns: int,
        kind: ArmCommandKind,
        *,
        twist: Twist3D | None = None,
        frame: str = "",
        duration_s: float = 0.0,
        opening: float = float("nan"),
    ) -> None:
        """A command the arm backend is given, after limits."""

    def can_frame(
        self, stamp_ns: int, can_id: int, data: bytes, *, direction: CanDirection, is_extended: bool = False
    ) -> None:
        """A raw CAN frame on the base's bus: received ("rx", stamped with the kernel's receive stamp on
        the robot's clock, `agent.base.frame_time`) or sent on the bus ("tx", stamped when the send
        returned)."""

    def kernel_stream_frame(self, stamp_ns: int, can_id: int, data: bytes) -> None:
        """The frame handed to the kernel's cyclic stream (CAN_BCM) at a refresh, every period: the
        kernel sends it on the bus each period until the next refresh."""

    def event(self, stamp_ns: int, kind: str, payload: Mapping[str, object]) -> None:
        """Something the agent decided or noticed (a grasp target, a refusal, a trip)."""

    def trial_started(self, *, run_dir: Path, run_id: str, trial_index: int, stamp_ns: int) -> None:
        """A trial begins; a recorder opens its bag here."""

    def trial_ended(self, record: TrialRecord) -> tuple[str, ...]:
        """The trial is complete (not yet committed); returns what it recorded (bag paths)."""
        return ()

    def trial_aborted(self, stamp_ns: int, reason: str) -> None:
        """The trial ended by an exception; whatever was recorded is closed and kept."""


NO_TAP = Tap()  # what a device not on a robot taps into: nothing


class TapHub(Tap):
    """The robot's one tap: fans out to the attached taps; a tap that raises is logged and counted."""

    def __init__(self, clock: Clock) -> None:
        self.clock = clock
        self._taps: tuple[Tap, ...] = ()
        self._lock = threading.Lock()
        self.errors = 0

    @property
    def taps(self) -> tuple[Tap, ...]:
        return self._taps

    def add(self, tap: Tap) -> None:
        with self._lock:
            self._taps = (*self._taps, tap)

    def remove(self, tap: Tap) -> None:
        with self._lock:
            self._taps = tuple(t for t in self._taps if t is not tap)

    def now_ns(self) -> int:
        return self.clock.now_ns()

    def _failed(self, tap: Tap, what: str) -> None:
        with self._lock:
            self.errors += 1
        log.exception("tap %s failed on %s (the trial goes on)", type(tap).__name__, what)

    def _each(self, what: str, call: Callable[[Tap], object]) -> None:
        """`call(tap)` for every attached tap; one that raises is logged and counted, the rest still run."""
        for tap in self._taps:
            try:
                call(tap)
            except Exception:
                self._failed(tap, what)

    def camera_frame(self, frame: RGBDFrame) -> None:
        self._each("camera_frame", lambda tap: tap.camera_frame(frame))

    def visual_odometry(self, sample: VisualOdometrySample) -> None:
        self._each("visual_odometry", lambda tap: tap.visual_odometry(sample))

    def wheel_odometry(self, odom: WheelOdometry) -> None:
        self._each("wheel_odometry", lambda tap: tap.wheel_odometry(odom))

    def fused_estimate(self, estimate: PoseEstimate) -> None:
        self._each("fused_estimate", lambda tap: tap.fused_estimate(estimate))

    def joint_currents(self, sample: JointCurrents) -> None:
        self._each("joint_currents", lambda tap: tap.joint_currents(sample))

    def base_command(self, stamp_ns: int, twist: BodyTwist) -> None:
        self._each("base_command", lambda tap: tap.base_command(stamp_ns, twist))

    def arm_command(
        self,
        stamp_ns: int,
        kind: ArmCommandKind,
        *,
        twist: Twist3D | None = None,
        frame: str = "",
        duration_s: float = 0.0,
        opening: float = float("nan"),
    ) -> None:
        self._each(
            "arm_command",
            lambda tap: tap.arm_command(
                stamp_ns, kind, twist=twist, frame=frame, duration_s=duration_s, opening=opening
            ),
        )

    def can_frame(
        self, stamp_ns: int, can_id: int, data: bytes, *, direction: CanDirection, is_extended: bool = False
    ) -> None:
        self._each(
            "can_frame",
            lambda tap: tap.can_frame(stamp_ns, can_id, data, direction=direction, is_extended=is_extended),
        )

    def kernel_stream_frame(self, stamp_ns: int, can_id: int, data: bytes) -> None:
        self._each("kernel_stream_frame", lambda tap: tap.kernel_stream_frame(stamp_ns, can_id, data))

    def event(self, stamp_ns: int, kind: str, payload: Mapping[str, object]) -> None:
        self._each("event", lambda tap: tap.event(stamp_ns, kind, payload))

    def trial_started(self, *, run_dir: Path, run_id: str, trial_index: int, stamp_ns: int) -> None:
        self._each(
            "trial_started",
            lambda tap: tap.trial_started(
                run_dir=run_dir, run_id=run_id, trial_index=trial_index, stamp_ns=stamp_ns
            ),
        )

    def trial_ended(self, record: TrialRecord) -> tuple[str, ...]:
        recorded: list[str] = []
        self._each("trial_ended", lambda tap: recorded.extend(tap.trial_ended(record)))
        return tuple(recorded)

    def trial_aborted(self, stamp_ns: int, reason: str) -> None:
        self._each("trial_aborted", lambda tap: tap.trial_aborted(stamp_ns, reason))


class TappedCamera(Camera):
    """A camera whose every frame handed out also goes to the tap; opens and closes the inner one."""

    def __init__(self, inner: Camera, tap: Tap) -> None:
        self.inner = inner
        self.tap = tap

    def _open(self) -> None:
        self.inner.open()

    def _close(self) -> None:
        self.inner.close()

    def read(self, timeout_s: float = 1.0) -> RGBDFrame:
        return self._seen(self.inner.read(timeout_s))

    def async_read(self, timeout_s: float = 1.0) -> RGBDFrame:
        return self._seen(self.inner.async_read(timeout_s))

    def read_latest(self, max_age_s: float) -> RGBDFrame:
        return self._seen(self.inner.read_latest(max_age_s))

    def _seen(self, frame: RGBDFrame) -> RGBDFrame:
        self.tap.camera_frame(frame)
        return frame


class TappedPoseSource(PoseSource):
    """A pose source whose every sample handed out also goes to the tap."""

    def __init__(self, inner: PoseSource, tap: Tap) -> None:
        self.inner = inner
        self.tap = tap

    def _open(self) -> None:
        self.inner.open()

    def _close(self) -> None:
        self.inner.close()

    def latest(self, max_age_s: float | None = None) -> VisualOdometrySample:
        sample = self.inner.latest(max_age_s)
        self.tap.visual_odometry(sample)
        return sample
