"""Users' meshes: read, validate, repair, and turn into a :class:`~synth.geometry.shapes.Shape`.

A user's mesh (OBJ, STL, PLY, OFF, GLB/GLTF, through trimesh) can be used wherever a
library shape can, once it is a single closed, outward-oriented solid.
:func:`validate_mesh` reports what is wrong with it:

==========================  ===================================================  ==================
problem                     detected as                                          handling
==========================  ===================================================  ==================
``empty``                   no vertices or no faces                              stop
``non_finite``              vertex coordinates that are NaN or infinite          stop
``degenerate_faces``        faces with a repeated vertex or (near) zero area     removed
``duplicate_faces``         the same triangle twice                              removed
``seams``                   distinct vertices at the same position (STL, UVs)    merged
``open_edges``              edges used by one face (not watertight)              small holes filled,
                                                                                 else pytetwild
``non_manifold_edges``      edges shared by more than two faces                  pytetwild
``inconsistent_winding``    neighbouring faces wound in opposite directions      re-wound
``inverted``                normals pointing inward (negative volume)            flipped
``several_bodies``          more than one connected component                    united (manifold3d)
                                                                                 if they overlap,
                                                                                 else stop
``zero_volume``             encloses (almost) no volume: flat or a sheet         stop
==========================  ===================================================  ==================

:func:`repair_mesh` applies those repairs in order and checks the result; the
robust fallback tetrahedralizes with pytetwild (fTetWild's envelope, which closes
holes by the generalized winding number) and keeps the boundary of the tet mesh,
provided it stays within 2 % of the diagonal of the user's surface.  A mesh that
cannot be made into a solid raises :class:`~synth.errors.MeshError` with the
remaining problems -- it is never silently accepted.

Examples
--------
>>> from synth.geometry.usermesh import load_user_shape
>>> shape = load_user_shape("teapot.obj", size_m=0.25, materials=["ceramic"])  # doctest: +SKIP
>>> shape.attributes.has_hole, shape.size_class                                 # doctest: +SKIP
(True, 'small')
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Sequence

import numpy as np
import trimesh

from ..errors import MeshError

__all__ = [
    "SUPPORTED_FORMATS",
    "MeshProblem",
    "MeshReport",
    "read_mesh",
    "validate_mesh",
    "repair_mesh",
    "load_user_shape",
]

#: File extensions read through trimesh.
SUPPORTED_FORMATS = ("obj", "stl", "ply", "off", "glb", "gltf")

#: Holes whose boundary is at most this fraction of the bounding-box diagonal long are filled.
SMALL_HOLE_FRACTION = 0.25
#: The robust (pytetwild) repair must stay within this fraction of the diagonal of the input.
ROBUST_MAX_DEVIATION = 0.02
#: Target tet edge (fraction of the diagonal) of the robust rebuild; only its boundary is kept.
ROBUST_RESOLUTION = 0.06
#: A face is degenerate below this area, relative to the squared diagonal.
DEGENERATE_AREA = 1e-14
#: A closed mesh whose volume is below this fraction of its bounding box encloses "zero volume".
ZERO_VOLUME_FRACTION = 1e-9


@dataclasses.dataclass(frozen=True)
class MeshProblem:
    """One thing wrong with a mesh: a code (see the module table), a message, and whether
    :func:`repair_mesh` can fix it."""

    code: str
    message: str
    repairable: bool


@dataclasses.dataclass(frozen=True)
class MeshReport:
    """What :func:`validate_mesh` found.

    Attributes
    ----------
    n_vertices, n_faces, n_bodies : int
    volume : float
        Signed enclosed volume in the mesh's units (nan unless closed).
    problems : tuple of MeshProblem
    """

    n_vertices: int
    n_faces: int
    n_bodies: int
    volume: float
    problems: tuple[MeshProblem, ...]

    @property
    def ok(self) -> bool:
        """True when the mesh is a single closed, outward-oriented solid as it is."""
        return not self.problems

    @property
    def codes(self) -> tuple[str, ...]:
        return tuple(problem.code for problem in self.problems)

    def describe(self) -> str:
        head = f"{self.n_vertices} vertices, {self.n_faces} faces, {self.n_bodies} bodies"
        if self.ok:
            return f"{head}: a valid solid (volume {self.volume:.6g})"
        lines = [f"{head}: {len(self.problems)} problem(s)"]
        for problem in self.problems:
            fix = "repairable" if problem.repairable else "cannot be repaired"
            lines.append(f"  - {problem.code}: {problem.message} ({fix})")
        return "\n".join(lines)

    def raise_if_invalid(self, *, what: str = "mesh") -> None:
        """Raise :class:`MeshError` listing every problem, if there is any."""
        if not self.ok:
            raise MeshError(f"{what} is not a valid solid: " + "; ".join(f"{p.code}: {p.message}" for p in self.problems))


def read_mesh(path: str | Path) -> trimesh.Trimesh:
    """Read a mesh file as it is (no merging or cleaning, so problems stay visible).

    Scenes (GLB/GLTF, multi-object OBJ) are concatenated into one mesh with their
    transforms applied.  Raises :class:`MeshError` for a missing file, an unsupported
    format, an unreadable file or a file without triangles.
    """
    path = Path(path)
    if not path.is_file():
        raise MeshError(f"mesh file not found: {path}")
    extension = path.suffix.lower().lstrip(".")
    if extension not in SUPPORTED_FORMATS:
        raise MeshError(f"unsupported mesh format {path.suffix!r} ({path}); supported: "
                        + ", ".join(f".{e}" for e in SUPPORTED_FORMATS))
    try:
        loaded = trimesh.load(path, force="mesh", process=False)
    except Exception as exc:  # trimesh raises many types for corrupt files
        raise MeshError(f"cannot read mesh {path}: {exc}") from exc
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise MeshError(f"mesh {path} contains no triangles")
    loaded.metadata.setdefault("name", path.stem)
    loaded.metadata["source"] = str(path)
    return loaded


def _raw(mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)


def _boundary_loops(mesh: trimesh.Trimesh) -> list[np.ndarray]:
    """Closed loops of open edges, each an ordered array of vertex indices (of a merged mesh)."""
    edges = mesh.edges_sorted
    unique, counts = np.unique(edges, axis=0, return_counts=True)
    boundary = unique[counts == 1]
    if len(boundary) == 0:
        return []
    # orient each boundary edge as it appears in its face, then chain them
    directed = {}
    face_edges = np.asarray(mesh.faces)[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    boundary_set = {tuple(e) for e in boundary.tolist()}
    for a, b in face_edges.tolist():
        if (min(a, b), max(a, b)) in boundary_set:
            directed[b] = a  # walk against the face winding: the hole's boundary
    loops, seen = [], set()
    for start in list(directed):
        if start in seen:
            continue
        loop, node = [], start
        while node not in seen and node in directed:
            seen.add(node)
            loop.append(node)
            node = directed[node]
        if len(loop) >= 3 and node == start:
            loops.append(np.array(loop))
    return loops


def validate_mesh(mesh: trimesh.Trimesh) -> MeshReport:
    """Check a mesh against every problem of the module table (the mesh is not changed)."""
    if not isinstance(mesh, trimesh.Trimesh):
        raise MeshError(f"validate_mesh needs a trimesh.Trimesh; got {type(mesh).__name__}")
    vertices, faces = _raw(mesh)
    problems: list[MeshProblem] = []
    if len(vertices) == 0 or len(faces) == 0:
        problems.append(MeshProblem("empty", "the mesh has no vertices or no faces", False))
        return MeshReport(len(vertices), len(faces), 0, float("nan"), tuple(problems))
    bad = ~np.isfinite(vertices).all(axis=1)
    if bad.any():
        problems.append(MeshProblem("non_finite", f"{int(bad.sum())} vertices have NaN or infinite coordinates", False))
        return MeshReport(len(vertices), len(faces), 0, float("nan"), tuple(problems))
    if faces.min() < 0 or faces.max() >= len(vertices):
        problems.append(MeshProblem("empty", "faces index vertices that do not exist", False))
        return MeshReport(len(vertices), len(faces), 0, float("nan"), tuple(problems))

    diagonal = float(np.linalg.norm(vertices.max(axis=0) - vertices.min(axis=0)))
    repeated = (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 0] == faces[:, 2])
    tri = vertices[faces]
    areas = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    degenerate = repeated | (areas <= DEGENERATE_AREA * max(diagonal, 1e-300) ** 2)
    if degenerate.any():
        problems.append(MeshProblem("degenerate_faces", f"{int(degenerate.sum())} faces have zero area", True))

    _, position_index = np.unique(np.round(vertices, 12), axis=0, return_inverse=True)
    position_index = position_index.ravel()
    n_seams = len(vertices) - int(position_index.max()) - 1
    used = np.unique(faces)
    if n_seams > 0 and len(np.unique(position_index[used])) < len(used):
        problems.append(MeshProblem("seams", f"{n_seams} vertices repeat another vertex's position "
                                             "(unmerged seams)", True))

    merged_faces = position_index[faces]
    keep = ~degenerate
    keys = np.sort(merged_faces[keep], axis=1)
    n_duplicates = len(keys) - len(np.unique(keys, axis=0))
    if n_duplicates:
        problems.append(MeshProblem("duplicate_faces", f"{n_duplicates} faces repeat another face", True))

    merged = trimesh.Trimesh(vertices, faces[keep], process=False)
    merged.merge_vertices()
    merged.update_faces(merged.unique_faces())
    edges = merged.edges_sorted
    _, edge_counts = np.unique(edges, axis=0, return_counts=True)
    n_open = int(np.sum(edge_counts == 1))
    n_nonmanifold = int(np.sum(edge_counts > 2))
    if n_open:
        loops = _boundary_loops(merged)
        problems.append(MeshProblem("open_edges", f"not watertight: {n_open} open edges in {len(loops)} hole(s)", True))
    if n_nonmanifold:
        problems.append(MeshProblem("non_manifold_edges", f"{n_nonmanifold} edges are shared by more than two faces",
                                    True))
    if not merged.is_winding_consistent and not n_nonmanifold:
        problems.append(MeshProblem("inconsistent_winding", "neighbouring faces are wound in opposite directions",
                                    True))
    n_bodies = int(merged.body_count)
    if n_bodies > 1:
        problems.append(MeshProblem("several_bodies", f"{n_bodies} separate bodies (connected components)", True))
    volume = float("nan")
    if merged.is_watertight and merged.is_winding_consistent:
        volume = float(merged.volume)
        box = float(np.prod(np.maximum(merged.extents, 0.0)))
        if abs(volume) <= ZERO_VOLUME_FRACTION * max(diagonal, 1e-300) ** 3 or box == 0.0:
            problems.append(MeshProblem("zero_volume", f"encloses zero volume ({volume:.3g})", False))
        elif volume < 0:
            problems.append(MeshProblem("inverted", f"normals point inward (volume {volume:.6g})", True))
    elif float(np.min(merged.extents)) <= 1e-12 * max(diagonal, 1e-300):
        problems.append(MeshProblem("zero_volume", "the mesh is flat (zero extent along an axis)", False))
    return MeshReport(len(vertices), len(faces), n_bodies, volume, tuple(problems))


def _fill_small_holes(mesh: trimesh.Trimesh, max_perimeter: float) -> int:
    """Close small boundary loops with a fan around their centroid.

    A loop is small when it is at most ``max_perimeter`` long, or when it has at most
    six edges and is flat (within 1 % of its perimeter of its plane): a missing
    triangle or quad, whatever its size.
    """
    filled = 0
    new_vertices, new_faces = [], []
    n = len(mesh.vertices)
    for loop in _boundary_loops(mesh):
        points = mesh.vertices[loop]
        perimeter = float(np.linalg.norm(points - np.roll(points, -1, axis=0), axis=1).sum())
        centred = points - points.mean(axis=0)
        flatness = float(np.linalg.svd(centred, compute_uv=False)[-1]) / math.sqrt(len(points))
        few_and_flat = len(loop) <= 6 and flatness <= 0.01 * perimeter
        if perimeter > max_perimeter and not few_and_flat:
            continue
        if len(loop) == 3:
            new_faces.append(loop[[0, 1, 2]])
        else:
            center = n + len(new_vertices)
            new_vertices.append(points.mean(axis=0))
            for a, b in zip(loop, np.roll(loop, -1)):
                new_faces.append([a, b, center])
        filled += 1
    if filled:
        vertices = np.concatenate([mesh.vertices, np.asarray(new_vertices).reshape(-1, 3)])
        faces = np.concatenate([mesh.faces, np.asarray(new_faces, dtype=np.int64).reshape(-1, 3)])
        mesh.vertices, mesh.faces = vertices, faces
    return filled


def _union_bodies(mesh: trimesh.Trimesh) -> trimesh.Trimesh | None:
    """Unite the closed bodies of ``mesh`` with manifold3d; None when a body is not a manifold."""
    from manifold3d import Manifold, Mesh64, OpType

    parts = []
    for body in mesh.split(only_watertight=False):
        if not body.is_watertight:
            return None
        trimesh.repair.fix_normals(body)
        solid = Manifold(Mesh64(np.ascontiguousarray(body.vertices, dtype=np.float64),
                                np.ascontiguousarray(body.faces, dtype=np.uint64)))
        if solid.status().name != "NoError" or solid.is_empty():
            return None
        parts.append(solid)
    united = Manifold.batch_boolean(parts, OpType.Add)
    out = united.to_mesh64() if hasattr(united, "to_mesh64") else united.to_mesh()
    result = trimesh.Trimesh(np.asarray(out.vert_properties)[:, :3], np.asarray(out.tri_verts), process=False)
    result.merge_vertices()
    return result


def _robust_solid(mesh: trimesh.Trimesh, *, attempts: int = 4) -> trimesh.Trimesh:
    """The boundary of a pytetwild tet mesh of ``mesh`` (closes holes, resolves non-manifold input).

    fTetWild's output varies from run to run and now and then has two tets meeting the
    boundary at one edge (a non-manifold boundary); such a run is repeated, up to
    ``attempts`` times.  Returns the last boundary when none is a closed manifold (the
    caller then refuses it).
    """
    import warnings

    from .tetmesh import tetrahedralize

    surface = None
    for _ in range(attempts):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "not watertight: the tet volume cannot be checked"
            tets = tetrahedralize(mesh, backend="pytetwild", resolution=ROBUST_RESOLUTION, cache=False)
        surface = tets.surface.copy()
        surface.remove_unreferenced_vertices()
        if surface.is_watertight and surface.is_winding_consistent:
            break
    return surface


def _max_deviation(original: trimesh.Trimesh, repaired: trimesh.Trimesh, *, n: int = 2000) -> float:
    """Largest distance from samples of ``original`` to ``repaired``."""
    points, _ = trimesh.sample.sample_surface(original, n, seed=0)
    _, distance, _ = trimesh.proximity.closest_point(repaired, points)
    return float(np.max(distance))


def repair_mesh(
    mesh: trimesh.Trimesh,
    *,
    small_hole_fraction: float = SMALL_HOLE_FRACTION,
    robust: bool = True,
    keep_largest_body: bool = False,
) -> tuple[trimesh.Trimesh, tuple[str, ...]]:
    """Make a single closed, outward-oriented solid of ``mesh``, or raise :class:`MeshError`.

    Parameters
    ----------
    mesh : Trimesh
        Not modified.
    small_hole_fraction : float, default=0.25
        Holes whose boundary is at most this fraction of the diagonal long are filled
        with a fan; larger ones go to the robust path.
    robust : bool, default=True
        If simple repairs leave it open or non-manifold, rebuild the surface from a
        pytetwild tet mesh (it must stay within 2 % of the diagonal of the input).
    keep_largest_body : bool, default=False
        Keep the largest of several separate bodies instead of stopping.

    Returns
    -------
    mesh : Trimesh
        The repaired solid (same units).
    log : tuple of str
        What was done, in order.
    """
    report = validate_mesh(mesh)
    fatal = [p for p in report.problems if not p.repairable]
    if fatal:
        raise MeshError("mesh cannot be made into a solid: " + "; ".join(f"{p.code}: {p.message}" for p in fatal))
    log: list[str] = []
    vertices, faces = _raw(mesh)
    work = trimesh.Trimesh(vertices.copy(), faces.copy(), process=False)
    diagonal = float(np.linalg.norm(work.extents))
    codes = set(report.codes)
    before = len(work.vertices)
    work.merge_vertices()
    if "seams" in codes:
        log.append(f"merged {before - len(work.vertices)} seam vertices")
    if "degenerate_faces" in codes or "duplicate_faces" in codes:
        before = len(work.faces)
        work.update_faces(work.nondegenerate_faces(height=None))
        work.update_faces(work.unique_faces())
        log.append(f"removed {before - len(work.faces)} degenerate or duplicate faces")
    work.remove_unreferenced_vertices()
    if not work.is_watertight:
        filled = _fill_small_holes(work, small_hole_fraction * diagonal)
        if filled:
            work.merge_vertices()
            log.append(f"filled {filled} small hole(s)")
    if work.is_watertight and not work.is_winding_consistent:
        trimesh.repair.fix_winding(work)
        log.append("re-wound faces consistently")
    if work.is_watertight and work.body_count > 1:
        united = _union_bodies(work)
        if united is not None and united.body_count < work.body_count:
            log.append(f"united {work.body_count} overlapping bodies into {united.body_count}")
            work = united
        if work.body_count > 1:
            if not keep_largest_body:
                raise MeshError(f"mesh has {work.body_count} separate bodies that do not overlap; "
                                "pass keep_largest_body=True to keep the largest")
            bodies = work.split(only_watertight=False)
            work = max(bodies, key=lambda b: abs(b.volume) if b.is_watertight else 0.0)
            log.append(f"kept the largest of {len(bodies)} bodies")
    if work.is_watertight and work.is_winding_consistent and work.volume < 0:
        work.invert()
        log.append("flipped inward-pointing normals")
    if not (work.is_watertight and work.is_winding_consistent):
        if not robust:
            raise MeshError("mesh is still not a closed manifold after simple repairs "
                            f"({validate_mesh(work).describe()}); allow robust=True to rebuild it with pytetwild")
        original = work
        try:
            work = _robust_solid(original)
        except MeshError as exc:
            raise MeshError(f"mesh cannot be made into a solid: pytetwild failed ({exc})") from exc
        if len(work.faces) == 0 or not work.is_watertight or work.volume <= ZERO_VOLUME_FRACTION * diagonal**3:
            raise MeshError("mesh cannot be made into a solid: the robust rebuild encloses no volume "
                            "(is it a sheet rather than the surface of a solid?)")
        deviation = _max_deviation(original, work)
        if deviation > ROBUST_MAX_DEVIATION * diagonal:
            raise MeshError(f"mesh cannot be made into a solid: the robust rebuild moves the surface by "
                            f"{deviation / diagonal:.1%} of the diagonal (> {ROBUST_MAX_DEVIATION:.0%})")
        if work.body_count > 1:
            if not keep_largest_body:
                raise MeshError(f"mesh rebuilds into {work.body_count} separate bodies; "
                                "pass keep_largest_body=True to keep the largest")
            work = max(work.split(only_watertight=False), key=lambda b: abs(b.volume))
        log.append(f"rebuilt a closed surface with pytetwild (max deviation {deviation / diagonal:.2%} of the diagonal)")
    final = validate_mesh(work)
    final.raise_if_invalid(what="the repaired mesh")
    work.metadata.update(mesh.metadata)
    return work, tuple(log)


def load_user_shape(
    source: str | Path | trimesh.Trimesh,
    *,
    size_m: float,
    name: str | None = None,
    materials: Sequence[str] | None = None,
    category: str = "user",
    super_category: str = "user",
    repair: bool = True,
    robust: bool = True,
    keep_largest_body: bool = False,
):
    """A user's mesh as a :class:`~synth.geometry.shapes.Shape`, usable wherever a library shape is.

    Parameters
    ----------
    source : path or Trimesh
        OBJ, STL, PLY, OFF, GLB/GLTF file, or a mesh in memory.
    size_m : float > 0
        Real bounding-box diagonal in metres (the shape is stored at unit diagonal;
        ``size_range_m`` is ``(size_m, size_m)`` and the size class follows from it).
    name : str, optional
        Default: the file name without extension.
    materials : sequence of str, optional
        Plausible materials, most common first; default: the seven Sound-20K materials.
    repair : bool, default=True
        Repair what :func:`validate_mesh` reports (see :func:`repair_mesh`); with False, any
        problem raises :class:`MeshError`.
    robust, keep_largest_body :
        Passed to :func:`repair_mesh`.
    """
    from ..config import check_range
    from ..materials import SOUND20K_MATERIALS, get_material
    from .solid import Shape, normalize_mesh, size_class_for

    size = check_range("load_user_shape", "size_m", size_m, low=0.0, low_inclusive=False)
    if isinstance(source, trimesh.Trimesh):
        mesh, origin = source, str(source.metadata.get("source", "in-memory mesh"))
    else:
        mesh, origin = read_mesh(source), str(source)
    report = validate_mesh(mesh)
    if not report.ok:
        if not repair:
            report.raise_if_invalid(what=f"mesh {origin}")
        mesh, _ = repair_mesh(mesh, robust=robust, keep_largest_body=keep_largest_body)
    else:
        mesh = trimesh.Trimesh(*_raw(mesh), process=False)
    unit = normalize_mesh(mesh)
    chosen = tuple(get_material(m).name for m in (materials or SOUND20K_MATERIALS))
    if not chosen:
        raise MeshError("materials must name at least one material")
    shape_name = name or (Path(origin).stem if not isinstance(source, trimesh.Trimesh) else "user_mesh")
    return Shape(
        name=shape_name,
        category=category,
        super_category=super_category,
        size_class=size_class_for(size),
        size_range_m=(size, size),
        materials=chosen,
        vertices=np.asarray(unit.vertices),
        faces=np.asarray(unit.faces),
        parameters={},
        seed=None,
        source=origin,
        declared_attributes={},
    )
