"""A tiny object in PartNet-Mobility's layout, written by the tests (never the dataset's files).

A carcass of boxes with a hinged door (a vertical bar handle that only its geometry marks) and a
drawer above-right of it (a horizontal bar in a visual named `handle-3`, as the dataset names
parts). Dataset units (1.0 tall, a low StorageFurniture: 0.88 m real); its front faces +x, so the
loader must turn it round to face the robot.
"""

from __future__ import annotations

import json
from pathlib import Path

RAW_HEIGHT = 1.0
REAL_HEIGHT_M = 0.88  # harness.partnet.REAL_HEIGHT_M["StorageFurniture"], low
SCALE = REAL_HEIGHT_M / RAW_HEIGHT
DOOR_WIDTH = 0.3
DOOR_HEIGHT = 0.53
# Handle bar centres in their leaf link's frame (dataset units).
DOOR_HANDLE = (0.03, -0.26, 0.85)  # link_0's frame sits on the hinge, (0.27, 0.3, 0)
DRAWER_HANDLE = (0.30, -0.15, 0.89)  # link_1's frame is the base's


def _box(name: str, size: tuple[float, float, float], xyz: tuple[float, float, float]) -> str:
    s = " ".join(f"{v:g}" for v in size)
    o = " ".join(f"{v:g}" for v in xyz)
    geom = f'<origin xyz="{o}"/><geometry><box size="{s}"/></geometry>'
    return f'<visual name="{name}">{geom}</visual><collision>{geom}</collision>'


def write_object(folder: Path) -> Path:
    """Write mobility.urdf, semantics.txt and meta.json into `folder`; returns it."""
    folder.mkdir(parents=True, exist_ok=True)
    hx, hy, hz = DOOR_HANDLE
    dx, dy, dz = DRAWER_HANDLE
    body = _box("carcass-1", (0.5, 0.7, RAW_HEIGHT), (0.0, 0.0, RAW_HEIGHT / 2))
    door = (
        _box("door_surface-2", (0.02, DOOR_WIDTH, DOOR_HEIGHT), (-0.01, -0.15, 0.45 + DOOR_HEIGHT / 2))
        + _box("bar", (0.015, 0.015, 0.14), (hx, hy, hz))
        + _box("foot_a", (0.023, 0.012, 0.012), (0.0115, hy, hz + 0.06))
        + _box("foot_b", (0.023, 0.012, 0.012), (0.0115, hy, hz - 0.06))
    )
    drawer = (
        _box("drawer_front-4", (0.02, 0.3, 0.18), (0.26, -0.15, 0.89))
        + _box("drawer_box-5", (0.4, 0.28, 0.02), (0.05, -0.15, 0.81))
        + _box("handle-3", (0.015, 0.12, 0.015), (dx, dy, dz))
        + _box("handle-3", (0.023, 0.012, 0.012), (0.2815, dy - 0.05, dz))
        + _box("handle-3", (0.023, 0.012, 0.012), (0.2815, dy + 0.05, dz))
    )
    urdf = f"""<?xml version="1.0" ?>
<robot name="partnet_fixture">
  <link name="base"/>
  <link name="link_2">{body}</link>
  <joint name="joint_2" type="fixed">
    <origin xyz="0 0 0"/><child link="link_2"/><parent link="base"/>
  </joint>
  <link name="link_0">{door}</link>
  <joint name="joint_0" type="revolute">
    <origin xyz="0.27 0.3 0"/><axis xyz="0 0 1"/>
    <child link="link_0"/><parent link="link_2"/>
    <limit lower="0.0" upper="2.0"/>
  </joint>
  <link name="link_1">{drawer}</link>
  <joint name="joint_1" type="prismatic">
    <origin xyz="0 0 0"/><axis xyz="1 0 0"/>
    <child link="link_1"/><parent link="link_2"/>
    <limit lower="0" upper="0.4"/>
  </joint>
</robot>
"""
    (folder / "mobility.urdf").write_text(urdf)
    (folder / "semantics.txt").write_text(
        "link_0 hinge rotation_door\nlink_1 slider drawer\nlink_2 heavy furniture_body\n"
    )
    (folder / "meta.json").write_text(json.dumps({"model_cat": "StorageFurniture", "anno_id": "fixture"}))
    return folder


