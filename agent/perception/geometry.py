"""Pure geometry of the grasp: back-projection, robust plane fit, handle point, frames, base pose.

Frames are in the names: `p_cam` is a point in the camera's optical frame (x right, y down, z forward,
OpenCV), `p_base` the same in the mobile base frame; `T_base_cam` maps camera coordinates to base
coordinates (`p_base = R @ p_cam + t`). Arrays of points are N x 3 float64 in metres.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import cv2
import numpy as np
import numpy.typing as npt

from agent.camera.interface import CameraIntrinsics
from agent.errors import AgentError
from agent.types import Pose2D, Pose3D

Points = npt.NDArray[np.float64]
Vector = npt.NDArray[np.float64]
Transform = npt.NDArray[np.float64]
Mask = npt.NDArray[np.bool_]


class PerceptionError(AgentError, ValueError):
    """The frame does not support an estimate (too few valid points, no plane, degenerate geometry)."""


class Plane(NamedTuple):
    """A plane `n · p + d = 0` with unit normal `n`; `inlier_count` of `point_count` fitted points."""

    n: Vector
    d: float
    inlier_count: int
    point_count: int

    def signed_distance(self, points: Points) -> npt.NDArray[np.float64]:
        """Distance of each point along `n` (positive on the side `n` points to)."""
        return points @ self.n + self.d


def backproject(depth_m: npt.NDArray[np.float32], mask: Mask | None, intrinsics: CameraIntrinsics) -> Points:
    """The 3-D points (camera frame) of the pixels in `mask` that have depth; N x 3.

    Pinhole model: x = (u - cx) z / fx, y = (v - cy) z / fy. With distortion coefficients (a
    calibrated lens), pixels are first undistorted to normalised coordinates with OpenCV's model.
    """
    if depth_m.ndim != 2:
        raise PerceptionError(f"depth image of shape {depth_m.shape}: expected H x W")
    valid = np.isfinite(depth_m) & (depth_m > 0.0)
    if mask is not None:
        if mask.shape != depth_m.shape:
            raise PerceptionError(f"mask of shape {mask.shape} does not match depth {depth_m.shape}")
        valid &= mask
    v, u = np.nonzero(valid)
    z = depth_m[v, u].astype(np.float64)
    if any(intrinsics.distortion) and u.size:
        pixels = np.stack([u, v], axis=1).astype(np.float64).reshape(-1, 1, 2)
        normalised = cv2.undistortPoints(pixels, intrinsics.matrix(), np.array(intrinsics.distortion))
        xn, yn = normalised[:, 0, 0], normalised[:, 0, 1]
        return np.stack([xn * z, yn * z, z], axis=1)
    x = (u - intrinsics.cx) * z / intrinsics.fx
    y = (v - intrinsics.cy) * z / intrinsics.fy
    return np.stack([x, y, z], axis=1)


def project(p_cam: Points, intrinsics: CameraIntrinsics) -> npt.NDArray[np.float64]:
    """Pixel coordinates (u, v) of camera-frame points; N x 2."""
    z = p_cam[:, 2]
    return np.stack(
        [intrinsics.fx * p_cam[:, 0] / z + intrinsics.cx, intrinsics.fy * p_cam[:, 1] / z + intrinsics.cy],
        axis=1,
    )


def _plane_through(points: Points) -> tuple[Vector, float]:
    """Least-squares plane of `points` (total least squares: the normal is the smallest principal axis)."""
    centroid = points.mean(axis=0)
    centred = points - centroid
    _, eigvecs = np.linalg.eigh(centred.T @ centred)
    n = eigvecs[:, 0]
    return n, float(-n @ centroid)


def fit_plane(
    points: Points,
    *,
    rng: np.random.Generator,
    iterations: int = 200,
    threshold_m: float = 0.01,
    threshold_per_m2: float = 0.0,
    max_sample_points: int = 4000,
    refine_iterations: int = 3,
) -> Plane:
    """Robust plane fit: RANSAC on a subsample, then least-squares refinement on the inliers.

    The inlier band grows with depth like the D435's noise, `tol = threshold_m + threshold_per_m2 z²`.
    Refinement re-selects the inliers of all points against the refined plane a few times.
    """
    if points.shape[0] < 3:
        raise PerceptionError(f"{points.shape[0]} points: a plane needs at least 3")
    tol_all = threshold_m + threshold_per_m2 * points[:, 2] ** 2
    if points.shape[0] > max_sample_points:
        pick = rng.choice(points.shape[0], size=max_sample_points, replace=False)
        sample, tol_sample = points[pick], tol_all[pick]
    else:
        sample, tol_sample = points, tol_all
    triples = rng.integers(0, sample.shape[0], size=(iterations, 3))
    a, b, c = sample[triples[:, 0]], sample[triples[:, 1]], sample[triples[:, 2]]
    normals = np.cross(b - a, c - a)  # n ∝ (b - a) × (c - a)
    norms = np.linalg.norm(normals, axis=1)
    ok = norms > 1e-9
    if not np.any(ok):
        raise PerceptionError("every RANSAC sample was degenerate (collinear points)")
    normals, a = normals[ok] / norms[ok, None], a[ok]
    offsets = -np.einsum("ij,ij->i", normals, a)
    residuals = np.abs(sample @ normals.T + offsets)  # S x K
    scores = (residuals < tol_sample[:, None]).sum(axis=0)
    best = int(np.argmax(scores))
    n, d = normals[best], float(offsets[best])
    inliers = np.abs(points @ n + d) < tol_all
    for _ in range(refine_iterations):
        if inliers.sum() < 3:
            raise PerceptionError("the plane lost its inliers during refinement")
        n, d = _plane_through(points[inliers])
        inliers = np.abs(points @ n + d) < tol_all
    return Plane(n=n, d=d, inlier_count=int(inliers.sum()), point_count=int(points.shape[0]))


def orient_towards(plane: Plane, viewpoint: Vector) -> Plane:
    """The same plane with its normal flipped, if needed, to point at `viewpoint` (n · v + d > 0)."""
    if float(plane.n @ viewpoint) + plane.d >= 0.0:
        return plane
    return plane._replace(n=-plane.n, d=-plane.d)


def in_plane_basis(n: Vector, up_hint: Vector) -> tuple[Vector, Vector]:
    """Two unit axes spanning the plane: `e_up` (the hint projected into the plane) and `e_side`."""
    up = up_hint - (up_hint @ n) * n
    if np.linalg.norm(up) < 1e-6:  # the plane faces the hint: any in-plane axis will do
        up = np.cross(n, np.array([1.0, 0.0, 0.0]))
        if np.linalg.norm(up) < 1e-6:
            up = np.cross(n, np.array([0.0, 1.0, 0.0]))
    e_up = up / np.linalg.norm(up)
    return e_up, np.cross(n, e_up)


def handle_point(
    p_cam_handle: Points,
    plane: Plane,
    *,
    front_tolerance_m: float = 0.01,
    front_tolerance_per_m2: float = 0.0,
    trim_fraction: float = 0.01,
    min_points: int = 10,
) -> Vector:
    """The centre of the handle's outermost face, in the frame of the inputs.

    The handle's points stand off the plane by their signed distance h (the plane's normal points at
    the camera). The outermost face is the points within a depth-scaled tolerance of the 95th
    percentile of h; its height is their median, and its in-plane centre the midpoint of the trimmed
    extent (the `trim_fraction` and `1 - trim_fraction` quantiles) along the face's principal axes,
    which is unbiased for a uniformly sampled face and ignores stray points.
    """
    if p_cam_handle.shape[0] < min_points:
        raise PerceptionError(f"{p_cam_handle.shape[0]} handle points: expected at least {min_points}")
    h = plane.signed_distance(p_cam_handle)
    in_front = h > 0.0
    if in_front.sum() < min_points:
        raise PerceptionError("the handle does not stand out in front of the door plane")
    points, h = p_cam_handle[in_front], h[in_front]
    tol = front_tolerance_m + front_tolerance_per_m2 * points[:, 2] ** 2
    front = h > np.quantile(h, 0.95) - tol
    face, h_face = points[front], h[front]
    height = float(np.median(h_face))
    on_plane = face - np.outer(h_face, plane.n)  # projections onto the plane
    centre = on_plane.mean(axis=0)
    centred = on_plane - centre
    _, eigvecs = np.linalg.eigh(centred.T @ centred)
    axes = eigvecs[:, 1:]  # the two in-plane principal axes (the smallest is the normal)
    coords = centred @ axes
    # A pixel covers an area ∝ range³ / |n · p| of a plane, so weight by range³ to sample the face
    # uniformly in area; unweighted quantiles drift towards the side nearer the camera.
    weights = np.linalg.norm(face, axis=1) ** 3
    lo = np.array([weighted_quantile(coords[:, k], weights, trim_fraction) for k in range(2)])
    hi = np.array([weighted_quantile(coords[:, k], weights, 1.0 - trim_fraction) for k in range(2)])
    mid = 0.5 * (lo + hi)  # midpoint of the trimmed extent
    result: Vector = centre + axes @ mid + height * plane.n
    return result


def handle_point_from_mask_centre(
    depth_m: npt.NDArray[np.float32], handle_mask: Mask, intrinsics: CameraIntrinsics, *, min_samples: int = 5
) -> Vector:
    """The paper's nominal grasp point: the handle mask's 2-D centre, back-projected with the median
    depth of the handle pixels nearest to it (the window grows until it holds `min_samples`)."""
    v, u = np.nonzero(handle_mask)
    if u.size == 0:
        raise PerceptionError("the handle mask is empty")
    uc, vc = float(u.mean()), float(v.mean())
    z = depth_m[v, u].astype(np.float64)
    has_depth = np.isfinite(z) & (z > 0.0)
    if has_depth.sum() < min_samples:
        raise PerceptionError(f"{int(has_depth.sum())} handle pixels with depth: expected {min_samples}")
    distance = np.hypot(u - uc, v - vc)[has_depth]
    nearest = np.argsort(distance)[:min_samples]
    zc = float(np.median(z[has_depth][nearest]))
    pixel = np.array([[[uc, vc]]])
    if any(intrinsics.distortion):
        xn, yn = cv2.undistortPoints(pixel, intrinsics.matrix(), np.array(intrinsics.distortion))[0, 0]
    else:
        xn, yn = (uc - intrinsics.cx) / intrinsics.fx, (vc - intrinsics.cy) / intrinsics.fy
    return np.array([xn * zc, yn * zc, zc])


def weighted_quantile(values: npt.NDArray[np.float64], weights: npt.NDArray[np.float64], q: float) -> float:
    """The `q` quantile of `values` under `weights` (linear between the sorted points' mid-masses)."""
    order = np.argsort(values)
    v, w = values[order], weights[order]
    cumulative = np.cumsum(w) - 0.5 * w  # each point sits at the middle of its mass
    return float(np.interp(q * w.sum(), cumulative, v))


def transform_points(T_a_b: Transform, p_b: Points) -> Points:
    """Points from frame b to frame a: p_a = R p_b + t."""
    result: Points = p_b @ T_a_b[:3, :3].T + T_a_b[:3, 3]
    return result


def transform_direction(T_a_b: Transform, v_b: Vector) -> Vector:
    """A direction from frame b to frame a: v_a = R v_b."""
    result: Vector = T_a_b[:3, :3] @ v_b
    return result


def standoff_base_pose(
    p_base: Vector, n_base: Vector, *, standoff_m: float, lateral_offset_m: float = 0.0
) -> Pose2D:
    """Where the base should stand, in the current base frame, to face the door square-on.

    The base origin goes `standoff_m` out from the handle along the door's horizontal normal; its
    heading is against the normal, so the robot's x axis points into the door. `lateral_offset_m`
    puts the handle that far to the robot's left: the base origin moves that far to its right of the
    normal through the handle (for an arm mounted off the base's centre line).
    """
    n_xy = n_base[:2]
    norm = float(np.linalg.norm(n_xy))
    if norm < 1e-6:
        raise PerceptionError("the door normal is vertical: no heading to align to")
    n_xy = n_xy / norm
    forward = -n_xy
    left = np.array([-forward[1], forward[0]])
    xy = p_base[:2] + standoff_m * n_xy - lateral_offset_m * left
    return Pose2D(float(xy[0]), float(xy[1]), math.atan2(forward[1], forward[0]))


def gripper_rotation(n_base: Vector, *, wrist_roll_rad: float = 0.0) -> npt.NDArray[np.float64]:
    """The tool orientation R_base_tool for a grasp against the door: tool z into the door (-n), tool x
    as close to base up as the approach allows, then rolled by `wrist_roll_rad` about tool z."""
    z_tool = -n_base / np.linalg.norm(n_base)
    x_tool, _ = in_plane_basis(z_tool, np.array([0.0, 0.0, 1.0]))
    c, s = math.cos(wrist_roll_rad), math.sin(wrist_roll_rad)
    y_tool = np.cross(z_tool, x_tool)
    x_rolled = c * x_tool + s * y_tool
    y_rolled = np.cross(z_tool, x_rolled)
    return np.stack([x_rolled, y_rolled, z_tool], axis=1)


def rotation_to_quaternion(R: npt.NDArray[np.float64]) -> tuple[float, float, float, float]:
    """Unit quaternion (x, y, z, w) of a rotation matrix (Shepperd's method, stable for every angle)."""
    trace = float(np.trace(R))
    if trace > 0.0:
        s = 2.0 * math.sqrt(trace + 1.0)
        q = (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, 0.25 * s
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s, (R[2, 1] - R[1, 2]) / s
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s, (R[0, 2] - R[2, 0]) / s
    else:
        s = 2.0 * math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s, (R[1, 0] - R[0, 1]) / s
    x, y, z, w = (float(v) for v in q)
    if w < 0.0:  # one hemisphere, so equal rotations compare equal
        x, y, z, w = -x, -y, -z, -w
    return x, y, z, w


def quaternion_to_rotation(q_xyzw: tuple[float, float, float, float]) -> npt.NDArray[np.float64]:
    """Rotation matrix of a quaternion (x, y, z, w); normalises it first."""
    x, y, z, w = np.asarray(q_xyzw, dtype=np.float64) / np.linalg.norm(q_xyzw)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def make_transform(R: npt.NDArray[np.float64], t: Vector) -> Transform:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def invert_transform(T_a_b: Transform) -> Transform:
    """T_b_a = (T_a_b)⁻¹ = [Rᵀ, -Rᵀ t]."""
    R, t = T_a_b[:3, :3], T_a_b[:3, 3]
    return make_transform(R.T, -R.T @ t)


def pose3d_from_transform(T: Transform) -> Pose3D:
    return Pose3D(float(T[0, 3]), float(T[1, 3]), float(T[2, 3]), *rotation_to_quaternion(T[:3, :3]))


def transform_from_pose3d(pose: Pose3D) -> Transform:
    R = quaternion_to_rotation((pose.qx, pose.qy, pose.qz, pose.qw))
    return make_transform(R, np.array([pose.x, pose.y, pose.z]))


def angle_between(a: Vector, b: Vector) -> float:
    """The angle between two directions in rad, computed with atan2 for accuracy at small angles."""
    return math.atan2(float(np.linalg.norm(np.cross(a, b))), float(a @ b))


def rotation_angle(R: npt.NDArray[np.float64]) -> float:
    """The angle of a rotation matrix in rad: cos θ = (tr R - 1) / 2."""
    return math.acos(max(-1.0, min(1.0, (float(np.trace(R)) - 1.0) / 2.0)))
