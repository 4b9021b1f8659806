"""The procedural shape library: seeded, watertight solids in 32 categories.

The paper draws 39 watertight ShapeNet shapes in 21 categories and 6
super-categories (Sec. 5).  ShapeNet cannot be downloaded here, so this module
builds its own shapes from real constructions -- surfaces of revolution of
wall-thickness profiles, extrusions of 2-D outlines, signed-distance level sets
and boolean unions / differences -- all through manifold3d (trimesh's boolean
engine), whose output is manifold by construction.

Every category has continuous (and a few integer) parameters drawn from a seed,
so one category yields endless distinct instances and the same seed always
yields the same mesh.  Each shape is

* a single closed, manifold, outward-oriented body (one connected component),
* normalized to unit bounding-box diagonal and centred at the centre of its
  axis-aligned bounding box (its "geometric centre"), z up, resting on ``z = min``,
* labelled with category, super-category, size class, real-world size range
  (bounding-box diagonal, metres) and plausible materials, most common first
  (the paper textures each shape with its most common material).

Category labels and the default set of named shapes (what the dataset generator
uses by default, like Sound-20K's 39) live in ``configs/shapes.yaml``; the
geometry (builders and their parameter ranges) lives here.

Examples
--------
>>> from synth.geometry.shapes import get_shape
>>> mug = get_shape("mug_classic")
>>> mug.category, mug.super_category, mug.size_class
('mug', 'tableware', 'small')
>>> round(float(mug.mesh.extents @ mug.mesh.extents) ** 0.5, 6)
1.0
>>> other = get_shape("mug:17")           # category:seed -> a new instance
>>> mesh_m = mug.scaled_mesh()           # in metres, at the default size
"""

from __future__ import annotations

import dataclasses
import math
import zlib
from functools import lru_cache
from pathlib import Path
from types import MappingProxyType
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import trimesh
from manifold3d import CrossSection, JoinType, Manifold, OpType
from scipy.spatial.transform import Rotation

from ..config import CONFIG_DIR, check_range, from_mapping, load_yaml
from ..errors import ConfigError, MeshError
from .solid import SIZE_CLASSES, Shape, check_solid, default_size_m, normalize_mesh, size_class_for

__all__ = [
    "Shape",
    "ParameterRange",
    "CategoryConfig",
    "ShapeEntry",
    "ShapeLibrary",
    "SIZE_CLASSES",
    "MAX_FACES",
    "load_library",
    "category_names",
    "category_parameters",
    "sample_parameters",
    "make_shape",
    "default_shape_names",
    "default_shapes",
    "get_shape",
    "default_size_m",
    "size_class_for",
    "normalize_mesh",
    "check_solid",
]

#: Face budget per library shape, so that tetrahedralization and eigensolves stay fast.
MAX_FACES = 6000

#: Segments around the axis of surfaces of revolution (and of round parts).
_SEGMENTS = 40
_SMALL_SEGMENTS = 16
#: Edges shorter than about this fraction of the size are collapsed after construction.
_COLLAPSE_TOLERANCE = 1e-5
#: Outlines of surfaces of revolution turn by at least this much at every vertex (degrees).
_MIN_TURN_DEG = 2.0


# --------------------------------------------------------------------------------------------
# parameters
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class ParameterRange:
    """A shape parameter drawn uniformly from ``[low, high]`` (integers: inclusive)."""

    low: float
    high: float
    integer: bool = False
    doc: str = ""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.low) and math.isfinite(self.high) and self.low <= self.high):
            raise ConfigError(f"parameter range needs finite low <= high; got [{self.low}, {self.high}]")

    def sample(self, rng: np.random.Generator) -> float | int:
        if self.integer:
            return int(rng.integers(int(self.low), int(self.high) + 1))
        return float(rng.uniform(self.low, self.high))

    def check(self, category: str, name: str, value: Any) -> float | int:
        number = check_range(f"shape category '{category}'", name, value, low=self.low, high=self.high)
        if self.integer:
            if number != int(number):
                raise ConfigError(f"'{name}' of shape category '{category}' must be an integer; got {value!r}")
            return int(number)
        return number


def _p(low: float, high: float, doc: str = "") -> ParameterRange:
    return ParameterRange(float(low), float(high), False, doc)


def _i(low: int, high: int, doc: str = "") -> ParameterRange:
    return ParameterRange(float(low), float(high), True, doc)


_Builder = Callable[[Mapping[str, float]], Manifold]
_BUILDERS: dict[str, tuple[_Builder, Mapping[str, ParameterRange]]] = {}


def _builder(category: str, **parameters: ParameterRange) -> Callable[[_Builder], _Builder]:
    def register(function: _Builder) -> _Builder:
        _BUILDERS[category] = (function, MappingProxyType(dict(parameters)))
        return function

    return register


# --------------------------------------------------------------------------------------------
# geometry helpers (manifold3d)
# --------------------------------------------------------------------------------------------


# manifold3d 4 replaced the FillRule argument of CrossSection by one constructor per rule
# (CrossSection(contours) reads them by the positive rule, CrossSection.non_zero by the non-zero rule)
if hasattr(CrossSection, "non_zero"):
    _non_zero_section: Callable[[list[np.ndarray]], CrossSection] = CrossSection.non_zero
    _positive_section: Callable[[list[np.ndarray]], CrossSection] = CrossSection
else:  # manifold3d 3.x
    from manifold3d import FillRule

    def _non_zero_section(contours: list[np.ndarray]) -> CrossSection:
        return CrossSection(contours, FillRule.NonZero)

    def _positive_section(contours: list[np.ndarray]) -> CrossSection:
        return CrossSection(contours, FillRule.Positive)


def _polygon(points: Sequence[Sequence[float]]) -> CrossSection:
    """A cross-section from one closed outline, whatever its orientation."""
    return _non_zero_section([np.asarray(points, dtype=np.float64)])


def _mirror_rz(points_rz: np.ndarray) -> np.ndarray:
    """The outline and its mirror image across the axis, as one closed outline."""
    mirrored = points_rz[::-1].copy()
    mirrored[:, 0] *= -1.0
    return np.concatenate([points_rz, mirrored])


def _silhouette(side_rz: Sequence[Sequence[float]]) -> np.ndarray:
    """Close a side curve ``(r, z)`` from the bottom to the top along the axis."""
    side = np.asarray(side_rz, dtype=np.float64)
    bottom = [[0.0, side[0, 1]]] if side[0, 0] > 0 else []
    top = [[0.0, side[-1, 1]]] if side[-1, 0] > 0 else []
    return np.concatenate([np.asarray(bottom).reshape(-1, 2), side, np.asarray(top).reshape(-1, 2)])


def _cavity_rz(side_rz: Sequence[Sequence[float]], wall: float, *, floor: float | None = None) -> CrossSection:
    """The inside of a vessel whose outer side curve is ``side_rz``, open at the top, as an
    ``(r, z)`` region mirrored across the axis.

    It is the silhouette (continued past the rim) shrunk by ``wall`` along its normals,
    so the wall is ``wall`` thick everywhere; a thicker ``floor`` cuts it off higher.
    """
    side = np.asarray(side_rz, dtype=np.float64)
    # continue the side past the rim along its last direction, then straight up, so the
    # rim is no corner of the outline (a corner's round join would put a ring of cavity
    # vertices exactly on the rim's plane)
    tangent = side[-1] - side[-2]
    tangent /= np.linalg.norm(tangent)
    beyond = side[-1] + 6.0 * wall * tangent
    extended = np.concatenate([side, [beyond, [beyond[0], beyond[1] + 6.0 * wall]]])
    outline = _mirror_rz(_silhouette(extended))
    inner = _polygon(outline).offset(-wall, JoinType.Round, 2.0, _SMALL_SEGMENTS)
    if floor is not None and floor > wall:
        span = 4.0 * (np.abs(side[:, 0]).max() + 1.0)
        keep = CrossSection.square((span, span)).translate((-span / 2.0, side[0, 1] + floor))
        inner = inner ^ keep
    return inner


def _revolve_profile(profile: CrossSection, *, wall: float, segments: int = _SEGMENTS) -> Manifold:
    """Revolve an ``(r, z)`` region about z after cleaning its outline (:func:`_clean_outline`:
    no vertex turning by less than 2 degrees, no edge shorter than 10 % of ``wall``), so the
    surface has no almost-coplanar neighbours and few tiny edges (fewer tiny tets)."""
    return Manifold.revolve(_clean_profile(profile, wall=wall), segments)


