"""Solids with labels: the :class:`Shape` every stage consumes, size classes, normalization and the
solidity check. Both the procedural library (:mod:`.shapes`) and users' meshes (:mod:`.usermesh`) make them."""

from __future__ import annotations

import dataclasses
import math
from types import MappingProxyType
from typing import Mapping

import numpy as np
import trimesh

from ..config import check_range, reduce_frozen_dataclass
from ..errors import MeshError

__all__ = ["Shape", "SIZE_CLASSES", "default_size_m", "size_class_for", "normalize_mesh", "check_solid"]

#: Size classes by real bounding-box diagonal in metres, ``[low, high)``.  Only
#: shapes of one class share a scene (Sec. 5: "only shapes of similar actual
#: dimensions are allowed to jointly appear").
SIZE_CLASSES: Mapping[str, tuple[float, float]] = MappingProxyType(
    {"small": (0.03, 0.45), "medium": (0.45, 1.2), "large": (1.2, 4.0)}
)


@dataclasses.dataclass(frozen=True, eq=False)
class Shape:
    """A normalized solid with its labels.

    Attributes
    ----------
    name : str
    category, super_category : str
    size_class : {'small', 'medium', 'large'}
    size_range_m : (float, float)
        Plausible real bounding-box diagonal, metres.
    materials : tuple of str
        Plausible materials, most common first (``materials[0]`` is the texture).
    vertices : ndarray of shape (n_vertices, 3), float64, read-only
        Unit bounding-box diagonal, centred at the bounding-box centre, z up.
    faces : ndarray of shape (n_faces, 3), int64, read-only
        Outward-oriented triangles of one closed manifold body.
    parameters : mapping of str to float
        The construction parameters (empty for user meshes).
    seed : int or None
    source : str
        ``'procedural'`` or the path of the user's mesh.
    declared_attributes : mapping of str to bool
    """

    name: str
    category: str
    super_category: str
    size_class: str
    size_range_m: tuple[float, float]
    materials: tuple[str, ...]
    vertices: np.ndarray
    faces: np.ndarray
    parameters: Mapping[str, float] = dataclasses.field(default_factory=dict)
    seed: int | None = None
    source: str = "procedural"
    declared_attributes: Mapping[str, bool] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        vertices = np.array(self.vertices, dtype=np.float64)
        faces = np.array(self.faces, dtype=np.int64)
        if vertices.ndim != 2 or vertices.shape[1] != 3:
            raise MeshError(f"vertices of shape '{self.name}' must have shape (n, 3); got {vertices.shape}")
        if faces.ndim != 2 or faces.shape[1] != 3:
            raise MeshError(f"faces of shape '{self.name}' must have shape (m, 3); got {faces.shape}")
        vertices.setflags(write=False)
        faces.setflags(write=False)
        object.__setattr__(self, "vertices", vertices)
        object.__setattr__(self, "faces", faces)
        object.__setattr__(self, "size_range_m", tuple(float(s) for s in self.size_range_m))
        object.__setattr__(self, "materials", tuple(self.materials))
        object.__setattr__(self, "parameters", MappingProxyType(dict(self.parameters)))
        object.__setattr__(self, "declared_attributes", MappingProxyType(dict(self.declared_attributes)))

    __reduce__ = reduce_frozen_dataclass

    @property
    def mesh(self) -> trimesh.Trimesh:
        """A fresh Trimesh of the unit-diagonal surface (labels in ``metadata``)."""
        mesh = trimesh.Trimesh(self.vertices.copy(), self.faces.copy(), process=False)
        mesh.metadata.update(
            name=self.name,
            category=self.category,
            super_category=self.super_category,
            size_class=self.size_class,
            size_range_m=self.size_range_m,
            materials=self.materials,
            parameters=dict(self.parameters),
            seed=self.seed,
            source=self.source,
        )
        return mesh

    @property
    def default_size_m(self) -> float:
        """Midpoint of :attr:`size_range_m` (bounding-box diagonal, metres)."""
        return default_size_m(self)

    @property
    def primary_material(self) -> str:
        """The most common material, which the renderer applies as texture."""
        return self.materials[0]

    @property
    def n_faces(self) -> int:
        return int(self.faces.shape[0])

    def scaled_mesh(self, *, size_m: float | None = None) -> trimesh.Trimesh:
        """The surface in metres with bounding-box diagonal ``size_m`` (default: :attr:`default_size_m`)."""
        size = self.default_size_m if size_m is None else check_range(
            f"Shape '{self.name}'", "size_m", size_m, low=0.0, low_inclusive=False
        )
        mesh = self.mesh
        mesh.apply_scale(size)
        mesh.metadata["size_m"] = size
        return mesh

    @property
    def attributes(self):
        """The nine 3D shape attributes computed from the geometry (:class:`synth.geometry.attributes.ShapeAttributes`)."""
        cached = self.__dict__.get("_attributes")
        if cached is None:
            from .attributes import compute_attributes

            cached = compute_attributes(self.mesh)
            object.__setattr__(self, "_attributes", cached)
        return cached


def default_size_m(shape: Shape) -> float:
    """The size a shape gets when none is given: the midpoint of its size range (metres)."""
    low, high = shape.size_range_m
    return 0.5 * (low + high)


def size_class_for(size_m: float) -> str:
    """The size class whose band holds a bounding-box diagonal of ``size_m`` metres."""
    size = check_range("size_class_for", "size_m", size_m, low=0.0, low_inclusive=False)
    for name, (low, high) in SIZE_CLASSES.items():
        if low <= size < high:
            return name
    return "small" if size < SIZE_CLASSES["small"][0] else "large"


def normalize_mesh(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """A copy scaled to unit bounding-box diagonal and centred at the bounding-box centre."""
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    low, high = vertices.min(axis=0), vertices.max(axis=0)
    diagonal = float(np.linalg.norm(high - low))
    if not math.isfinite(diagonal) or diagonal <= 0.0:
        raise MeshError(f"cannot normalize a mesh with bounding-box diagonal {diagonal!r}")
    out = trimesh.Trimesh((vertices - 0.5 * (low + high)) / diagonal, np.asarray(mesh.faces), process=False)
    out.metadata.update(mesh.metadata)
    return out


def check_solid(mesh: trimesh.Trimesh, *, name: str = "mesh") -> None:
    """Raise :class:`MeshError` unless ``mesh`` is one closed, consistently wound,
    outward-oriented body with positive volume (the costly trimesh checks)."""
    problems = []
    if not mesh.is_watertight:
        problems.append("not watertight")
    if not mesh.is_winding_consistent:
        problems.append("inconsistent winding")
    bodies = mesh.body_count
    if bodies != 1:
        problems.append(f"{bodies} bodies")
    if mesh.is_watertight and mesh.volume <= 0:
        problems.append(f"inverted (volume {mesh.volume:.3g})")
    if problems:
        raise MeshError(f"{name} is not a single outward-oriented solid: {', '.join(problems)}")
