"""Cross-check of the Ranger's dead-reckoned pose (0x221 integrated) against its 0x311 odometers.

0x221 gives speeds; integrating them needs every frame, on time. A frame that is dropped, or a gap
longer than the driver's `max_integration_gap`, loses distance for good. The 0x311 odometers are
cumulative, so the distance between two of them holds whatever happened in between. The driver keeps
a window from an anchor (a 0x311 frame and the pose then); it closes the window once the wheels have
rolled `window_m` or the base stands still, compares the two paths, and (in "correct") rescales the
window's motion to the odometers' length, keeping the direction that 0x221 integrated.

What 0x311 counts on a 4-wheel-steer base is UNCONFIRMED (spec §3, docs/unconfirmed.md). The model
here is the emulator's and the V2 manual's: left and right odometers in mm, each the mean travel of
that side's wheels, so (L + R) / 2 is the path along the direction of motion in dual-Ackermann and
parallel modes, and in spin mode (R - L) / 2 is the rim's travel, r·Δθ.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from agent.types import Pose2D


@dataclass(frozen=True)
class OdometerWindow:
    """What 0x221 integrated since the anchor 0x311 frame."""

    anchor: Pose2D  # the dead-reckoned pose when the anchor 0x311 arrived
    left_mm: int  # the anchor's odometers (raw int32)
    right_mm: int
    path_m: float = 0.0  # ∫ v dt of 0x221's linear speed since the anchor (dual-Ackermann, parallel)
    spin_rad: float = 0.0  # ∫ w dt of 0x221's yaw rate while in spin mode

    def advanced(self, *, path_m: float, spin_rad: float) -> OdometerWindow:
        return OdometerWindow(
            self.anchor, self.left_mm, self.right_mm, self.path_m + path_m, self.spin_rad + spin_rad
        )


@dataclass(frozen=True)
class OdometerVerdict:
    """One closed window: both paths, and the pose to keep."""

    odometer_path_m: float
    integrated_path_m: float
    odometer_spin_rad: float
    integrated_spin_rad: float
    disagrees: bool
    pose: Pose2D


def int32_delta_m(now_mm: int, then_mm: int) -> float:
    """Metres between two int32 mm counters, across a wrap."""
    return (((now_mm - then_mm + 2**31) % 2**32) - 2**31) * 0.001


def odometer_motion(dl_m: float, dr_m: float, rim_radius_m: float) -> tuple[float, float]:
    """(path, spin angle) the odometers say: s = (ΔL + ΔR)/2, Δθ_spin = (ΔR − ΔL)/(2r)."""
    return 0.5 * (dl_m + dr_m), 0.5 * (dr_m - dl_m) / rim_radius_m


def rescaled(anchor: Pose2D, pose: Pose2D, *, translation: float, rotation: float) -> Pose2D:
    """The pose whose motion since `anchor` is the integrated one, translation x`translation` and
    heading change x`rotation`, both in the anchor's frame: p' = p0 ⊕ (k_t·Δx, k_t·Δy, k_r·Δθ)."""
    delta = anchor.inverse().compose(pose)
    return anchor.compose(Pose2D(delta.x * translation, delta.y * translation, delta.yaw * rotation))


def close_window(
    window: OdometerWindow,
    pose: Pose2D,
    *,
    left_mm: int,
    right_mm: int,
    rim_radius_m: float,
    tolerance_m: float,
    tolerance_ratio: float,
    correct: bool,
    direction: tuple[float, float] | None = None,
) -> OdometerVerdict:
    """Compare a window's integrated path with the odometers'; rescale it to them when `correct`.

    A path disagrees when |s_odo − s_int| > max(tolerance_m, tolerance_ratio·|s_odo|); the spin angle
    likewise, as rim travel r·Δθ. A window that 0x221 saw no motion in disagrees if the odometers moved
    beyond the tolerance; correcting, their path is applied along `direction` (the unit direction of
    travel for a positive path, in the pose's frame, from the last 0x221 that moved: p' = p + s_odo·u),
    and without one the pose is kept (nothing gives a direction).
    """
    dl = int32_delta_m(left_mm, window.left_mm)
    dr = int32_delta_m(right_mm, window.right_mm)
    odo_path, odo_spin = odometer_motion(dl, dr, rim_radius_m)

    def off(odometer: float, integrated: float) -> bool:
        return abs(odometer - integrated) > max(tolerance_m, tolerance_ratio * abs(odometer))

    disagrees = off(odo_path, window.path_m) or off(odo_spin * rim_radius_m, window.spin_rad * rim_radius_m)
    kept = pose
    unseen = abs(window.path_m) <= 1e-6 and abs(window.spin_rad) <= 1e-6
    if correct and unseen and direction is not None and off(odo_path, 0.0):
        kept = Pose2D(pose.x + odo_path * direction[0], pose.y + odo_path * direction[1], pose.yaw)
    elif correct:
        translation = odo_path / window.path_m if abs(window.path_m) > 1e-6 else 1.0
        # Spin turns on the spot; otherwise the heading changes with the path (Ackermann's curvature).
        rotation = odo_spin / window.spin_rad if abs(window.spin_rad) > 1e-6 else translation
        if all(math.isfinite(k) and k >= 0.0 for k in (translation, rotation)):
            kept = rescaled(window.anchor, pose, translation=translation, rotation=rotation)
    return OdometerVerdict(odo_path, window.path_m, odo_spin, window.spin_rad, disagrees, kept)
