"""A PartNet-Mobility door whose lever has a joint of its own loads as category A (`harness.partnet`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pybullet as p
import pytest

from agent.types import Pose2D, PrimitiveType
from harness.partnet import LEVER_UNLATCH_RAD, PartNetError, load_partnet
from harness.world import SimWorld
from tests.sim.conftest import expert_trial
from tests.sim.partnet_fixture import (
    DOOR_SCALE,
    LEAF_WIDTH,
    LEVER_HUB,
    LEVER_LENGTH,
    LEVER_TRAVEL,
    MIRRORED_HUB_Y,
    one_demo,
    write_door,
)

pytestmark = [pytest.mark.sim]


def _hub_from_hinge_m(lever_sign: float) -> float:
    """Real metres: link_0's frame is on the hinge, the hub at LEVER_HUB (mirrored: MIRRORED_HUB_Y) in it."""
    return abs(LEVER_HUB[1] if lever_sign > 0 else MIRRORED_HUB_Y) * DOOR_SCALE


def _run(world: SimWorld, seconds: float) -> None:
    for _ in range(round(seconds / world.config.dt)):
        world.step()


@pytest.mark.parametrize(
    ("lever_sign", "points", "turn"),
    [(1.0, "right", "cw"), (-1.0, "left", "ccw")],
    ids=["points-to-the-hinge", "points-to-the-free-edge"],
)
def test_a_leaf_with_a_lever_joint_is_category_a(
    tmp_path: Path, lever_sign: float, points: str, turn: str
) -> None:
    spec = load_partnet(write_door(tmp_path / "Door" / "0001", lever_sign=lever_sign))
    assert (spec.category, spec.kind, spec.hinge_side) == ("A", "door", "right")
    # Seen from the robot the hinge is on the right; a bar pointing at it points right and is pressed
    # down clockwise, the mirrored one points left and turns counter-clockwise.
    assert (spec.lever_points, spec.turn) == (points, turn)
    assert spec.width == pytest.approx(LEAF_WIDTH * DOOR_SCALE, abs=0.01)
    assert spec.width - spec.handle_inset == pytest.approx(_hub_from_hinge_m(lever_sign), abs=0.01)
    assert spec.handle_height == pytest.approx(LEVER_HUB[2] * DOOR_SCALE, abs=0.01)
    assert spec.handle_length == pytest.approx(LEVER_LENGTH * DOOR_SCALE, abs=0.015)
    assert spec.unlatch_angle == pytest.approx(LEVER_UNLATCH_RAD)
    assert spec.handle_travel == pytest.approx(LEVER_TRAVEL)
    assert spec.mesh is not None
    assert spec.mesh.handle_link != spec.mesh.leaf_link  # the lever's own link is the handle
    assert spec.mesh.locked == ()  # the lever is the handle, not a locked part


def test_the_latch_holds_the_leaf_until_the_lever_turns(tmp_path: Path) -> None:
    spec = load_partnet(write_door(tmp_path / "Door" / "0001"))
    world = SimWorld(spec, start_pose=Pose2D(-1.0, 0.0, 0.0))
    try:
        assert world.latched
        assert world.handle_angle() == pytest.approx(0.0)
        centre, _, _ = world.handle_axis_world()
        for _ in range(round(1.0 / world.config.dt)):  # 60 N pulling the handle towards the robot
            p.applyExternalForce(
                world.obj,
                world.leaf_link,
                [-60.0, 0.0, 0.0],
                list(centre),
                p.WORLD_FRAME,
                physicsClientId=world.cid,
            )
            world.step()
        assert abs(world.opening()) < 0.01
        p.resetJointState(
            world.obj, world.handle_link, spec.unlatch_angle + 0.05, 0.0, physicsClientId=world.cid
        )
        world.step()
        assert not world.latched
        _run(world, 2.0)  # let go: the lever's spring turns it back to rest
        assert world.handle_angle() < 0.1
    finally:
        world.close()


@pytest.mark.parametrize("lever_sign", [1.0, -1.0], ids=["points-to-the-hinge", "points-to-the-free-edge"])
def test_the_expert_unlatches_and_opens_the_door(tmp_path: Path, lever_sign: float) -> None:
    folder = write_door(tmp_path / "Door" / "0001", lever_sign=lever_sign)
    outcome = expert_trial(f"partnet:{folder}", seed=0)
    assert outcome.success, outcome
    assert outcome.safety_event is None


def test_the_grasp_target_is_the_lever_in_its_own_link(tmp_path: Path) -> None:
    spec = load_partnet(write_door(tmp_path / "Door" / "0001"))
    world = SimWorld(spec, start_pose=Pose2D(-1.0, 0.0, 0.0))
    try:
        best = np.asarray(world.best_grasp_world())
        p.resetJointState(world.obj, world.handle_link, 0.6, 0.0, physicsClientId=world.cid)
        centre, direction, _ = world.handle_axis_world()
        # The hub stays on the lever's axis while the bar turns with its link (about x, the normal).
        assert np.asarray(world.best_grasp_world()) == pytest.approx(best, abs=0.005)
        assert abs(float(direction[2])) == pytest.approx(np.sin(0.6), abs=0.05)
        assert float(centre[2]) != pytest.approx(float(best[2]), abs=0.01)
    finally:
        world.close()


def test_a_handle_that_turns_about_its_middle_is_refused_as_a_knob(tmp_path: Path) -> None:
    with pytest.raises(PartNetError, match="knob"):
        load_partnet(write_door(tmp_path / "Door" / "0001", centred=True))


def test_demos_of_the_door_record_its_unlock_then_open(tmp_path: Path) -> None:
    name = f"partnet:{write_door(tmp_path / 'Door' / '0001')}"
    episode = one_demo(name, tmp_path / "demos")
    assert episode.object_id == name
    assert episode.success is True
    assert episode.types == (PrimitiveType.UNLOCK, PrimitiveType.OPEN)
