"""The model-free fallback segmenter: the door is the nearest upright plane in the depth image that faces
the camera and has a handle, the handle the largest blob standing out of it towards the camera. Needs the
camera's extrinsic to tell upright from floor; no learned model, so the agent still works when the model
server is down."""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from agent.camera.interface import RGBDFrame
from agent.perception.geometry import (
    Mask,
    PerceptionError,
    Plane,
    Transform,
    backproject,
    fit_plane,
    orient_towards,
    transform_direction,
    transform_points,
)
from agent.perception.segmentation import SegmentationMasks, Segmenter


@dataclass(frozen=True, kw_only=True)
class DepthPlaneConfig:
    """Settings of the fallback. The defaults are for D435 frames at 640 x 480; `low_resolution()` is
    the documented setting for about 128 x 128 frames (the harness's simulated camera), where a door
    has a few hundred to a few thousand pixels and a handle 15-60, a lever bar 2-3 px tall:

        [perception.segmentation.depth_plane]
        min_door_px = 200
        min_handle_px = 8
        hull_margin_px = 4
        door_refits = 1
        handle_open_px = 0

    It needs depth noise near the D435's: under a few times that noise the on-plane mask is speckle and
    it refuses every frame, and widening `plane_threshold_per_m2` to make up for it takes wrong blobs for
    handles, so do not. How it does on the harness's frames is in docs/experiments.md.
    Tests: tests/perception/test_depth_plane_low_resolution.py, tests/sim/.
    """

    pixel_stride: int = 4  # plane search on every n-th pixel in each direction
    floor_clearance_m: float = 0.05  # points lower than this in the base frame are floor
    max_tilt_rad: float = math.radians(20.0)  # an upright plane's normal is this close to horizontal
    # A door faces the camera that looks at it: an upright plane whose normal is further than this from
    # the optical axis (about the vertical) is a side wall seen obliquely, not a door. The bound lies
    # between the harness's doors and its side walls (docs/experiments.md); tests/perception view a door
    # from 37 deg.
    max_door_yaw_rad: float = math.radians(40.0)
    # The same bound when the close looks for the handle of an object that stands open: its leaf is
    # turned by up to its opening (about 1 rad on the harness's cabinets and fridges) from where the
    # robot faced it closed. The close checks the handle's height against where it held it closed.
    max_open_door_yaw_rad: float = math.radians(80.0)
    max_planes: int = 3  # planes tried before giving up
    ransac_iterations: int = 200
    plane_threshold_m: float = 0.01
    plane_threshold_per_m2: float = 0.012
    min_protrusion_m: float = 0.025  # a handle stands this far out of the door at least...
    max_protrusion_m: float = 0.12  # ...and at most this far
    max_handle_extent_m: float = 0.4  # a blob wider than this is a door leaf proud of its wall, not a handle
    min_handle_px: int = 30
    hull_margin_px: int = 15
    min_door_px: int = 500
    # Refits of the plane on the door region alone: RANSAC over the whole view can tilt its plane to
    # take in part of a parallel wall or frame a few cm behind the leaf, and then misses part of the leaf
    door_refits: int = 0
    # The protrusion mask is opened with a (2 r + 1)² square against speckle; at low resolution a
    # lever bar is 2-3 px tall and the opening erases it (0 = no opening)
    handle_open_px: int = 1
    seed: int = 0

    @classmethod
    def low_resolution(cls) -> DepthPlaneConfig:
        """The setting documented above for frames of about 128 x 128 px."""
        return cls(min_door_px=200, min_handle_px=8, hull_margin_px=4, door_refits=1, handle_open_px=0)

    def __post_init__(self) -> None:
        if self.pixel_stride < 1 or self.max_planes < 1 or self.ransac_iterations < 3:
            raise ValueError("pixel_stride, max_planes and ransac_iterations must be positive")
        for name in ("plane_threshold_m", "max_handle_extent_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} = {value!r}: expected a positive distance in m")
        if not (math.isfinite(self.plane_threshold_per_m2) and self.plane_threshold_per_m2 >= 0.0):
            raise ValueError(f"plane_threshold_per_m2 = {self.plane_threshold_per_m2!r}: expected >= 0")
        if not math.isfinite(self.floor_clearance_m):
            raise ValueError(f"floor_clearance_m = {self.floor_clearance_m!r}: expected a finite height")
        for name in ("max_tilt_rad", "max_door_yaw_rad", "max_open_door_yaw_rad"):
            value = getattr(self, name)
            if not 0.0 < value < math.pi / 2:
                raise ValueError(f"{name} = {value!r}: expected in (0, pi/2)")
        for name in ("min_handle_px", "min_door_px"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} = {getattr(self, name)!r}: expected >= 1")
        if self.door_refits < 0 or self.handle_open_px < 0:
            raise ValueError("door_refits and handle_open_px must be >= 0")
        if self.hull_margin_px < 0:
            raise ValueError(f"hull_margin_px = {self.hull_margin_px!r}: expected >= 0")
        if not 0.0 < self.min_protrusion_m < self.max_protrusion_m:
            raise ValueError(
                f"protrusion band [{self.min_protrusion_m}, {self.max_protrusion_m}] m: "
                "expected 0 < min < max"
            )


