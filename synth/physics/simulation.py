"""Rigid-body physics with pybullet (paper section 3.1: Bullet at 1/300 s per step).

Static scenery (the nine frameworks of the paper, built by :func:`build_framework`)
may be concave: it is made of planes, boxes and static triangle meshes.  Dynamic
objects collide through their convex hull, or, for concave shapes, through a
convex decomposition from pybullet's VHACD, cached on disk by content hash.

Every body's frame has its origin at the centre of mass, axes parallel to the
shape's own axes; its mass is ``rho * volume`` of the scaled mesh and its inertia
the diagonal of the mesh's inertia tensor in that frame.  :func:`simulate` steps
the world, records poses and all contact points with their impulses
(pybullet's ``normalForce * dt``), and stops early once every body has rested
for :data:`REST_HOLD_S`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import math
import operator
import os
import sys
import tempfile
from typing import Sequence

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from ..cache import atomic_save_npz, atomic_write_bytes, cache_root, content_hash, load_npz
from ..errors import ConfigError

__all__ = [
    "StaticPart",
    "Support",
    "Framework",
    "FRAMEWORKS",
    "build_framework",
    "BodySpec",
    "hull_topology",
    "hull_topologies",
    "Contacts",
    "SimulationResult",
    "collision_parts",
    "simulate",
    "DEFAULT_TIME_STEP_S",
    "GRAVITY_M_S2",
]

DEFAULT_TIME_STEP_S = 1.0 / 300.0
GRAVITY_M_S2 = 9.81
#: A body is at rest when its speed and angular speed stay below these for REST_HOLD_S.
REST_SPEED_M_S = 0.01
REST_SPIN_RAD_S = 0.1
REST_HOLD_S = 0.3
STATIC_BODY = -1
#: Bullet's rolling and spinning friction (resisting torque per unit normal force, metres): a few mm, of
#: the order of the contact patch of rigid objects on a wooden floor; without it polyhedral balls roll forever.
ROLLING_FRICTION_M = 0.005
#: collision='auto' uses the convex hull when the hull surface stays this close to the shape
#: (95th percentile distance / bbox diagonal), else VHACD: a hollow ball keeps its hull, a cup does not.
HULL_TOLERANCE = 0.03
#: Each convex collision part keeps at most this many vertices (farthest-point subset of its hull): Bullet's
#: convex-vs-triangle and GJK costs grow with the vertex count, and a 900-vertex hull made the concave
#: sceneries 5-10x slower; the subset's hull stays within about 1 % of the diagonal of a sphere's (tested).
MAX_HULL_VERTICES = 64
#: VHACD's pieces are merged (greedily, the pair whose joint hull adds the least volume first) down to this
#: many: Bullet's cost grows with the number of parts in contact, and a bell came out of VHACD in 24.
MAX_CONVEX_PARTS = 8


@contextlib.contextmanager
def quiet_native_output():
    """Silence C-level stdout/stderr (pybullet's banner, VHACD's progress) for the duration."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = os.dup(1), os.dup(2)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        yield
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        os.close(devnull)
        os.close(saved[0])
        os.close(saved[1])


def import_pybullet():
    """pybullet, imported without its build-time banner on stdout."""
    if "pybullet" not in sys.modules:
        with quiet_native_output():
            import pybullet  # noqa: F401
    return sys.modules["pybullet"]


@dataclasses.dataclass(frozen=True, eq=False)
class StaticPart:
    """One piece of static scenery: ``kind`` 'plane', 'box', 'mesh' or 'convex' (world frame, metres).

    A 'mesh' part collides as a concave triangle mesh; a 'convex' part is rendered from
    ``vertices``/``faces`` but collides as the compound of ``convex_parts`` (each a vertex array),
    which Bullet handles an order of magnitude faster than a triangle mesh under a resting body.
    """

    name: str
    kind: str
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    orientation_xyzw: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    half_extents: tuple[float, float, float] | None = None
    vertices: np.ndarray | None = None
    faces: np.ndarray | None = None
    convex_parts: tuple[np.ndarray, ...] | None = None

    def trimesh(self) -> trimesh.Trimesh:
        """The part as a triangle mesh in the world frame (for rendering); planes become a 20 m square."""
        if self.kind == "plane":
            mesh = trimesh.creation.box(extents=(20.0, 20.0, 0.02))
            mesh.apply_translation((0, 0, -0.01))
        elif self.kind == "box":
            mesh = trimesh.creation.box(extents=2 * np.asarray(self.half_extents))
        else:
            mesh = trimesh.Trimesh(self.vertices, self.faces, process=False)
        transform = np.eye(4)
        transform[:3, :3] = quaternions_to_matrices(self.orientation_xyzw)
        transform[:3, 3] = self.position
        return mesh.apply_transform(transform)


@dataclasses.dataclass(frozen=True)
class Support:
    """A horizontal rectangle objects can be placed on or dropped onto: top at ``z_m``."""

    name: str
    z_m: float
    x_range_m: tuple[float, float]
    y_range_m: tuple[float, float]
    #: size classes that are realistic on this support (the paper's second sampling constraint)
    size_classes: tuple[str, ...] = ("small", "medium", "large")


@dataclasses.dataclass(frozen=True, eq=False)
class Framework:
    """Static scenery of one of the paper's nine basic frameworks."""

    name: str
    parts: tuple[StaticPart, ...]
    supports: dict[str, Support]
    camera_position_m: tuple[float, float, float]
    camera_look_at_m: tuple[float, float, float]
    camera_fov_deg: float = 45.0


