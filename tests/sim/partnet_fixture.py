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