def _largest_component(mask: Mask, min_px: int) -> Mask | None:
    count, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if count <= 1:
        return None
    best = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    if stats[best, cv2.CC_STAT_AREA] < min_px:
        return None
    component: Mask = labels == best
    return component


def _blobs_by_size(mask: Mask, min_px: int) -> list[Mask]:
    count, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    order = sorted(range(1, count), key=lambda i: -int(stats[i, cv2.CC_STAT_AREA]))
    return [labels == i for i in order if stats[i, cv2.CC_STAT_AREA] >= min_px]


def find_upright_planes(
    frame: RGBDFrame, T_base_cam: Transform, config: DepthPlaneConfig, rng: np.random.Generator
) -> list[Plane]:
    """Upright planes (camera frame, normals towards the camera), the best supported first."""
    grid = np.zeros(frame.depth_m.shape, bool)
    grid[:: config.pixel_stride, :: config.pixel_stride] = True
    points = backproject(frame.depth_m, grid, frame.intrinsics)
    points = points[transform_points(T_base_cam, points)[:, 2] > config.floor_clearance_m]
    planes: list[Plane] = []
    for _ in range(config.max_planes):
        if points.shape[0] < 50:
            break
        plane = fit_plane(
            points,
            rng=rng,
            iterations=config.ransac_iterations,
            threshold_m=config.plane_threshold_m,
            threshold_per_m2=config.plane_threshold_per_m2,
        )
        n_base = transform_direction(T_base_cam, plane.n)
        if abs(float(n_base[2])) < math.sin(config.max_tilt_rad):
            planes.append(orient_towards(plane, np.zeros(3)))
        tol = config.plane_threshold_m + config.plane_threshold_per_m2 * points[:, 2] ** 2
        points = points[np.abs(plane.signed_distance(points)) >= tol]  # drop that plane, try the next
    if not planes:
        raise PerceptionError("no upright plane in the depth image")
    return planes


