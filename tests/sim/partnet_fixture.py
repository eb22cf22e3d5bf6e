"""A tiny object in PartNet-Mobility's layout, written by the tests (never the dataset's files).

A carcass of boxes with a hinged door (a vertical bar handle that only its geometry marks) and a
drawer above-right of it (a horizontal bar in a visual named `handle-3`, as the dataset names
parts). Dataset units (1.0 tall, a low StorageFurniture: 0.88 m real); its front faces +x, so the
loader must turn it round to face the robot.
"""

from __future__ import annotations

import json
from pathlib import Path

from agent.cli import main
from agent.episodes import Episode, load_episodes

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


def one_demo(name: str, out: Path) -> Episode:
    """`owmm demos --sim` of one episode of `name` into `out`, read back."""
    assert main(["demos", "--sim", "--out", str(out), "--per-object", "1", "--objects", name]) == 0
    (episode,) = load_episodes(out)
    return episode


def _joint(
    name: str,
    kind: str,
    child: str,
    parent: str,
    *,
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0),
    axis: tuple[float, float, float] | None = None,
    limits: tuple[float, float] | None = None,
) -> str:
    xyz = " ".join(f"{v:g}" for v in origin)
    parts = [f'<origin xyz="{xyz}"/>']
    if axis is not None:
        parts.append('<axis xyz="{}"/>'.format(" ".join(f"{v:g}" for v in axis)))
    parts.append(f'<child link="{child}"/><parent link="{parent}"/>')
    if limits is not None:
        parts.append(f'<limit lower="{limits[0]:g}" upper="{limits[1]:g}"/>')
    return f'<joint name="{name}" type="{kind}">{"".join(parts)}</joint>'


def _write(
    folder: Path,
    *,
    robot: str,
    links: dict[str, str],
    joints: list[str],
    semantics: str,
    meta: dict[str, str],
) -> Path:
    """mobility.urdf (a root link `base`, then `links`' visuals and `joints`), semantics.txt, meta.json."""
    folder.mkdir(parents=True, exist_ok=True)
    body = "".join(f'<link name="{name}">{visuals}</link>' for name, visuals in links.items())
    urdf = (
        f'<?xml version="1.0" ?>\n<robot name="{robot}"><link name="base"/>{body}{"".join(joints)}</robot>\n'
    )
    (folder / "mobility.urdf").write_text(urdf)
    (folder / "semantics.txt").write_text(semantics)
    (folder / "meta.json").write_text(json.dumps(meta))
    return folder


def write_object(folder: Path) -> Path:
    """Write mobility.urdf, semantics.txt and meta.json into `folder`; returns it."""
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
    return _write(
        folder,
        robot="partnet_fixture",
        links={"link_2": body, "link_0": door, "link_1": drawer},
        joints=[
            _joint("joint_2", "fixed", "link_2", "base"),
            _joint(
                "joint_0",
                "revolute",
                "link_0",
                "link_2",
                origin=(0.27, 0.3, 0.0),
                axis=(0, 0, 1),
                limits=(0.0, 2.0),
            ),
            _joint("joint_1", "prismatic", "link_1", "link_2", axis=(1, 0, 0), limits=(0.0, 0.4)),
        ],
        semantics="link_0 hinge rotation_door\nlink_1 slider drawer\nlink_2 heavy furniture_body\n",
        meta={"model_cat": "StorageFurniture", "anno_id": "fixture"},
    )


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
    it down still opens. `centred` puts the bar's middle on the hub instead: a handle that turns like a
    knob."""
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
    return _write(
        folder,
        robot="partnet_door_fixture",
        links={"link_1": frame, "link_0": leaf, "link_2": lever},
        joints=[
            _joint("joint_1", "fixed", "link_1", "base"),
            _joint(
                "joint_0",
                "revolute",
                "link_0",
                "link_1",
                origin=(0.0, LEAF_WIDTH / 2, 0.0),
                axis=(0, 0, 1),
                limits=(0.0, 1.8),
            ),
            _joint(
                "joint_2",
                "revolute",
                "link_2",
                "link_0",
                origin=(hx, hy, hz),
                axis=(-s, 0, 0),
                limits=(0.0, LEVER_TRAVEL),
            ),
        ],
        semantics="link_0 hinge rotation_door\nlink_1 static door_frame\nlink_2 hinge rotation_door\n",
        meta={"model_cat": "Door", "anno_id": "fixture-door"},
    )
