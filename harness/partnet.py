"""PartNet-Mobility objects as harness objects of category A (a leaf with a lever of its own), C (a
hinged leaf) or D (a drawer).

`load_partnet(folder, link)` reads the dataset's layout (mobility.urdf, semantics.txt, meta.json),
picks one leaf or drawer (by default the largest), scales the object to a real height for its kind,
finds the handle on the mesh, turns the object so that leaf faces the robot, and returns an
`ObjectSpec` whose `mesh` tells `harness.world` what to load. The spec's geometry fields (width,
hinge side, handle height, inset, standoff) are measured from the mesh, so the expert and the
privileged target read them as they read a procedural object's; its dynamics (friction, closer,
hold-open zone, mass) are the harness's, from `PartNetDynamics`. A hinged leaf that carries a lever
on a joint of its own (a revolute child turning about the leaf's normal, as the dataset's doors have)
is category A: the lever's joint is the handle, its lower limit is rest, and the harness's latch holds
the leaf until the lever has turned `unlatch_angle` from rest. Every other moving joint is locked.
Names: `partnet:DIR` or `partnet:DIR:LINK` (`parse_name`).
"""

from __future__ import annotations

import json
import math
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import numpy.typing as npt
import pybullet as p

from agent.errors import ConfigError
from harness.objects import MeshObject, ObjectSpec

PREFIX = "partnet:"
Points = npt.NDArray[np.float64]

# Real object heights (m) by the dataset's model_cat: (tall, low), tall when height > 1.6 x the
# larger footprint side: a fridge or a tall cabinet, else a mini fridge, a base cabinet or a desk.
REAL_HEIGHT_M: dict[str, tuple[float, float]] = {
    "Door": (2.0, 2.0),
    "Refrigerator": (1.75, 0.85),
    "StorageFurniture": (1.85, 0.88),
    "Table": (0.9, 0.75),
}
TALL_ASPECT = 1.6
PROTRUSION_M = 0.008  # what stands this far in front of the leaf's face is handle
_DENSITY = 20_000.0  # surface points per square dataset unit (objects are about one unit across)


class PartNetError(ConfigError):
    """A PartNet-Mobility folder that cannot be made into a harness object (the message says why)."""


@dataclass(frozen=True, kw_only=True)
class PartNetDynamics:
    """The harness's mechanics for a real leaf (as `ObjectSpec`'s fields, same units); None = the
    category's default (the middle of the training distribution in `harness.objects.generate`)."""

    leaf_mass: float | None = None
    hinge_friction: float | None = None
    hinge_damping: float = 1.0
    closer_torque: float = 1.0
    closer_zone: float | None = None
    success_threshold: float | None = None
    # Category A only: the latch, and the lever's own joint (rad from its rest, N m).
    latch_strength: float = 300.0
    unlatch_angle: float | None = None  # None = LEVER_UNLATCH_RAD, or half the lever's travel if less
    handle_spring: float = 0.55


_DEFAULTS = {
    # category: leaf_mass (fridge, other), friction, closer zone, success threshold
    "A": ((10.0, 10.0), 1.0, 0.12, 0.3),
    "C": ((6.0, 2.2), 0.6, 0.12, 0.3),
    "D": ((2.0, 2.0), 2.5, 0.04, 0.12),
}


LEVER_UNLATCH_RAD = 0.42  # the middle of `harness.objects.generate`'s A range
LEVER_AXIS_COS = 0.9  # a lever turns about the leaf's normal, within about 25 deg
KNOB_ARM_RATIO = 0.5  # a bar centred this close to its own axis (in half lengths) turns as a knob
LEVER_MASS_KG = 0.3  # as the harness's own levers


@dataclass(frozen=True, kw_only=True)
class PartNetOptions:
    link: str | None = None  # "link_N" or "joint_N"; None = the largest leaf or drawer
    height_m: float | None = None  # the object's real height; None = by kind (`REAL_HEIGHT_M`)
    up_axis: str = "z"  # the up axis of the URDF as loaded (the dataset's root joint turns y-up meshes z-up)
    dynamics: PartNetDynamics = field(default_factory=PartNetDynamics)


