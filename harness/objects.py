"""Procedural articulated objects (types A lever door, B knob door, C hinged door, D drawer) as URDF.

Object frame: x points into the object (away from the robot), y to the robot's left, z up; the
closed door's (or drawer front's) outer face lies in the plane x = 0. Every joint is oriented so a
positive angle (or travel) is the useful direction: opening for the hinge and slide, unlatching for
the lever and knob. The latch, the closer and the handle spring are driven by `harness.world`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np

Category = Literal["A", "B", "C", "D"]
CATEGORIES: tuple[Category, ...] = ("A", "B", "C", "D")
Rgba = tuple[float, float, float, float]
Vec3T = tuple[float, float, float]


@dataclass(frozen=True, kw_only=True)
class MeshObject:
    """An object with a URDF of its own (`harness.partnet`) instead of one that `to_urdf` draws.

    `urdf` is the document to load (mesh paths absolute, sizes already in metres); the base goes at
    `base_position` / `base_orientation` (xyzw) so that the chosen leaf meets the object-frame
    conventions above. Handle geometry is given in the handle link's frame.
    """

    source: str  # where it came from, for people
    urdf: str = field(repr=False)
    base_position: Vec3T
    base_orientation: tuple[float, float, float, float]
    leaf_link: int  # pybullet index of the chosen joint (= its child link)
    handle_link: int  # the link the handle is on (the leaf itself when the handle is part of its mesh)
    leaf_zero: float  # joint position of the closed leaf
    handle_centre: Vec3T  # the graspable bar's centre, handle-link frame
    handle_direction: Vec3T  # its unit direction, handle-link frame
    handle_half_length: float
    locked: tuple[tuple[int, float], ...]  # (joint index, closed position) of every other moving joint
    handle_zero: float = 0.0  # joint position of a handle link's rest (a lever of its own: category A)


@dataclass(frozen=True, kw_only=True)
class ObjectSpec:
    """Every parameter of one object; `generate` draws them, the catalogue fixes some.

    Lengths in m, angles in rad, torques in N m, forces in N.
    """

    object_id: str
    category: Category
    kind: str  # "door", "cabinet", "fridge", "drawer": appearance only
    width: float  # door leaf or drawer front width
    height: float
    thickness: float
    bottom: float  # height of the leaf's lower edge above the floor
    hinge_side: Literal["left", "right"]  # seen from the robot; drawers: unused
    opens: Literal["pull", "push"]  # drawers always pull
    leaf_mass: float  # kg
    hinge_friction: float  # N m (N for a drawer): Coulomb friction of the main joint
    hinge_damping: float  # N m s/rad (N s/m)
    closer_torque: float  # N m (N): pulls the leaf shut while it is inside `closer_zone`
    closer_zone: float  # rad (m): beyond this the leaf stays where it is left (hold-open / soft-close)
    latch_strength: float  # N m: holding torque of the latch bolt while latched (A, B only)
    handle_height: float  # above the floor
    handle_inset: float  # from the free edge to the handle axis
    handle_length: float  # lever arm, bar length, or knob diameter
    handle_standoff: float  # from the leaf face to the grasp point, along -x
    turn: Literal["cw", "ccw", "none"]  # unlatch direction as seen from the robot
    lever_points: Literal["left", "right"]  # where a lever's free end points, seen from the robot
    unlatch_angle: float  # handle angle past which the latch releases
    handle_travel: float  # the handle's mechanical range beyond rest in the unlatch direction
    handle_spring: float  # N m return torque of the lever or knob
    success_threshold: float  # rad or m of opening that counts as open
    leaf_rgba: Rgba
    frame_rgba: Rgba
    handle_rgba: Rgba
    wall_rgba: Rgba
    stripes: int  # texture: 0 plain, else number of wood-grain stripes on the leaf
    mesh: MeshObject | None = None  # None: drawn by `to_urdf`; else loaded from its own URDF

    @property
    def prismatic(self) -> bool:
        return self.category == "D"

    @property
    def hinge_y(self) -> float:
        """y of the hinge axis in the object frame."""
        return self.width / 2.0 if self.hinge_side == "left" else -self.width / 2.0

    @property
    def free_dir(self) -> float:
        """+1 if the free edge is at +y of the hinge (hinge right), -1 otherwise."""
        return 1.0 if self.hinge_side == "right" else -1.0

    @property
    def hinge_axis_sign(self) -> float:
        """Sign of the z-axis of the hinge so that a positive angle opens (pull = towards -x)."""
        return self.free_dir * (1.0 if self.opens == "pull" else -1.0)

    @property
    def handle_y(self) -> float:
        """y of the handle axis (pivot) in the object frame, closed leaf."""
        if self.prismatic:
            return 0.0
        return self.hinge_y + self.free_dir * (self.width - self.handle_inset)

    @property
    def lever_dir(self) -> float:
        """Lateral direction (+1 = +y, the robot's left) in which a lever's free end points.

        Pressing a lever down turns it clockwise seen from the robot when it points right; a lever
        that points right and unlatches counter-clockwise must be lifted.
        """
        return 1.0 if self.lever_points == "left" else -1.0

    def nominal_grasp_point(self) -> tuple[float, float, float]:
        """The handle's visual centre in the object frame (what a mask centre would give)."""
        x = -self.handle_standoff
        if self.category == "A":
            return (x, self.handle_y + self.lever_dir * self.handle_length / 2.0, self.handle_height)
        return (x, self.handle_y, self.handle_height)

    def best_grasp_point(self) -> tuple[float, float, float]:
        """Where a rigid hook can turn the handle: on the turning axis (a lever's hub, the knob centre),
        or the middle of a bar. Off the axis, turning the hook fights the handle and the grasp slips."""
        x = -self.handle_standoff
        if self.category == "A":
            return (x, self.handle_y, self.handle_height)
        return (x, self.handle_y, self.handle_height)

    def grasp_axis(self) -> tuple[float, float, float]:
        """Direction of the graspable bar (object frame); a knob's is vertical by convention."""
        if self.category in ("A", "D"):
            return (0.0, 1.0, 0.0)
        return (0.0, 0.0, 1.0)


# A bar or a drawer pull: nothing turns, nothing latches it (categories C and D).
FIXED_HANDLE: dict[str, Any] = {
    "turn": "none",
    "lever_points": "right",
    "unlatch_angle": 0.0,
    "handle_travel": 0.0,
    "handle_spring": 0.0,
}


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


def _colour(rng: np.random.Generator, lo: float = 0.15, hi: float = 0.95) -> Rgba:
    r, g, b = (float(v) for v in rng.uniform(lo, hi, 3))
    return (r, g, b, 1.0)


def generate(category: Category, seed: int, object_id: str | None = None) -> ObjectSpec:
    """Draw one object of `category` from the training distribution, deterministically from `seed`."""
    if category not in CATEGORIES:
        raise ValueError(f"category {category!r}: expected one of {CATEGORIES}")
    rng = np.random.default_rng([ord(category), seed])
    oid = object_id or f"{category}-gen{seed}"
    common = {
        "object_id": oid,
        "category": category,
        "leaf_rgba": _colour(rng),
        "frame_rgba": _colour(rng, 0.5, 1.0),
        "handle_rgba": _colour(rng, 0.05, 0.6),
        "wall_rgba": _colour(rng, 0.6, 0.95),
        "stripes": int(rng.integers(0, 6)),
        "hinge_damping": _u(rng, 0.5, 2.0),
    }
    if category in ("A", "B"):
        return ObjectSpec(
            kind="door",
            width=_u(rng, 0.75, 0.9),
            height=2.0,
            thickness=0.04,
            bottom=0.01,
            hinge_side="right" if rng.random() < 0.5 else "left",
            opens="pull" if rng.random() < 0.75 else "push",
            leaf_mass=_u(rng, 8.0, 15.0),
            hinge_friction=_u(rng, 0.5, 2.0),
            closer_torque=_u(rng, 0.0, 3.0),
            closer_zone=_u(rng, 0.05, 0.2),
            latch_strength=300.0,
            handle_height=_u(rng, 0.9, 1.05),
            handle_inset=_u(rng, 0.06, 0.08),
            handle_length=_u(rng, 0.10, 0.13) if category == "A" else _u(rng, 0.05, 0.065),
            handle_standoff=_u(rng, 0.05, 0.065),
            turn="cw",
            lever_points="right",
            unlatch_angle=_u(rng, 0.35, 0.5) if category == "A" else _u(rng, 0.4, 0.6),
            handle_travel=1.3 if category == "A" else 1.5,
            handle_spring=_u(rng, 0.3, 0.8) if category == "A" else _u(rng, 0.1, 0.3),
            success_threshold=0.3,
            **common,  # type: ignore[arg-type]
        )
    if category == "C":
        fridge = bool(rng.random() < 0.4)
        return ObjectSpec(
            kind="fridge" if fridge else "cabinet",
            width=_u(rng, 0.55, 0.7) if fridge else _u(rng, 0.4, 0.55),
            height=_u(rng, 1.4, 1.7) if fridge else _u(rng, 0.6, 0.8),
            thickness=0.05 if fridge else 0.025,
            bottom=0.05 if fridge else _u(rng, 0.35, 0.5),
            hinge_side="right" if rng.random() < 0.5 else "left",
            opens="pull",
            leaf_mass=_u(rng, 4.0, 8.0) if fridge else _u(rng, 1.5, 3.0),
            hinge_friction=_u(rng, 0.3, 1.0),
            closer_torque=_u(rng, 0.0, 2.0),
            closer_zone=_u(rng, 0.05, 0.2),
            latch_strength=0.0,
            handle_height=_u(rng, 0.9, 1.1) if fridge else _u(rng, 0.75, 0.95),
            handle_inset=_u(rng, 0.04, 0.06),
            handle_length=_u(rng, 0.12, 0.25),
            handle_standoff=_u(rng, 0.035, 0.05),
            **FIXED_HANDLE,
            success_threshold=0.3,
            **common,  # type: ignore[arg-type]
        )
    return ObjectSpec(
        kind="drawer",
        width=_u(rng, 0.4, 0.6),
        height=_u(rng, 0.15, 0.25),
        thickness=0.02,
        bottom=_u(rng, 0.45, 0.7),
        hinge_side="right",
        opens="pull",
        leaf_mass=_u(rng, 1.0, 3.0),
        hinge_friction=_u(rng, 1.0, 4.0),
        closer_torque=_u(rng, 0.0, 5.0),
        closer_zone=_u(rng, 0.02, 0.06),
        latch_strength=0.0,
        handle_height=0.0,  # set below from the front's centre
        handle_inset=0.0,
        handle_length=_u(rng, 0.1, 0.2),
        handle_standoff=_u(rng, 0.035, 0.05),
        **FIXED_HANDLE,
        success_threshold=0.12,
        **common,  # type: ignore[arg-type]
    )


def finish(spec: ObjectSpec) -> ObjectSpec:
    """Derived fields that depend on others (a drawer's handle sits at the front's centre)."""
    if spec.category == "D":
        return replace(spec, handle_height=spec.bottom + spec.height / 2.0)
    return spec


def _box(name: str, size: tuple[float, float, float], xyz: tuple[float, float, float], rgba: Rgba) -> str:
    sx, sy, sz = size
    x, y, z = xyz
    r, g, b, a = rgba
    geom = f'<geometry><box size="{sx:.4f} {sy:.4f} {sz:.4f}"/></geometry>'
    origin = f'<origin xyz="{x:.4f} {y:.4f} {z:.4f}"/>'
    return (
        f'<visual name="{name}">{origin}{geom}<material name="{name}_m"><color rgba="{r} {g} {b} {a}"/>'
        f"</material></visual><collision>{origin}{geom}</collision>"
    )


def _cyl(
    name: str, radius: float, length: float, xyz: tuple[float, float, float], *, rpy: str, rgba: Rgba
) -> str:
    x, y, z = xyz
    r, g, b, a = rgba
    origin = f'<origin xyz="{x:.4f} {y:.4f} {z:.4f}" rpy="{rpy}"/>'
    geom = f'<geometry><cylinder radius="{radius:.4f}" length="{length:.4f}"/></geometry>'
    return (
        f'<visual name="{name}">{origin}{geom}<material name="{name}_m"><color rgba="{r} {g} {b} {a}"/>'
        f"</material></visual><collision>{origin}{geom}</collision>"
    )


def _inertial(mass: float, size: tuple[float, float, float], xyz: tuple[float, float, float]) -> str:
    sx, sy, sz = size
    ixx = mass * (sy**2 + sz**2) / 12.0
    iyy = mass * (sx**2 + sz**2) / 12.0
    izz = mass * (sx**2 + sy**2) / 12.0
    x, y, z = xyz
    return (
        f'<inertial><origin xyz="{x:.4f} {y:.4f} {z:.4f}"/><mass value="{mass:.4f}"/>'
        f'<inertia ixx="{ixx:.5f}" ixy="0" ixz="0" iyy="{iyy:.5f}" iyz="0" izz="{izz:.5f}"/></inertial>'
    )


# Link indices of every generated object (pybullet numbers links in URDF joint order).
LEAF_LINK = 0
HANDLE_LINK = 1


def to_urdf(spec: ObjectSpec) -> str:
    """The object as a URDF document: base (frame or carcass) -> leaf (hinge/slide) -> handle."""
    w, h, t = spec.width, spec.height, spec.thickness
    post = 0.05
    frame_parts = []
    if spec.category in ("A", "B"):
        # A door frame in a wall: two jambs and a header around the opening.
        frame_parts.append(
            _box("jamb_l", (0.1, post, h + 0.1), (0.05, w / 2 + post / 2, h / 2 + 0.05), spec.frame_rgba)
        )
        frame_parts.append(
            _box("jamb_r", (0.1, post, h + 0.1), (0.05, -w / 2 - post / 2, h / 2 + 0.05), spec.frame_rgba)
        )
        frame_parts.append(
            _box("header", (0.1, w + 2 * post, post), (0.05, 0.0, h + 0.1 + post / 2), spec.frame_rgba)
        )
        frame_parts.append(_box("wall_l", (0.05, 1.2, 2.4), (0.1, w / 2 + post + 0.6, 1.2), spec.wall_rgba))
        frame_parts.append(_box("wall_r", (0.05, 1.2, 2.4), (0.1, -w / 2 - post - 0.6, 1.2), spec.wall_rgba))
    else:
        depth = 0.45 if spec.category == "D" else (0.6 if spec.kind == "fridge" else 0.4)
        top = spec.bottom + h
        frame_parts.append(
            _box(
                "carcass",
                (depth, w + 2 * post, top + post),
                (t + depth / 2 + 0.002, 0.0, (top + post) / 2),
                spec.frame_rgba,
            )
        )
        frame_parts.append(_box("wall", (0.05, 2.4, 2.4), (t + depth + 0.05, 0.0, 1.2), spec.wall_rgba))
    fixed = '<inertial><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>'
    base = f'<link name="base">{fixed}{"".join(frame_parts)}</link>'

    leaf_parts = []
    if spec.prismatic:
        leaf_xyz = (t / 2, 0.0, spec.bottom + h / 2)
        leaf_parts.append(_box("front", (t, w, h), leaf_xyz, spec.leaf_rgba))
        leaf_parts.append(
            _box("tray", (0.4, w - 0.04, 0.02), (t + 0.2, 0.0, spec.bottom + 0.02), spec.frame_rgba)
        )
        joint_origin = "0 0 0"
        joint = (
            f'<joint name="slide" type="prismatic"><parent link="base"/><child link="leaf"/>'
            f'<origin xyz="{joint_origin}"/><axis xyz="-1 0 0"/>'
            f'<limit lower="0" upper="0.45" effort="1000" velocity="5"/>'
            f'<dynamics damping="{spec.hinge_damping}" friction="0"/></joint>'
        )
        inertial = _inertial(spec.leaf_mass, (0.4, w, h), (0.2, 0.0, spec.bottom + h / 2))
        leaf_frame_y = 0.0
    else:
        # Leaf frame sits on the hinge axis; the leaf extends towards the free edge.
        leaf_frame_y = spec.hinge_y
        cy = spec.free_dir * w / 2
        leaf_xyz = (t / 2, cy, spec.bottom + h / 2)
        leaf_parts.append(_box("leaf", (t, w, h), leaf_xyz, spec.leaf_rgba))
        for i in range(spec.stripes):
            z = spec.bottom + h * (i + 1) / (spec.stripes + 1)
            dark = (*tuple(c * 0.7 for c in spec.leaf_rgba[:3]), 1.0)
            leaf_parts.append(_box(f"grain{i}", (0.002, w * 0.9, 0.01), (-0.001, cy, z), dark))  # type: ignore[arg-type]
        s = spec.hinge_axis_sign
        joint = (
            f'<joint name="hinge" type="revolute"><parent link="base"/><child link="leaf"/>'
            f'<origin xyz="0 {leaf_frame_y:.4f} 0"/><axis xyz="0 0 {s:.0f}"/>'
            f'<limit lower="0" upper="1.6" effort="1000" velocity="5"/>'
            f'<dynamics damping="{spec.hinge_damping}" friction="0"/></joint>'
        )
        inertial = _inertial(spec.leaf_mass, (t, w, h), leaf_xyz)
    leaf = f'<link name="leaf">{inertial}{"".join(leaf_parts)}</link>'

    # Handle, in its own link: articulated for A and B, fixed for C and D.
    hy = spec.handle_y - leaf_frame_y
    hz = spec.handle_height
    so = spec.handle_standoff
    hr = spec.handle_rgba
    parts = []
    if spec.category == "A":
        d = spec.lever_dir
        length = spec.handle_length
        parts.append(_cyl("rosette", 0.03, 0.012, (-0.006, 0.0, 0.0), rpy="0 1.5708 0", rgba=hr))
        parts.append(_cyl("neck", 0.009, so, (-so / 2, 0.0, 0.0), rpy="0 1.5708 0", rgba=hr))
        parts.append(_box("lever", (0.018, length, 0.02), (-so, d * length / 2, 0.0), hr))
        axis = f"{-1.0 if spec.turn == 'ccw' else 1.0:.0f} 0 0"  # positive = the unlatch turn
        jtype, limit = (
            "revolute",
            f'<limit lower="0" upper="{spec.handle_travel}" effort="100" velocity="10"/>',
        )
        mass, size = 0.3, (so, length, 0.02)
    elif spec.category == "B":
        rad = spec.handle_length / 2
        parts.append(_cyl("rosette", 0.035, 0.01, (-0.005, 0.0, 0.0), rpy="0 1.5708 0", rgba=hr))
        parts.append(_cyl("neck", 0.01, so, (-so / 2, 0.0, 0.0), rpy="0 1.5708 0", rgba=hr))
        parts.append(_cyl("knob", rad, 0.025, (-so, 0.0, 0.0), rpy="0 1.5708 0", rgba=hr))
        axis = f"{-1.0 if spec.turn == 'ccw' else 1.0:.0f} 0 0"
        jtype, limit = (
            "revolute",
            f'<limit lower="0" upper="{spec.handle_travel}" effort="100" velocity="10"/>',
        )
        mass, size = 0.2, (so, 2 * rad, 2 * rad)
    else:
        length = spec.handle_length
        vertical = spec.category == "C"
        bar = (0.018, 0.018, length) if vertical else (0.018, length, 0.018)
        parts.append(_box("bar", bar, (-so, 0.0, 0.0), hr))
        off = length / 2 - 0.01
        for i, sign in enumerate((1.0, -1.0)):
            foot = (0.0, 0.0, sign * off) if vertical else (0.0, sign * off, 0.0)
            parts.append(_box(f"foot{i}", (so, 0.015, 0.015), (-so / 2 + foot[0], foot[1], foot[2]), hr))
        axis, jtype, limit = "1 0 0", "fixed", ""
        mass, size = 0.2, bar
    handle = f'<link name="handle">{_inertial(mass, size, (-so / 2, 0.0, 0.0))}{"".join(parts)}</link>'
    hjoint = (
        f'<joint name="handle_joint" type="{jtype}"><parent link="leaf"/><child link="handle"/>'
        f'<origin xyz="0 {hy:.4f} {hz:.4f}"/><axis xyz="{axis}"/>{limit}'
        f'<dynamics damping="0.02" friction="0"/></joint>'
    )
    return f'<?xml version="1.0"?><robot name="{spec.object_id}">{base}{leaf}{joint}{handle}{hjoint}</robot>'


def hinge_open_distance(spec: ObjectSpec, angle: float) -> float:
    """How far the nominal grasp point moves towards the robot when the leaf opens by `angle`."""
    if spec.prismatic:
        return angle
    radius = abs(spec.handle_y - spec.hinge_y)
    return radius * math.sin(angle)