def _vessel(side_rz: Sequence[Sequence[float]], wall: float, *, floor: float | None = None,
            rings: Sequence[CrossSection] = (), attached: Sequence[Manifold] = ()) -> Manifold:
    """A vessel open at the top with outer side curve ``side_rz`` and walls ``wall`` thick.

    The wall is made in 2-D -- silhouette plus ``rings`` (lips, beads, foot rings: regions
    in the ``(r, z)`` plane) minus the cavity -- and revolved once, which keeps the surface
    clean.  ``attached`` 3-D parts (handles) are cut off at the middle of the wall (so they
    neither reach into the cavity nor share a surface with the wall) and united with it.
    """
    cavity = _cavity_rz(side_rz, wall, floor=floor)
    profile = _polygon(_silhouette(side_rz))
    for ring in rings:
        profile = profile + ring
    body = _revolve_profile(profile - cavity, wall=wall)
    if attached:
        mid_wall = Manifold.revolve(_cavity_rz(side_rz, 0.5 * wall, floor=floor), _SEGMENTS)
        body = body + (_union(attached) - mid_wall)
    return body


def _ring_rz(r: float, z: float, radius: float, segments: int = 10) -> CrossSection:
    """The cross-section of a ring (torus) in the ``(r, z)`` plane."""
    return CrossSection.circle(radius, segments).translate((r, z))


def _band_rz(r0: float, r1: float, z0: float, z1: float) -> CrossSection:
    """A rectangular ring cross-section ``[r0, r1] x [z0, z1]``."""
    return CrossSection.square((r1 - r0, z1 - z0)).translate((r0, z0))


def _box(extents: Sequence[float], center: Sequence[float] = (0.0, 0.0, 0.0)) -> Manifold:
    return Manifold.cube(tuple(float(e) for e in extents), center=True).translate(tuple(float(c) for c in center))


def _torus(major: float, minor: float, *, segments: int = _SEGMENTS, tube_segments: int = _SMALL_SEGMENTS,
           aspect: float = 1.0) -> Manifold:
    """A torus around z: tube of radius ``minor`` (height ``aspect * 2 * minor``) at radius ``major``."""
    tube = CrossSection.circle(minor, tube_segments).scale((1.0, aspect)).translate((major, 0.0))
    return Manifold.revolve(tube, segments)


def _rotation_to(direction: np.ndarray) -> np.ndarray:
    """Rotation matrix taking +z to ``direction`` (the smallest such rotation; half a turn about x for -z)."""
    d = np.asarray(direction, dtype=np.float64)
    d = d / np.linalg.norm(d)
    if math.hypot(d[0], d[1]) < 1e-12:  # (anti)parallel to z, where the smallest rotation is not unique for -z
        return np.eye(3) if d[2] > 0 else np.diag([1.0, -1.0, -1.0])
    rotation, _ = Rotation.align_vectors(d, (0.0, 0.0, 1.0))
    return rotation.as_matrix()


def _place(part: Manifold, rotation: np.ndarray, translation: Sequence[float]) -> Manifold:
    matrix = np.concatenate([rotation, np.asarray(translation, dtype=np.float64).reshape(3, 1)], axis=1)
    return part.transform(matrix)


def _rod(start: Sequence[float], end: Sequence[float], radius: float, *, segments: int = _SMALL_SEGMENTS) -> Manifold:
    """A round rod from ``start`` to ``end``."""
    start, end = np.asarray(start, dtype=np.float64), np.asarray(end, dtype=np.float64)
    axis = end - start
    rod = Manifold.cylinder(float(np.linalg.norm(axis)), radius, radius, segments)
    return _place(rod, _rotation_to(axis), start)


def _union(parts: Sequence[Manifold]) -> Manifold:
    return Manifold.batch_boolean(list(parts), OpType.Add)


def _ellipsoid(center: Sequence[float], radii: Sequence[float], *, rotation_deg: Sequence[float] = (0, 0, 0),
               segments: int = 28) -> Manifold:
    """An ellipsoid with semi-axes ``radii`` (rotated by Euler angles in degrees) at ``center``."""
    body = Manifold.sphere(1.0, segments).scale(tuple(float(r) for r in radii))
    return body.rotate(tuple(float(a) for a in rotation_deg)).translate(tuple(float(c) for c in center))


def _hollow_cast(parts: Sequence[Manifold], core: tuple[np.ndarray, np.ndarray, np.ndarray], *, shell: float,
                 vent_radius: float) -> Manifold:
    """A hollow cast (figurines, lost-wax sculptures): the union of ``parts`` minus the inside of
    the ``core`` ellipsoid ``(centre, radii, rotation_deg)`` shrunk by ``shell``, with a vent of
    radius ``vent_radius`` drilled into that cavity from below.  The vent makes the surface one
    closed shell: a sealed void would be filled by a tet mesher.
    """
    body = _union(parts)
    center, radii, rotation = core
    cavity = _ellipsoid(center, np.asarray(radii) - shell, rotation_deg=rotation, segments=24)
    low = body.bounding_box()[2]
    height = float(center[2] - low) + 1.0
    vent = Manifold.cylinder(height, vent_radius, vent_radius, _SMALL_SEGMENTS)
    vent = vent.translate((float(center[0]), float(center[1]), low - 1.0))
    return body - cavity - vent


def _clean_outline(points: np.ndarray, *, min_turn_deg: float, min_edge: float) -> np.ndarray:
    """Drop vertices of a closed outline where it turns by less than ``min_turn_deg`` or that
    end an edge shorter than ``min_edge``.

    tetgen (as :func:`synth.geometry.tetmesh.tetrahedralize` calls it) merges adjacent surface
    triangles that are almost, but not exactly, coplanar and re-triangulates them, which
    changes the enclosed volume; an outline whose every vertex turns by a clear angle
    gives no such pairs along the profile of a surface of revolution.
    """
    pts = np.asarray(points, dtype=np.float64)
    changed = True
    while changed and len(pts) > 3:
        changed = False
        prev, nxt = np.roll(pts, 1, axis=0), np.roll(pts, -1, axis=0)
        a, b = pts - prev, nxt - pts
        la, lb = np.linalg.norm(a, axis=1), np.linalg.norm(b, axis=1)
        cos = np.einsum("ij,ij->i", a, b) / np.maximum(la * lb, 1e-300)
        turn = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
        score = np.where(lb < min_edge, -1.0, turn)  # short edges first
        worst = int(np.argmin(score))
        if score[worst] < min_turn_deg:
            pts = np.delete(pts, worst, axis=0)
            changed = True
    return pts


def _clean_profile(profile: CrossSection, *, wall: float) -> CrossSection:
    contours = [
        _clean_outline(np.asarray(c), min_turn_deg=_MIN_TURN_DEG, min_edge=0.1 * wall)
        for c in profile.to_polygons()
    ]
    return _positive_section([c for c in contours if len(c) >= 3])


# --------------------------------------------------------------------------------------------
# tableware
# --------------------------------------------------------------------------------------------


@_builder(
    "plate",
    well_radius=_p(0.5, 0.72, "radius of the flat well / plate radius"),
    rim_rise=_p(0.07, 0.16, "height of the rim above the well / plate radius"),
    thickness=_p(0.025, 0.045, "wall thickness / plate radius"),
    foot_ring=_i(0, 1, "1: a foot ring under the well"),
)
def _plate(p: Mapping[str, float]) -> Manifold:
    w, rise, t = p["well_radius"], p["rim_rise"], p["thickness"]
    s = np.linspace(0.0, 1.0, 9)[1:]
    side = [[0.0, 0.0], [w, 0.0]] + [[w + (1.0 - w) * u, rise * u**1.6] for u in s]
    rings = [_band_rz(0.52 * w, 0.62 * w, -1.0 * t, 0.5 * t)] if p["foot_ring"] else []
    return _vessel(side, t, rings=rings)


@_builder(
    "bowl",
    base_radius=_p(0.3, 0.5, "flat base radius / rim radius"),
    height=_p(0.4, 0.65, "height / rim radius"),
    wall=_p(0.035, 0.06, "wall thickness / rim radius"),
    roundness=_p(0.45, 0.8, "exponent of the wall curve r(z); smaller is rounder"),
    foot_ring=_i(0, 1, "1: a foot ring"),
)
def _bowl(p: Mapping[str, float]) -> Manifold:
    b, h, t, e = p["base_radius"], p["height"], p["wall"], p["roundness"]
    s = np.linspace(0.0, 1.0, 13)[1:]
    side = [[0.0, 0.0], [b, 0.0]] + [[b + (1.0 - b) * u**e, h * u] for u in s]
    rings = [_band_rz(0.8 * b, b, -1.2 * t, 0.8 * t)] if p["foot_ring"] else []
    return _vessel(side, t, floor=1.2 * t, rings=rings)


