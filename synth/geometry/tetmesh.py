"""Surface mesh -> volumetric linear tetrahedral mesh, checked and cached.

Two backends:

``tetgen``
    fast and deterministic, for clean watertight input (quality refinement with
    radius-edge ratio 1.5 and a maximum tet volume derived from the resolution).
``pytetwild``
    fTetWild's envelope-based meshing, robust to imperfect (open, self-intersecting)
    input; its output differs from run to run, so reproducibility comes from the
    cache: the first result for a given input is stored and reused.

The resolution knob is the target tet edge length as a fraction of the surface's
bounding-box diagonal (pytetwild's ``edge_length_fac``); :data:`DEFAULT_RESOLUTION`
is 0.05.  Results are cached by the SHA-256 of the surface arrays, the backend and
the resolution.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import tempfile
import threading
import warnings
from functools import cached_property
from pathlib import Path

import numpy as np
import trimesh

from ..cache import MemoryCache, atomic_save_npz, cache_root, content_hash, load_npz
from ..errors import MeshError
from ..presets import load_preset
from .meshio import load_surface

__all__ = [
    "TetMesh",
    "tetrahedralize",
    "tet_signed_volumes",
    "tet_quality",
    "check_tetmesh",
    "boundary_faces",
    "structured_box_tetmesh",
    "DEFAULT_RESOLUTION",
    "BACKENDS",
]

#: The `default` preset's tet_resolution (configs/presets/default.yaml): one default for the knob everywhere.
DEFAULT_RESOLUTION = load_preset("default").tet_resolution
BACKENDS = ("tetgen", "pytetwild")
_CACHE_VERSION = "tetmesh-v2"
#: Tets whose quality (1 for a regular tet, 0 for a flat one) falls below this are degenerate.
DEGENERATE_QUALITY = 1e-4
_NATIVE_CWD_LOCK = threading.Lock()
_MEMORY = MemoryCache(256)


@dataclasses.dataclass(frozen=True, eq=False)
class TetMesh:
    """A linear tetrahedral mesh.

    Attributes
    ----------
    vertices : ndarray of shape (n_vertices, 3), float64
        Node positions (metres, or the units of the source mesh).
    tets : ndarray of shape (n_tets, 4), int64
        Node indices of each tet, positively oriented (``det[x1-x0, x2-x0, x3-x0] > 0``).
    backend, resolution :
        How it was made.
    source_hash : str
        Hash of the surface it was made from (with backend and resolution).
    """

    vertices: np.ndarray
    tets: np.ndarray
    backend: str = "structured"
    resolution: float = float("nan")
    source_hash: str = ""

    @property
    def n_vertices(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def n_tets(self) -> int:
        return int(self.tets.shape[0])

    @cached_property
    def content_hash(self) -> str:
        """Hash of the vertex and tet arrays (keys the modal cache)."""
        return content_hash("tetmesh", self.vertices, self.tets)

    @cached_property
    def boundary_faces(self) -> np.ndarray:
        """Outward-oriented boundary triangles, ``(n_faces, 3) int64``."""
        return boundary_faces(self.tets)

    @cached_property
    def surface(self) -> trimesh.Trimesh:
        """The boundary as a Trimesh over all vertices (interior ones unreferenced)."""
        return trimesh.Trimesh(self.vertices, self.boundary_faces, process=False)

    @property
    def volume(self) -> float:
        return float(tet_signed_volumes(self.vertices, self.tets).sum())

    @property
    def bbox_diagonal(self) -> float:
        return float(np.linalg.norm(self.vertices.max(axis=0) - self.vertices.min(axis=0)))


def tet_signed_volumes(vertices: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """Signed volume of each tet, ``(n_tets,)``; positive for positive orientation."""
    p = vertices[tets]
    edges = p[:, 1:, :] - p[:, :1, :]
    return np.linalg.det(edges) / 6.0


def tet_quality(vertices: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """Volume-to-edge quality ``6*sqrt(2)*V / l_rms**3``: 1 for a regular tet, 0 when flat."""
    p = vertices[tets]
    pairs = [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)]
    sq = np.stack([np.sum((p[:, a] - p[:, b]) ** 2, axis=1) for a, b in pairs], axis=1)
    l_rms = np.sqrt(sq.mean(axis=1))
    with np.errstate(divide="ignore", invalid="ignore"):
        return 6.0 * math.sqrt(2.0) * tet_signed_volumes(vertices, tets) / l_rms**3


def boundary_faces(tets: np.ndarray) -> np.ndarray:
    """Faces used by exactly one tet, oriented outward for positively oriented tets."""
    # face opposite local node i, ordered so that the normal points away from node i
    local = np.array([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]])
    faces = tets[:, local].reshape(-1, 3)
    key = np.sort(faces, axis=1)
    _, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    return faces[counts[inverse.ravel()] == 1].astype(np.int64)


def check_tetmesh(mesh: TetMesh, *, expected_volume: float | None = None, volume_rtol: float = 1e-6) -> None:
    """Raise :class:`MeshError` unless every tet is positive and non-degenerate and the volume matches."""
    if mesh.n_tets == 0:
        raise MeshError("tetrahedralization produced no tets")
    if not np.all(np.isfinite(mesh.vertices)):
        raise MeshError("tet mesh has non-finite vertex coordinates")
    volumes = tet_signed_volumes(mesh.vertices, mesh.tets)
    n_negative = int(np.sum(volumes <= 0))
    if n_negative:
        raise MeshError(f"{n_negative} of {mesh.n_tets} tets are inverted or flat (signed volume <= 0)")
    quality = tet_quality(mesh.vertices, mesh.tets)
    n_degenerate = int(np.sum(quality < DEGENERATE_QUALITY))
    if n_degenerate:
        raise MeshError(
            f"{n_degenerate} of {mesh.n_tets} tets are degenerate (quality < {DEGENERATE_QUALITY:g}); "
            "try another resolution or backend"
        )
    if expected_volume is not None:
        total = float(volumes.sum())
        if not math.isclose(total, expected_volume, rel_tol=volume_rtol):
            raise MeshError(
                f"tet volume {total:.6g} differs from the enclosed surface volume {expected_volume:.6g} "
                f"by more than {volume_rtol:.1%}"
            )


def _validate_surface(surface: trimesh.Trimesh, backend: str) -> trimesh.Trimesh:
    vertices = np.asarray(surface.vertices, dtype=np.float64)
    faces = np.asarray(surface.faces, dtype=np.int64)
    if len(vertices) == 0 or len(faces) == 0:
        raise MeshError("surface mesh is empty (no vertices or no faces)")
    if not np.all(np.isfinite(vertices)):
        raise MeshError(f"surface mesh has {int(np.sum(~np.isfinite(vertices).all(axis=1)))} non-finite vertices")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise MeshError("surface mesh faces index vertices that do not exist")
    clean = trimesh.Trimesh(vertices=vertices, faces=faces, process=True)
    clean.remove_unreferenced_vertices()
    extent = clean.extents
    if clean.is_empty or not np.all(extent > 0):
        raise MeshError(f"surface mesh has zero extent along an axis (extents {np.round(extent, 6).tolist()})")
    if backend == "tetgen":
        if not clean.is_watertight:
            raise MeshError(
                "surface mesh is not watertight (it has open edges); tetgen needs a closed surface: "
                "repair it or use backend='pytetwild'"
            )
        if not clean.is_winding_consistent:
            raise MeshError("surface mesh has inconsistent face winding; repair it or use backend='pytetwild'")
        if clean.volume < 0:
            clean.invert()
    if clean.is_watertight and abs(clean.volume) <= 1e-12 * np.linalg.norm(extent) ** 3:
        raise MeshError("surface mesh encloses zero volume")
    return clean


def _run_tetgen(vertices: np.ndarray, faces: np.ndarray, edge_length: float, *, merge_facets: bool = True) -> tuple[np.ndarray, np.ndarray]:
    import tetgen

    max_volume = edge_length**3 / (6.0 * math.sqrt(2.0))  # a regular tet of that edge
    # tetgen drops _skipped.face/_skipped.node into the working directory on bad input: keep it private
    with _NATIVE_CWD_LOCK, tempfile.TemporaryDirectory(prefix="tetgen-") as scratch, contextlib.chdir(scratch):
        try:
            nodes, elements, *_ = tetgen.TetGen(vertices, faces.astype(np.int32)).tetrahedralize(
                quality=True, minratio=1.5, fixedvolume=True, maxvolume=max_volume, quiet=True, nowarning=True,
                nomergefacet=not merge_facets,
            )
        except RuntimeError as exc:
            raise MeshError(f"tetgen failed on this surface ({exc}); try backend='pytetwild'") from exc
    return np.asarray(nodes, dtype=np.float64), np.asarray(elements, dtype=np.int64)


def _run_pytetwild(vertices: np.ndarray, faces: np.ndarray, resolution: float) -> tuple[np.ndarray, np.ndarray]:
    import pytetwild

    # fTetWild writes a scratch file (__tracked_surface.stl) into the working directory:
    # run it in a private temporary one so that parallel workers never share it
    with _NATIVE_CWD_LOCK, tempfile.TemporaryDirectory(prefix="pytetwild-") as scratch, contextlib.chdir(scratch):
        try:
            nodes, elements = pytetwild.tetrahedralize(
                vertices, faces.astype(np.int32), edge_length_fac=resolution, optimize=True, vtk_ordering=True
            )
        except RuntimeError as exc:
            raise MeshError(f"pytetwild failed on this surface: {exc}") from exc
    return np.asarray(nodes, dtype=np.float64), np.asarray(elements, dtype=np.int64)


def _compact(vertices: np.ndarray, tets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    used, inverse = np.unique(tets.ravel(), return_inverse=True)
    return np.ascontiguousarray(vertices[used]), inverse.reshape(tets.shape).astype(np.int64)


_VALIDATED: dict[str, tuple[str, str]] = {}  # raw surface hash -> (tet cache key, cache path)


def tetrahedralize(
    source: str | Path | trimesh.Trimesh,
    *,
    backend: str = "tetgen",
    resolution: float = DEFAULT_RESOLUTION,
    cache: bool = True,
    cache_dir: str | Path | None = None,
) -> TetMesh:
    """Fill a closed surface with linear tets.

    Parameters
    ----------
    source : Trimesh, path or bundled solid name
        The surface, in metres.
    backend : {'tetgen', 'pytetwild'}, default='tetgen'
    resolution : float in (0, 1], default=0.05
        Target edge length as a fraction of the bounding-box diagonal.
    cache : bool, default=True
        Reuse (and store) the result under ``cache_root(cache_dir) / 'tetmesh'``.

    Returns
    -------
    TetMesh
        Checked: positive orientation, no degenerate tets, volume equal to the enclosed
        surface volume (1e-5 relative for tetgen, 5 % for pytetwild, whose envelope
        approximates the surface).
    """
    if backend not in BACKENDS:
        raise MeshError(f"unknown tetrahedralization backend {backend!r}; choose one of {BACKENDS}")
    if not (isinstance(resolution, (int, float)) and 0 < resolution <= 1 and math.isfinite(resolution)):
        raise MeshError(f"resolution must be in (0, 1] (edge length / bbox diagonal); got {resolution!r}")
    loaded = load_surface(source)
    # validating a surface costs milliseconds per clip: remember which raw surfaces already passed
    raw_key = content_hash(_CACHE_VERSION, np.asarray(loaded.vertices), np.asarray(loaded.faces), backend,
                           float(resolution), str(cache_root(cache_dir)))
    known = _VALIDATED.get(raw_key) if cache else None
    if known is not None and _MEMORY.get(known[1]) is not None:
        key, path_text = known
        entry = _MEMORY.get(path_text)
        mesh = TetMesh(entry["vertices"], entry["tets"], backend, float(resolution), key)
        mesh.__dict__["boundary_faces"] = entry["boundary_faces"]
        return mesh
    surface = _validate_surface(loaded, backend)
    vertices = np.asarray(surface.vertices, dtype=np.float64)
    faces = np.asarray(surface.faces, dtype=np.int64)
    key = content_hash(_CACHE_VERSION, vertices, faces, backend, float(resolution))
    path = cache_root(cache_dir) / "tetmesh" / f"{key}.npz"
    if cache:
        entry = _MEMORY.get(str(path)) or load_npz(path)
        if entry is not None and {"vertices", "tets", "boundary_faces"} <= set(entry):
            if len(_VALIDATED) > 4096:
                _VALIDATED.clear()
            _VALIDATED[raw_key] = (key, str(path))
        if entry is not None:
            _MEMORY.put(str(path), entry)
        if entry is not None and {"vertices", "tets", "boundary_faces"} <= set(entry):
            mesh = TetMesh(entry["vertices"], entry["tets"], backend, float(resolution), key)
            mesh.__dict__["boundary_faces"] = entry["boundary_faces"]  # prefill the cached property
            return mesh

    diagonal = float(np.linalg.norm(surface.extents))
    if backend == "tetgen":
        nodes, elements = _run_tetgen(vertices, faces, resolution * diagonal)
        rtol = 1e-5  # exact up to round-off, which hollow shapes (outer minus inner volume) amplify
        if elements.size and not math.isclose(abs(float(tet_signed_volumes(nodes, elements).sum())),
                                              abs(float(surface.volume)), rel_tol=rtol):
            # tetgen merged nearly coplanar facets and moved the surface: keep every input facet
            nodes, elements = _run_tetgen(vertices, faces, resolution * diagonal, merge_facets=False)
    else:
        nodes, elements = _run_pytetwild(vertices, faces, resolution)
        rtol = 0.05
    if elements.size == 0:
        raise MeshError(f"{backend} produced no tets for this surface (is it closed and non-degenerate?)")
    nodes, elements = _compact(nodes, elements)
    volumes = tet_signed_volumes(nodes, elements)
    if np.all(volumes < 0):  # a backend with the opposite convention
        elements = elements[:, [0, 2, 1, 3]]
    mesh = TetMesh(nodes, elements, backend, float(resolution), key)
    expected = abs(float(surface.volume)) if surface.is_watertight else None
    if expected is None:
        warnings.warn("surface is not watertight: the tet volume cannot be checked against it", stacklevel=2)
    check_tetmesh(mesh, expected_volume=expected, volume_rtol=rtol)
    if cache:
        atomic_save_npz(path, vertices=mesh.vertices, tets=mesh.tets, boundary_faces=mesh.boundary_faces)
    return mesh


def structured_box_tetmesh(extents: tuple[float, float, float], divisions: tuple[int, int, int]) -> TetMesh:
    """A box ``[0, ex] x [0, ey] x [0, ez]`` (centred at the origin) split into 6 tets per hex cell.

    Each hex is cut along its main diagonal into six positively oriented tets (Kuhn
    triangulation), which gives a conforming mesh; used for analytic checks where a
    controlled, refinable mesh matters more than generality.
    """
    ex, ey, ez = (float(e) for e in extents)
    nx, ny, nz = (int(n) for n in divisions)
    if min(nx, ny, nz) < 1 or min(ex, ey, ez) <= 0:
        raise MeshError(f"box needs positive extents and divisions; got {extents}, {divisions}")
    xs, ys, zs = np.linspace(0, ex, nx + 1), np.linspace(0, ey, ny + 1), np.linspace(0, ez, nz + 1)
    grid = np.stack(np.meshgrid(xs, ys, zs, indexing="ij"), axis=-1).reshape(-1, 3)
    grid -= np.array([ex, ey, ez]) / 2.0

    def node(i, j, k):
        return (i * (ny + 1) + j) * (nz + 1) + k

    i, j, k = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
    i, j, k = i.ravel(), j.ravel(), k.ravel()
    corner = {
        (a, b, c): node(i + a, j + b, k + c) for a in (0, 1) for b in (0, 1) for c in (0, 1)
    }
    # the six monotone lattice paths from (0,0,0) to (1,1,1)
    paths = [
        [(1, 0, 0), (1, 1, 0)],
        [(1, 0, 0), (1, 0, 1)],
        [(0, 1, 0), (1, 1, 0)],
        [(0, 1, 0), (0, 1, 1)],
        [(0, 0, 1), (1, 0, 1)],
        [(0, 0, 1), (0, 1, 1)],
    ]
    tets = []
    for mid1, mid2 in paths:
        tets.append(np.stack([corner[(0, 0, 0)], corner[mid1], corner[mid2], corner[(1, 1, 1)]], axis=1))
    tets = np.concatenate(tets, axis=0).astype(np.int64)
    volumes = tet_signed_volumes(grid, tets)
    flip = volumes < 0
    tets[flip] = tets[flip][:, [0, 2, 1, 3]]
    mesh = TetMesh(grid, tets, "structured", float("nan"), content_hash("box", extents, divisions))
    check_tetmesh(mesh, expected_volume=ex * ey * ez, volume_rtol=1e-9)
    return mesh