# A door in its frame with a lever on a joint of its own (the dataset's Door layout: link_0 the leaf,
# link_1 the static frame, link_2 the lever, child of the leaf). Dataset units, 1.0 tall (a Door is
# 2.0 m real); the front faces +x. Seen from the front the hinge is on the right at y = +0.22, and the
# lever's hub sits near the free edge with its bar pointing back towards the hinge (+y).
DOOR_RAW_HEIGHT = 1.0
DOOR_SCALE = 2.0  # harness.partnet.REAL_HEIGHT_M["Door"]
LEAF_WIDTH = 0.42
LEVER_HUB = (0.0, -0.385, 0.5)  # link_2's frame in link_0's (which sits on the hinge)
MIRRORED_HUB_Y = -0.30  # a bar pointing to the free edge needs its hub further in to stay on the leaf
LEVER_LENGTH = 0.06
LEVER_STANDOFF = 0.028  # from the leaf's face to the bar's axis
LEVER_TRAVEL = 1.2  # rad, from rest (its lower limit)


def write_door(folder: Path, *, lever_sign: float = 1.0, centred: bool = False) -> Path:
    """A door with a lever in the dataset's layout; `lever_sign` -1 mirrors the lever about its hub
    (its bar points to the free edge, its hub at `MIRRORED_HUB_Y`) and reverses its joint, so pressing
    it down still opens.
    `centred` puts the bar's middle on the hub instead: a handle that turns like a knob."""
    folder.mkdir(parents=True, exist_ok=True)
    half = LEAF_WIDTH / 2 + 0.01
    frame = (
        _box("frame_post_a", (0.06, 0.04, DOOR_RAW_HEIGHT), (0.0, half + 0.02, DOOR_RAW_HEIGHT / 2))
        + _box("frame_post_b", (0.06, 0.04, DOOR_RAW_HEIGHT), (0.0, -half - 0.02, DOOR_RAW_HEIGHT / 2))
        + _box("frame_lintel", (0.06, 2 * half + 0.08, 0.03), (0.0, 0.0, DOOR_RAW_HEIGHT - 0.015))
    )
    leaf = _box("surface_board", (0.02, LEAF_WIDTH, 0.96), (-0.01, -LEAF_WIDTH / 2, 0.49))
    s = lever_sign
    bar_y = 0.0 if centred else s * LEVER_LENGTH / 2
    lever = (
        _box("rosette", (0.006, 0.03, 0.03), (0.003, 0.0, 0.0))
        + _box("neck", (LEVER_STANDOFF, 0.008, 0.008), (LEVER_STANDOFF / 2, 0.0, 0.0))
        + _box("lever_bar", (0.008, LEVER_LENGTH, 0.009), (LEVER_STANDOFF, bar_y, 0.0))
    )
    hx, hy, hz = LEVER_HUB if lever_sign > 0 else (LEVER_HUB[0], MIRRORED_HUB_Y, LEVER_HUB[2])
    urdf = f"""<?xml version="1.0" ?>
<robot name="partnet_door_fixture">
  <link name="base"/>
  <link name="link_1">{frame}</link>
  <joint name="joint_1" type="fixed">
    <origin xyz="0 0 0"/><child link="link_1"/><parent link="base"/>
  </joint>
  <link name="link_0">{leaf}</link>
  <joint name="joint_0" type="revolute">
    <origin xyz="0 {LEAF_WIDTH / 2:g} 0"/><axis xyz="0 0 1"/>
    <child link="link_0"/><parent link="link_1"/>
    <limit lower="0.0" upper="1.8"/>
  </joint>
  <link name="link_2">{lever}</link>
  <joint name="joint_2" type="revolute">
    <origin xyz="{hx:g} {hy:g} {hz:g}"/><axis xyz="{-s:g} 0 0"/>
    <child link="link_2"/><parent link="link_0"/>
    <limit lower="0.0" upper="{LEVER_TRAVEL:g}"/>
  </joint>
</robot>
"""
    (folder / "mobility.urdf").write_text(urdf)
    (folder / "semantics.txt").write_text(
        "link_0 hinge rotation_door\nlink_1 static door_frame\nlink_2 hinge rotation_door\n"
    )
    (folder / "meta.json").write_text(json.dumps({"model_cat": "Door", "anno_id": "fixture-door"}))
    return folder
