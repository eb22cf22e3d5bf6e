"""The depth-plane fallback's low-resolution setting on the harness's own 128 x 128 frames.

`sim128_frames.npz` holds noise-free depth (1 mm steps) and labels of one object per category, as
`harness.experiments.simrobot.open_practice_robot(<id>, 0)` rendered them at harness commit 5cff242
with `camera.depth_noise = False`; the tests add the D435's noise, sigma_z = 0.0042 z². (The harness's
own noise was about 4 x that until it took the depth imager's focal length, 0.0047 z² now; the stored
frames hold no noise, so that change does not touch them. See docs/experiments.md.)

`sim128_side_planes.npz` holds two more start frames, made the same way at commit e12fd43, where an
upright plane other than the door's carries a blob that passes for a handle: C1 at seed 1 (the wall
behind the cabinet, with the cabinet's top edge 0.6 m from the knob, was the best supported plane) and
C2 at seed 0 (a side wall seen at 57 deg, nearer to the camera than the fridge door).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from agent.camera.interface import CameraIntrinsics, RGBDFrame
from agent.perception.depth_plane import DepthPlaneConfig, DepthPlaneSegmenter
from agent.perception.geometry import PerceptionError, angle_between, make_transform, quaternion_to_rotation
from agent.perception.grasp import PerceptionConfig, perceive_grasp
from agent.perception.segmentation import SegmentationMasks

pytestmark = pytest.mark.unit

FRAMES = Path(__file__).with_name("sim128_frames.npz")
SIDE_PLANE_FRAMES = Path(__file__).with_name("sim128_side_planes.npz")
# calibration/sim/camera.toml, written out so that a change there does not move this fixture
K = CameraIntrinsics(width=128, height=128, fx=93.12057783503649, fy=93.12057783503649, cx=64.0, cy=63.0)
T_BASE_CAM = make_transform(
    quaternion_to_rotation(
        (-0.5691046052048208, 0.5691046052048208, -0.41966647273122154, 0.41966647273122154)
    ),
    np.array([0.05, 0.0, 1.35]),
)
LEAF, HANDLE = 3, 4  # harness.render.LABELS


def _frame(object_id: str, seed: int, path: Path = FRAMES) -> tuple[RGBDFrame, np.ndarray]:
    with np.load(path) as data:
        depth = data[f"{object_id}_depth_mm"].astype(np.float64) * 1e-3
        labels = data[f"{object_id}_labels"]
    rng = np.random.default_rng(seed)
    noisy = np.where(depth > 0, depth + rng.standard_normal(depth.shape) * 0.0042 * depth**2, 0.0)
    frame = RGBDFrame(
        stamp_ns=1,
        seq=1,
        rgb=np.zeros((K.height, K.width, 3), np.uint8),
        depth_m=noisy.astype(np.float32),
        intrinsics=K,
    )
    return frame, labels


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize(
    ("object_id", "path"),
    [
        ("A1", FRAMES),
        ("B1", FRAMES),
        ("C2", FRAMES),
        ("D1", FRAMES),
        ("C1_seed1", SIDE_PLANE_FRAMES),  # the wall behind is the best supported plane: the nearest wins
        ("C2_seed0", SIDE_PLANE_FRAMES),  # a side wall is nearer: it does not face the robot
    ],
)
def test_low_resolution_setting_finds_the_handle_on_harness_frames(
    object_id: str, path: Path, seed: int
) -> None:
    frame, labels = _frame(object_id, seed, path)
    truth = labels == HANDLE
    with DepthPlaneSegmenter(T_BASE_CAM, DepthPlaneConfig.low_resolution()) as segmenter:
        masks = segmenter.segment(frame)
    iou = (masks.handle & truth).sum() / (masks.handle | truth).sum()
    assert iou > 0.4, f"handle IoU {iou:.2f}"
    # The grasp from these masks is the grasp from the true masks (a drawer's front is flush with its
    # carcass, so the door mask may take in the carcass: the plane is the same).
    config = PerceptionConfig()
    found = perceive_grasp(frame, masks, T_BASE_CAM, config)
    true_masks = SegmentationMasks(door=labels == LEAF, handle=truth, source="labels")
    expected = perceive_grasp(frame, true_masks, T_BASE_CAM, config)
    assert math.degrees(angle_between(found.n_base, expected.n_base)) < 2.0
    assert np.linalg.norm(found.p_base - expected.p_base) < 0.01


def test_low_resolution_setting_keeps_the_default_bands() -> None:
    low, default = DepthPlaneConfig.low_resolution(), DepthPlaneConfig()
    assert (low.min_protrusion_m, low.max_protrusion_m) == (
        default.min_protrusion_m,
        default.max_protrusion_m,
    )
    assert (low.plane_threshold_m, low.plane_threshold_per_m2) == (
        default.plane_threshold_m,
        default.plane_threshold_per_m2,
    )


def test_a_plane_that_does_not_face_the_camera_is_not_a_door() -> None:
    frame, _ = _frame("C2_seed0", 0, SIDE_PLANE_FRAMES)  # the fridge door faces the camera within 4 deg
    strict = dataclasses.replace(DepthPlaneConfig.low_resolution(), max_door_yaw_rad=math.radians(0.5))
    with (
        DepthPlaneSegmenter(T_BASE_CAM, strict) as segmenter,
        pytest.raises(PerceptionError, match="deg off facing the camera is no door"),
    ):
        segmenter.segment(frame)


def test_door_yaw_bound_is_validated() -> None:
    with pytest.raises(ValueError, match="max_door_yaw_rad"):
        DepthPlaneConfig(max_door_yaw_rad=0.0)