def parse_name(name: str) -> tuple[Path, str | None]:
    """`partnet:DIR[:LINK]` -> (DIR, LINK or None)."""
    if not name.startswith(PREFIX):
        raise PartNetError(f"object {name!r}: a PartNet object is named partnet:DIR[:LINK]")
    rest = name[len(PREFIX) :]
    if Path(rest).is_dir() or ":" not in rest:
        return Path(rest), None
    folder, link = rest.rsplit(":", 1)
    return Path(folder), link or None


# ---- the URDF and its geometry --------------------------------------------------------------------


def _floats(text: str | None, default: tuple[float, ...]) -> npt.NDArray[np.float64]:
    return np.array([float(v) for v in text.split()] if text else default, dtype=float)


def _origin(el: ET.Element) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    o = el.find("origin")
    if o is None:
        return np.zeros(3), np.zeros(3)
    return _floats(o.get("xyz"), (0, 0, 0)), _floats(o.get("rpy"), (0, 0, 0))


def _rpy_matrix(rpy: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    q = p.getQuaternionFromEuler(rpy.tolist())
    return np.array(p.getMatrixFromQuaternion(q), dtype=float).reshape(3, 3)


def _read_obj(path: Path) -> tuple[Points, npt.NDArray[np.int64]]:
    """Vertices and triangles of a Wavefront OBJ (polygons fanned into triangles)."""
    verts: list[list[float]] = []
    tris: list[tuple[int, int, int]] = []
    with path.open() as f:
        for line in f:
            if line.startswith("v "):
                verts.append([float(v) for v in line.split()[1:4]])
            elif line.startswith("f "):
                idx = [int(t.split("/")[0]) for t in line.split()[1:]]
                idx = [i - 1 if i > 0 else len(verts) + i for i in idx]
                tris.extend((idx[0], idx[k], idx[k + 1]) for k in range(1, len(idx) - 1))
    return np.asarray(verts, dtype=float).reshape(-1, 3), np.asarray(tris, dtype=np.int64).reshape(-1, 3)


def _box_mesh(size: npt.NDArray[np.float64]) -> tuple[Points, npt.NDArray[np.int64]]:
    h = size / 2.0
    v = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float) * h
    faces = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    tris = [(a, b, c) for a, b, c, d in faces] + [(a, c, d) for a, b, c, d in faces]
    return v, np.asarray(tris, dtype=np.int64)


def _visual_mesh(visual: ET.Element, folder: Path) -> tuple[Points, npt.NDArray[np.int64]] | None:
    geom = visual.find("geometry")
    if geom is None:
        return None
    mesh, box, cyl = geom.find("mesh"), geom.find("box"), geom.find("cylinder")
    if mesh is not None:
        v, t = _read_obj(folder / str(mesh.get("filename")))
        v = v * _floats(mesh.get("scale"), (1, 1, 1))
    elif box is not None:
        v, t = _box_mesh(_floats(box.get("size"), (0, 0, 0)))
    elif cyl is not None:  # its bounding box: only sizes and positions are read from it
        r, length = float(cyl.get("radius", 0)), float(cyl.get("length", 0))
        v, t = _box_mesh(np.array([2 * r, 2 * r, length]))
    else:
        return None
    xyz, rpy = _origin(visual)
    return v @ _rpy_matrix(rpy).T + xyz, t


def _sample(v: Points, t: npt.NDArray[np.int64], rng: np.random.Generator) -> Points:
    """Points spread over the triangles' surface at `_DENSITY` (a mesh's vertices crowd its details,
    so only area-weighted points tell a face from a handle)."""
    if len(t) == 0:
        return v
    a, b, c = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    if area.sum() <= 0:
        return v
    n = max(20, round(float(area.sum()) * _DENSITY))
    pick = rng.choice(len(t), size=n, p=area / area.sum())
    r1, r2 = rng.random((2, n))
    s = np.sqrt(r1)
    w = np.stack([1 - s, s * (1 - r2), s * r2], axis=1)
    return np.asarray(w[:, :1] * a[pick] + w[:, 1:2] * b[pick] + w[:, 2:] * c[pick], dtype=float)


