"""Validation of a calibration against residual bounds; a calibration over its bounds is never saved."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from agent.errors import DataError
from agent.perception.calibration_files import CameraCalibration, save_camera_calibration


class CalibrationRejectedError(DataError):
    """A calibration's residuals exceed the bounds; the message lists each one."""


@dataclass(frozen=True, kw_only=True)
class ValidationBounds:
    max_reprojection_rms_px: float = 0.5
    max_handeye_translation_rms_m: float = 0.005
    max_handeye_rotation_rms_rad: float = math.radians(0.5)

    def __post_init__(self) -> None:
        for name in (
            "max_reprojection_rms_px",
            "max_handeye_translation_rms_m",
            "max_handeye_rotation_rms_rad",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):  # an infinite bound would pass anything
                raise ValueError(f"{name} = {value!r}: expected a finite positive bound")


@dataclass(frozen=True)
class ValidationReport:
    lines: tuple[str, ...]  # one per residual: value, bound, verdict
    failures: tuple[str, ...]

    @property
    def ok(self) -> bool:
        return not self.failures


def validate(
    calibration: CameraCalibration, bounds: ValidationBounds, *, require_handeye: bool = True
) -> ValidationReport:
    """Compare the calibration's residuals with the bounds; a missing residual fails where it is required."""
    res = calibration.residuals
    checks = [
        ("reprojection RMS", res.reprojection_rms_px, bounds.max_reprojection_rms_px, "px", 1.0, True),
        (
            "hand-eye translation RMS",
            res.handeye_translation_rms_m,
            bounds.max_handeye_translation_rms_m,
            "mm",
            1e3,
            require_handeye,
        ),
        (
            "hand-eye rotation RMS",
            res.handeye_rotation_rms_rad,
            bounds.max_handeye_rotation_rms_rad,
            "deg",
            math.degrees(1.0),
            require_handeye,
        ),
    ]
    lines, failures = [], []
    for name, value, bound, unit, scale, required in checks:
        if value is None:
            line = f"{name}: not measured"
            if required:
                failures.append(line)
        else:
            within = value <= bound  # False for NaN too: an unmeasurable residual is not a pass
            verdict = "ok" if within else "OVER BOUND"
            line = f"{name}: {value * scale:.4f} {unit} (bound {bound * scale:.4f} {unit}) {verdict}"
            if not within:
                failures.append(line)
        lines.append(line)
    return ValidationReport(lines=tuple(lines), failures=tuple(failures))


def save_if_valid(
    path: Path, calibration: CameraCalibration, bounds: ValidationBounds, *, require_handeye: bool = True
) -> ValidationReport:
    """Save a calibration within its bounds; else `CalibrationRejectedError`, and nothing is written."""
    report = validate(calibration, bounds, require_handeye=require_handeye)
    if not report.ok:
        raise CalibrationRejectedError(f"calibration not saved to {path}: " + "; ".join(report.failures))
    save_camera_calibration(path, calibration)
    return report