@_builder(
    "cup",
    flare=_p(1.1, 1.35, "rim radius / base radius (straight tapered wall)"),
    height=_p(1.5, 2.4, "height / base radius"),
    wall=_p(0.05, 0.08, "wall thickness / base radius"),
)
def _cup(p: Mapping[str, float]) -> Manifold:
    rt, h, t = p["flare"], p["height"], p["wall"]
    z = np.linspace(0.0, h, 6)
    side = [[0.0, 0.0]] + [[1.0 + (rt - 1.0) * zi / h, zi] for zi in z]
    return _vessel(side, t, floor=1.3 * t)


@_builder(
    "mug",
    height=_p(1.6, 2.4, "height / body radius"),
    wall=_p(0.07, 0.11, "wall thickness / body radius"),
    handle_height=_p(0.5, 0.72, "handle span / height"),
    handle_reach=_p(0.45, 0.8, "how far the handle sticks out / body radius"),
    handle_thickness=_p(0.1, 0.16, "handle tube radius / body radius"),
)
def _mug(p: Mapping[str, float]) -> Manifold:
    h, t = p["height"], p["wall"]
    side = [[0.0, 0.0], [0.96, 0.0], [1.0, 0.04]] + [[1.0, z] for z in np.linspace(0.2, h, 5)]
    half_span = 0.5 * p["handle_height"] * h
    r_h = p["handle_thickness"]
    loop = _torus(half_span, r_h, segments=28, tube_segments=12).scale((p["handle_reach"] / half_span, 1.0, 1.0))
    loop = loop.rotate((90.0, 0.0, 0.0)).translate((1.0, 0.0, 0.5 * h))
    handle = loop ^ _box((2.0, 4.0 * r_h, 2.0 * h), (1.0 - 0.5 * t + 1.0, 0.0, 0.5 * h))
    return _vessel(side, t, floor=1.4 * t, attached=[handle])


@_builder(
    "tumbler",
    flare=_p(1.0, 1.15, "rim radius / base radius"),
    height=_p(1.6, 2.6, "height / base radius"),
    wall=_p(0.04, 0.065, "wall thickness / base radius"),
    base_thickness=_p(0.06, 0.16, "solid base thickness / height"),
)
def _tumbler(p: Mapping[str, float]) -> Manifold:
    rt, h, t = p["flare"], p["height"], p["wall"]
    z = np.linspace(0.0, h, 6)
    side = [[0.0, 0.0], [0.97, 0.0]] + [[1.0 + (rt - 1.0) * zi / h, zi + (0.03 if i == 0 else 0.0)]
                                         for i, zi in enumerate(z)]
    return _vessel(side, t, floor=p["base_thickness"] * h)


@_builder(
    "wine_glass",
    bowl_height=_p(1.1, 1.6, "bowl height / bowl radius"),
    stem_height=_p(0.8, 1.5, "stem length / bowl radius"),
    stem_radius=_p(0.05, 0.08, "stem radius / bowl radius"),
    foot_radius=_p(0.7, 0.95, "foot radius / bowl radius"),
    rim_closure=_p(0.75, 0.98, "rim radius / widest bowl radius (tulip shape)"),
    wall=_p(0.045, 0.07, "wall thickness / bowl radius"),
)
def _wine_glass(p: Mapping[str, float]) -> Manifold:
    bh, sh, sr, fr, rc, t = (p[k] for k in ("bowl_height", "stem_height", "stem_radius", "foot_radius",
                                             "rim_closure", "wall"))
    foot_t = 0.05
    z_bowl = foot_t + 0.1 + sh
    u = np.linspace(0.0, 1.0, 16)
    equator = 0.55
    bowl = []
    for ui in u:
        if ui <= equator:
            r = math.sqrt(max(0.0, 1.0 - (1.0 - ui / equator) ** 2))
        else:
            r = 1.0 - (1.0 - rc) * ((ui - equator) / (1.0 - equator)) ** 2
        bowl.append([r, z_bowl + bh * ui])
    bowl = [b for b in bowl if b[0] > 1.6 * sr]
    side = [[0.0, 0.0], [fr, 0.0], [fr, foot_t], [2.0 * sr, foot_t + 0.1], [sr, foot_t + 0.2],
            [sr, z_bowl - 0.05]] + bowl
    bowl_side = [[0.0, z_bowl]] + bowl
    profile = _polygon(_silhouette(side)) - _cavity_rz(bowl_side, t, floor=2.0 * t)
    return _revolve_profile(profile, wall=t)


@_builder(
    "pan",
    depth=_p(0.18, 0.32, "depth / pan radius"),
    wall=_p(0.03, 0.05, "wall thickness / pan radius"),
    handle_length=_p(0.8, 1.2, "handle length / pan radius"),
    handle_width=_p(0.12, 0.2, "handle width / pan radius"),
    handle_hole=_i(0, 1, "1: a hanging hole at the end of the handle"),
)
def _pan(p: Mapping[str, float]) -> Manifold:
    d, t, length, width = p["depth"], p["wall"], p["handle_length"], p["handle_width"]
    side = [[0.0, 0.0], [0.8, 0.0], [0.9, 0.03]] + [[0.9 + 0.1 * u, d * (0.1 + 0.9 * u)] for u in (0.2, 0.5, 1.0)]
    thickness = 1.6 * t
    # outline from the root (x = 0, inside the wall) outwards, just below the rim
    outline = CrossSection.square((length + 0.25, width), center=True).translate(((length + 0.25) / 2.0, 0.0))
    outline = outline + CrossSection.circle(width / 2.0, _SMALL_SEGMENTS).translate((length + 0.25, 0.0))
    if p["handle_hole"]:
        outline = outline - CrossSection.circle(width / 4.0, _SMALL_SEGMENTS).translate((length + 0.25, 0.0))
    handle = Manifold.extrude(outline, thickness).translate((0.0, 0.0, -thickness / 2.0))
    handle = handle.translate((0.85, 0.0, d - 1.2 * thickness))
    return _vessel(side, t, attached=[handle])


# --------------------------------------------------------------------------------------------
# containers
# --------------------------------------------------------------------------------------------


@_builder(
    "bottle",
    body_height=_p(2.0, 3.2, "height of the cylindrical body / body radius"),
    shoulder_height=_p(0.5, 1.0, "shoulder height / body radius"),
    neck_radius=_p(0.3, 0.42, "neck radius / body radius"),
    neck_height=_p(0.5, 1.0, "neck length / body radius"),
    wall=_p(0.08, 0.12, "wall thickness / body radius"),
)
def _bottle(p: Mapping[str, float]) -> Manifold:
    bh, sh, rn, nh, t = (p[k] for k in ("body_height", "shoulder_height", "neck_radius", "neck_height", "wall"))
    side = [[0.0, 0.0], [0.9, 0.0], [1.0, 0.1], [1.0, bh]]
    for u in np.linspace(0.0, 1.0, 8)[1:]:
        side.append([rn + (1.0 - rn) * 0.5 * (1.0 + math.cos(math.pi * u)), bh + sh * u])
    side += [[rn, bh + sh + nh]]
    lip = _ring_rz(rn + 0.2 * t, bh + sh + nh - 1.2 * t, 1.1 * t, 11)
    return _vessel(side, t, floor=1.3 * t, rings=[lip])


@_builder(
    "vase",
    height=_p(2.2, 3.6, "height / widest radius"),
    base_radius=_p(0.5, 0.8, "base radius / widest radius"),
    belly_position=_p(0.25, 0.55, "height of the widest point / height"),
    neck_radius=_p(0.35, 0.6, "neck radius / widest radius"),
    lip_flare=_p(0.0, 0.45, "rim flare beyond the neck / neck radius"),
    wall=_p(0.06, 0.09, "wall thickness / widest radius"),
)
def _vase(p: Mapping[str, float]) -> Manifold:
    from scipy.interpolate import PchipInterpolator

    h, rb, zb, rn, flare, t = (p[k] for k in ("height", "base_radius", "belly_position", "neck_radius",
                                               "lip_flare", "wall"))
    knots_z = np.array([0.0, zb * h, 0.8 * h, h])
    knots_r = np.array([rb, 1.0, rn, rn * (1.0 + flare)])
    radius = PchipInterpolator(knots_z, knots_r)
    z = np.linspace(0.0, h, 18)
    side = [[0.0, 0.0]] + [[float(radius(zi)), zi] for zi in z]
    return _vessel(side, t, floor=1.5 * t)


