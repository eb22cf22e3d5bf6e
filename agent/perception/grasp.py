"""From one RGB-D frame and its door and handle masks to the grasp: target, base pose, tool orientation."""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Literal, NamedTuple

import cv2
import numpy as np
import numpy.typing as npt

from agent.camera.interface import RGBDFrame
from agent.perception.geometry import (
    Mask,
    PerceptionError,
    Plane,
    Transform,
    Vector,
    backproject,
    fit_plane,
    gripper_rotation,
    handle_point,
    handle_point_from_mask_centre,
    orient_towards,
    rotation_to_quaternion,
    standoff_base_pose,
    transform_direction,
    transform_points,
)
from agent.perception.segmentation import SegmentationMasks
from agent.types import GraspTarget, Pose2D, Pose3D

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class PerceptionConfig:
    """Parameters of the grasp geometry. Depth-scaled tolerances follow the D435's noise, which grows
    with z² (about 4 mm at 1 m at the default preset)."""

    ransac_iterations: int = 120
    ransac_threshold_m: float = 0.006
    ransac_threshold_per_m2: float = 0.012  # tol = threshold_m + threshold_per_m2 z²
    max_sample_points: int = 1500
    min_door_points: int = 100
    min_handle_points: int = 8
    min_inlier_fraction: float = 0.3
    door_pixel_stride: int = 1  # fit the plane on every n-th pixel in each direction, at least...
    max_door_points: int = 12000  # ...and coarser still for a door filling the view
    mask_erosion_px: int = 1  # mask edges carry mixed depth; drop a rim of this width
    # front_face: centre of the handle's outermost face (robust, default); mask_centre: the paper's
    # nominal point, the mask's 2-D centre back-projected with the depth there
    handle_method: Literal["front_face", "mask_centre"] = "front_face"
    handle_front_tolerance_m: float = 0.006
    handle_front_tolerance_per_m2: float = 0.01
    handle_trim_fraction: float = 0.01
    standoff_m: float = 0.75  # base origin to handle, along the door normal
    lateral_offset_m: float = 0.0  # the handle this far to the robot's left (the base stands to its right)
    wrist_roll_rad: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        for name in (
            "ransac_iterations",
            "max_sample_points",
            "max_door_points",
            "min_door_points",
            "min_handle_points",
        ):
            if getattr(self, name) < 3:
                raise ValueError(f"{name} = {getattr(self, name)!r}: expected at least 3")
        for name in (
            "ransac_threshold_m",
            "ransac_threshold_per_m2",
            "handle_front_tolerance_m",
            "handle_front_tolerance_per_m2",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} = {value!r}: expected a non-negative number")
        if self.ransac_threshold_m <= 0.0:
            raise ValueError(f"ransac_threshold_m = {self.ransac_threshold_m!r}: expected > 0")
        if not 0.0 < self.min_inlier_fraction <= 1.0:
            raise ValueError(f"min_inlier_fraction = {self.min_inlier_fraction!r}: expected in (0, 1]")
        if not 0.0 <= self.handle_trim_fraction < 0.5:
            raise ValueError(f"handle_trim_fraction = {self.handle_trim_fraction!r}: expected in [0, 0.5)")
        if self.door_pixel_stride < 1:
            raise ValueError(f"door_pixel_stride = {self.door_pixel_stride!r}: expected >= 1")
        if self.mask_erosion_px < 0:
            raise ValueError(f"mask_erosion_px = {self.mask_erosion_px!r}: expected >= 0")
        if not (math.isfinite(self.standoff_m) and self.standoff_m > 0.0):
            raise ValueError(f"standoff_m = {self.standoff_m!r}: expected a positive distance")
        for name in ("lateral_offset_m", "wrist_roll_rad"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} = {getattr(self, name)!r}: expected a finite number")


class GraspPerception(NamedTuple):
    """Everything the grasp primitive needs, in the base frame, plus the camera-frame fit for logs."""

    target: GraspTarget
    p_base: Vector
    n_base: Vector
    base_goal: Pose2D  # where to stand, in the current base frame
    R_base_tool: npt.NDArray[np.float64]  # gripper orientation for the approach
    tool_pose_base: Pose3D  # handle point with that orientation
    door_plane_cam: Plane
    p_cam: Vector
    stamp_ns: int


