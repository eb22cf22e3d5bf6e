"""Intrinsics as a TOML table (`[intrinsics]` in calibration files and replay folders), checked on load."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from agent.camera.interface import CameraIntrinsics
from agent.errors import DataError

_KEYS = {"width", "height", "fx", "fy", "cx", "cy", "distortion"}


def intrinsics_from_table(table: Mapping[str, Any], *, where: str = "intrinsics") -> CameraIntrinsics:
    """`DataError` naming the key for a missing, unknown or wrong value."""
    if not isinstance(table, Mapping):
        raise DataError(f"[{where}]: expected a table")
    unknown = sorted(set(table) - _KEYS)
    if unknown:
        raise DataError(f"[{where}] has unknown key {unknown[0]!r}; expected {sorted(_KEYS)}")
    try:
        values: dict[str, Any] = {}
        for key in ("width", "height"):
            value = table[key]
            if isinstance(value, bool) or not isinstance(value, int):
                raise DataError(f"{where}.{key} = {value!r}: expected an integer")
            values[key] = value
        for key in ("fx", "fy", "cx", "cy"):
            value = table[key]
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                raise DataError(f"{where}.{key} = {value!r}: expected a finite number")
            values[key] = float(value)
    except KeyError as err:
        raise DataError(f"[{where}] is missing {err.args[0]!r}") from err
    distortion = table.get("distortion", [])
    if not isinstance(distortion, list) or not all(
        isinstance(c, int | float) and not isinstance(c, bool) and math.isfinite(c) for c in distortion
    ):
        raise DataError(f"{where}.distortion = {distortion!r}: expected a list of finite numbers")
    if len(distortion) not in (0, 4, 5, 8, 12, 14):
        raise DataError(
            f"{where}.distortion has {len(distortion)} coefficients: OpenCV takes 4, 5, 8, 12 or 14"
        )
    try:
        return CameraIntrinsics(distortion=tuple(float(c) for c in distortion), **values)
    except ValueError as err:
        raise DataError(f"[{where}]: {err}") from err


def intrinsics_to_toml(intrinsics: CameraIntrinsics, *, table: str = "intrinsics") -> str:
    """The `[intrinsics]` table as TOML text (full float precision)."""
    distortion = ", ".join(repr(float(c)) for c in intrinsics.distortion)
    return (
        f"[{table}]\n"
        f"width = {intrinsics.width}\n"
        f"height = {intrinsics.height}\n"
        f"fx = {float(intrinsics.fx)!r}\n"
        f"fy = {float(intrinsics.fy)!r}\n"
        f"cx = {float(intrinsics.cx)!r}\n"
        f"cy = {float(intrinsics.cy)!r}\n"
        f"distortion = [{distortion}]\n"
    )