@_builder(
    "jar",
    height=_p(1.1, 1.7, "height / body radius"),
    shoulder=_p(0.12, 0.25, "shoulder height / body radius"),
    mouth_radius=_p(0.6, 0.85, "mouth radius / body radius"),
    neck_height=_p(0.15, 0.28, "neck height / body radius"),
    wall=_p(0.06, 0.09, "wall thickness / body radius"),
    threads=_i(1, 3, "number of thread rings on the neck"),
)
def _jar(p: Mapping[str, float]) -> Manifold:
    h, sh, rm, nh, t = (p[k] for k in ("height", "shoulder", "mouth_radius", "neck_height", "wall"))
    body_top = h - nh - sh
    side = [[0.0, 0.0], [0.88, 0.0], [0.97, 0.04], [1.0, 0.12], [1.0, body_top]]
    for u in np.linspace(0.0, 1.0, 5)[1:]:
        side.append([rm + (1.0 - rm) * math.cos(0.5 * math.pi * u), body_top + sh * math.sin(0.5 * math.pi * u)])
    side += [[rm, h]]
    thread_radius = min(0.45 * t, 0.4 * nh / int(p["threads"]))  # apart, so no sealed gaps between rings
    threads = [_ring_rz(rm + 0.2 * t, h - nh * (k + 0.5) / int(p["threads"]), thread_radius, 9)
               for k in range(int(p["threads"]))]
    return _vessel(side, t, floor=1.3 * t, rings=threads)


@_builder(
    "can",
    height=_p(1.3, 2.2, "height / radius"),
    wall=_p(0.06, 0.09, "wall thickness / radius"),
    beads=_i(1, 3, "number of stiffening beads around the side"),
)
def _can(p: Mapping[str, float]) -> Manifold:
    h, t = p["height"], p["wall"]
    side = [[0.0, 0.0], [0.92, 0.0], [1.0, 0.06], [1.0, h]]
    n = int(p["beads"])
    beads = [_ring_rz(1.0 + 0.15 * t, h * (0.2 + 0.6 * (k + 0.5) / n), 0.8 * t, 9) for k in range(n)]
    rim = _ring_rz(1.0 - 0.3 * t, h - 0.6 * t, 1.1 * t, 10)
    return _vessel(side, t, floor=1.2 * t, rings=beads + [rim])


@_builder(
    "box_with_lid",
    depth=_p(0.6, 1.0, "depth / width"),
    height=_p(0.4, 0.8, "height / width"),
    wall=_p(0.04, 0.07, "wall thickness / width"),
    lid_angle_deg=_p(25.0, 110.0, "how far the hinged lid is open, degrees"),
)
def _box_with_lid(p: Mapping[str, float]) -> Manifold:
    d, h, t, angle = p["depth"], p["height"], p["wall"], p["lid_angle_deg"]
    body = _box((1.0, d, h), (0.0, 0.0, h / 2.0)) - _box((1.0 - 2 * t, d - 2 * t, h), (0.0, 0.0, h / 2.0 + t))
    # the lid, closed, spans y in [-d/2, d/2] just above the rim; it turns about the back top edge
    lid = _box((1.0, d, t), (0.0, -d / 2.0, t / 2.0)).rotate((-angle, 0.0, 0.0))
    lid = lid.translate((0.0, d / 2.0, h))
    hinge = _rod((-0.5, d / 2.0, h), (0.5, d / 2.0, h), 0.9 * t, segments=12)
    return _union([body, lid, hinge])


# --------------------------------------------------------------------------------------------
# furniture
# --------------------------------------------------------------------------------------------


@_builder(
    "chair",
    depth=_p(0.9, 1.1, "seat depth / seat width"),
    seat_height=_p(0.9, 1.1, "seat height / seat width"),
    seat_thickness=_p(0.05, 0.09, "seat thickness / seat width"),
    leg_width=_p(0.06, 0.09, "leg side / seat width"),
    back_height=_p(0.9, 1.3, "back height above the seat / seat width"),
    back_slats=_i(1, 4, "vertical slats in the back"),
    stretchers=_i(0, 1, "1: side stretchers between front and back legs"),
)
def _chair(p: Mapping[str, float]) -> Manifold:
    d, sh, st, lw, bh = (p[k] for k in ("depth", "seat_height", "seat_thickness", "leg_width", "back_height"))
    x0, y0 = 0.5 - lw / 2.0, d / 2.0 - lw / 2.0
    parts = [_box((1.0, d, st), (0.0, 0.0, sh + st / 2.0))]
    for sx in (-1, 1):
        parts.append(_box((lw, lw, sh + st / 2.0), (sx * x0, -y0, (sh + st / 2.0) / 2.0)))  # front legs
        parts.append(_box((lw, lw, sh + st + bh), (sx * x0, y0, (sh + st + bh) / 2.0)))  # back legs and posts
        if p["stretchers"]:
            parts.append(_box((0.6 * lw, d - lw, 0.6 * lw), (sx * x0, 0.0, 0.3 * sh)))
    top = sh + st + bh
    rail = 0.18 * bh
    parts.append(_box((1.0 - lw, 0.8 * lw, rail), (0.0, y0, top - rail / 2.0)))
    n = int(p["back_slats"])
    slat_w = min(0.08, 0.5 * (1.0 - 2 * lw) / n)
    for k in range(n):
        x = -0.5 + lw + (1.0 - 2 * lw) * (k + 1) / (n + 1)
        parts.append(_box((slat_w, 0.5 * lw, bh - rail + 0.02), (x, y0, sh + st + (bh - rail) / 2.0)))
    return _union(parts)


@_builder(
    "table",
    width=_p(0.5, 0.9, "width / length"),
    height=_p(0.5, 0.75, "height / length"),
    top_thickness=_p(0.03, 0.05, "top thickness / length"),
    leg_width=_p(0.035, 0.06, "leg side or diameter / length"),
    round_legs=_i(0, 1, "1: round legs, 0: square legs"),
    apron=_i(0, 1, "1: an apron (rails) under the top"),
)
def _table(p: Mapping[str, float]) -> Manifold:
    w, h, tt, lw = p["width"], p["height"], p["top_thickness"], p["leg_width"]
    inset = 0.04
    x0, y0 = 0.5 - inset - lw / 2.0, w / 2.0 - inset - lw / 2.0
    parts = [_box((1.0, w, tt), (0.0, 0.0, h - tt / 2.0))]
    for sx in (-1, 1):
        for sy in (-1, 1):
            if p["round_legs"]:
                parts.append(_rod((sx * x0, sy * y0, 0.0), (sx * x0, sy * y0, h - tt / 2.0), lw / 2.0))
            else:
                parts.append(_box((lw, lw, h - tt / 2.0), (sx * x0, sy * y0, (h - tt / 2.0) / 2.0)))
    if p["apron"]:
        ah = 0.12 * h
        z = h - tt - ah / 2.0 + 0.005
        parts.append(_box((2 * x0, 0.4 * lw, ah), (0.0, y0, z)))
        parts.append(_box((2 * x0, 0.4 * lw, ah), (0.0, -y0, z)))
        parts.append(_box((0.4 * lw, 2 * y0, ah), (x0, 0.0, z)))
        parts.append(_box((0.4 * lw, 2 * y0, ah), (-x0, 0.0, z)))
    return _union(parts)


@_builder(
    "stool",
    height=_p(1.6, 2.4, "height / seat radius"),
    seat_thickness=_p(0.1, 0.18, "seat thickness / seat radius"),
    legs=_i(3, 4, "number of legs"),
    leg_radius=_p(0.06, 0.09, "leg radius / seat radius"),
    splay=_p(0.05, 0.2, "outward lean of the legs, radius gained per unit height"),
    ring_height=_p(0.25, 0.45, "height of the foot ring / height"),
)
def _stool(p: Mapping[str, float]) -> Manifold:
    h, st, n, lr, splay, zr = (p[k] for k in ("height", "seat_thickness", "legs", "leg_radius", "splay",
                                               "ring_height"))
    seat = Manifold.cylinder(st, 1.0, 1.0, _SEGMENTS).translate((0.0, 0.0, h - st))
    r_top = 0.72
    parts = [seat]
    for k in range(int(n)):
        a = 2.0 * math.pi * (k + 0.5) / int(n)
        direction = np.array([math.cos(a), math.sin(a), 0.0])
        top = direction * r_top + np.array([0.0, 0.0, h - st / 2.0])
        bottom = direction * (r_top + splay * h) + np.array([0.0, 0.0, 0.0])
        parts.append(_rod(bottom, top, lr))
    ring_r = r_top + splay * h * (1.0 - zr * h / (h - st / 2.0))
    parts.append(_torus(ring_r, 0.7 * lr, segments=_SEGMENTS, tube_segments=10).translate((0.0, 0.0, zr * h)))
    return _union(parts)