@dataclass
class _Part:
    """One moving joint of the URDF and the points of what moves with it (base frame, dataset units)."""

    joint: str
    kind: str  # "revolute" or "prismatic"
    parent: str
    child: str
    links: tuple[str, ...]  # the child and every link fixed to it
    lower: float
    upper: float
    leaf: Points
    handle: Points  # points of visuals named handle*; empty when the handle must be found
    axis: npt.NDArray[np.float64]  # unit, base frame
    axis_point: npt.NDArray[np.float64]


def _scaled_urdf(root: ET.Element, folder: Path, scale: float, inertials: dict[str, str]) -> str:
    """The URDF in metres: lengths times `scale`, mesh paths absolute, no collision shapes (the world
    switches every collision off), and the inertials given (the dataset has none)."""
    doc = ET.fromstring(ET.tostring(root))
    for link in doc.iter("link"):
        for tag in ("collision", "inertial"):
            for el in link.findall(tag):
                link.remove(el)
        link.insert(0, ET.fromstring(inertials.get(str(link.get("name")), _LIGHT)))
    for o in doc.iter("origin"):
        if o.get("xyz"):
            o.set("xyz", " ".join(f"{v * scale:.6f}" for v in _floats(o.get("xyz"), (0, 0, 0))))
    for mesh in doc.iter("mesh"):
        mesh.set("filename", str((folder / str(mesh.get("filename"))).resolve()))
        mesh.set("scale", " ".join(f"{v * scale:.6f}" for v in _floats(mesh.get("scale"), (1, 1, 1))))
    for box in doc.iter("box"):
        box.set("size", " ".join(f"{v * scale:.6f}" for v in _floats(box.get("size"), (0, 0, 0))))
    for cyl in doc.iter("cylinder"):
        for key in ("radius", "length"):
            cyl.set(key, f"{float(cyl.get(key, 0)) * scale:.6f}")
    for joint in doc.iter("joint"):
        limit = joint.find("limit")
        if joint.get("type") == "prismatic" and limit is not None:
            for key in ("lower", "upper"):
                limit.set(key, f"{float(limit.get(key, 0)) * scale:.6f}")
        if limit is not None:
            limit.set("effort", "1000")
            limit.set("velocity", "5")
    return ET.tostring(doc, encoding="unicode")


_LIGHT = (
    '<inertial><origin xyz="0 0 0"/><mass value="0.1"/>'
    '<inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>'
)


def _inertial(mass: float, com: npt.NDArray[np.float64], size: npt.NDArray[np.float64]) -> str:
    sx, sy, sz = np.maximum(size, 0.01)
    i = (mass * (sy**2 + sz**2) / 12, mass * (sx**2 + sz**2) / 12, mass * (sx**2 + sy**2) / 12)
    x, y, z = com
    return (
        f'<inertial><origin xyz="{x:.6f} {y:.6f} {z:.6f}"/><mass value="{mass:.4f}"/>'
        f'<inertia ixx="{i[0]:.6f}" ixy="0" ixz="0" iyy="{i[1]:.6f}" iyz="0" izz="{i[2]:.6f}"/></inertial>'
    )


def _read_folder(folder: Path) -> tuple[ET.Element, dict[str, str], str]:
    urdf = folder / "mobility.urdf"
    if not urdf.is_file():
        raise PartNetError(f"{folder}: no mobility.urdf (not a PartNet-Mobility object folder)")
    try:
        root = ET.parse(urdf).getroot()
    except ET.ParseError as err:
        raise PartNetError(f"{urdf}: not a URDF ({err})") from err
    semantics: dict[str, str] = {}
    sem = folder / "semantics.txt"
    if sem.is_file():
        for line in sem.read_text().splitlines():
            parts = line.split()
            if len(parts) >= 3:
                semantics[parts[0]] = parts[2]
    category = ""
    meta = folder / "meta.json"
    if meta.is_file():
        try:
            category = str(json.loads(meta.read_text()).get("model_cat", ""))
        except json.JSONDecodeError as err:
            raise PartNetError(f"{meta}: not JSON ({err})") from err
    return root, semantics, category


