"""`FusedOdometry`: reads the base's wheel odometry and a `PoseSource`, and feeds the EKF (`ekf`)."""

from __future__ import annotations

import logging

from agent.base.interface import MobileBase, WheelOdometry
from agent.base.ranger_kinematics import integrate_twist
from agent.clock import Clock
from agent.errors import ClosedError, DeviceTimeoutError, StaleDataError
from agent.odometry.ekf import OdometryFilter, PoseEstimate
from agent.odometry.interface import PoseSource
from agent.odometry.modes import MotionMode
from agent.taps import NO_TAP, Tap
from agent.types import Pose2D

log = logging.getLogger(__name__)


class FusedOdometry:
    """One `poll()` per control tick: new wheel and VO samples into the filter, then a forecast to now.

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
                    gap = last is not None and (odom.stamp_ns - last.stamp_ns) * 1e-9 > self.max_wheel_gap_s
                    # the twist does not hold a correction of the base's pose (its 0x311 check)
                    corrected = last is not None and odom.corrections != last.corrections
                    if last is not None and (gap or corrected):
                        self._bridge(last, odom)
                    self.filter.update_wheel(odom.stamp_ns, odom.twist, mode)
        if self.vo is not None:
            try:
                sample = self.vo.latest()
            except (DeviceTimeoutError, StaleDataError):
                log.debug("no T265 sample yet")
            else:
                self.filter.update_vo(sample)
            self.filter.check_vo_timeout(now_ns)
        # The forecast to now, never committed: the filter stays at its newest measurement. It is what
        # the caller drives on, so it is what the tap (the recorder's /odom/fused) sees.
        estimate = self.filter.forecast(now_ns)
        self.tap.fused_estimate(estimate)
        return estimate

    def measured(self) -> PoseEstimate:
        """The estimate at the newest fused measurement, without the forecast to now that `poll` adds.

        For a base known to stand still (a trial gate, a settled reset): its pose now is the pose then,
        and the forecast's covariance, which grows with the cube of the lag, would only measure how late
        the frames were read. Not tapped: it is the state the last `poll` already forecast from.
        """
        return self.filter.estimate()

    def _bridge(self, last: WheelOdometry, odom: WheelOdometry) -> None:
        """Move the filter over a gap by the base's own odometry, instead of predicting it blind.

        Across a gap (nobody polled while a primitive drove, or wheel frames came late) the
        constant-twist model's pose covariance would grow with the cube of the time, and wheels never
        shrink the yaw part again. The base's increment from `last` to `odom` replaces it; if VO moved
        the filter past `last` meanwhile, the increment starts there, or that stretch would count twice.
        """
        predicted_s = max(0.0, (self.filter.stamp_ns - last.stamp_ns) * 1e-9)
        already = integrate_twist(last.pose, self.filter.estimate().twist, predicted_s)
        self.filter.apply_odometry_increment(odom.stamp_ns, odom.pose.relative_to(already))