def _quat_from_axis_angle(axis: str, angle_rad: float) -> tuple[float, float, float, float]:
    """Quaternion (x, y, z, w) of a rotation by ``angle_rad`` about the coordinate axis ``'x'``, ``'y'`` or ``'z'``."""
    return tuple(float(v) for v in Rotation.from_euler(axis, angle_rad).as_quat())  # type: ignore[return-value]


def quaternions_to_matrices(q: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` from unit quaternions ``(..., 4)`` in pybullet's (x, y, z, w) order."""
    return Rotation.from_quat(np.asarray(q, dtype=np.float64)).as_matrix()


def _box(name, size, center, *, yaw_deg=0.0) -> StaticPart:
    half = tuple(float(s) / 2 for s in size)
    return StaticPart(name, "box", tuple(float(c) for c in center), _quat_from_axis_angle("z", math.radians(yaw_deg)), half)


def _ground() -> StaticPart:
    return StaticPart("ground", "plane")


def _table_parts(prefix, *, top_size, height, leg=0.05, top_thickness=0.04, center=(0.0, 0.0)) -> list[StaticPart]:
    cx, cy = center
    sx, sy = top_size
    parts = [_box(f"{prefix}_top", (sx, sy, top_thickness), (cx, cy, height - top_thickness / 2))]
    leg_height = height - top_thickness
    for i, (dx, dy) in enumerate([(1, 1), (1, -1), (-1, 1), (-1, -1)]):
        x = cx + dx * (sx / 2 - leg)
        y = cy + dy * (sy / 2 - leg)
        parts.append(_box(f"{prefix}_leg{i}", (leg, leg, leg_height), (x, y, leg_height / 2)))
    return parts


def _flat_ground() -> Framework:
    return Framework("flat_ground", (_ground(),), {"ground": Support("ground", 0.0, (-0.6, 0.6), (-0.6, 0.6))},
                     (2.2, -2.2, 1.4), (0.0, 0.0, 0.2))


def _ramp(angle_deg: float = 20.0) -> Framework:
    length, width, thickness = 2.0, 1.2, 0.1
    a = math.radians(angle_deg)
    # the ramp's top surface passes through z = 0 at x = +length/2 * cos(a) and rises towards -x
    cx, cz = 0.0, length / 2 * math.sin(a) - thickness / 2 * math.cos(a)
    ramp = StaticPart("ramp", "box", (cx, 0.0, cz), _quat_from_axis_angle("y", a), (length / 2, width / 2, thickness / 2))
    top_high = length * math.sin(a)
    return Framework("ramp", (_ground(), ramp),
                     # the paper's relative-size constraint: chairs, tables and shelves do not start on a ramp
                     {"ramp_top": Support("ramp_top", top_high, (-0.8, -0.6), (-0.3, 0.3), ("small", "medium")),
                      "ground": Support("ground", 0.0, (1.2, 1.8), (-0.5, 0.5))},
                     (1.5, -3.0, 1.5), (0.2, 0.0, 0.3))


def _staircase(n_steps: int = 4, rise_m: float = 0.18, run_m: float = 0.3) -> Framework:
    parts = [_ground()]
    for i in range(n_steps):
        height = rise_m * (i + 1)
        parts.append(_box(f"step{i}", (run_m, 1.2, height), (-(i + 0.5) * run_m, 0.0, height / 2)))
    top = rise_m * n_steps
    return Framework("staircase", tuple(parts),
                     # a 0.3 m step holds small objects only (the paper's relative-size constraint)
                     {"top_step": Support("top_step", top, (-(n_steps - 0.3) * run_m, -(n_steps - 0.7) * run_m),
                                          (-0.3, 0.3), ("small",)),
                      "ground": Support("ground", 0.0, (0.2, 0.8), (-0.4, 0.4))},
                     (1.6, -2.6, 1.6), (-0.4, 0.0, 0.4))


def _corner() -> Framework:
    parts = (_ground(), _box("wall_x", (0.1, 2.0, 1.2), (-1.05, 0.0, 0.6)), _box("wall_y", (2.0, 0.1, 1.2), (0.0, 1.05, 0.6)))
    return Framework("corner", parts, {"ground": Support("ground", 0.0, (-0.9, -0.2), (0.2, 0.9), ("small", "medium"))},
                     (1.6, -1.8, 1.3), (-0.5, 0.5, 0.3))


def _bowl_tiles(radius_m: float, thickness_m: float, n_azimuth: int, n_polar: int) -> tuple[np.ndarray, ...]:
    """Convex tiles of the lower half of a spherical shell centred at the origin: each tile is the hull
    of its four corners on the inner and the outer sphere (chord error ``r (1 - cos(pi / n_azimuth))``)."""
    polar = np.linspace(math.pi / 2, math.pi, n_polar + 1)
    azimuth = np.linspace(0.0, 2 * math.pi, n_azimuth + 1)
    tiles = []
    for i in range(n_polar):
        for j in range(n_azimuth):
            corners = []
            for t in polar[i:i + 2]:
                for a in azimuth[j:j + 2]:
                    direction = (math.sin(t) * math.cos(a), math.sin(t) * math.sin(a), math.cos(t))
                    corners += [np.multiply(direction, radius_m), np.multiply(direction, radius_m - thickness_m)]
            tiles.append(np.unique(np.round(np.array(corners), 12), axis=0))
    return tuple(tiles)


def _hemispherical_shell(radius_m: float = 0.6, thickness_m: float = 0.03) -> Framework:
    # a bowl open at the top: the lower half of a spherical shell resting on the ground; it is rendered
    # from a smooth mesh and collides through convex tiles (5 mm chord error at the default size)
    outer = trimesh.creation.icosphere(subdivisions=4, radius=radius_m)
    inner = trimesh.creation.icosphere(subdivisions=4, radius=radius_m - thickness_m)
    cut = trimesh.creation.box(extents=(3 * radius_m,) * 3)
    cut.apply_translation((0, 0, 1.5 * radius_m))
    shell = outer.difference(inner).difference(cut)
    shell.apply_translation((0, 0, radius_m))
    tiles = tuple(t + (0.0, 0.0, radius_m) for t in _bowl_tiles(radius_m, thickness_m, 24, 6))
    part = StaticPart("shell", "convex", vertices=np.asarray(shell.vertices), faces=np.asarray(shell.faces),
                      convex_parts=tiles)
    return Framework("hemispherical_shell", (_ground(), part),
                     {"shell_rim": Support("shell_rim", radius_m, (-0.25, 0.25), (-0.25, 0.25), ("small", "medium"))},
                     (1.4, -1.8, 1.6), (0.0, 0.0, 0.35))


def _table_on_ground() -> Framework:
    parts = [_ground(), *_table_parts("table", top_size=(1.2, 0.8), height=0.75)]
    return Framework("table_on_ground", tuple(parts),
                     {"table": Support("table", 0.75, (-0.45, 0.45), (-0.3, 0.3), ("small",)),
                      "ground": Support("ground", 0.0, (0.9, 1.5), (-0.6, 0.6), ("small", "medium", "large"))},
                     (2.0, -2.2, 1.7), (0.3, 0.0, 0.5))


def _uneven_floor(bump_height_m: float = 0.06, n: int = 41, extent_m: float = 4.0) -> Framework:
    xs = np.linspace(-extent_m / 2, extent_m / 2, n)
    x, y = np.meshgrid(xs, xs, indexing="ij")
    z = bump_height_m * (np.sin(3.1 * x) * np.cos(2.3 * y) + 0.5 * np.sin(5.7 * x + 1.3) * np.sin(4.9 * y + 0.7))
    vertices = np.stack([x, y, z], -1).reshape(-1, 3)
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    part = StaticPart("uneven_floor", "mesh", vertices=vertices, faces=faces)
    return Framework("uneven_floor", (part,),
                     {"ground": Support("ground", float(z.max()), (-0.6, 0.6), (-0.6, 0.6))},
                     (2.2, -2.2, 1.5), (0.0, 0.0, 0.2))


def _study_room() -> Framework:
    parts = [_ground(), _box("wall_back", (4.0, 0.1, 2.5), (0.0, 1.55, 1.25)), _box("wall_side", (0.1, 3.2, 2.5), (-2.05, 0.0, 1.25))]
    parts += _table_parts("desk", top_size=(1.4, 0.7), height=0.74, center=(-0.6, 1.05))
    parts += [_box("shelf_body", (0.4, 1.0, 1.6), (-1.75, -0.2, 0.8)), _box("shelf_board", (0.45, 1.0, 0.03), (-1.55, -0.2, 1.615))]
    return Framework("study_room", tuple(parts),
                     {"desk": Support("desk", 0.74, (-1.1, -0.1), (0.85, 1.25), ("small",)),
                      "shelf": Support("shelf", 1.63, (-1.7, -1.45), (-0.55, 0.15), ("small",)),
                      "ground": Support("ground", 0.0, (-0.5, 0.8), (-0.8, 0.4))},
                     (1.8, -2.6, 1.8), (-0.6, 0.3, 0.6))


def _dining_table() -> Framework:
    parts = [_ground(), *_table_parts("dining", top_size=(1.8, 0.9), height=0.76)]
    for i, (x, y) in enumerate([(-0.5, 0.7), (0.5, 0.7), (-0.5, -0.7), (0.5, -0.7)]):
        parts.append(_box(f"chair{i}_seat", (0.45, 0.45, 0.04), (x, y, 0.45)))
    return Framework("dining_table", tuple(parts),
                     {"table": Support("table", 0.76, (-0.7, 0.7), (-0.3, 0.3), ("small",)),
                      "ground": Support("ground", 0.0, (1.2, 1.7), (-0.5, 0.5), ("small", "medium"))},
                     (2.2, -2.4, 1.9), (0.0, 0.0, 0.6))


FRAMEWORKS = {
    "flat_ground": _flat_ground,
    "ramp": _ramp,
    "staircase": _staircase,
    "corner": _corner,
    "hemispherical_shell": _hemispherical_shell,
    "table_on_ground": _table_on_ground,
    "uneven_floor": _uneven_floor,
    "study_room": _study_room,
    "dining_table": _dining_table,
}


def build_framework(name: str, **options) -> Framework:
    """One of the nine frameworks by name, with its options (e.g. ``ramp`` takes ``angle_deg``).

    Frameworks are immutable and kept per process (the shell's mesh boolean costs tens of ms).
    """
    if name not in FRAMEWORKS:
        raise ConfigError(f"unknown framework {name!r}; frameworks: {', '.join(FRAMEWORKS)}")
    key = (name, repr(sorted(options.items())))
    if key not in _FRAMEWORK_MEMO:
        try:
            framework = FRAMEWORKS[name](**options)
        except TypeError as exc:
            raise ConfigError(f"bad options for framework {name!r}: {exc}") from None
        for part in framework.parts:
            for array in (part.vertices, part.faces, *(part.convex_parts or ())):
                if array is not None:
                    array.setflags(write=False)
        _FRAMEWORK_MEMO[key] = framework
    return _FRAMEWORK_MEMO[key]


_FRAMEWORK_MEMO: dict[tuple[str, str], Framework] = {}


@dataclasses.dataclass(frozen=True, eq=False)
class BodySpec:
    """A dynamic body: convex collision parts in its COM frame and its initial state (world frame, SI)."""

    name: str
    convex_parts: tuple[np.ndarray, ...]
    mass_kg: float
    inertia_diagonal_kg_m2: tuple[float, float, float]
    friction: float
    restitution: float
    position_m: tuple[float, float, float]
    orientation_xyzw: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    linear_velocity_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    angular_velocity_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    #: :func:`hull_topologies` of the parts before scaling (None: computed from ``convex_parts``; a body of one
    #: part passes its vertices to pybullet and needs none)
    convex_hulls: tuple[tuple[np.ndarray, np.ndarray], ...] | None = None


def _obj_objects(text: str) -> list[np.ndarray]:
    """Vertices of each ``o`` block of a Wavefront OBJ that lists every object's ``v`` lines after its ``o`` line
    (VHACD's output; trimesh's loader merges the blocks into one mesh)."""
    objects: list[list[list[float]]] = []
    for line in text.splitlines():
        if line.startswith("o "):
            objects.append([])
        elif line.startswith("v "):
            if not objects:
                objects.append([])
            objects[-1].append([float(x) for x in line.split()[1:4]])
    return [np.asarray(o, dtype=np.float64) for o in objects if len(o) >= 4]


def _run_vhacd(mesh: trimesh.Trimesh) -> list[np.ndarray]:
    pybullet = import_pybullet()
    with tempfile.TemporaryDirectory(prefix="vhacd-") as scratch:
        src, dst, log = (os.path.join(scratch, n) for n in ("in.obj", "out.obj", "log.txt"))
        mesh.export(src)
        with quiet_native_output():
            client = pybullet.connect(pybullet.DIRECT)
            try:
                pybullet.vhacd(src, dst, log, resolution=20000, maxNumVerticesPerCH=64, physicsClientId=client)
            finally:
                pybullet.disconnect(client)
        with open(dst) as handle:
            parts = _obj_objects(handle.read())
    if not parts:
        raise ConfigError("VHACD produced no convex parts for this shape")
    return parts


def merge_convex_parts(parts: Sequence[np.ndarray], max_parts: int = MAX_CONVEX_PARTS) -> list[np.ndarray]:
    """Merge convex parts (vertex arrays) until at most ``max_parts`` remain, each time the pair whose
    joint convex hull adds the least volume to the two parts' own hull volumes (deterministic order)."""
    parts = [np.asarray(part, dtype=np.float64) for part in parts]
    if len(parts) <= max_parts:
        return parts

    def hull(points):
        return trimesh.convex.convex_hull(points)

    volumes = [abs(hull(part).volume) for part in parts]
    added = {}
    for i in range(len(parts)):
        for j in range(i + 1, len(parts)):
            joint = hull(np.concatenate([parts[i], parts[j]]))
            added[i, j] = (abs(joint.volume) - volumes[i] - volumes[j], joint)
    alive = set(range(len(parts)))
    while len(alive) > max_parts:
        (i, j), (_, joint) = min(((k, v) for k, v in added.items()), key=lambda item: (item[1][0], item[0]))
        parts[i], volumes[i] = np.asarray(joint.vertices), abs(joint.volume)
        alive.discard(j)
        added = {k: v for k, v in added.items() if j not in k and i not in k}
        for k in alive - {i}:
            a, b = min(i, k), max(i, k)
            merged = hull(np.concatenate([parts[a], parts[b]]))
            added[a, b] = (abs(merged.volume) - volumes[a] - volumes[b], merged)
    return [parts[k] for k in sorted(alive)]


def limit_hull_vertices(vertices: np.ndarray, max_vertices: int = MAX_HULL_VERTICES) -> np.ndarray:
    """The hull vertices of ``vertices`` ``(n, 3)``, reduced to at most ``max_vertices`` by farthest-point
    sampling (deterministic: it starts from the vertex farthest from the centroid)."""
    points = np.asarray(trimesh.convex.convex_hull(np.asarray(vertices, dtype=np.float64)).vertices)
    if len(points) <= max_vertices:
        return points
    chosen = [int(np.argmax(np.linalg.norm(points - points.mean(0), axis=1)))]
    distance = np.linalg.norm(points - points[chosen[0]], axis=1)
    for _ in range(max_vertices - 1):
        chosen.append(int(np.argmax(distance)))
        distance = np.minimum(distance, np.linalg.norm(points - points[chosen[-1]], axis=1))
    return points[np.sort(chosen)]


def collision_parts(mesh: trimesh.Trimesh, *, method: str = "auto", cache: bool = True,
                    max_vertices: int = MAX_HULL_VERTICES) -> tuple[tuple[np.ndarray, ...], str]:
    """Convex parts approximating ``mesh`` (same frame): its hull, or VHACD's decomposition (cached).

    ``method`` is 'hull', 'vhacd' or 'auto': the hull when its surface stays within
    :data:`HULL_TOLERANCE` of the shape (95th percentile over 500 sampled hull points), else VHACD.
    VHACD's pieces are merged down to :data:`MAX_CONVEX_PARTS`; each part keeps at most
    ``max_vertices`` hull vertices (0: all of them; the fidelity knob ``hull_max_vertices``).  Returns the parts and the method used.
    """
    if method not in ("auto", "hull", "vhacd"):
        raise ConfigError(f"collision method must be 'auto', 'hull' or 'vhacd'; got {method!r}")
    if isinstance(max_vertices, bool) or not isinstance(max_vertices, (int, np.integer)) or not (
            max_vertices == 0 or max_vertices >= 4):
        raise ConfigError(f"max_vertices must be 0 (the full hull) or an integer >= 4; got {max_vertices!r}")
    memo_key = content_hash("collision", np.asarray(mesh.vertices), np.asarray(mesh.faces), method, int(max_vertices),
                            MAX_CONVEX_PARTS)
    if memo_key in _COLLISION_MEMO:
        return _COLLISION_MEMO[memo_key]
    # the final parts are a disk-cache entry of their own: merging VHACD's pieces costs a fresh process about
    # 0.4 s per shape (dozens of hulls), which every generation or DataLoader worker paid again
    key = content_hash(_COLLISION_PARTS_VERSION, np.asarray(mesh.vertices), np.asarray(mesh.faces), method,
                       int(max_vertices), MAX_CONVEX_PARTS, HULL_TOLERANCE)
    path = cache_root() / "collision_parts" / f"{key}.npz"
    entry = load_npz(path) if cache else None
    part_names = _part_names(entry) if entry is not None and "method" in entry else None
    if part_names:
        result = tuple(entry[name] for name in part_names), str(entry["method"])
    else:
        parts, used = _collision_parts(mesh, method, cache)
        merged = merge_convex_parts(parts)
        result = tuple(limit_hull_vertices(part, max_vertices) if max_vertices else part for part in merged), used
        if cache:
            atomic_save_npz(path, method=np.array(used), **{f"part{i}": part for i, part in enumerate(result[0])})
    if len(_COLLISION_MEMO) > 512:
        _COLLISION_MEMO.clear()
    _COLLISION_MEMO[memo_key] = result
    return result


_COLLISION_MEMO: dict[str, tuple[tuple[np.ndarray, ...], str]] = {}

#: Bump when what collision_parts computes changes (the merge, the vertex limit, the auto rule).
_COLLISION_PARTS_VERSION = "collision-parts-v1"


def _part_names(entry: dict[str, np.ndarray]) -> list[str] | None:
    """The ``part0, part1, ...`` keys of a cache entry in order, or None unless they run from 0 without a gap
    (an entry written by other code is then recomputed, not misread)."""
    names = [key for key in entry if key.startswith("part")]
    expected = [f"part{i}" for i in range(len(names))]
    return expected if names and sorted(names) == sorted(expected) else None


def _collision_parts(mesh: trimesh.Trimesh, method: str, cache: bool) -> tuple[tuple[np.ndarray, ...], str]:
    hull = mesh.convex_hull
    if method == "auto":
        samples, _ = trimesh.sample.sample_surface_even(hull, 500, seed=0)
        _, distance, _ = trimesh.proximity.closest_point(mesh, samples)
        diagonal = float(np.linalg.norm(mesh.extents))
        method = "hull" if np.percentile(distance, 95) <= HULL_TOLERANCE * diagonal else "vhacd"
    if method == "hull":
        return (np.asarray(hull.vertices),), "hull"
    key = content_hash("vhacd-v2", np.asarray(mesh.vertices), np.asarray(mesh.faces))
    path = cache_root() / "vhacd" / f"{key}.npz"
    if cache and path.is_file():
        with np.load(path) as data:
            return tuple(data[k] for k in sorted(data.files, key=lambda s: int(s[4:]))), "vhacd"
    parts = _run_vhacd(mesh)
    if cache:
        atomic_save_npz(path, **{f"part{i}": p for i, p in enumerate(parts)})
    return tuple(parts), "vhacd"


@dataclasses.dataclass(frozen=True, eq=False)
class Contacts:
    """All contact points of a simulation, one row each (world frame).

    ``body_a``/``body_b`` index the dynamic bodies (``-1`` = static scenery, always ``body_b``);
    ``normal_on_b`` points from B towards A; ``impulse_ns`` is ``normalForce * dt``.
    """

    step: np.ndarray
    body_a: np.ndarray
    body_b: np.ndarray
    point_on_a_m: np.ndarray
    point_on_b_m: np.ndarray
    normal_on_b: np.ndarray
    impulse_ns: np.ndarray
    static_name: np.ndarray

    def __len__(self) -> int:
        return int(self.step.shape[0])


@dataclasses.dataclass(frozen=True, eq=False)
class SimulationResult:
    """Trajectories ``(n_steps + 1, n_bodies, ...)`` sampled at ``times_s`` and every contact."""

    times_s: np.ndarray
    positions_m: np.ndarray
    orientations_xyzw: np.ndarray
    linear_velocities_m_s: np.ndarray
    angular_velocities_rad_s: np.ndarray
    contacts: Contacts
    time_step_s: float
    rest_time_s: float | None
    body_names: tuple[str, ...]

    def point_velocity(self, step: int, body: int, point_m: np.ndarray) -> np.ndarray:
        """Velocity (m/s) of the material point of ``body`` at world ``point_m`` at recorded ``step``."""
        if body < 0:
            return np.zeros(3)
        arm = np.asarray(point_m) - self.positions_m[step, body]
        return self.linear_velocities_m_s[step, body] + np.cross(self.angular_velocities_rad_s[step, body], arm)

    def pose_at(self, time_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Positions ``(n_bodies, 3)`` and rotation matrices ``(n_bodies, 3, 3)`` at the nearest recorded step
        (held at the final pose after the simulation stopped)."""
        index = min(int(round(time_s / self.time_step_s)), len(self.times_s) - 1)
        return self.positions_m[index], quaternions_to_matrices(self.orientations_xyzw[index])


def hull_topology(part: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(vertex_ids, triangles)`` of the convex hull of ``part`` ``(n, 3)``: its hull vertices are
    ``part[vertex_ids]`` and ``triangles`` index them (trimesh's ``convex_hull``, outward winding).

    The hull of a part scaled about the origin has the same vertices and triangles, so a body's collision
    hulls are computed once per shape and not again for every size it is drawn at (:func:`hull_topologies`).
    """
    part = np.asarray(part, dtype=np.float64)
    hull = trimesh.convex.convex_hull(part)
    # each hull vertex's row in the part (its first, if the part repeats a point)
    rows = {tuple(v): i for i, v in reversed(list(enumerate(part.tolist())))}
    vertex_ids = np.array([rows[tuple(v)] for v in np.asarray(hull.vertices).tolist()], dtype=np.int64)
    return vertex_ids, np.asarray(hull.faces, dtype=np.int64)


def hull_topologies(parts: Sequence[np.ndarray], *, cache: bool = True) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
    """:func:`hull_topology` of every part of a body's shape (unscaled), memoized and stored in the disk cache
    (``hulls/``, keyed by the parts), so that a fresh process reads them instead of computing them again."""
    parts = [np.asarray(part, dtype=np.float64) for part in parts]
    key = content_hash(_HULLS_VERSION, *parts)
    cached = _HULL_MEMO.get(key)
    if cached is not None:
        return cached
    path = cache_root() / "hulls" / f"{key}.npz"
    entry = load_npz(path) if cache else None
    if entry is not None and all(f"ids{k}" in entry and f"triangles{k}" in entry for k in range(len(parts))):
        cached = tuple((entry[f"ids{k}"], entry[f"triangles{k}"]) for k in range(len(parts)))
    else:
        cached = tuple(hull_topology(part) for part in parts)
        if cache:
            atomic_save_npz(path, **{f"{name}{k}": array for k, hull in enumerate(cached)
                                     for name, array in zip(("ids", "triangles"), hull)})
    if len(_HULL_MEMO) > 1024:
        _HULL_MEMO.clear()
    _HULL_MEMO[key] = cached
    return cached


_HULL_MEMO: dict[str, tuple[tuple[np.ndarray, np.ndarray], ...]] = {}

#: Bump when what hull_topology computes changes.
_HULLS_VERSION = "hull-topology-v1"


def _obj_text(parts: Sequence[np.ndarray], hulls: Sequence[tuple[np.ndarray, np.ndarray]]) -> bytes:
    lines, offset = [], 1
    for k, (vertices, (vertex_ids, triangles)) in enumerate(zip(parts, hulls)):
        lines.append(f"o part{k}")
        lines += [f"v {x!r} {y!r} {z!r}" for x, y, z in np.asarray(vertices)[vertex_ids].tolist()]
        lines += [f"f {a + offset} {b + offset} {c + offset}" for a, b, c in np.asarray(triangles).tolist()]
        offset += len(vertex_ids)
    return ("\n".join(lines) + "\n").encode()


def _compound_shape(p, client, parts: Sequence[np.ndarray],
                    hulls: Sequence[tuple[np.ndarray, np.ndarray]] | None = None) -> int:
    """One collision shape from several convex parts (same frame): pybullet builds a compound of one hull per
    ``o`` block when it loads a multi-object OBJ (``createCollisionShapeArray`` takes no vertex lists).

    Without ``hulls`` (scenery, the same every clip) the hulls are computed here and the OBJ is cached under the
    cache root by content hash.  With ``hulls`` (:func:`hull_topologies` of a body's unscaled parts, which a
    body's parts scaled to its size share) the OBJ goes to a temporary file, deleted once loaded: a body's size
    is drawn per clip, so a cached file would never be read again.
    """
    if hulls is None:
        key = content_hash("compound-obj-v2", *[np.asarray(v, dtype=np.float64) for v in parts])
        path = cache_root() / "collision" / f"{key}.obj"
        if not path.is_file():
            atomic_write_bytes(path, _obj_text(parts, [hull_topology(part) for part in parts]))
        shape = p.createCollisionShape(p.GEOM_MESH, fileName=str(path), physicsClientId=client)
    else:
        if len(hulls) != len(parts):
            raise ConfigError(f"{len(parts)} convex parts but {len(hulls)} hulls")
        handle, name = tempfile.mkstemp(prefix="compound-", suffix=".obj")
        try:
            with os.fdopen(handle, "wb") as stream:
                stream.write(_obj_text(parts, hulls))
            shape = p.createCollisionShape(p.GEOM_MESH, fileName=name, physicsClientId=client)
        finally:
            os.unlink(name)
        path = name
    if shape < 0:
        raise ConfigError(f"pybullet could not build a compound collision shape from {path}")
    return shape


def _add_static(p, client, part: StaticPart, friction: float, restitution: float) -> int:
    if part.kind == "plane":
        shape = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=client)
    elif part.kind == "box":
        shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=list(part.half_extents), physicsClientId=client)
    elif part.kind == "mesh":
        shape = p.createCollisionShape(p.GEOM_MESH, vertices=np.asarray(part.vertices).tolist(),
                                       indices=np.asarray(part.faces).ravel().astype(int).tolist(),
                                       flags=p.GEOM_FORCE_CONCAVE_TRIMESH, physicsClientId=client)
    elif part.kind == "convex":
        shape = _compound_shape(p, client, part.convex_parts)
    else:
        raise ConfigError(f"unknown static part kind {part.kind!r}")
    body = p.createMultiBody(0.0, shape, -1, list(part.position), list(part.orientation_xyzw), physicsClientId=client)
    p.changeDynamics(body, -1, lateralFriction=friction, restitution=restitution, physicsClientId=client)
    return body


def _add_dynamic(p, client, spec: BodySpec) -> int:
    if len(spec.convex_parts) == 1:
        shape = p.createCollisionShape(p.GEOM_MESH, vertices=np.asarray(spec.convex_parts[0]).tolist(), physicsClientId=client)
    else:
        shape = _compound_shape(p, client, spec.convex_parts, spec.convex_hulls)
    body = p.createMultiBody(spec.mass_kg, shape, -1, list(spec.position_m), list(spec.orientation_xyzw),
                             physicsClientId=client)
    p.changeDynamics(body, -1, lateralFriction=spec.friction, restitution=spec.restitution,
                     localInertiaDiagonal=list(spec.inertia_diagonal_kg_m2), linearDamping=0.0, angularDamping=0.0,
                     rollingFriction=ROLLING_FRICTION_M, spinningFriction=ROLLING_FRICTION_M, physicsClientId=client)
    p.resetBaseVelocity(body, list(spec.linear_velocity_m_s), list(spec.angular_velocity_rad_s), physicsClientId=client)
    return body


class InterpenetrationError(ConfigError):
    """Bodies overlap the scenery or each other at the start; ``bodies`` are their indices."""

    def __init__(self, message: str, *, bodies: tuple[int, ...]):
        super().__init__(message)
        self.bodies = bodies


_WORLD: dict[str, int] = {}


def _empty_world(p) -> int:
    """This process's pybullet DIRECT client with an empty world.

    Connecting costs milliseconds per clip, so the client is kept and ``resetSimulation``
    (which rebuilds the dynamics world) clears it between simulations; a forked child
    connects its own.  Results do not depend on what ran before (tested).
    """
    pid = os.getpid()
    client = _WORLD.get("client")
    if _WORLD.get("pid") != pid or client is None or not p.isConnected(physicsClientId=client):
        client = p.connect(p.DIRECT)
        _WORLD.update(pid=pid, client=client)
    else:
        p.resetSimulation(physicsClientId=client)
    return client


def _contacts_table(raw: list[tuple], static_ids: dict[int, str], index_of: dict[int, int],
                    time_step_s: float) -> Contacts:
    """pybullet contact tuples (``(step, contacts of that step)`` pairs) to :class:`Contacts`: static-static
    pairs and points with no normal force dropped; the dynamic body is always A (sides swapped and the
    normal flipped where needed)."""
    flat = [c for _, per_step in raw for c in per_step]
    if flat:
        steps = np.repeat(np.array([step for step, _ in raw], dtype=np.int64),
                          [len(per_step) for _, per_step in raw])
        n = len(flat)

        def scalars(k, dtype):
            return np.fromiter(map(operator.itemgetter(k), flat), dtype=dtype, count=n)

        def vectors(k):
            return np.fromiter(itertools.chain.from_iterable(map(operator.itemgetter(k), flat)), dtype=np.float64,
                               count=3 * n).reshape(n, 3)

        ids_a, ids_b = scalars(1, np.int64), scalars(2, np.int64)
        on_a, on_b, normal, force = vectors(5), vectors(6), vectors(7), scalars(9, np.float64)
        static = np.array(sorted(static_ids), dtype=np.int64)
        a_static, b_static = np.isin(ids_a, static), np.isin(ids_b, static)
        keep = ~(a_static & b_static) & (force > 0)
        steps, ids_a, ids_b, on_a, on_b, normal, force, swap = (
            x[keep] for x in (steps, ids_a, ids_b, on_a, on_b, normal, force, a_static))
    if not flat or len(steps) == 0:
        z3 = np.zeros((0, 3))
        return Contacts(np.zeros(0, int), np.zeros(0, int), np.zeros(0, int), z3, z3, z3, np.zeros(0),
                        np.zeros(0, dtype=object))
    on_a, on_b = np.where(swap[:, None], on_b, on_a), np.where(swap[:, None], on_a, on_b)
    normal = np.where(swap[:, None], -normal, normal)
    a, b = np.where(swap, ids_b, ids_a), np.where(swap, ids_a, ids_b)
    body_a = np.array([index_of[x] for x in a.tolist()], dtype=np.int64)
    body_b = np.array([index_of.get(x, STATIC_BODY) for x in b.tolist()], dtype=np.int64)
    static_name = np.array([static_ids.get(x, "") for x in b.tolist()], dtype=object)
    return Contacts(steps, body_a, body_b, on_a, on_b, normal, force * time_step_s, static_name)


def simulate(
    framework: Framework,
    bodies: Sequence[BodySpec],
    *,
    duration_s: float,
    time_step_s: float = DEFAULT_TIME_STEP_S,
    static_friction: float = 0.45,
    static_restitution: float = 0.5,
    stop_when_resting: bool = True,
    penetration_tolerance_m: float = 1e-3,
    sleep_resting: bool = True,
) -> SimulationResult:
    """Simulate ``bodies`` in ``framework`` for ``duration_s`` (or until all rest).

    With ``sleep_resting`` (the default) a body that has rested for ``REST_HOLD_S`` on its own is put to sleep
    (Bullet's ``ACTIVATION_STATE_SLEEP``): Bullet neither integrates it nor tests it against the scenery until a
    moving body touches it, which wakes it (Bullet's own sleeping waits 2 s).  On 180 clips of three recipes it
    left every impact (body, time, impulse, point) exactly as without it and took 5-9 % off the physics
    (``benchmarks/bench_physics_sleeping.py``); a sleeping body's pose is frozen instead of creeping.

    Raises :class:`ConfigError` if a body starts interpenetrating the scenery or another body
    by more than ``penetration_tolerance_m``.
    """
    p = import_pybullet()
    if not (math.isfinite(duration_s) and duration_s > 0):
        raise ConfigError(f"duration_s must be > 0; got {duration_s!r}")
    if not (math.isfinite(time_step_s) and 0 < time_step_s <= 0.05):
        raise ConfigError(f"time_step_s must be in (0, 0.05]; got {time_step_s!r}")
    client = _empty_world(p)  # the bodies stay until the next simulation resets the world
    p.setGravity(0, 0, -GRAVITY_M_S2, physicsClientId=client)
    p.setPhysicsEngineParameter(fixedTimeStep=time_step_s, numSubSteps=0, numSolverIterations=50,
                                deterministicOverlappingPairs=1, physicsClientId=client)
    static_ids = {_add_static(p, client, part, static_friction, static_restitution): part.name for part in framework.parts}
    body_ids = [_add_dynamic(p, client, spec) for spec in bodies]
    if sleep_resting:
        for bid in body_ids:
            p.changeDynamics(bid, -1, activationState=p.ACTIVATION_STATE_ENABLE_SLEEPING, physicsClientId=client)
    index_of = {bid: i for i, bid in enumerate(body_ids)}
    p.performCollisionDetection(physicsClientId=client)
    for i, bid in enumerate(body_ids):
        for other in list(static_ids) + body_ids[i + 1:]:
            for c in p.getClosestPoints(bid, other, 0.0, physicsClientId=client):
                if c[8] < -penetration_tolerance_m:
                    what = static_ids.get(other) or bodies[index_of[other]].name
                    raise InterpenetrationError(
                        f"object '{bodies[i].name}' interpenetrates '{what}' at the start by {-c[8] * 1000:.1f} mm; "
                        "raise it or move it apart",
                        bodies=(i,) if other in static_ids else (i, index_of[other]),
                    )
    n_steps = int(math.ceil(duration_s / time_step_s))
    n_bodies = len(body_ids)
    # per step: flat lists of floats, turned into arrays once at the end (per-step arrays dominate otherwise)
    initial = [p.getBasePositionAndOrientation(b, physicsClientId=client) for b in body_ids]
    positions = [[x for s in initial for x in s[0]]]
    orientations = [[x for s in initial for x in s[1]]]
    velocities = [[float(x) for s in bodies for x in s.linear_velocity_m_s]]
    spins = [[float(x) for s in bodies for x in s.angular_velocity_rad_s]]
    raw_contacts: list[tuple] = []  # (step, that step's pybullet contact tuples); sorted out with numpy at the end
    rest_time = None
    hold_steps = int(math.ceil(REST_HOLD_S / time_step_s))
    rest_speed2, rest_spin2 = REST_SPEED_M_S**2, REST_SPIN_RAD_S**2
    # per body: consecutive steps below the rest speeds; all bodies have rested together for min(still_steps)
    still_steps = [0] * len(body_ids)
    asleep = [False] * len(body_ids)
    sleep_state = p.ACTIVATION_STATE_SLEEP
    for step in range(1, n_steps + 1):
        p.stepSimulation(physicsClientId=client)
        raw_contacts.append((step, p.getContactPoints(physicsClientId=client)))
        position, orientation, velocity, spin = [], [], [], []
        for k, b in enumerate(body_ids):
            pos, orn = p.getBasePositionAndOrientation(b, physicsClientId=client)
            lin, ang = p.getBaseVelocity(b, physicsClientId=client)
            position.extend(pos)
            orientation.extend(orn)
            velocity.extend(lin)
            spin.extend(ang)
            if (lin[0] * lin[0] + lin[1] * lin[1] + lin[2] * lin[2] >= rest_speed2
                    or ang[0] * ang[0] + ang[1] * ang[1] + ang[2] * ang[2] >= rest_spin2):
                still_steps[k], asleep[k] = 0, False
            else:
                still_steps[k] += 1
                if sleep_resting and not asleep[k] and still_steps[k] >= hold_steps:
                    p.changeDynamics(b, -1, activationState=sleep_state, physicsClientId=client)
                    asleep[k] = True
        positions.append(position)
        orientations.append(orientation)
        velocities.append(velocity)
        spins.append(spin)
        resting_steps = min(still_steps, default=step)
        if stop_when_resting and resting_steps > hold_steps:
            rest_time = (step - resting_steps + 1) * time_step_s
            break
    times = np.arange(len(positions)) * time_step_s
    contacts = _contacts_table(raw_contacts, static_ids, index_of, time_step_s)

    def as_array(per_step: list[list[float]], width: int) -> np.ndarray:
        return np.array(per_step, dtype=np.float64).reshape(len(per_step), n_bodies, width)

    return SimulationResult(times, as_array(positions, 3), as_array(orientations, 4), as_array(velocities, 3),
                            as_array(spins, 3), contacts,
                            float(time_step_s), rest_time, tuple(s.name for s in bodies))