Frames = dict[str, tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]]


def _measure(root: ET.Element, folder: Path) -> tuple[dict[str, int], Frames, list[_Part], Points]:
    """Load the URDF at the dataset's scale with every joint closed and collect, per moving joint,
    the points of its link and what is fixed to it; plus the points of the whole object."""
    links = {str(link.get("name")): link for link in root.iter("link")}
    joints = list(root.iter("joint"))
    fixed_children: dict[str, list[str]] = {}
    for j in joints:
        if j.get("type") == "fixed":
            parent, child = j.find("parent"), j.find("child")
            if parent is not None and child is not None:
                fixed_children.setdefault(str(parent.get("link")), []).append(str(child.get("link")))
    cid = p.connect(p.DIRECT)
    try:
        with tempfile.TemporaryDirectory(prefix="owmm-partnet-") as tmp:
            path = Path(tmp) / "measure.urdf"
            path.write_text(_scaled_urdf(root, folder, 1.0, {}))
            body = p.loadURDF(str(path), useFixedBase=True, physicsClientId=cid)
        index: dict[str, int] = {}
        for i in range(p.getNumJoints(body, physicsClientId=cid)):
            info = p.getJointInfo(body, i, physicsClientId=cid)
            index[info[1].decode()] = i
            index[info[12].decode()] = i
            if info[2] in (p.JOINT_REVOLUTE, p.JOINT_PRISMATIC):
                p.resetJointState(body, i, float(info[8]), physicsClientId=cid)
        frames: Frames = {}
        for name in links:
            if name in index:
                st = p.getLinkState(body, index[name], computeForwardKinematics=True, physicsClientId=cid)
                rot = np.array(p.getMatrixFromQuaternion(st[5]), dtype=float).reshape(3, 3)
                frames[name] = (np.asarray(st[4], dtype=float), rot)
            else:
                frames[name] = (np.zeros(3), np.eye(3))
    finally:
        p.disconnect(physicsClientId=cid)
    rng = np.random.default_rng(0)

    def points(names: list[str], handle: bool | None) -> Points:
        out = [np.zeros((0, 3))]
        for name in names:
            pos, rot = frames[name]
            for vis in links[name].findall("visual"):
                named_handle = str(vis.get("name", "")).lower().startswith(
                    "handle"
                ) or name.lower().startswith("handle")
                if handle is not None and named_handle != handle:
                    continue
                m = _visual_mesh(vis, folder)
                if m is not None:
                    out.append(_sample(*m, rng) @ rot.T + pos)
        return np.vstack(out)

    def assembly(link: str) -> list[str]:
        out, todo = [], [link]
        while todo:
            name = todo.pop()
            out.append(name)
            todo.extend(fixed_children.get(name, []))
        return out

    parts = []
    for j in joints:
        kind = str(j.get("type"))
        if kind not in ("revolute", "prismatic"):
            continue
        child_el, parent_el = j.find("child"), j.find("parent")
        child = str(child_el.get("link")) if child_el is not None else ""
        parent = str(parent_el.get("link")) if parent_el is not None else ""
        limit = j.find("limit")
        lower = float(limit.get("lower", 0)) if limit is not None else 0.0
        upper = float(limit.get("upper", 0)) if limit is not None else 0.0
        axis_el = j.find("axis")
        axis_local = _floats(axis_el.get("xyz") if axis_el is not None else None, (1, 0, 0))
        pos, rot = frames[child]
        axis = rot @ (axis_local / (np.linalg.norm(axis_local) or 1.0))
        names = assembly(child)
        parts.append(
            _Part(
                joint=str(j.get("name")),
                kind=kind,
                parent=parent,
                child=child,
                links=tuple(names),
                lower=lower,
                upper=upper,
                leaf=points(names, False),
                handle=points(names, True),
                axis=axis,
                axis_point=pos,
            )
        )
    whole = points(list(links), None)
    return index, frames, parts, whole