def erode(mask: Mask, pixels: int, *, keep_at_least: int = 0) -> Mask:
    """`mask` without a rim of `pixels`; the mask itself where eroding leaves fewer than `keep_at_least`
    pixels or under half of them (a handle a few pixels wide in a small image would all but vanish)."""
    if pixels <= 0:
        return mask
    kernel = np.ones((2 * pixels + 1, 2 * pixels + 1), np.uint8)
    eroded: Mask = cv2.erode(mask.astype(np.uint8), kernel).astype(bool)
    kept = np.count_nonzero(eroded)
    return eroded if kept >= keep_at_least and 2 * kept >= np.count_nonzero(mask) else mask


def perceive_grasp(
    frame: RGBDFrame, masks: SegmentationMasks, T_base_cam: Transform, config: PerceptionConfig
) -> GraspPerception:
    """Fit the door plane from the door mask and depth, find the handle's front centre, move both to
    the base frame and derive the base goal and tool orientation. `PerceptionError` when the masks or
    depth do not support an estimate."""
    rng = np.random.default_rng(config.seed)
    door_mask = (
        erode(masks.door, config.mask_erosion_px, keep_at_least=config.min_door_points) & ~masks.handle
    )
    handle_mask = erode(masks.handle, config.mask_erosion_px, keep_at_least=config.min_handle_points)
    # stride² ≥ pixels / max points, so the fit's cost stays bounded however close the door is
    stride = max(
        config.door_pixel_stride, math.ceil(math.sqrt(np.count_nonzero(door_mask) / config.max_door_points))
    )
    if stride > 1:
        grid = np.zeros_like(door_mask)
        grid[::stride, ::stride] = True
        door_mask &= grid
    p_cam_door = backproject(frame.depth_m, door_mask, frame.intrinsics)
    if p_cam_door.shape[0] < config.min_door_points:
        raise PerceptionError(
            f"{p_cam_door.shape[0]} door points with depth (stride {stride}): "
            f"expected at least {config.min_door_points}"
        )
    plane = fit_plane(
        p_cam_door,
        rng=rng,
        iterations=config.ransac_iterations,
        threshold_m=config.ransac_threshold_m,
        threshold_per_m2=config.ransac_threshold_per_m2,
        max_sample_points=config.max_sample_points,
    )
    if plane.inlier_count < config.min_inlier_fraction * plane.point_count:
        raise PerceptionError(
            f"door plane fits {plane.inlier_count} of {plane.point_count} points: the mask is not a plane"
        )
    plane = orient_towards(plane, np.zeros(3))  # the camera sits at the optical frame's origin
    p_cam_handle = backproject(frame.depth_m, handle_mask, frame.intrinsics)
    if config.handle_method == "mask_centre":
        p_cam = handle_point_from_mask_centre(frame.depth_m, handle_mask, frame.intrinsics)
    else:
        p_cam = handle_point(
            p_cam_handle,
            plane,
            front_tolerance_m=config.handle_front_tolerance_m,
            front_tolerance_per_m2=config.handle_front_tolerance_per_m2,
            trim_fraction=config.handle_trim_fraction,
            min_points=config.min_handle_points,
        )
    p_base = transform_points(T_base_cam, p_cam[None, :])[0]
    n_base = transform_direction(T_base_cam, plane.n)
    base_goal = standoff_base_pose(
        p_base, n_base, standoff_m=config.standoff_m, lateral_offset_m=config.lateral_offset_m
    )
    R_base_tool = gripper_rotation(n_base, wrist_roll_rad=config.wrist_roll_rad)
    tool_pose = Pose3D(
        float(p_base[0]), float(p_base[1]), float(p_base[2]), *rotation_to_quaternion(R_base_tool)
    )
    target = GraspTarget(
        p_base=(float(p_base[0]), float(p_base[1]), float(p_base[2])),
        n_base=(float(n_base[0]), float(n_base[1]), float(n_base[2])),
        source="perception",
    )
    log.log(
        5, "grasp target %s from %d door and %d handle points", target, plane.point_count, len(p_cam_handle)
    )
    return GraspPerception(
        target=target,
        p_base=p_base,
        n_base=n_base,
        base_goal=base_goal,
        R_base_tool=R_base_tool,
        tool_pose_base=tool_pose,
        door_plane_cam=plane,
        p_cam=p_cam,
        stamp_ns=frame.stamp_ns,
    )


def perceive_grasp_target(
    frame: RGBDFrame, masks: SegmentationMasks, T_base_cam: Transform, config: PerceptionConfig
) -> GraspTarget:
    """The grasp target (handle point and door normal in the base frame, `source="perception"`)."""
    return perceive_grasp(frame, masks, T_base_cam, config).target
