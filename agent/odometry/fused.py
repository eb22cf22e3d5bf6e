"""`FusedOdometry`: reads the base's wheel odometry and a `PoseSource`, and feeds the fusion filter."""

from __future__ import annotations

import logging

from agent.base.interface import MobileBase
from agent.clock import Clock
from agent.errors import DeviceTimeoutError, StaleDataError
from agent.odometry.fusion import OdometryFilter, PoseEstimate
from agent.odometry.interface import PoseSource
from agent.odometry.modes import MotionMode

log = logging.getLogger(__name__)


class FusedOdometry:
    """One `poll()` per control tick: new wheel and VO samples into the filter, then predict to now.

    `base=None` runs on VO alone and `vo=None` on wheels alone (the benchmark compares the three).
    The caller that commands the base passes the motion mode it is driving in (`mode_for_twist`).
    """

    def __init__(
        self,
        odometry_filter: OdometryFilter,
        clock: Clock,
        *,
        base: MobileBase | None,
        vo: PoseSource | None,
    ) -> None:
        if base is None and vo is None:
            raise ValueError("FusedOdometry needs wheel odometry, a pose source, or both")
        self.filter = odometry_filter
        self.clock = clock
        self.base = base
        self.vo = vo
        self._last_wheel_ns: int | None = None

    def poll(self, mode: MotionMode = MotionMode.UNKNOWN) -> PoseEstimate:
        """Fuse what arrived since the last poll and return the estimate at the clock's now."""
        now_ns = self.clock.now_ns()
        if self.base is not None:
            try:
                odom = self.base.wheel_odometry()
            except (DeviceTimeoutError, StaleDataError):
                log.debug("no wheel odometry yet")
            else:
                if self._last_wheel_ns is None or odom.stamp_ns > self._last_wheel_ns:
                    self._last_wheel_ns = odom.stamp_ns
                    self.filter.update_wheel(odom.stamp_ns, odom.twist, mode)
        if self.vo is not None:
            try:
                sample = self.vo.latest()
            except (DeviceTimeoutError, StaleDataError):
                log.debug("no T265 sample yet")
            else:
                self.filter.update_vo(sample)
            self.filter.check_vo_timeout(now_ns)
        self.filter.predict_to(now_ns)
        return self.filter.estimate()
