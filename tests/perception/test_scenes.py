"""The test renderer itself: a box lands on the pixels the pinhole model predicts (sub-pixel, on average)."""

from __future__ import annotations

import numpy as np
import pybullet as pb
import pytest

from agent.camera.interface import CameraIntrinsics
from tests.perception.scenes import look_at, render

pytestmark = pytest.mark.sim


def test_rendered_box_centre_matches_the_pinhole_projection() -> None:
    K = CameraIntrinsics(width=128, height=96, fx=110.0, fy=110.0, cx=63.5, cy=47.5)
    client = pb.connect(pb.DIRECT)
    try:
        shape = pb.createVisualShape(pb.GEOM_BOX, halfExtents=[0.01, 0.1, 0.1], physicsClientId=client)
        body = pb.createMultiBody(0, -1, shape, [1.01, 0.0, 0.0], physicsClientId=client)
        T_world_cam = look_at(np.zeros(3), np.array([1.0, 0.0, 0.0]))
        rng = np.random.default_rng(0)
        offsets = []
        for _ in range(20):
            y, z = rng.uniform(-0.15, 0.15, 2)
            pb.resetBasePositionAndOrientation(body, [1.01, y, z], [0, 0, 0, 1], physicsClientId=client)
            _, _, labels = render(client, T_world_cam, K)
            v, u = np.nonzero(labels == body)
            offsets.append((u.mean() - (K.fx * -y + K.cx), v.mean() - (K.fy * -z + K.cy)))
    finally:
        pb.disconnect(client)
    np.testing.assert_allclose(np.mean(offsets, axis=0), [0.0, 0.0], atol=0.15)