class DepthPlaneSegmenter(Segmenter):
    """Door = the biggest connected region of the nearest upright plane that faces the camera and has a
    handle (of the `max_planes` best supported); handle = the biggest blob in front
    of it within the protrusion band, inside the door region's outline."""

    def __init__(self, T_base_cam: Transform, config: DepthPlaneConfig | None = None) -> None:
        self.T_base_cam = T_base_cam
        self.config = config or DepthPlaneConfig()

    def _segment(self, frame: RGBDFrame) -> SegmentationMasks:
        planes = find_upright_planes(
            frame, self.T_base_cam, self.config, np.random.default_rng(self.config.seed)
        )
        failures = []
        found: list[tuple[float, SegmentationMasks]] = []
        for plane in planes:
            yaw = self._door_yaw_rad(plane)
            if yaw > self.config.max_door_yaw_rad:
                failures.append(f"a plane {math.degrees(yaw):.0f} deg off facing the camera is no door")
                continue
            try:
                found.append((plane.d, self._door_and_handle(frame, plane)))
            except PerceptionError as err:
                failures.append(str(err))
        if found:
            # The nearest upright plane with a handle on it is the door: a leaf stands in front of the wall
            # or carcass it is set in, and the wall (often the best supported plane) has edges of its own
            # that pass for a handle: a cabinet's top edge on the wall behind it, 0.4-0.6 m off.
            return min(found, key=lambda item: item[0])[1]  # d = the plane's distance from the camera
        raise PerceptionError(
            f"no door with a handle among {len(planes)} upright planes: {'; '.join(failures)}"
        )

    def _door_yaw_rad(self, plane: Plane) -> float:
        """The angle about the base's z axis between the camera's optical axis and the plane's normal
        (turned away from the camera): 0 for a plane seen face-on."""
        n_base = transform_direction(self.T_base_cam, plane.n)
        axis = self.T_base_cam[:3, 2]  # the optical axis (camera z) in the base frame
        # the angle between the horizontal parts of -n and the axis, from their dot and cross products
        dot = -float(n_base[0] * axis[0] + n_base[1] * axis[1])
        cross = float(n_base[0] * axis[1] - n_base[1] * axis[0])
        return abs(math.atan2(cross, dot))  # in [0, pi]

    def _door_and_handle(self, frame: RGBDFrame, plane: Plane) -> SegmentationMasks:
        cfg = self.config
        K = frame.intrinsics
        z = frame.depth_m.astype(np.float64)
        v, u = np.indices(z.shape)
        # every pixel's point: x = (u - cx) z / fx, y = (v - cy) z / fy; its height over the plane n · p + d
        x_cam, y_cam = (u - K.cx) * z / K.fx, (v - K.cy) * z / K.fy
        R, t = self.T_base_cam[:3, :3], self.T_base_cam[:3, 3]
        z_base = R[2, 0] * x_cam + R[2, 1] * y_cam + R[2, 2] * z + t[2]
        valid = (z > 0.0) & (z_base > cfg.floor_clearance_m)  # the floor is neither door nor handle
        tol = cfg.plane_threshold_m + cfg.plane_threshold_per_m2 * z**2
        rng = np.random.default_rng(cfg.seed)
        h, door = self._door_region(plane, x_cam=x_cam, y_cam=y_cam, z=z, valid=valid, tol=tol)
        for _ in range(cfg.door_refits):
            points = np.stack([x_cam[door], y_cam[door], z[door]], axis=1)
            plane = orient_towards(
                fit_plane(
                    points,
                    rng=rng,
                    iterations=cfg.ransac_iterations,
                    threshold_m=cfg.plane_threshold_m,
                    threshold_per_m2=cfg.plane_threshold_per_m2,
                ),
                np.zeros(3),
            )
            h, door = self._door_region(plane, x_cam=x_cam, y_cam=y_cam, z=z, valid=valid, tol=tol)
        # The handle hides part of the door and, seen obliquely, may overhang its edge: look inside the
        # door region's convex hull, grown by a margin.
        hull = cv2.convexHull(cv2.findNonZero(door.astype(np.uint8)))
        filled = np.zeros(z.shape, np.uint8)
        cv2.fillConvexPoly(filled, hull, 1)
        margin = cfg.hull_margin_px
        outline = cv2.dilate(filled, np.ones((2 * margin + 1, 2 * margin + 1), np.uint8)) > 0
        bump = valid & outline & (h > cfg.min_protrusion_m) & (h < cfg.max_protrusion_m)
        if cfg.handle_open_px > 0:
            side = 2 * cfg.handle_open_px + 1
            bump = (
                cv2.morphologyEx(bump.astype(np.uint8), cv2.MORPH_OPEN, np.ones((side, side), np.uint8)) > 0
            )
        handle = self._handle_blob(frame, bump)
        if handle is None:
            raise PerceptionError("nothing stands out of the door plane like a handle")
        # The handle's rim sits between the band's floor and the door; grow it back by a pixel, but not
        # onto whatever stands further out than a handle can (the arm beside it: 70-280 mm errors)
        grown = cv2.dilate(handle.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        handle = grown & valid & (h > 0.005) & (h < cfg.max_protrusion_m)
        return SegmentationMasks(
            door=door & ~handle, handle=handle, source="depth_plane", stamp_ns=frame.stamp_ns
        )

    def _door_region(
        self,
        plane: Plane,
        *,
        x_cam: npt.NDArray[np.float64],
        y_cam: npt.NDArray[np.float64],
        z: npt.NDArray[np.float64],
        valid: Mask,
        tol: npt.NDArray[np.float64],
    ) -> tuple[npt.NDArray[np.float64], Mask]:
        """Each pixel's height over `plane` and the largest connected region on it (speckle opened away)."""
        h: npt.NDArray[np.float64] = plane.n[0] * x_cam + plane.n[1] * y_cam + plane.n[2] * z + plane.d
        on_plane = valid & (np.abs(h) < tol)
        kernel = np.ones((5, 5), np.uint8)
        door = _largest_component(
            cv2.morphologyEx(on_plane.astype(np.uint8), cv2.MORPH_OPEN, kernel) > 0, self.config.min_door_px
        )
        if door is None:
            raise PerceptionError("the upright plane has no connected region large enough for a door")
        return h, door

    def _handle_blob(self, frame: RGBDFrame, bump: Mask) -> Mask | None:
        """The biggest blob no wider than a handle can be."""
        for blob in _blobs_by_size(bump, self.config.min_handle_px):
            points = backproject(frame.depth_m, blob, frame.intrinsics)
            extent = np.quantile(points, 0.98, axis=0) - np.quantile(points, 0.02, axis=0)
            if float(np.linalg.norm(extent)) <= self.config.max_handle_extent_m:
                return blob
        return None
