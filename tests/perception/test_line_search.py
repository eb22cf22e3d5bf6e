"""`first_surface_along`: the first point of a base-frame line that lies on a surface the depth shows."""

from __future__ import annotations

import numpy as np
import pytest

from agent.camera.interface import CameraIntrinsics
from agent.perception.geometry import make_transform
from agent.perception.line_search import first_surface_along

pytestmark = [pytest.mark.unit]

K = CameraIntrinsics(width=128, height=128, fx=90.0, fy=90.0, cx=63.5, cy=63.5)
# Camera at the base origin looking along base +x (optical z = base x, x = -y, y = -z).
R_BASE_CAM = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
T_BASE_CAM = make_transform(R_BASE_CAM, np.zeros(3))


def _wall_at(x_m: float) -> np.ndarray:
    """A depth image of a wall square to the camera, x_m ahead (optical depth x_m at every pixel)."""
    return np.full((K.height, K.width), x_m, dtype=np.float32)


def test_a_line_towards_a_wall_stops_on_it() -> None:
    # From 0.3 m to 1.5 m ahead, a little off the optical axis; the wall stands at 1.0 m.
    hit = first_surface_along(
        _wall_at(1.0), K, T_BASE_CAM, np.array([0.3, 0.05, -0.05]), np.array([1.5, 0.05, -0.05])
    )
    assert hit is not None
    assert float(hit.p_base[0]) == pytest.approx(1.0, abs=0.02)
    assert hit.distance_m == pytest.approx(0.7, abs=0.02)


def test_marching_inwards_from_the_far_end_finds_the_nearest_surface_on_the_way() -> None:
    depth = _wall_at(1.2)
    depth[60:68, 60:68] = 0.8  # something nearer around the optical axis: the handle on the line
    hit = first_surface_along(depth, K, T_BASE_CAM, np.array([0.5, 0.0, 0.0]), np.array([1.4, 0.0, 0.0]))
    assert hit is not None
    assert float(hit.p_base[0]) == pytest.approx(0.8, abs=0.02)


def test_points_hidden_behind_something_nearer_are_skipped_not_taken() -> None:
    # An arm 0.3 m ahead hides the line's pixels: no sample agrees with it, and the wall is not seen.
    depth = _wall_at(1.0)
    depth[40:90, 40:90] = 0.3
    assert (
        first_surface_along(depth, K, T_BASE_CAM, np.array([0.6, 0.0, 0.0]), np.array([1.4, 0.0, 0.0]))
        is None
    )


def test_no_surface_and_no_depth_give_none() -> None:
    line = (np.array([0.4, 0.0, 0.0]), np.array([0.9, 0.0, 0.0]))
    assert first_surface_along(_wall_at(2.0), K, T_BASE_CAM, *line) is None  # only air on the line
    assert first_surface_along(np.zeros((K.height, K.width), np.float32), K, T_BASE_CAM, *line) is None


def test_a_line_behind_the_camera_or_off_the_image_is_not_looked_at() -> None:
    assert (
        first_surface_along(
            _wall_at(1.0), K, T_BASE_CAM, np.array([-1.0, 0.0, 0.0]), np.array([-0.2, 0.0, 0.0])
        )
        is None
    )
    assert (
        first_surface_along(
            _wall_at(1.0), K, T_BASE_CAM, np.array([1.0, 5.0, 0.0]), np.array([1.0, 6.0, 0.0])
        )
        is None
    )
