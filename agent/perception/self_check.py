"""Start-up check of the stored camera extrinsic against a quick observation: the floor.

With the stored `T_base_cam`, the floor seen in one depth frame should be the base frame's z = 0
plane with its normal straight up. A bumped camera mount shows as a tilt or a height error. The
floor cannot show a yaw error or a horizontal shift; those need the hand-eye target.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np

from agent.camera.interface import RGBDFrame
from agent.perception.geometry import (
    PerceptionError,
    Transform,
    angle_between,
    backproject,
    fit_plane,
    transform_points,
)

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class ExtrinsicCheckConfig:
    band_m: float = 0.15  # floor candidates: |z_base| below this under the stored extrinsic
    max_tilt_rad: float = math.radians(1.5)
    max_height_error_m: float = 0.02
    min_floor_points: int = 300
    pixel_stride: int = 4
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("band_m", "max_tilt_rad", "max_height_error_m"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} = {getattr(self, name)!r}: expected a positive bound")
        if self.min_floor_points < 3 or self.pixel_stride < 1:
            raise ValueError("min_floor_points must be at least 3 and pixel_stride at least 1")


class ExtrinsicCheck(NamedTuple):
    """`status` is "ok", "mismatch" (over a bound: the extrinsic needs a recalibration), or
    "unobservable" (too little floor in view to say)."""

    status: Literal["ok", "mismatch", "unobservable"]
    tilt_error_rad: float
    height_error_m: float
    floor_points: int


def check_extrinsic_against_floor(
    frame: RGBDFrame, T_base_cam: Transform, config: ExtrinsicCheckConfig
) -> ExtrinsicCheck:
    """Fit the floor under the stored extrinsic and compare it with z = 0 (normal +z); logs a warning
    on a mismatch. Never raises for a scene without floor: that is `unobservable`."""
    grid = np.zeros(frame.depth_m.shape, bool)
    grid[:: config.pixel_stride, :: config.pixel_stride] = True
    p_base = transform_points(T_base_cam, backproject(frame.depth_m, grid, frame.intrinsics))
    floor = p_base[np.abs(p_base[:, 2]) < config.band_m]
    if floor.shape[0] < config.min_floor_points:
        log.info("extrinsic self-check: only %d floor points in view, nothing to compare", floor.shape[0])
        return ExtrinsicCheck("unobservable", math.nan, math.nan, int(floor.shape[0]))
    try:
        plane = fit_plane(floor, rng=np.random.default_rng(config.seed), threshold_m=0.01)
    except PerceptionError as err:
        log.info("extrinsic self-check: no floor plane (%s)", err)
        return ExtrinsicCheck("unobservable", math.nan, math.nan, int(floor.shape[0]))
    n_up = plane.n if plane.n[2] >= 0.0 else -plane.n
    d_up = plane.d if plane.n[2] >= 0.0 else -plane.d
    tilt = angle_between(n_up, np.array([0.0, 0.0, 1.0]))
    height_error = float(d_up)  # the base origin's height over the observed floor; 0 when they agree
    ok = tilt <= config.max_tilt_rad and abs(height_error) <= config.max_height_error_m
    if not ok:
        log.warning(
            "camera extrinsic disagrees with the floor: tilt %.2f deg (max %.2f), height %+.3f m (max %.3f); "
            "recalibrate with `owmm calib handeye`",
            math.degrees(tilt),
            math.degrees(config.max_tilt_rad),
            height_error,
            config.max_height_error_m,
        )
    return ExtrinsicCheck("ok" if ok else "mismatch", tilt, height_error, plane.inlier_count)