@_builder(
    "bench",
    depth=_p(0.22, 0.35, "seat depth / length"),
    height=_p(0.25, 0.4, "height / length"),
    seat_thickness=_p(0.03, 0.05, "seat thickness / length"),
    panel_thickness=_p(0.03, 0.05, "thickness of the end panels / length"),
    stretcher=_i(0, 1, "1: a stretcher between the end panels"),
    backrest=_i(0, 1, "1: a backrest panel on two posts"),
)
def _bench(p: Mapping[str, float]) -> Manifold:
    d, h, st, pt = p["depth"], p["height"], p["seat_thickness"], p["panel_thickness"]
    x0 = 0.5 - 0.06 - pt / 2.0
    parts = [_box((1.0, d, st), (0.0, 0.0, h - st / 2.0))]
    for sx in (-1, 1):
        panel = _box((pt, 0.85 * d, h - st / 2.0), (sx * x0, 0.0, (h - st / 2.0) / 2.0))
        arch = _rod((sx * x0 - pt, 0.0, 0.0), (sx * x0 + pt, 0.0, 0.0), 0.25 * d, segments=20)
        parts.append(panel - arch)
    if p["stretcher"]:
        parts.append(_box((2 * x0, 0.3 * d, 0.06 * h), (0.0, 0.0, 0.4 * h)))
    if p["backrest"]:
        for sx in (-1, 1):
            parts.append(_box((pt, pt, 0.9 * h), (sx * x0, d / 2.0 - pt / 2.0, h + 0.45 * h - st)))
        parts.append(_box((1.0 - 0.1, 0.6 * pt, 0.35 * h), (0.0, d / 2.0 - pt / 2.0, h + 0.7 * h - st)))
    return _union(parts)


@_builder(
    "shelf",
    depth=_p(0.25, 0.45, "depth / width"),
    height=_p(1.0, 2.0, "height / width"),
    shelves=_i(2, 5, "number of shelves between top and bottom"),
    panel_thickness=_p(0.035, 0.05, "panel thickness / width"),
    back=_i(0, 1, "1: a back panel"),
)
def _shelf(p: Mapping[str, float]) -> Manifold:
    d, h, n, t = p["depth"], p["height"], int(p["shelves"]), p["panel_thickness"]
    parts = [_box((t, d, h), (-0.5 + t / 2.0, 0.0, h / 2.0)), _box((t, d, h), (0.5 - t / 2.0, 0.0, h / 2.0))]
    levels = [0.08 * h + (h - 0.08 * h - t / 2.0) * k / (n + 1) for k in range(n + 2)]
    for z in levels:
        parts.append(_box((1.0 - 0.5 * t, d, t), (0.0, 0.0, z)))
    parts.append(_box((1.0 - t, 0.6 * t, 0.08 * h), (0.0, -d / 2.0 + 0.4 * t, 0.04 * h + 0.001)))  # kick plate
    if p["back"]:
        parts.append(_box((1.0 - t, 0.5 * t, h - 0.08 * h), (0.0, d / 2.0 - 0.25 * t, 0.54 * h)))
    return _union(parts)


# --------------------------------------------------------------------------------------------
# toys and primitives
# --------------------------------------------------------------------------------------------


@_builder(
    "ball",
    shell=_p(0.07, 0.14, "shell thickness / radius (a hollow toy ball)"),
    vent_radius=_p(0.06, 0.14, "radius of the vent hole / radius"),
    seam=_i(0, 1, "1: a raised seam around the equator"),
)
def _ball(p: Mapping[str, float]) -> Manifold:
    t, vent = p["shell"], p["vent_radius"]
    profile = CrossSection.circle(1.0, 48) - CrossSection.circle(1.0 - t, 40)
    if p["seam"]:
        profile = profile + _ring_rz(1.0 - 0.5 * t, 0.0, 0.6 * t, 9)
    profile = profile - CrossSection.square((2.0 * vent, 1.0)).translate((-vent, -1.5))
    return _revolve_profile(profile, wall=t, segments=40)


@_builder(
    "block",
    studs_x=_i(1, 4, "studs along x"),
    studs_y=_i(1, 2, "studs along y"),
    height=_p(0.8, 1.3, "height / stud pitch"),
    wall=_p(0.1, 0.15, "wall thickness / stud pitch"),
)
def _block(p: Mapping[str, float]) -> Manifold:
    nx, ny, h, t = int(p["studs_x"]), int(p["studs_y"]), p["height"], p["wall"]
    body = _box((nx, ny, h), (0.0, 0.0, h / 2.0)) - _box((nx - 2 * t, ny - 2 * t, h), (0.0, 0.0, h / 2.0 - t))
    studs = []
    for i in range(nx):
        for j in range(ny):
            stud = Manifold.cylinder(0.2 + 0.01, 0.3, 0.3, 24).translate((i - (nx - 1) / 2.0, j - (ny - 1) / 2.0, h - 0.01))
            studs.append(stud)
    tubes = []
    if nx >= 2 and ny >= 2:
        for i in range(nx - 1):
            tube = Manifold.cylinder(h - t + 0.01, 0.4, 0.4, 24) - Manifold.cylinder(h, 0.3, 0.3, 24).translate((0, 0, -0.1))
            tubes.append(tube.translate((i - (nx - 2) / 2.0, 0.0, 0.0)))
    elif max(nx, ny) >= 2:
        for i in range(max(nx, ny) - 1):
            offset = i - (max(nx, ny) - 2) / 2.0
            pin = Manifold.cylinder(h - t + 0.01, 0.16, 0.16, 16)
            tubes.append(pin.translate((offset, 0.0, 0.0) if nx >= ny else (0.0, offset, 0.0)))
    return _union([body] + studs + tubes)


@_builder(
    "cylinder",
    height=_p(1.0, 3.0, "height / radius"),
    chamfer=_p(0.02, 0.1, "edge chamfer / radius"),
)
def _cylinder(p: Mapping[str, float]) -> Manifold:
    h, c = p["height"], p["chamfer"]
    side = [[0.0, 0.0], [1.0 - c, 0.0], [1.0, c], [1.0, h - c], [1.0 - c, h], [0.0, h]]
    return _revolve_profile(_polygon(side), wall=c)


@_builder(
    "ring",
    tube_radius=_p(0.08, 0.2, "tube radius / ring radius"),
    tube_aspect=_p(0.7, 1.3, "tube height / tube width"),
)
def _ring(p: Mapping[str, float]) -> Manifold:
    return _torus(1.0, p["tube_radius"], segments=48, tube_segments=16, aspect=p["tube_aspect"])


@_builder(
    "cone",
    height=_p(2.4, 3.4, "height / cone base radius"),
    top_radius=_p(0.12, 0.25, "top opening radius / cone base radius"),
    wall=_p(0.05, 0.08, "wall thickness / cone base radius"),
    base_size=_p(2.3, 2.7, "side of the square base / cone base radius"),
    base_thickness=_p(0.06, 0.1, "base thickness / cone base radius"),
)
def _cone(p: Mapping[str, float]) -> Manifold:
    h, rt, t, b, bt = (p[k] for k in ("height", "top_radius", "wall", "base_size", "base_thickness"))
    outer = [[1.0, 0.0], [rt, h], [rt - t, h], [1.0 - t / math.cos(math.atan((1.0 - rt) / h)), 0.0]]
    shell = _revolve_profile(_polygon(outer), wall=t).translate((0.0, 0.0, 0.5 * bt))
    hole = Manifold.cylinder(3 * bt, 1.0 - 1.5 * t, 1.0 - 1.5 * t, _SEGMENTS).translate((0, 0, -bt))
    base = _box((b, b, bt), (0.0, 0.0, bt / 2.0)) - hole
    return shell + base


# --------------------------------------------------------------------------------------------
# tools and hardware
# --------------------------------------------------------------------------------------------


@_builder(
    "hammer",
    handle_radius=_p(0.03, 0.045, "handle radius / handle length"),
    head_length=_p(0.28, 0.4, "head length / handle length"),
    head_width=_p(0.06, 0.09, "head cross-section / handle length"),
    peen=_i(0, 1, "0: claw-like tapered back, 1: round peen"),
)
def _hammer(p: Mapping[str, float]) -> Manifold:
    rh, hl, hw = p["handle_radius"], p["head_length"], p["head_width"]
    handle = Manifold.cylinder(1.0, rh, rh, 20).scale((1.0, 0.75, 1.0))
    r = 0.5 * hw
    # head: a surface of revolution about its own axis, face at +hl/2, peen or wedge at -hl/2
    side = [[0.0, 0.5 * hl], [1.15 * r, 0.5 * hl], [1.2 * r, 0.42 * hl], [r, 0.3 * hl], [r, -0.1 * hl]]
    if p["peen"]:
        side += [[0.8 * r, -0.25 * hl]] + [[0.8 * r * math.cos(a), -0.25 * hl - 0.8 * r * math.sin(a)]
                                          for a in np.linspace(0.3, 0.5 * math.pi, 5)]
    else:
        side += [[0.45 * r, -0.5 * hl], [0.0, -0.5 * hl]]
    head = _revolve_profile(_polygon(_silhouette(side[::-1])[::-1]), wall=0.2 * r, segments=24)
    head = head.rotate((0.0, 90.0, 0.0)).translate((0.0, 0.0, 1.0 - 0.8 * r))
    return handle + head


