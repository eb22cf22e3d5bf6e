"""Where a line in the base frame first meets a surface that a depth image shows.

The slide's close (`agent.loop.trial`) knows the line a drawer's handle travels on (out of the front
along its normal) but not how far out it stopped: a pull longer than the drawer's travel lets the hook
slip off at the end stop, so where the hook let go is only an upper bound. Marching that line inwards
through the depth image finds the handle where it is, with no segmentation of the open object.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from agent.camera.interface import CameraIntrinsics
from agent.perception.geometry import Transform, Vector, invert_transform, project, transform_points

MIN_DEPTH_M = 0.05  # samples nearer the camera than this (or behind it) are not looked at


class SurfaceHit(NamedTuple):
    distance_m: float  # from the line's outer end, along it
    p_base: Vector  # the point, base frame


def first_surface_along(
    depth_m: np.ndarray,
    intrinsics: CameraIntrinsics,
    T_base_cam: Transform,
    outer_base: Vector,
    inner_base: Vector,
    *,
    step_m: float = 0.005,
    tolerance_m: float = 0.015,
) -> SurfaceHit | None:
    """The first sample, marching from `outer_base` to `inner_base` every `step_m`, that lies on a
    surface the image shows: its pixel's depth z_img agrees with its own depth z_p (|z_img - z_p| <=
    `tolerance_m`). A sample in free air reads z_img > z_p + tol (the camera sees past it); one hidden
    behind something nearer (the arm) reads z_img < z_p - tol and is skipped, as are samples off the
    image, too near the camera and at pixels with no depth. None when no sample lies on a surface.
    Pinhole projection without distortion, as `project`."""
    outer, inner = np.asarray(outer_base, dtype=float), np.asarray(inner_base, dtype=float)
    length = float(np.linalg.norm(inner - outer))
    count = max(2, int(length / step_m) + 1)
    distances = np.linspace(0.0, length, count)
    direction = (inner - outer) / length if length > 0.0 else np.zeros(3)
    samples = outer + distances[:, None] * direction  # p(s) = outer + s (inner - outer) / |inner - outer|
    p_cam = transform_points(invert_transform(T_base_cam), samples)
    height, width = depth_m.shape
    z_p = p_cam[:, 2]
    seen = np.flatnonzero(z_p >= MIN_DEPTH_M)  # in front of the camera; projected all at once
    u, v = np.rint(project(p_cam[seen], intrinsics)).astype(int).T
    on_image = (u >= 0) & (u < width) & (v >= 0) & (v < height)
    seen, u, v = seen[on_image], u[on_image], v[on_image]
    z_img = depth_m[v, u].astype(float)
    hits = np.isfinite(z_img) & (z_img > 0.0) & (np.abs(z_img - z_p[seen]) <= tolerance_m)
    if not hits.any():
        return None
    first = int(seen[np.argmax(hits)])  # samples are in marching order: the first hit is the nearest
    return SurfaceHit(float(distances[first]), samples[first])
