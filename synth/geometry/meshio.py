"""Loading surface meshes: files in any format trimesh reads, and a few bundled solids.

Bundled solids are addressed by name (``bar``, ``plate``, ``sphere``, ``cube``,
``tube``); their dimensions are in metres.  A path that exists always wins over a
bundled name.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np
import trimesh

from ..errors import MeshError

__all__ = ["load_surface", "BUILTIN_SOLIDS", "builtin_solid", "as_surface"]


def _bar() -> trimesh.Trimesh:
    # glockenspiel-like bar: 0.3 m x 0.032 m x 0.008 m
    return trimesh.creation.box(extents=(0.3, 0.032, 0.008))


def _plate() -> trimesh.Trimesh:
    return trimesh.creation.box(extents=(0.2, 0.2, 0.005))


def _sphere() -> trimesh.Trimesh:
    return trimesh.creation.icosphere(subdivisions=3, radius=0.05)


def _cube() -> trimesh.Trimesh:
    return trimesh.creation.box(extents=(0.05, 0.05, 0.05))


def _tube() -> trimesh.Trimesh:
    return trimesh.creation.annulus(r_min=0.02, r_max=0.025, height=0.2, sections=48)


BUILTIN_SOLIDS: dict[str, Callable[[], trimesh.Trimesh]] = {
    "bar": _bar,
    "plate": _plate,
    "sphere": _sphere,
    "cube": _cube,
    "tube": _tube,
}


def builtin_solid(name: str) -> trimesh.Trimesh:
    """A bundled solid by name (metres)."""
    if name not in BUILTIN_SOLIDS:
        raise MeshError(f"unknown bundled solid {name!r}; bundled solids: {', '.join(BUILTIN_SOLIDS)}")
    mesh = BUILTIN_SOLIDS[name]()
    mesh.metadata["name"] = name
    return mesh


def as_surface(vertices: np.ndarray, faces: np.ndarray) -> trimesh.Trimesh:
    """Wrap arrays as a Trimesh, checking shapes: vertices ``(n, 3) float``, faces ``(m, 3) int``."""
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise MeshError(f"vertices must have shape (n, 3); got {vertices.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise MeshError(f"faces must have shape (m, 3); got {faces.shape}")
    return trimesh.Trimesh(vertices=vertices, faces=faces.astype(np.int64), process=False)


def load_surface(source: str | Path | trimesh.Trimesh) -> trimesh.Trimesh:
    """A surface mesh from a Trimesh, a file path (OBJ, STL, PLY, OFF, GLB, ...) or a bundled name.

    Scenes with several geometries are concatenated into one mesh.  Raises
    :class:`MeshError` if the file is missing, unreadable or holds no triangles.
    """
    if isinstance(source, trimesh.Trimesh):
        return source
    path = Path(source)
    if not path.exists():
        if str(source) in BUILTIN_SOLIDS:
            return builtin_solid(str(source))
        raise MeshError(
            f"mesh file not found: {source} (and it is not a bundled solid: {', '.join(BUILTIN_SOLIDS)})"
        )
    try:
        loaded = trimesh.load(path, force="mesh", process=True)
    except Exception as exc:  # trimesh raises many types for corrupt files
        raise MeshError(f"cannot read mesh {path}: {exc}") from exc
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise MeshError(f"mesh {path} contains no triangles")
    loaded.metadata.setdefault("name", path.stem)
    return loaded