@_builder(
    "wrench",
    bar_width=_p(0.08, 0.12, "bar width / length"),
    thickness=_p(0.018, 0.028, "thickness / length"),
    head_radius=_p(0.09, 0.13, "radius of the ends / length"),
    jaw_opening=_p(0.45, 0.6, "jaw opening / end diameter"),
    ring_end=_i(0, 1, "1: the other end is a closed ring (box end)"),
)
def _wrench(p: Mapping[str, float]) -> Manifold:
    w, t, r, jaw = p["bar_width"], p["thickness"], p["head_radius"], p["jaw_opening"]
    outline = CrossSection.square((1.0, w), center=True)
    outline = outline + CrossSection.circle(r, 32).translate((0.5, 0.0)) + CrossSection.circle(r, 32).translate((-0.5, 0.0))
    slot = CrossSection.square((2 * r, jaw * 2 * r), center=True).translate((0.5 + 0.9 * r, 0.0)).rotate(0.0)
    outline = outline - slot
    if p["ring_end"]:
        outline = outline - CrossSection.circle(jaw * r, 6).translate((-0.5, 0.0))
    return Manifold.extrude(outline.simplify(0.05 * t), t)


@_builder(
    "pipe",
    outer_radius=_p(0.05, 0.12, "outer radius / length"),
    wall=_p(0.2, 0.35, "wall thickness / outer radius"),
    flanges=_i(0, 2, "number of end flanges"),
)
def _pipe(p: Mapping[str, float]) -> Manifold:
    ro, t = p["outer_radius"], p["wall"] * p["outer_radius"]
    tube = Manifold.cylinder(1.0, ro, ro, _SEGMENTS)
    flanges = []
    for k in range(int(p["flanges"])):
        z = 0.0 if k == 0 else 1.0 - 0.04
        flanges.append(Manifold.cylinder(0.04, 1.8 * ro, 1.8 * ro, _SEGMENTS).translate((0.0, 0.0, z)))
    bore = Manifold.cylinder(1.2, ro - t, ro - t, _SEGMENTS).translate((0.0, 0.0, -0.1))
    return _union([tube] + flanges) - bore


@_builder(
    "bracket",
    leg_ratio=_p(0.6, 1.0, "second leg length / first leg length"),
    width=_p(0.3, 0.5, "width / first leg length"),
    thickness=_p(0.03, 0.05, "plate thickness / first leg length"),
    holes=_i(1, 3, "mounting holes per leg"),
    gusset=_i(0, 1, "1: a triangular stiffening rib"),
)
def _bracket(p: Mapping[str, float]) -> Manifold:
    b, w, t, n = p["leg_ratio"], p["width"], p["thickness"], int(p["holes"])
    horizontal = _box((1.0, w, t), (0.5, 0.0, t / 2.0))
    vertical = _box((t, w, b), (t / 2.0, 0.0, b / 2.0))
    parts = [horizontal, vertical]
    if p["gusset"]:
        rib = _polygon([[0.5 * t, 0.5 * t], [0.45, 0.5 * t], [0.5 * t, 0.45 * b]])
        parts.append(Manifold.extrude(rib, 0.6 * t).rotate((90.0, 0.0, 0.0)).translate((0.0, 0.3 * t, 0.0)))
    body = _union(parts)
    radius = min(0.12 * w, 0.08)
    holes = []
    for k in range(n):
        x = 0.25 + 0.7 * (k + 0.5) / n
        holes.append(Manifold.cylinder(3 * t, radius, radius, 16).translate((x, 0.22 * w if p["gusset"] else 0.0, -t)))
        z = 0.25 * b + 0.7 * b * (k + 0.5) / n
        holes.append(_rod((-t, 0.22 * w if p["gusset"] else 0.0, z), (2 * t, 0.22 * w if p["gusset"] else 0.0, z), radius))
    return body - _union(holes)


# --------------------------------------------------------------------------------------------
# decor
# --------------------------------------------------------------------------------------------


@_builder(
    "bell",
    height=_p(1.0, 1.4, "height / mouth radius"),
    waist_radius=_p(0.5, 0.65, "waist radius / mouth radius"),
    shoulder_radius=_p(0.4, 0.55, "shoulder radius / mouth radius"),
    wall=_p(0.07, 0.11, "wall thickness / mouth radius"),
    crown_loop=_i(0, 1, "1: a hanging loop on top, 0: a knob"),
)
def _bell(p: Mapping[str, float]) -> Manifold:
    from scipy.interpolate import PchipInterpolator

    h, rw, rs, t = p["height"], p["waist_radius"], p["shoulder_radius"], p["wall"]
    # built upside down (crown at z=0, mouth at z=h) as a vessel, then flipped
    knots = PchipInterpolator([0.0, 0.15 * h, 0.55 * h, 0.85 * h, h], [rs * 0.9, rs, rw, 0.85, 1.0])
    z = np.linspace(0.0, h, 16)
    side = [[0.0, 0.0]] + [[float(knots(zi)), zi] for zi in z]
    knob = [] if p["crown_loop"] else [CrossSection.circle(0.15, 20).translate((0.0, -0.08))]
    body = _vessel(side, t, floor=1.5 * t, rings=knob)
    body = body.rotate((180.0, 0.0, 0.0)).translate((0.0, 0.0, h))
    if p["crown_loop"]:
        loop = _torus(0.18, 0.05, segments=24, tube_segments=10).rotate((90.0, 0.0, 0.0))
        body = body + loop.translate((0.0, 0.0, h + 0.15))
    return body


@_builder(
    "figurine",
    head_radius=_p(0.22, 0.32, "head radius / body height"),
    body_width=_p(0.28, 0.4, "body half-width / body height"),
    arm_spread=_p(0.3, 0.6, "how far the arms stand out / body height"),
    ear_size=_p(0.0, 0.12, "ear radius / body height (below 0.03: no ears)"),
    shell=_p(0.06, 0.09, "wall thickness of the hollow cast / body height"),
)
def _figurine(p: Mapping[str, float]) -> Manifold:
    hr, bw, arm, ear, t = (p[k] for k in ("head_radius", "body_width", "arm_spread", "ear_size", "shell"))
    body = (np.array([0.0, 0.0, 0.5]), np.array([bw, 0.8 * bw, 0.5]), (0.0, 0.0, 0.0))
    parts = [_ellipsoid(body[0], body[1], segments=32),
             _ellipsoid((0.0, 0.0, 1.0 + 0.6 * hr), (hr, 0.9 * hr, hr), segments=28)]
    for sx in (-1.0, 1.0):  # mirror-symmetric (x -> -x) arms, feet and ears
        parts.append(_ellipsoid((sx * (bw + 0.35 * arm), 0.0, 0.62), (0.5 * arm + 0.06, 0.1, 0.1),
                                rotation_deg=(0.0, sx * 25.0, 0.0), segments=20))
        parts.append(_ellipsoid((sx * 0.5 * bw, -0.08, 0.1), (0.15, 0.22, 0.1), segments=20))
        if ear >= 0.03:
            parts.append(_ellipsoid((sx * 0.7 * hr, 0.0, 1.0 + 1.4 * hr), (ear, 0.5 * ear, ear), segments=16))
    return _hollow_cast(parts, body, shell=t, vent_radius=0.07)


@_builder(
    "sculpture",
    lumps=_i(4, 7, "number of lumps"),
    spread=_p(0.35, 0.6, "step between lump centres / mean lump radius"),
    shell=_p(0.06, 0.08, "wall thickness of the hollow cast / size"),
    form=_i(0, 999_999, "seed of the random walk that places, sizes and turns the lumps"),
)
def _sculpture(p: Mapping[str, float]) -> Manifold:
    rng = np.random.default_rng(int(p["form"]))
    n, spread = int(p["lumps"]), p["spread"]
    lumps = []
    position = np.array([0.0, 0.0, 0.3])
    for _ in range(n):
        radii = rng.uniform(0.18, 0.36, size=3)
        rotation = rng.uniform(0.0, 180.0, size=3)
        lumps.append((position.copy(), radii, tuple(rotation)))
        step = rng.normal(size=3)
        step[2] = abs(step[2]) + 0.3
        position = position + spread * 0.5 * step / np.linalg.norm(step)
    parts = [_ellipsoid(c, r, rotation_deg=a, segments=28) for c, r, a in lumps]
    core = max(lumps, key=lambda lump: float(np.prod(lump[1])))
    return _hollow_cast(parts, core, shell=p["shell"], vent_radius=0.06)


