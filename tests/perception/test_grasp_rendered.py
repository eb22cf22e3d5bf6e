"""The grasp geometry on rendered pybullet scenes with D435-like depth noise, against the scene's truth."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agent.perception.geometry import PerceptionError, angle_between
from agent.perception.grasp import PerceptionConfig, perceive_grasp, perceive_grasp_target
from agent.perception.segmentation import SegmentationMasks
from tests.perception.scenes import CATEGORIES, Category, render_scene

pytestmark = pytest.mark.sim

CONFIG = PerceptionConfig()

# One view per category at the ends of the required ranges: near and square-on, far and oblique.
VIEWS = [
    ("A", 0.6, 0.0),
    ("B", 1.5, math.radians(40)),
    ("C", 1.0, math.radians(-30)),
    ("D", 1.2, math.radians(40)),
]


@pytest.mark.parametrize(("category", "distance_m", "angle_rad"), VIEWS)
def test_normal_and_handle_point_match_the_scene(
    category: Category, distance_m: float, angle_rad: float
) -> None:
    scene = render_scene(category, distance_m=distance_m, angle_rad=angle_rad, seed=11)
    masks = SegmentationMasks(door=scene.door_mask, handle=scene.handle_mask, source="ground_truth")
    result = perceive_grasp(scene.frame, masks, scene.truth.T_base_cam, CONFIG)
    assert math.degrees(angle_between(result.n_base, scene.truth.n_base_door)) < 2.0
    assert np.linalg.norm(result.p_base - scene.truth.p_base_handle) < 0.015
    assert result.target.source == "perception"


def test_base_goal_faces_the_door_at_the_standoff() -> None:
    scene = render_scene("A", distance_m=1.0, angle_rad=math.radians(25), seed=5)
    masks = SegmentationMasks(door=scene.door_mask, handle=scene.handle_mask, source="ground_truth")
    result = perceive_grasp(scene.frame, masks, scene.truth.T_base_cam, CONFIG)
    goal_xy = np.array([result.base_goal.x, result.base_goal.y])
    expected_xy = scene.truth.p_base_handle[:2] + CONFIG.standoff_m * scene.truth.n_base_door[:2]
    assert np.linalg.norm(goal_xy - expected_xy) < 0.02
    door_yaw = math.atan2(-scene.truth.n_base_door[1], -scene.truth.n_base_door[0])
    assert abs(math.remainder(result.base_goal.yaw - door_yaw, math.tau)) < math.radians(2)


def test_grasp_target_refuses_a_frame_without_depth() -> None:
    scene = render_scene("B", distance_m=1.0, angle_rad=0.0, seed=6)
    blind = scene.frame._replace(depth_m=np.zeros_like(scene.frame.depth_m))
    masks = SegmentationMasks(door=scene.door_mask, handle=scene.handle_mask, source="ground_truth")
    with pytest.raises(PerceptionError):
        perceive_grasp_target(blind, masks, scene.truth.T_base_cam, CONFIG)


def test_every_category_is_covered_by_the_views() -> None:
    assert {view[0] for view in VIEWS} == set(CATEGORIES)


def test_mask_centre_method_lands_on_a_knob() -> None:
    scene = render_scene("B", distance_m=1.0, angle_rad=0.0, seed=9)
    masks = SegmentationMasks(door=scene.door_mask, handle=scene.handle_mask, source="ground_truth")
    config = PerceptionConfig(handle_method="mask_centre")
    result = perceive_grasp(scene.frame, masks, scene.truth.T_base_cam, config)
    assert np.linalg.norm(result.p_base - scene.truth.p_base_handle) < 0.015
