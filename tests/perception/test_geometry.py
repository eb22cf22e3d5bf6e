"""Unit tests of the grasp geometry on synthetic point sets with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agent.camera.interface import CameraIntrinsics
from agent.perception.geometry import (
    PerceptionError,
    Plane,
    angle_between,
    backproject,
    fit_plane,
    gripper_rotation,
    handle_point,
    handle_point_from_mask_centre,
    invert_transform,
    make_transform,
    orient_towards,
    project,
    quaternion_to_rotation,
    rotation_to_quaternion,
    standoff_base_pose,
    transform_points,
    weighted_quantile,
)

pytestmark = pytest.mark.unit

K = CameraIntrinsics(width=64, height=48, fx=60.0, fy=61.0, cx=31.5, cy=23.5)


def _plane_points(rng: np.random.Generator, n: np.ndarray, d: float, count: int) -> np.ndarray:
    e1 = np.cross(n, [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    uv = rng.uniform(-0.5, 0.5, size=(count, 2))
    return -d * n + uv[:, :1] * e1 + uv[:, 1:] * e2


def test_backproject_then_project_returns_the_pixels() -> None:
    depth = np.full((48, 64), 1.5, np.float32)
    depth[0, 0] = 0.0
    points = backproject(depth, None, K)
    assert points.shape == (48 * 64 - 1, 3)
    uv = project(points, K)
    v, u = np.nonzero(depth > 0)
    np.testing.assert_allclose(uv, np.stack([u, v], 1), atol=1e-9)


def test_backproject_rejects_a_mask_of_another_size() -> None:
    with pytest.raises(PerceptionError):
        backproject(np.ones((48, 64), np.float32), np.ones((10, 10), bool), K)


def test_fit_plane_ignores_forty_percent_outliers() -> None:
    rng = np.random.default_rng(1)
    n_true = np.array([0.2, -0.3, -1.0]) / np.linalg.norm([0.2, -0.3, -1.0])
    inliers = _plane_points(rng, n_true, 1.2, 3000) + rng.normal(scale=0.003, size=(3000, 3))
    outliers = rng.uniform(-1.0, 2.0, size=(2000, 3))
    plane = fit_plane(np.vstack([inliers, outliers]), rng=rng, threshold_m=0.01)
    assert angle_between(plane.n, n_true) < math.radians(0.3) or angle_between(
        -plane.n, n_true
    ) < math.radians(0.3)
    assert plane.inlier_count >= 2900


def test_fit_plane_needs_three_points() -> None:
    with pytest.raises(PerceptionError):
        fit_plane(np.zeros((2, 3)), rng=np.random.default_rng(0))


def test_orient_towards_flips_the_normal_to_face_the_viewpoint() -> None:
    plane = Plane(n=np.array([0.0, 0.0, 1.0]), d=-1.0, inlier_count=1, point_count=1)  # z = 1
    oriented = orient_towards(plane, np.zeros(3))
    np.testing.assert_allclose(oriented.n, [0.0, 0.0, -1.0])
    assert oriented.d == 1.0


def test_handle_point_is_the_centre_of_the_outer_face() -> None:
    rng = np.random.default_rng(2)
    plane = Plane(
        n=np.array([0.0, 0.0, -1.0]), d=1.0, inlier_count=1, point_count=1
    )  # z = 1, facing the camera
    face = np.column_stack([rng.uniform(0.1, 0.22, 800), rng.uniform(-0.05, -0.03, 800), np.full(800, 0.95)])
    side = np.column_stack([np.full(300, 0.22), rng.uniform(-0.05, -0.03, 300), rng.uniform(0.95, 1.0, 300)])
    p = handle_point(np.vstack([face, side]), plane)
    np.testing.assert_allclose(p, [0.16, -0.04, 0.95], atol=0.002)


def test_handle_point_refuses_a_handle_behind_the_door() -> None:
    plane = Plane(n=np.array([0.0, 0.0, -1.0]), d=1.0, inlier_count=1, point_count=1)
    behind = np.column_stack([np.zeros(50), np.zeros(50), np.full(50, 1.1)])
    with pytest.raises(PerceptionError):
        handle_point(behind, plane)


def test_weighted_quantile_with_equal_weights_is_the_median() -> None:
    values = np.array([3.0, 1.0, 2.0])
    assert weighted_quantile(values, np.ones(3), 0.5) == pytest.approx(2.0)


def test_standoff_pose_stands_on_the_normal_facing_the_door() -> None:
    p_base = np.array([2.0, 1.0, 1.0])
    n_base = np.array([-1.0, 0.0, 0.0])  # the door faces back at the robot
    pose = standoff_base_pose(p_base, n_base, standoff_m=0.7)
    assert pose.x == pytest.approx(1.3)
    assert pose.y == pytest.approx(1.0)
    assert pose.yaw == pytest.approx(0.0)


def test_standoff_pose_lateral_offset_puts_the_handle_on_the_robots_left() -> None:
    pose = standoff_base_pose(
        np.array([2.0, 0.0, 1.0]), np.array([-1.0, 0.0, 0.0]), standoff_m=0.7, lateral_offset_m=0.2
    )
    assert pose.y == pytest.approx(-0.2)  # the base stands right of the handle so the handle is on its left


def test_gripper_rotation_points_the_tool_into_the_door() -> None:
    n_base = np.array([-math.cos(0.3), -math.sin(0.3), 0.0])
    R = gripper_rotation(n_base)
    np.testing.assert_allclose(R[:, 2], -n_base, atol=1e-12)
    np.testing.assert_allclose(R[:, 0], [0.0, 0.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)


def test_quaternion_round_trip() -> None:
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        R = quaternion_to_rotation((q[0], q[1], q[2], q[3]))
        np.testing.assert_allclose(quaternion_to_rotation(rotation_to_quaternion(R)), R, atol=1e-12)


def test_invert_transform_composes_to_identity() -> None:
    T = make_transform(quaternion_to_rotation((0.1, 0.2, 0.3, 0.9)), np.array([1.0, -2.0, 0.5]))
    p = np.array([[0.3, 0.4, 0.5]])
    np.testing.assert_allclose(transform_points(invert_transform(T), transform_points(T, p)), p, atol=1e-12)


def test_backproject_undoes_lens_distortion() -> None:
    import cv2

    distorted = CameraIntrinsics(
        width=64, height=48, fx=60.0, fy=61.0, cx=31.5, cy=23.5, distortion=(0.1, -0.05, 0, 0, 0)
    )
    p_cam = np.array([[0.2, -0.1, 1.0]])
    uv, _ = cv2.projectPoints(
        p_cam, np.zeros(3), np.zeros(3), distorted.matrix(), np.array(distorted.distortion)
    )
    u, v = uv[0, 0]
    depth = np.zeros((48, 64), np.float32)
    mask = np.zeros((48, 64), bool)
    # a pixel-exact check: put the point's depth at the nearest pixel and compare that pixel's ray
    iu, iv = round(u), round(v)
    depth[iv, iu] = 1.0
    mask[iv, iu] = True
    point = backproject(depth, mask, distorted)[0]
    ray_uv, _ = cv2.projectPoints(
        point[None, :], np.zeros(3), np.zeros(3), distorted.matrix(), np.array(distorted.distortion)
    )
    np.testing.assert_allclose(ray_uv[0, 0], [iu, iv], atol=1e-6)


def test_mask_centre_point_back_projects_the_centre_pixel() -> None:
    depth = np.zeros((48, 64), np.float32)
    mask = np.zeros((48, 64), bool)
    mask[20:27, 40:45] = True  # centre pixel (42, 23)
    depth[mask] = 0.8
    p = handle_point_from_mask_centre(depth, mask, K)
    np.testing.assert_allclose(p, [(42 - 31.5) * 0.8 / 60.0, (23 - 23.5) * 0.8 / 61.0, 0.8], atol=1e-12)
