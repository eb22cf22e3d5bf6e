"""Camera calibration files: versioned, human-readable TOML, validated on load.

Written by the `calibration/` tools (`owmm calib ...`), read by the agent at start-up. Layout:

    format = "owmm.camera_calibration"
    version = 1
    camera = "d435-front"                # free text
    created = "2026-12-13T16:00:00Z"     # ISO 8601, UTC
    source = "owmm calib handeye, 18 views"

    [intrinsics]                         # see agent.camera.intrinsics_io
    width = 640 ...

    [T_base_cam]                         # camera optical frame -> mobile base frame
    translation_m = [x, y, z]
    quaternion_xyzw = [qx, qy, qz, qw]

    [residuals]                          # optional; what the validation measured
    reprojection_rms_px = 0.2
    handeye_translation_rms_m = 0.001
    handeye_rotation_rms_rad = 0.002
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agent.camera.interface import CameraIntrinsics
from agent.camera.intrinsics_io import intrinsics_from_table, intrinsics_to_toml
from agent.errors import DataError
from agent.perception.geometry import (
    Transform,
    make_transform,
    quaternion_to_rotation,
    rotation_to_quaternion,
)
from agent.storage import atomic_write_bytes

FORMAT = "owmm.camera_calibration"
VERSION = 1
SUPPORTED_VERSIONS = (1,)
MAX_MOUNT_DISTANCE_M = 5.0  # a camera further than this from the base origin is a unit mistake


@dataclass(frozen=True, kw_only=True)
class CalibrationResiduals:
    """Residuals measured when the calibration was made; None where that step was not run."""

    reprojection_rms_px: float | None = None
    handeye_translation_rms_m: float | None = None
    handeye_rotation_rms_rad: float | None = None


@dataclass(frozen=True, kw_only=True, eq=False)
class CameraCalibration:
    """Intrinsics and the camera-to-base extrinsic `T_base_cam` (4 x 4, p_base = T_base_cam p_cam)."""

    intrinsics: CameraIntrinsics
    T_base_cam: Transform
    camera: str = ""
    created: str = ""
    source: str = ""
    residuals: CalibrationResiduals = field(default_factory=CalibrationResiduals)

    def __post_init__(self) -> None:
        T = np.asarray(self.T_base_cam, dtype=np.float64)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ValueError(f"T_base_cam of shape {T.shape}: expected a finite 4 x 4 transform")
        R = T[:3, :3]
        if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0.0:
            raise ValueError("T_base_cam's rotation is not orthonormal and right-handed")
        if np.linalg.norm(T[:3, 3]) > MAX_MOUNT_DISTANCE_M:
            raise ValueError(
                f"T_base_cam puts the camera {np.linalg.norm(T[:3, 3]):.1f} m from the base (mm?)"
            )


def _number(table: dict[str, Any], key: str, where: str) -> float | None:
    value = table.get(key)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value) or value < 0:
        raise DataError(f"{where}.{key} = {value!r}: expected a non-negative number")
    return float(value)


def _vector(table: dict[str, Any], key: str, length: int, where: str) -> list[float]:
    value = table.get(key)
    if (
        not isinstance(value, list)
        or len(value) != length
        or not all(isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in value)
    ):
        raise DataError(f"{where}.{key} = {value!r}: expected {length} finite numbers")
    return [float(v) for v in value]


def calibration_from_toml(data: dict[str, Any], *, where: str = "calibration") -> CameraCalibration:
    """Validate a parsed calibration file; `DataError` naming the key for any problem."""
    if data.get("format") != FORMAT:
        raise DataError(f"{where}: format = {data.get('format')!r}, expected {FORMAT!r}")
    version = data.get("version")
    if version not in SUPPORTED_VERSIONS:
        raise DataError(f"{where}: version = {version!r}; this agent reads versions {SUPPORTED_VERSIONS}")
    known = {"format", "version", "camera", "created", "source", "intrinsics", "T_base_cam", "residuals"}
    unknown = sorted(set(data) - known)
    if unknown:
        raise DataError(f"{where}: unknown key {unknown[0]!r}; expected {sorted(known)}")
    for key in ("camera", "created", "source"):
        if not isinstance(data.get(key, ""), str):
            raise DataError(f"{where}.{key}: expected a string")
    intrinsics = intrinsics_from_table(data.get("intrinsics", {}), where=f"{where}.intrinsics")
    extrinsic = data.get("T_base_cam")
    if not isinstance(extrinsic, dict) or set(extrinsic) != {"translation_m", "quaternion_xyzw"}:
        raise DataError(f"{where}: [T_base_cam] needs exactly translation_m and quaternion_xyzw")
    t = _vector(extrinsic, "translation_m", 3, f"{where}.T_base_cam")
    q = _vector(extrinsic, "quaternion_xyzw", 4, f"{where}.T_base_cam")
    if abs(math.sqrt(sum(v * v for v in q)) - 1.0) > 1e-3:
        raise DataError(f"{where}.T_base_cam.quaternion_xyzw = {q}: expected a unit quaternion")
    res = data.get("residuals", {})
    if not isinstance(res, dict):
        raise DataError(f"{where}.residuals: expected a table")
    res_keys = {"reprojection_rms_px", "handeye_translation_rms_m", "handeye_rotation_rms_rad"}
    if set(res) - res_keys:
        raise DataError(f"{where}.residuals: unknown key {sorted(set(res) - res_keys)[0]!r}")
    residuals = CalibrationResiduals(**{k: _number(res, k, f"{where}.residuals") for k in res_keys})
    try:
        return CameraCalibration(
            intrinsics=intrinsics,
            T_base_cam=make_transform(quaternion_to_rotation((q[0], q[1], q[2], q[3])), np.array(t)),
            camera=data.get("camera", ""),
            created=data.get("created", ""),
            source=data.get("source", ""),
            residuals=residuals,
        )
    except ValueError as err:
        raise DataError(f"{where}: {err}") from err


def load_camera_calibration(path: Path) -> CameraCalibration:
    try:
        with path.open("rb") as f:
            data = tomllib.load(f)
    except FileNotFoundError as err:
        raise DataError(f"calibration file {path} does not exist") from err
    except (OSError, tomllib.TOMLDecodeError) as err:
        raise DataError(f"calibration file {path} is not readable TOML: {err}") from err
    return calibration_from_toml(data, where=str(path))


def _string(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"').replace("\n", " ") + '"'


def calibration_to_toml(calibration: CameraCalibration) -> str:
    t = calibration.T_base_cam[:3, 3]
    q = rotation_to_quaternion(calibration.T_base_cam[:3, :3])
    lines = [
        f"format = {_string(FORMAT)}",
        f"version = {VERSION}",
        f"camera = {_string(calibration.camera)}",
        f"created = {_string(calibration.created)}",
        f"source = {_string(calibration.source)}",
        "",
        intrinsics_to_toml(calibration.intrinsics),
        "[T_base_cam]  # camera optical frame (x right, y down, z forward) -> mobile base frame",
        f"translation_m = [{', '.join(repr(float(v)) for v in t)}]",
        f"quaternion_xyzw = [{', '.join(repr(float(v)) for v in q)}]",
    ]
    res = calibration.residuals
    values = {
        "reprojection_rms_px": res.reprojection_rms_px,
        "handeye_translation_rms_m": res.handeye_translation_rms_m,
        "handeye_rotation_rms_rad": res.handeye_rotation_rms_rad,
    }
    present = {k: v for k, v in values.items() if v is not None}
    if present:
        lines += ["", "[residuals]", *(f"{k} = {float(v)!r}" for k, v in present.items())]
    return "\n".join(lines) + "\n"


def save_camera_calibration(path: Path, calibration: CameraCalibration) -> None:
    """Write atomically; the text is re-read and validated first: a file that cannot load is never saved."""
    text = calibration_to_toml(calibration)
    calibration_from_toml(tomllib.loads(text), where=str(path))
    atomic_write_bytes(path, text.encode())
