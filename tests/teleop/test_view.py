"""The live view marks the perceived handle and where G(g) puts the hook, where the camera sees them."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from agent.camera.interface import CameraIntrinsics, RGBDFrame
from agent.teleop.view import live_view_png
from agent.types import GraspTarget

pytestmark = pytest.mark.unit


def test_the_live_view_draws_the_hook_point_green_where_it_projects() -> None:
    k = CameraIntrinsics(width=128, height=128, fx=100.0, fy=100.0, cx=64.0, cy=64.0)
    frame = RGBDFrame(0, 0, np.zeros((128, 128, 3), np.uint8), np.zeros((128, 128), np.float32), k)
    T_base_cam = np.eye(4)  # the camera at the base origin looking along base z, for the test's sake
    target = GraspTarget(p_base=(0.0, 0.0, 1.0), n_base=(0.0, 0.0, -1.0), source="test")
    png = live_view_png(frame, target, (0.2, 0.0, 1.0), (0.0, 0.5, 0.0), T_base_cam)
    image = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    assert image.shape[:2] == (512, 512)
    # u = 100 * 0.2 / 1 + 64 = 84 px of 128, scaled by 4 (pixel centres): x about 338, y about 258
    b, g, r = image[258, 338]
    assert (int(g) > 150, int(r) < 100, int(b) < 100) == (True, True, True)