# ---- placement ----------------------------------------------------------------------------------------


def _up_rotation(up: str) -> npt.NDArray[np.float64]:
    if up == "y":  # x stays, y -> z, z -> -y
        return np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
    if up == "z":
        return np.eye(3)
    raise PartNetError(f"up_axis {up!r}: expected 'y' (the dataset's) or 'z'")


def _front(part: _Part, up: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """The horizontal direction in which the part's leaf moves as it opens, after `up`."""
    pts = np.vstack([part.leaf, part.handle])
    if part.kind == "prismatic":
        v = up @ part.axis
    else:
        v = np.mean(np.cross(up @ part.axis, (pts - part.axis_point) @ up.T), axis=0)
    v[2] = 0.0
    n = float(np.linalg.norm(v))
    if n < 1e-9:
        raise PartNetError(f"{part.joint}: its leaf does not move horizontally as it opens")
    return v / n


def _frontal_area(part: _Part, up: npt.NDArray[np.float64]) -> float:
    n = _front(part, up)
    pts = part.leaf @ up.T
    side = np.array([-n[1], n[0], 0.0])
    w = np.ptp(np.percentile(pts @ side, [1, 99]))
    h = np.ptp(np.percentile(pts[:, 2], [1, 99]))
    return float(w * h)


def _lever_on(leaf: _Part, parts: list[_Part], rot: npt.NDArray[np.float64]) -> _Part | None:
    """The revolute part that rides on `leaf` and turns about its normal (object frame x, after
    `rot`): the leaf's own lever. None when it has none (its handle is part of its mesh)."""

    def size(q: _Part) -> int:
        return len(q.leaf) + len(q.handle)

    riders = [q for q in parts if q.kind == "revolute" and q is not leaf and q.parent in leaf.links]
    levers = [q for q in riders if abs(float((rot @ q.axis)[0])) >= LEVER_AXIS_COS and size(q) > 0]
    return max(levers, key=size, default=None)


def _face_x(x: npt.NDArray[np.float64]) -> float:
    """x of the leaf's front face: the front-most 5 mm bin holding a quarter of the fullest bin's
    surface (area-weighted points; a face is where the surface piles up)."""
    lo = float(x.min())
    counts, edges = np.histogram(x, bins=np.arange(lo, float(x.max()) + 0.01, 0.005))
    big = np.nonzero(counts >= 0.25 * counts.max())[0]
    return float(edges[big[0]] + 0.0025)


def _clusters(pts: Points, cell: float) -> list[npt.NDArray[np.int64]]:
    """Index sets of the points' connected groups on a grid of `cell` (26-neighbourhood)."""
    keys = [tuple(k) for k in np.floor(pts / cell).astype(np.int64)]
    cells: dict[tuple[int, ...], list[int]] = {}
    for i, k in enumerate(keys):
        cells.setdefault(k, []).append(i)
    seen: set[tuple[int, ...]] = set()
    out = []
    steps = [(a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1)]
    for start in cells:
        if start in seen:
            continue
        group, todo = [], [start]
        seen.add(start)
        while todo:
            k = todo.pop()
            group.extend(cells[k])
            for d in steps:
                nb = (k[0] + d[0], k[1] + d[1], k[2] + d[2])
                if nb in cells and nb not in seen:
                    seen.add(nb)
                    todo.append(nb)
        out.append(np.asarray(group, dtype=np.int64))
    return out


@dataclass(frozen=True)
class _Handle:
    centre: npt.NDArray[np.float64]  # object frame before the translation
    direction: npt.NDArray[np.float64]
    half_length: float
    standoff: float  # from the leaf's face to the bar's axis


def _find_handle(leaf: Points, named: Points, source: str) -> tuple[_Handle, float, Points]:
    """The handle (named visuals if any, else what protrudes from the face), the face's x, and the
    leaf's points without the handle. Points in metres, object frame (x into the object)."""
    if len(named):
        face = _face_x(leaf[:, 0])
        handle, rest = named, leaf
    else:
        face = _face_x(leaf[:, 0])
        out = leaf[:, 0] < face - PROTRUSION_M
        if not out.any():
            raise PartNetError(
                f"{source}: no handle found: nothing stands {PROTRUSION_M * 1000:.0f} mm in front of "
                "the leaf's face and no visual is named handle*"
            )
        groups = _clusters(leaf[out], 0.02)
        biggest = max(groups, key=len)
        handle, rest = leaf[out][biggest], leaf[~out]
    front = float(handle[:, 0].min())
    depth = face - front
    if depth <= 0.0:
        raise PartNetError(f"{source}: the handle does not stand in front of the leaf's face")
    # The bar: the outer part of the handle (its feet reach back to the face).
    bar = handle[handle[:, 0] <= front + 0.5 * depth]
    yz = bar[:, 1:] - bar[:, 1:].mean(axis=0)
    _, _, vt = np.linalg.svd(yz, full_matrices=False)
    d2 = vt[0]
    along = yz @ d2
    lo, hi = np.percentile(along, [1, 99])
    centre_yz = bar[:, 1:].mean(axis=0) + d2 * (lo + hi) / 2.0
    x_bar = float(np.median(bar[:, 0]))
    direction = np.array([0.0, d2[0], d2[1]])
    if direction[2] < 0 or (abs(direction[2]) < 1e-9 and direction[1] < 0):
        direction = -direction
    centre = np.array([x_bar, centre_yz[0], centre_yz[1]])
    return _Handle(centre, direction, float(hi - lo) / 2.0, face - x_bar), face, rest


def _yaw_matrix(yaw: float) -> npt.NDArray[np.float64]:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _quat_xyzw(m: npt.NDArray[np.float64]) -> tuple[float, float, float, float]:
    from harness.world import _matrix_to_quat  # noqa: PLC0415 (the world imports pybullet anyway)

    return _matrix_to_quat(m)


def load_partnet(
    folder: Path, options: PartNetOptions | None = None, *, object_id: str | None = None
) -> ObjectSpec:
    """The PartNet-Mobility object in `folder` as a category A, C or D `ObjectSpec` (see the module)."""
    opts = options or PartNetOptions()
    folder = folder.expanduser()
    if not folder.is_dir():
        raise PartNetError(f"{folder}: no such folder")
    root, semantics, model_cat = _read_folder(folder)
    index, frames, parts, whole = _measure(root, folder)
    if not parts:
        raise PartNetError(f"{folder}: no revolute or prismatic joint to open")
    up = _up_rotation(opts.up_axis)
    if opts.link is None:
        # semantics.txt names each link's part: by default only a door or a drawer is opened.
        leaves = [q for q in parts if any(w in semantics.get(q.child, "door") for w in ("door", "drawer"))]
        if not leaves:
            raise PartNetError(f"{folder}: semantics.txt names no door or drawer; give the link")
        part = max(leaves, key=lambda q: _frontal_area(q, up))
    else:
        named = [q for q in parts if opts.link in (q.joint, q.child)]
        if not named:
            choices = sorted(f"{q.child} ({q.joint}, {q.kind})" for q in parts)
            raise PartNetError(f"{folder}: link {opts.link!r}: expected one of {choices}")
        part = named[0]
    if part.kind == "revolute" and abs(float((up @ part.axis)[2])) < 0.95:
        raise PartNetError(f"{folder}: {part.child}'s hinge is not vertical (a flap, not a door)")
    if part.upper <= part.lower:
        raise PartNetError(f"{folder}: {part.child} cannot move (limits {part.lower}..{part.upper})")
    n = _front(part, up)
    rot = _yaw_matrix(math.pi - math.atan2(n[1], n[0])) @ up  # the leaf opens towards -x
    lever = _lever_on(part, parts, rot) if part.kind == "revolute" else None
    all_pts = whole @ rot.T
    height_raw = float(np.ptp(all_pts[:, 2]))
    footprint = float(max(np.ptp(all_pts[:, 0]), np.ptp(all_pts[:, 1])))
    if opts.height_m is not None:
        height_m = opts.height_m
    elif model_cat in REAL_HEIGHT_M:
        tall, low = REAL_HEIGHT_M[model_cat]
        height_m = tall if height_raw > TALL_ASPECT * footprint else low
    else:
        raise PartNetError(
            f"{folder}: category {model_cat!r} has no real height here (one of {sorted(REAL_HEIGHT_M)}); "
            "give height_m"
        )
    scale = height_m / height_raw
    category = "D" if part.kind == "prismatic" else ("C" if lever is None else "A")
    source = f"{folder}:{part.child}"
    leaf = part.leaf @ rot.T * scale
    if lever is None:
        named_handle = part.handle @ rot.T * scale
    else:  # the whole lever link is the handle, whatever its visuals are named
        named_handle = np.vstack([lever.leaf, lever.handle]) @ rot.T * scale
    handle, face, leaf_only = _find_handle(leaf, named_handle, source)
    floor = float(all_pts[:, 2].min()) * scale
    y0, y1 = np.percentile(leaf_only[:, 1], [0.5, 99.5])
    z0, z1 = np.percentile(leaf_only[:, 2], [0.5, 99.5])
    x_back = float(np.percentile(leaf_only[:, 0], 99.5))
    if part.kind == "revolute":
        hinge = float((rot @ part.axis_point)[1]) * scale
        hinge_side = "left" if hinge > (y0 + y1) / 2.0 else "right"
        width = float(max(abs(y1 - hinge), abs(hinge - y0)))
        ty = (width / 2.0 if hinge_side == "left" else -width / 2.0) - hinge
    else:
        hinge_side = "right"
        width = float(y1 - y0)
        ty = -float(handle.centre[1])
    shift = np.array([-face, ty, -floor])
    turn: Literal["cw", "ccw", "none"] = "none"
    lever_points: Literal["left", "right"] = "right"
    lever_arm = lever_travel = 0.0
    pivot_y = float(handle.centre[1])  # object frame, unshifted: a bar's centre, a lever's hub
    if lever is not None:
        # A lever's bar points away from its hub along +y (the direction the spec fields assume).
        if handle.direction[1] < 0:
            handle = _Handle(handle.centre, -handle.direction, handle.half_length, handle.standoff)
        hub_y = float((rot @ lever.axis_point)[1]) * scale
        lever_arm, pivot_y = abs(float(handle.centre[1]) - hub_y), hub_y
        if lever_arm < KNOB_ARM_RATIO * handle.half_length:
            raise PartNetError(
                f"{source}: its handle {lever.child} turns about its own middle (a knob, category B), "
                "which the loader does not build"
            )
        lever_points = "left" if handle.centre[1] > hub_y else "right"
        # Seen from the robot (looking along +x), a turn about +x is clockwise.
        turn = "cw" if float((rot @ lever.axis)[0]) > 0 else "ccw"
        lever_travel = lever.upper - lever.lower
    centre = handle.centre + shift
    kind = {"A": "door", "D": "drawer"}.get(category, "fridge" if model_cat == "Refrigerator" else "cabinet")
    dyn = opts.dynamics
    mass_d, friction_d, zone_d, threshold_d = _DEFAULTS[category]
    travel = (part.upper - part.lower) * (scale if category == "D" else 1.0)
    threshold = dyn.success_threshold if dyn.success_threshold is not None else threshold_d
    if threshold >= travel:
        raise PartNetError(f"{source}: travel {travel:.3f} is short of the success threshold {threshold:.3f}")
    unlatch = 0.0
    if lever is not None:
        unlatch = min(LEVER_UNLATCH_RAD, lever_travel / 2)
        unlatch = dyn.unlatch_angle if dyn.unlatch_angle is not None else unlatch
        if not 0.0 < unlatch < lever_travel:
            raise PartNetError(
                f"{source}: unlatch angle {unlatch:.3f} rad is outside the lever's travel "
                f"0..{lever_travel:.3f}"
            )
    leaf_mass = dyn.leaf_mass if dyn.leaf_mass is not None else mass_d[0 if kind == "fridge" else 1]
    hinge_y = width / 2.0 if hinge_side == "left" else -width / 2.0
    # Inertials, in each link's own (dataset) frame scaled to metres.
    leaf_link = index[part.child]
    leaf_pts_raw = np.vstack([part.leaf, part.handle])
    com_base = leaf_pts_raw.mean(axis=0) * scale
    # The measuring client's link frames are at the dataset's scale: positions scale, rotations do not.
    frame_pos, frame_rot = frames[part.child]
    com_local = frame_rot.T @ (com_base - frame_pos * scale)
    size_local = np.ptp((leaf_pts_raw * scale - frame_pos * scale) @ frame_rot, axis=0)
    inertials = {part.child: _inertial(leaf_mass, com_local, size_local)}
    handle_part = part if lever is None else lever
    if lever is not None:
        lever_raw = np.vstack([lever.leaf, lever.handle])
        lever_pos, lever_rot = frames[lever.child]
        inertials[lever.child] = _inertial(
            LEVER_MASS_KG,
            lever_rot.T @ (lever_raw.mean(axis=0) * scale - lever_pos * scale),
            np.ptp((lever_raw * scale - lever_pos * scale) @ lever_rot, axis=0),
        )
    urdf = _scaled_urdf(root, folder, scale, inertials)
    world_rot = rot  # object-frame orientation of the base
    base_position = (float(shift[0]), float(shift[1]), float(shift[2]))
    # Handle in the leaf link's frame (scaled): object frame -> base frame -> link frame.
    centre_base = world_rot.T @ (centre - shift)
    dir_base = world_rot.T @ handle.direction
    handle_pos, handle_rot = frames[handle_part.child]
    handle_centre = handle_rot.T @ (centre_base - handle_pos * scale)
    handle_dir = handle_rot.T @ dir_base
    mesh = MeshObject(
        source=source,
        urdf=urdf,
        base_position=base_position,
        base_orientation=_quat_xyzw(world_rot),
        leaf_link=leaf_link,
        handle_link=index[handle_part.child],
        leaf_zero=part.lower,
        handle_zero=lever.lower if lever is not None else 0.0,
        handle_centre=(float(handle_centre[0]), float(handle_centre[1]), float(handle_centre[2])),
        handle_direction=(float(handle_dir[0]), float(handle_dir[1]), float(handle_dir[2])),
        handle_half_length=handle.half_length,
        locked=tuple((index[q.child], q.lower) for q in parts if q is not part and q is not lever),
    )
    grey = (0.7, 0.7, 0.7, 1.0)
    return ObjectSpec(
        object_id=object_id or f"{PREFIX}{folder}:{part.child}",
        category=category,
        kind=kind,
        width=width,
        height=float(z1 - z0),
        thickness=max(0.005, x_back - face),
        bottom=float(z0) - floor,
        hinge_side=hinge_side,
        opens="pull",
        leaf_mass=leaf_mass,
        hinge_friction=dyn.hinge_friction if dyn.hinge_friction is not None else friction_d,
        hinge_damping=dyn.hinge_damping,
        closer_torque=dyn.closer_torque,
        closer_zone=dyn.closer_zone if dyn.closer_zone is not None else zone_d,
        latch_strength=dyn.latch_strength if lever is not None else 0.0,
        handle_height=float(centre[2]),
        handle_inset=width - abs(pivot_y + ty - hinge_y) if category != "D" else 0.0,
        handle_length=2.0 * (lever_arm if lever is not None else handle.half_length),
        handle_standoff=handle.standoff,
        turn=turn,
        lever_points=lever_points,
        unlatch_angle=unlatch,
        handle_travel=lever_travel,
        handle_spring=dyn.handle_spring if lever is not None else 0.0,
        success_threshold=threshold,
        leaf_rgba=grey,
        frame_rgba=grey,
        handle_rgba=grey,
        wall_rgba=grey,
        stripes=0,
        mesh=mesh,
    )
