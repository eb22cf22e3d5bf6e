"""`FusedOdometry`: reads the base's wheel odometry and a `PoseSource`, and feeds the fusion filter."""

from __future__ import annotations

import logging

import numpy as np

from agent.base.interface import MobileBase, WheelOdometry
from agent.base.ranger_kinematics import integrate_twist
from agent.clock import Clock
from agent.errors import ClosedError, DeviceTimeoutError, StaleDataError
from agent.odometry.fusion import OdometryFilter, PoseEstimate
from agent.odometry.interface import PoseSource
from agent.odometry.modes import MotionMode
from agent.taps import NO_TAP, Tap
from agent.types import Pose2D

log = logging.getLogger(__name__)


class FusedOdometry:
    """One `poll()` per control tick: new wheel and VO samples into the filter, then predict to now.

    `base=None` runs on VO alone and `vo=None` on wheels alone (the benchmark compares the three).
    The caller that commands the base passes the motion mode it is driving in (`mode_for_twist`).
    When nobody polled for longer than `max_wheel_gap_s` (a primitive drove the base meanwhile), the
    gap is bridged with the base driver's integrated odometry pose, not the last twist.
    The filter is reset to `start_pose` at the clock's now: the odom frame is where the base stands
    when this object is made (unless `start_pose` says otherwise).
    """

    def __init__(
        self,
        odometry_filter: OdometryFilter,
        clock: Clock,
        *,
        base: MobileBase | None,
        vo: PoseSource | None,
        max_wheel_gap_s: float = 0.1,
        start_pose: Pose2D = Pose2D(0.0, 0.0, 0.0),  # noqa: B008 (an immutable NamedTuple)
        tap: Tap = NO_TAP,
    ) -> None:
        if base is None and vo is None:
            raise ValueError("FusedOdometry needs wheel odometry, a pose source, or both")
        self.filter = odometry_filter
        self.clock = clock
        odometry_filter.reset(start_pose, clock.now_ns())  # the odom frame starts here and now
        self.base = base
        self.vo = vo
        self.max_wheel_gap_s = max_wheel_gap_s
        self.tap = tap  # sees every estimate (the recorder's fused odometry)
        self._last_wheel: WheelOdometry | None = None
        self._at_last_wheel = self._filter_state()
        if base is not None:
            # The base's odometry now is where the odom frame starts: a first poll long after this is
            # then bridged with the base's own increment, not predicted blind (the pose covariance of an
            # unobserved constant-twist model grows with the cube of the time, and wheels alone never
            # shrink the yaw part again).
            try:
                self._last_wheel = base.wheel_odometry()
            except (DeviceTimeoutError, StaleDataError, ClosedError):
                log.debug("no wheel odometry yet: the first poll starts the odometry")

    def poll(self, mode: MotionMode = MotionMode.UNKNOWN) -> PoseEstimate:
        """Fuse what arrived since the last poll and return the estimate at the clock's now."""
        now_ns = self.clock.now_ns()
        if self.base is not None:
            try:
                odom = self.base.wheel_odometry()
            except (DeviceTimeoutError, StaleDataError):
                log.debug("no wheel odometry yet")
            else:
                last = self._last_wheel
                if last is None or odom.stamp_ns > last.stamp_ns:
                    self._last_wheel = odom
                    if last is not None and (odom.stamp_ns - last.stamp_ns) * 1e-9 > self.max_wheel_gap_s:
                        self._bridge(last, odom)
                    self.filter.update_wheel(odom.stamp_ns, odom.twist, mode)
                    self._at_last_wheel = self._filter_state()
        if self.vo is not None:
            try:
                sample = self.vo.latest()
            except (DeviceTimeoutError, StaleDataError):
                log.debug("no T265 sample yet")
            else:
                self.filter.update_vo(sample)
            self.filter.check_vo_timeout(now_ns)
        self.filter.predict_to(now_ns)
        estimate = self.filter.estimate()
        self.tap.fused_estimate(estimate)
        return estimate

    def _filter_state(self) -> tuple[np.ndarray, np.ndarray, int, tuple[int, ...]]:
        """The filter's x, P and time, and its VO counters (to see whether VO touched it since)."""
        f = self.filter
        return f.kf.x.copy(), f.kf.P.copy(), f.stamp_ns, self._vo_counts()

    def _vo_counts(self) -> tuple[int, ...]:
        st = self.filter.stats
        return (st.vo_pose_fused, st.vo_twist_fused, st.vo_anchors, st.vo_losses, st.vo_recoveries)

    def _bridge(self, last: WheelOdometry, odom: WheelOdometry) -> None:
        """Move the filter over a gap by the base's own odometry, replacing the blind prediction.

        Polls during the gap (wheel frames late, as under a loaded machine) predicted the constant-twist
        model past `last`: its pose covariance grows with the cube of the time and wheels never shrink
        the yaw part again (0.14-0.31 rad yaw std after a reset in User-Mode Linux). With nothing else
        fused since `last`, the filter goes back to its state there and takes the base's increment
        instead. Otherwise (VO fused meanwhile) the increment starts where the prediction left the
        filter, or that stretch would be counted twice.
        """
        x, P, stamp_ns, vo_counts = self._at_last_wheel
        if vo_counts == self._vo_counts() and stamp_ns <= last.stamp_ns + round(self.max_wheel_gap_s * 1e9):
            kf = self.filter.kf
            kf.x[:] = x
            kf.P[:] = P
            self.filter.stamp_ns = stamp_ns
        predicted_s = max(0.0, (self.filter.stamp_ns - last.stamp_ns) * 1e-9)
        already = integrate_twist(last.pose, self.filter.estimate().twist, predicted_s)
        self.filter.apply_odometry_increment(odom.stamp_ns, odom.pose.relative_to(already))
