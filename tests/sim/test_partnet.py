"""PartNet-Mobility objects through `harness.partnet`, on a fixture object the tests write."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pybullet as p
import pytest

from agent.cli import main
from agent.types import Pose2D
from harness.backend import open_sim_robot, world_of
from harness.catalogue import get_object
from harness.partnet import PartNetError, PartNetOptions, load_partnet
from harness.world import SimWorld
from tests.sim.conftest import expert_trial
from tests.sim.partnet_fixture import (
    DOOR_HANDLE,
    DOOR_HEIGHT,
    DOOR_WIDTH,
    DRAWER_HANDLE,
    SCALE,
    one_demo,
    write_object,
)

pytestmark = [pytest.mark.sim]


@pytest.fixture
def folder(tmp_path: Path) -> Path:
    return write_object(tmp_path / "StorageFurniture" / "0001")


def _world(spec_folder: Path, link: str | None = None) -> SimWorld:
    spec = load_partnet(spec_folder, PartNetOptions(link=link))
    return SimWorld(spec, start_pose=Pose2D(-1.0, 0.0, 0.0))


def test_default_is_the_largest_leaf_a_hinged_door(folder: Path) -> None:
    spec = load_partnet(folder)
    assert spec.category == "C"
    assert spec.mesh is not None
    assert spec.mesh.source.endswith(":link_0")


def test_a_named_link_picks_the_drawer(folder: Path) -> None:
    spec = load_partnet(folder, PartNetOptions(link="link_1"))
    assert spec.category == "D"
    assert spec.kind == "drawer"


def test_an_unknown_link_names_the_choices(folder: Path) -> None:
    with pytest.raises(PartNetError, match="link_0"):
        load_partnet(folder, PartNetOptions(link="link_9"))


def test_scaled_to_the_real_height_of_a_low_cabinet(folder: Path) -> None:
    spec = load_partnet(folder)
    assert spec.width == pytest.approx(DOOR_WIDTH * SCALE, abs=0.01)
    assert spec.height == pytest.approx(DOOR_HEIGHT * SCALE, abs=0.01)


@pytest.mark.parametrize(
    ("link", "where", "vertical"), [("link_0", DOOR_HANDLE, True), ("link_1", DRAWER_HANDLE, False)]
)
def test_handle_found_where_the_fixture_put_it(
    folder: Path, link: str, where: tuple[float, float, float], vertical: bool
) -> None:
    world = _world(folder, link)
    try:
        centre, direction, _ = world.handle_axis_world()
        expected = world.object_point_world(world.leaf_link, tuple(v * SCALE for v in where))  # type: ignore[arg-type]
        assert np.linalg.norm(centre - expected) < 0.01
        assert bool(abs(direction[2]) > 0.95) == vertical
    finally:
        world.close()


def test_placed_facing_the_robot_at_the_spec_grasp_point(folder: Path) -> None:
    spec = load_partnet(folder)
    world = SimWorld(spec, start_pose=Pose2D(-1.0, 0.0, 0.0))
    try:
        centre, _, _ = world.handle_axis_world()
        assert np.allclose(centre, spec.nominal_grasp_point(), atol=0.01)
        assert np.allclose(world.leaf_normal_world(), (-1.0, 0.0, 0.0), atol=0.02)
    finally:
        world.close()


def test_other_joints_stay_locked_when_pushed(folder: Path) -> None:
    world = _world(folder, "link_1")
    try:
        assert world.spec.mesh is not None
        ((door, closed),) = world.spec.mesh.locked
        for _ in range(120):
            p.applyExternalForce(
                world.obj, door, (-40.0, 0.0, 0.0), (0.0, 0.0, 0.8), p.WORLD_FRAME, physicsClientId=world.cid
            )
            world.step()
        assert abs(p.getJointState(world.obj, door, physicsClientId=world.cid)[0] - closed) < 0.01
    finally:
        world.close()


def test_success_is_read_from_the_chosen_joint(folder: Path) -> None:
    name = f"partnet:{folder}:link_1"
    with open_sim_robot(object_id=name, seed=0) as robot:
        world = world_of(robot)
        assert robot.sim is not None
        assert not robot.sim.object_success()
        p.resetJointState(world.obj, world.leaf_link, 0.2, physicsClientId=world.cid)
        assert robot.sim.object_success()


def test_get_object_resolves_partnet_names_and_refuses_a_missing_folder(tmp_path: Path, folder: Path) -> None:
    assert get_object(f"partnet:{folder}").category == "C"
    with pytest.raises(KeyError, match="no such folder"):
        get_object(f"partnet:{tmp_path / 'absent'}")


@pytest.mark.parametrize("link", ["link_0", "link_1"])
def test_the_expert_opens_the_fixture(folder: Path, link: str) -> None:
    outcome = expert_trial(f"partnet:{folder}:{link}", seed=0)
    assert outcome.success, outcome


def test_sim_show_draws_a_partnet_object(
    folder: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "show.png"
    assert main(["sim", "show", "--object", f"partnet:{folder}:link_0", "--out", str(out)]) == 0
    assert cv2.imread(str(out)) is not None
    assert "success" in capsys.readouterr().out


def test_demos_writes_an_episode_of_a_partnet_object(folder: Path, tmp_path: Path) -> None:
    name = f"partnet:{folder}:link_1"
    episode = one_demo(name, tmp_path / "demos")
    assert episode.object_id == name
    assert episode.success is True