@_builder(
    "rock",
    elongation=_p(1.0, 1.6, "longest / middle semi-axis"),
    flatness=_p(0.55, 0.9, "shortest / middle semi-axis"),
    lumpiness=_p(0.12, 0.22, "amplitude of the large lumps / size"),
    roughness=_p(0.045, 0.07, "amplitude of the small bumps (one per surface vertex) / size"),
    form=_i(0, 999_999, "seed of the lumps"),
)
def _rock(p: Mapping[str, float]) -> Manifold:
    rng = np.random.default_rng(int(p["form"]))
    directions = rng.normal(size=(5, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    phases = rng.uniform(0.0, 2.0 * math.pi, size=5)
    lump, bump = p["lumpiness"], p["roughness"]
    radii = np.array([p["elongation"], 1.0, p["flatness"]])

    def displace(points: np.ndarray) -> np.ndarray:
        unit = points / np.linalg.norm(points, axis=1, keepdims=True)
        # large lumps: a few smooth waves over the sphere; small bumps: a hash of the vertex
        # position, so every vertex moves by its own pseudo-random amount (same mesh, same bumps)
        lumps = lump * np.sin(2.0 * unit @ directions.T + phases).mean(axis=1)
        hashed = np.sin(unit @ np.array([127.1, 311.7, 74.7]) + 0.5) * 43758.5453
        bumps = bump * (2.0 * (hashed - np.floor(hashed)) - 1.0)
        return unit * (1.0 + lumps + bumps)[:, None] * radii

    return Manifold.sphere(1.0, 64).warp_batch(displace)


@_builder(
    "candlestick",
    base_radius=_p(0.14, 0.2, "base radius / height"),
    stem_radius=_p(0.035, 0.055, "stem radius / height"),
    beads=_i(1, 3, "turned beads on the stem"),
    pan_radius=_p(0.09, 0.14, "drip-pan radius / height"),
)
def _candlestick(p: Mapping[str, float]) -> Manifold:
    rb, rs, n, rp = p["base_radius"], p["stem_radius"], int(p["beads"]), p["pan_radius"]
    side = [[rb, 0.0], [rb, 0.03], [0.6 * rb, 0.06], [rs * 1.6, 0.12]]
    for k in range(n):
        zc = 0.2 + 0.55 * (k + 0.5) / n
        side += [[rs, zc - 0.06], [rs * 1.8, zc - 0.02], [rs * 1.8, zc + 0.02], [rs, zc + 0.06]]
    side += [[rs, 0.86], [rp, 0.88], [rp, 0.9], [0.06, 0.92], [0.06, 1.0]]
    socket = CrossSection.square((0.09, 0.2)).translate((-0.045, 0.88))
    return _revolve_profile(_polygon(_silhouette(side)) - socket, wall=0.015)


@_builder(
    "frame",
    aspect=_p(0.7, 1.4, "height / width"),
    border=_p(0.1, 0.2, "border width / width"),
    thickness=_p(0.03, 0.06, "thickness / width"),
    stand=_i(0, 1, "1: a stand leg at the back"),
)
def _frame(p: Mapping[str, float]) -> Manifold:
    a, b, t = p["aspect"], p["border"], p["thickness"]
    outline = CrossSection.square((1.0, a), center=True) - CrossSection.square((1.0 - 2 * b, a - 2 * b), center=True)
    frame = Manifold.extrude(outline, t).rotate((90.0, 0.0, 0.0)).translate((0.0, t / 2.0, a / 2.0))
    if p["stand"]:
        leg = _box((0.12, 0.6 * t, 0.8 * a), (0.0, 0.0, 0.0)).rotate((-25.0, 0.0, 0.0))
        frame = frame + leg.translate((0.0, t / 2.0 + 0.17 * a, 0.36 * a))
    return frame


# --------------------------------------------------------------------------------------------
# configuration (configs/shapes.yaml)
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class CategoryConfig:
    """Labels of one category, from ``configs/shapes.yaml``.

    Parameters
    ----------
    name : str
    super_category : str
    size_class : {'small', 'medium', 'large'}
    size_range_m : (float, float)
        Real bounding-box diagonal, metres; inside the size class' band.
    materials : tuple of str
        Plausible materials (names in ``configs/materials.yaml``), most common first.
    declared_attributes : mapping of str to bool
        Attributes that hold for every instance by construction; tests check them
        against :func:`synth.geometry.attributes.compute_attributes`.
    description : str
    """

    name: str
    super_category: str
    size_class: str
    size_range_m: tuple[float, float]
    materials: tuple[str, ...]
    declared_attributes: Mapping[str, bool] = dataclasses.field(default_factory=dict)
    description: str = ""

    def __post_init__(self) -> None:
        from .attributes import ATTRIBUTE_NAMES
        from ..materials import get_material

        owner = f"CategoryConfig '{self.name}'"
        if self.size_class not in SIZE_CLASSES:
            raise ConfigError(f"'size_class' of {owner} must be one of {list(SIZE_CLASSES)}; got {self.size_class!r}")
        if not (isinstance(self.size_range_m, (list, tuple)) and len(self.size_range_m) == 2):
            raise ConfigError(f"'size_range_m' of {owner} must be [low, high] in metres; got {self.size_range_m!r}")
        low = check_range(owner, "size_range_m[0]", self.size_range_m[0], low=0.0, low_inclusive=False)
        high = check_range(owner, "size_range_m[1]", self.size_range_m[1], low=low)
        band = SIZE_CLASSES[self.size_class]
        if not (band[0] <= low and high <= band[1]):
            raise ConfigError(
                f"'size_range_m' of {owner} must lie inside the {self.size_class!r} band "
                f"[{band[0]:g}, {band[1]:g}] m; got [{low:g}, {high:g}]"
            )
        object.__setattr__(self, "size_range_m", (low, high))
        if isinstance(self.materials, str) or not self.materials:
            raise ConfigError(f"'materials' of {owner} must be a non-empty list of names; got {self.materials!r}")
        object.__setattr__(self, "materials", tuple(get_material(m).name for m in self.materials))
        declared = dict(self.declared_attributes or {})
        for key, value in declared.items():
            if key not in ATTRIBUTE_NAMES:
                raise ConfigError(f"unknown attribute '{key}' in 'declared_attributes' of {owner}; "
                                  f"known: {', '.join(ATTRIBUTE_NAMES)}")
            if not isinstance(value, bool):
                raise ConfigError(f"'declared_attributes.{key}' of {owner} must be true or false; got {value!r}")
        object.__setattr__(self, "declared_attributes", MappingProxyType(declared))


@dataclasses.dataclass(frozen=True)
class ShapeEntry:
    """One named shape of the default set: a category and seed (with optional parameter
    overrides), or a user mesh ``path`` with its real size ``size_m``."""

    name: str
    category: str | None = None
    seed: int = 0
    parameters: Mapping[str, float] = dataclasses.field(default_factory=dict)
    path: str | None = None
    size_m: float | None = None
    materials: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        owner = f"ShapeEntry '{self.name}'"
        if (self.category is None) == (self.path is None):
            raise ConfigError(f"{owner} needs exactly one of 'category' or 'path'")
        if self.path is not None and self.size_m is None:
            raise ConfigError(f"{owner} is a user mesh and needs 'size_m' (real bounding-box diagonal, metres)")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"'seed' of {owner} must be a non-negative integer; got {self.seed!r}")
        object.__setattr__(self, "parameters", MappingProxyType(dict(self.parameters or {})))
        object.__setattr__(self, "materials", tuple(self.materials or ()))


@dataclasses.dataclass(frozen=True)
class ShapeLibrary:
    """Categories and the default set, as read from ``configs/shapes.yaml``."""

    categories: Mapping[str, CategoryConfig]
    default_set: tuple[ShapeEntry, ...]
    path: str = ""

    def __post_init__(self) -> None:
        missing = sorted(set(_BUILDERS) - set(self.categories))
        unknown = sorted(set(self.categories) - set(_BUILDERS))
        if unknown:
            raise ConfigError(f"{self.path}: categories without a builder: {', '.join(unknown)}; "
                              f"known: {', '.join(sorted(_BUILDERS))}")
        if missing:
            raise ConfigError(f"{self.path}: builder categories without labels: {', '.join(missing)}")
        names = [entry.name for entry in self.default_set]
        duplicated = sorted({n for n in names if names.count(n) > 1})
        if duplicated:
            raise ConfigError(f"{self.path}: duplicated default shape names: {', '.join(duplicated)}")
        for entry in self.default_set:
            if entry.category is not None:
                if entry.category not in self.categories:
                    raise ConfigError(f"{self.path}: default shape '{entry.name}' has unknown category "
                                      f"{entry.category!r}")
                for key, value in entry.parameters.items():
                    ranges = _BUILDERS[entry.category][1]
                    if key not in ranges:
                        raise ConfigError(f"unknown key 'default_set.{entry.name}.parameters.{key}'; "
                                          f"allowed keys: {', '.join(ranges)}")
                    ranges[key].check(entry.category, key, value)

    @property
    def entries(self) -> Mapping[str, ShapeEntry]:
        return {entry.name: entry for entry in self.default_set}


@lru_cache(maxsize=4)
def _load_library(path: str) -> ShapeLibrary:
    data = load_yaml(path)
    expected = {"categories", "default_set"}
    if not isinstance(data, dict) or set(data) != expected:
        keys = sorted(data) if isinstance(data, dict) else data
        raise ConfigError(f"{path}: expected top-level keys {sorted(expected)}; got {keys!r}")
    categories = {}
    for name, entry in (data["categories"] or {}).items():
        categories[str(name)] = from_mapping(CategoryConfig, entry, path=f"categories.{name}",
                                             extra={"name": str(name)})
    entries = []
    for index, entry in enumerate(data["default_set"] or []):
        if not isinstance(entry, dict) or "name" not in entry:
            raise ConfigError(f"{path}: 'default_set[{index}]' must be a mapping with a 'name'")
        entries.append(from_mapping(ShapeEntry, entry, path=f"default_set.{entry['name']}"))
    return ShapeLibrary(MappingProxyType(categories), tuple(entries), path)


def load_library(path: str | Path | None = None) -> ShapeLibrary:
    """Categories and default set from ``path`` (default ``configs/shapes.yaml``)."""
    return _load_library(str(Path(path) if path else CONFIG_DIR / "shapes.yaml"))


def category_names() -> list[str]:
    """All procedural categories, in the order of ``configs/shapes.yaml``."""
    return list(load_library().categories)


def category_parameters(category: str) -> Mapping[str, ParameterRange]:
    """The parameter ranges of ``category``."""
    _check_category(category)
    return _BUILDERS[category][1]


def _check_category(category: str) -> None:
    if category not in _BUILDERS:
        raise ConfigError(f"unknown shape category {category!r}; known: {', '.join(sorted(_BUILDERS))}")


# --------------------------------------------------------------------------------------------
# shapes
# --------------------------------------------------------------------------------------------


def sample_parameters(category: str, *, seed: int) -> dict[str, float]:
    """Draw every parameter of ``category`` from ``seed`` (same seed, same values).

    The stream is seeded with ``(seed, crc32(category))`` so different categories with
    the same seed are independent.
    """
    _check_category(category)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ConfigError(f"'seed' must be a non-negative integer; got {seed!r}")
    rng = np.random.default_rng([int(seed), zlib.crc32(category.encode())])
    return {name: spec.sample(rng) for name, spec in _BUILDERS[category][1].items()}


def _to_trimesh(solid: Manifold) -> trimesh.Trimesh:
    mesh = solid.to_mesh()
    vertices = np.asarray(mesh.vert_properties, dtype=np.float64)[:, :3]
    faces = np.asarray(mesh.tri_verts, dtype=np.int64)
    out = trimesh.Trimesh(vertices, faces, process=False)
    out.merge_vertices()  # manifold3d keeps property seams as separate vertices
    out.remove_unreferenced_vertices()
    return out


@lru_cache(maxsize=256)
def _build(category: str, parameter_items: tuple[tuple[str, float], ...]) -> tuple[np.ndarray, np.ndarray]:
    builder, _ = _BUILDERS[category]
    solid = builder(dict(parameter_items))
    low, high = np.array(solid.bounding_box()).reshape(2, 3)
    # collapse the needle edges booleans leave where surfaces cross almost at a vertex (they
    # make tetgen produce flat tets); moving the surface by 1e-5 of the size changes nothing else
    solid = solid.simplify(_COLLAPSE_TOLERANCE * float(np.linalg.norm(high - low)))
    if solid.status().name != "NoError" or solid.is_empty():
        raise MeshError(f"building a {category} failed ({solid.status().name}) with parameters "
                        f"{dict(parameter_items)}")
    pieces = len(solid.decompose())
    if pieces != 1:
        raise MeshError(f"a {category} with parameters {dict(parameter_items)} fell into {pieces} bodies")
    mesh = normalize_mesh(_to_trimesh(solid))
    vertices, faces = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    vertices.setflags(write=False)
    faces.setflags(write=False)
    return vertices, faces


def make_shape(
    category: str,
    *,
    seed: int = 0,
    parameters: Mapping[str, float] | None = None,
    name: str | None = None,
    strict: bool = False,
    library: ShapeLibrary | None = None,
) -> Shape:
    """Build one instance of a procedural category.

    Parameters
    ----------
    category : str
        One of :func:`category_names`.
    seed : int >= 0, default=0
        Draws every parameter not given in ``parameters``.
    parameters : mapping, optional
        Overrides, each checked against its range (:func:`category_parameters`).
    name : str, optional
        Defaults to ``'{category}:{seed}'``.
    strict : bool, default=False
        Also run the costly trimesh checks (:func:`check_solid`); tests turn it on.

    Returns
    -------
    Shape
        Unit bounding-box diagonal, centred; labels from ``configs/shapes.yaml``.
    """
    _check_category(category)
    library = library or load_library()
    labels = library.categories[category]
    values = sample_parameters(category, seed=seed)
    ranges = _BUILDERS[category][1]
    for key, value in (parameters or {}).items():
        if key not in ranges:
            raise ConfigError(f"unknown parameter {key!r} of shape category '{category}'; "
                              f"allowed: {', '.join(ranges)}")
        values[key] = ranges[key].check(category, key, value)
    vertices, faces = _build(category, tuple(values.items()))
    shape = Shape(
        name=name or f"{category}:{seed}",
        category=category,
        super_category=labels.super_category,
        size_class=labels.size_class,
        size_range_m=labels.size_range_m,
        materials=labels.materials,
        vertices=vertices,
        faces=faces,
        parameters=values,
        seed=int(seed),
        source="procedural",
        declared_attributes=labels.declared_attributes,
    )
    if strict:
        check_solid(shape.mesh, name=f"shape '{shape.name}'")
    return shape


def default_shape_names() -> list[str]:
    """Names of the default set, in the order of ``configs/shapes.yaml``."""
    return [entry.name for entry in load_library().default_set]


def default_shapes(*, strict: bool = False) -> list[Shape]:
    """Every shape of the default set (what the dataset generator uses by default)."""
    return [get_shape(name, strict=strict) for name in default_shape_names()]


def get_shape(name: str, *, size_m: float | None = None, strict: bool = False) -> Shape:
    """Resolve a shape by name.

    ``name`` may be

    * a default-set name (``'mug_classic'``),
    * ``'category'`` or ``'category:seed'`` (``'mug:17'``), a fresh procedural instance,
    * a path to a mesh file (OBJ, STL, PLY, OFF, GLB): a user mesh, validated and
      repaired by :func:`synth.geometry.usermesh.load_user_shape`; ``size_m`` (its real
      bounding-box diagonal, metres) is then required.
    """
    if not isinstance(name, str) or not name:
        raise ConfigError(f"shape name must be a non-empty string; got {name!r}")
    library = load_library()
    entry = library.entries.get(name)
    if entry is not None:
        if entry.path is not None:
            from .usermesh import load_user_shape

            return load_user_shape(entry.path, size_m=entry.size_m, name=entry.name,
                                   materials=entry.materials or None)
        shape = make_shape(entry.category, seed=entry.seed, parameters=entry.parameters, name=entry.name,
                           strict=strict, library=library)
        if entry.materials:
            shape = dataclasses.replace(shape, materials=entry.materials)
        return shape
    category, _, seed_text = name.partition(":")
    if category in _BUILDERS:
        if seed_text and not seed_text.isdigit():
            raise ConfigError(f"shape name {name!r}: the seed after ':' must be a non-negative integer")
        return make_shape(category, seed=int(seed_text or 0), name=name, strict=strict, library=library)
    if Path(name).exists():
        if size_m is None:
            raise ConfigError(f"shape {name!r} is a mesh file: give its real size with size_m "
                              "(bounding-box diagonal, metres)")
        from .usermesh import load_user_shape

        return load_user_shape(name, size_m=size_m)
    raise ConfigError(
        f"unknown shape {name!r}: not a default shape ({', '.join(default_shape_names()[:6])}, ...), "
        f"not 'category[:seed]' with a category in {', '.join(sorted(_BUILDERS))}, and not a mesh file"
    )
