"""The nine 3D shape attributes of the paper (Sec. 5), computed from geometry.

Zhang et al. label every Sound-20K shape with nine of Fouhey et al.'s twelve 3D
shape attributes ("3D Shape Attributes", CVPR 2016), dropping the three that are
specific to sculptures.  Here each one is *measured* on the surface, so it works
on any closed mesh (a library shape or a user's mesh), with the definitions and
thresholds below.  Every measurement is made on the mesh scaled to unit
(oriented) bounding-box diagonal, so the thresholds are free of scale and pose.

============================  ============================================================  ===========
attribute                     measurement                                                   true when
============================  ============================================================  ===========
``has_planarity``             planar area fraction (below)                                  >= 0.25
``no_planarity``              planar area fraction                                          <= 0.02
``has_cylindrical``           cylindrical area fraction (below)                             >= 0.20
``has_roughness``             rough area fraction (below)                                   >= 0.25
``mainly_empty``              solidity: volume / convex-hull volume                         <= 0.35
``has_hole``                  genus from the Euler characteristic, (2 - chi - b) / 2 per    >= 1
                              body (b: boundary loops; 0 for closed surfaces)
``thin_structures``           thin-rod area fraction (below)                                >= 0.015
``mirror_symmetry``           reflection distance (below), fraction of the diagonal         <= 0.0015
``cubic_aspect_ratio``        shortest / longest side of the minimum-volume oriented        >= 0.6
                              bounding box
============================  ============================================================  ===========

"Has planarity" and "no planarity" exclude each other, but a shape may have neither
(a cup: its flat bottom is 15-20 % of its area).  The thresholds were set on shapes
with known answers (``tests/test_attributes.py``) and checked against what each
library category guarantees by construction (``tests/test_shapes.py``).

Local surface classes come from ``n_samples`` area-uniform surface samples (seeded,
so results are reproducible) and their neighbours within ``NEIGHBOURHOOD_RADIUS``
(4 % of the diagonal) on the smooth side: neighbours whose normal is
``SMOOTH_SIDE_DEG`` (60 degrees) or more away lie across a sharp edge or on the far
side of a thin wall, and are ignored.

* **planar**: every neighbour normal within ``PLANAR_ANGLE_DEG`` (3 degrees) of their
  mean and every neighbour within ``PLANAR_DISTANCE`` (0.2 %) of their plane.  Strips
  of a faceted curved surface narrower than twice the radius (8 % of the diagonal)
  never count: their neighbours on the next strip, a few degrees off, are included.
* **cylindrical**: not planar; the normals' second-moment tensor has one clear
  direction of no variation (smallest eigenvalue below ``CYLINDER_EIGEN_RATIO`` times
  the middle one, which is above ``CURVED_MIN_EIGEN``) -- the axis; the neighbours
  projected along it lie on a circle (algebraic fit, residual below 10 % of its
  radius, radius below the diagonal) and their normals point along its radii
  (mean ``|cos|`` above 0.95).  Cones and bent tubes count (locally they are
  cylinders); a sphere does not (its normals vary both ways).
* **rough**: normals vary strongly in *every* direction (smallest eigenvalue above
  ``ROUGH_MIN_EIGEN`` = 0.02, about 8 degrees of spread both ways; median angle to the
  neighbours' normals at least ``ROUGH_MEDIAN_ANGLE_DEG`` = 15 degrees) in a way a
  sphere does not explain (a sphere fit with radial normals would): bumps shorter
  than the neighbourhood.
* **thin rod**: the ray cast inward along the normal leaves the body within
  ``THIN_THICKNESS`` (5 % of the diagonal), and from the midpoint of that chord some
  direction in the tangent plane leaves it within ``ROD_WIDTH_FACTOR`` (1.6) times
  that thickness: legs, stems, rails, slats, wire loops -- but not the walls of a cup
  (a thin sheet is wide in every tangent direction).  500 samples.

The reflection distance reflects 1,000 samples in candidate planes through the area
centroid (normals along the principal axes of the samples and the coordinate axes),
refines the best (and, if that is no symmetry plane, the next two) with Nelder-Mead,
and takes the mean distance to the nearest of 15,000 reference samples minus the
same mean for the unreflected samples (the sampling noise).  Exactly symmetric
library shapes measure below 0.0007; a noise-displaced sphere about 0.004.

Examples
--------
>>> import trimesh
>>> from synth.geometry.attributes import compute_attributes
>>> a = compute_attributes(trimesh.creation.icosphere(subdivisions=3))
>>> a.no_planarity, a.has_hole, a.mirror_symmetry, a.cubic_aspect_ratio
(True, False, True, True)
"""

from __future__ import annotations

import dataclasses
import math
from types import MappingProxyType
from typing import Mapping

import numpy as np
import trimesh
from scipy.optimize import minimize
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from ..config import reduce_frozen_dataclass
from ..errors import MeshError

__all__ = [
    "ATTRIBUTE_NAMES",
    "ShapeAttributes",
    "compute_attributes",
    "surface_classes",
    "genus",
    "solidity",
    "mirror_symmetry_distance",
    "oriented_aspect_ratio",
    "thin_rod_fraction",
]

#: The nine attributes, in the order of the paper's Table 1.
ATTRIBUTE_NAMES = (
    "has_planarity",
    "no_planarity",
    "has_cylindrical",
    "has_roughness",
    "mainly_empty",
    "has_hole",
    "thin_structures",
    "mirror_symmetry",
    "cubic_aspect_ratio",
)

# --- thresholds (fractions of the bounding-box diagonal where lengths) ---------------------------
HAS_PLANARITY_MIN_FRACTION = 0.25
NO_PLANARITY_MAX_FRACTION = 0.02
HAS_CYLINDRICAL_MIN_FRACTION = 0.20
HAS_ROUGHNESS_MIN_FRACTION = 0.25
MAINLY_EMPTY_MAX_SOLIDITY = 0.35
THIN_STRUCTURES_MIN_FRACTION = 0.015
MIRROR_SYMMETRY_MAX_DISTANCE = 0.0015
CUBIC_MIN_ASPECT = 0.6

NEIGHBOURHOOD_RADIUS = 0.04
SMOOTH_SIDE_DEG = 60.0
ROUGH_MEDIAN_ANGLE_DEG = 15.0
PLANAR_ANGLE_DEG = 3.0
PLANAR_DISTANCE = 0.002
CURVED_MIN_EIGEN = math.radians(2.5) ** 2
CYLINDER_EIGEN_RATIO = 0.1
ROUGH_MIN_EIGEN = 0.02
THIN_THICKNESS = 0.05
ROD_WIDTH_FACTOR = 1.6

_DEFAULT_SAMPLES = 6000
_MIN_NEIGHBOURS = 6
_MAX_NEIGHBOURS = 32


@dataclasses.dataclass(frozen=True)
class ShapeAttributes:
    """The nine attributes and the measurements they were decided from.

    Attributes
    ----------
    has_planarity, no_planarity, has_cylindrical, has_roughness, mainly_empty, has_hole,
    thin_structures, mirror_symmetry, cubic_aspect_ratio : bool
    measurements : mapping of str to float
        ``planar_fraction``, ``cylindrical_fraction``, ``rough_fraction``, ``solidity``,
        ``genus``, ``thin_rod_fraction``, ``symmetry_distance``, ``aspect_ratio``.
    """

    has_planarity: bool
    no_planarity: bool
    has_cylindrical: bool
    has_roughness: bool
    mainly_empty: bool
    has_hole: bool
    thin_structures: bool
    mirror_symmetry: bool
    cubic_aspect_ratio: bool
    measurements: Mapping[str, float] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "measurements", MappingProxyType(dict(self.measurements)))

    __reduce__ = reduce_frozen_dataclass

    def as_dict(self) -> dict[str, bool]:
        """One boolean per attribute, keyed by :data:`ATTRIBUTE_NAMES`."""
        return {name: bool(getattr(self, name)) for name in ATTRIBUTE_NAMES}

    def as_vector(self) -> np.ndarray:
        """The attributes as a float vector of shape (9,), in :data:`ATTRIBUTE_NAMES` order
        (the 9-dim binary target of the paper's attribute classifier)."""
        return np.array([float(getattr(self, name)) for name in ATTRIBUTE_NAMES])

    def explain(self, name: str) -> str:
        """The measurement behind one attribute and its threshold, as text."""
        m = self.measurements
        texts = {
            "has_planarity": f"planar area fraction {m['planar_fraction']:.3f} (>= {HAS_PLANARITY_MIN_FRACTION})",
            "no_planarity": f"planar area fraction {m['planar_fraction']:.3f} (<= {NO_PLANARITY_MAX_FRACTION})",
            "has_cylindrical": f"cylindrical area fraction {m['cylindrical_fraction']:.3f} "
                               f"(>= {HAS_CYLINDRICAL_MIN_FRACTION})",
            "has_roughness": f"rough area fraction {m['rough_fraction']:.3f} (>= {HAS_ROUGHNESS_MIN_FRACTION})",
            "mainly_empty": f"volume / convex hull {m['solidity']:.3f} (<= {MAINLY_EMPTY_MAX_SOLIDITY})",
            "has_hole": f"genus {m['genus']:.0f} (>= 1)",
            "thin_structures": f"thin-rod area fraction {m['thin_rod_fraction']:.3f} "
                               f"(>= {THIN_STRUCTURES_MIN_FRACTION})",
            "mirror_symmetry": f"reflection distance {m['symmetry_distance']:.4f} of the diagonal "
                               f"(<= {MIRROR_SYMMETRY_MAX_DISTANCE})",
            "cubic_aspect_ratio": f"shortest / longest box side {m['aspect_ratio']:.3f} (>= {CUBIC_MIN_ASPECT})",
        }
        if name not in texts:
            raise KeyError(f"unknown attribute {name!r}; known: {', '.join(ATTRIBUTE_NAMES)}")
        return texts[name]


# --------------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------------


def _unit(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """A merged copy scaled to unit *oriented* bounding-box diagonal, centred at its box centre.

    The diagonal of the minimum-volume oriented box does not change when the mesh is
    turned (an axis-aligned box would grow), so every attribute is independent of pose
    and units; for an upright library shape both diagonals agree.  Idempotent.
    """
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise MeshError("attributes need a triangle mesh with at least one face")
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    if not np.all(np.isfinite(vertices)):
        raise MeshError("attributes need finite vertex coordinates; repair the mesh first")
    low, high = vertices.min(axis=0), vertices.max(axis=0)
    if float(np.linalg.norm(high - low)) <= 0:
        raise MeshError("attributes need a mesh with non-zero extent")
    out = trimesh.Trimesh(vertices - 0.5 * (low + high), np.asarray(mesh.faces), process=False)
    out.merge_vertices()
    out.remove_unreferenced_vertices()
    try:
        _, extents = trimesh.bounds.oriented_bounds(out)
        diagonal = float(np.linalg.norm(extents))
    except Exception:  # degenerate hulls (flat meshes): fall back to the axis-aligned box
        diagonal = float(np.linalg.norm(high - low))
    out.apply_scale(1.0 / diagonal)
    return out


def _samples(mesh: trimesh.Trimesh, count: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``count`` area-uniform surface points ``(count, 3)`` and their face normals."""
    points, faces = trimesh.sample.sample_surface(mesh, count, seed=seed)
    return np.asarray(points), np.asarray(mesh.face_normals)[faces]


def _circle_fit(points_2d: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Batched algebraic (Kasa) circle fit: centres ``(n, 2)``, radii ``(n,)``, rms residual ``(n,)``.

    ``points_2d`` has shape (n, k, 2); ``weights`` (n, k) is 1 for valid neighbours, 0 otherwise.
    """
    x, y = points_2d[..., 0], points_2d[..., 1]
    a = np.stack([x, y, np.ones_like(x)], axis=-1) * weights[..., None]
    b = (x**2 + y**2) * weights
    ata = np.einsum("nki,nkj->nij", a, a) + 1e-12 * np.eye(3)
    atb = np.einsum("nki,nk->ni", a, b)
    sol = np.linalg.solve(ata, atb[..., None])[..., 0]
    center = 0.5 * sol[:, :2]
    radius = np.sqrt(np.maximum(sol[:, 2] + np.sum(center**2, axis=1), 0.0))
    dist = np.sqrt((x - center[:, None, 0]) ** 2 + (y - center[:, None, 1]) ** 2)
    n_valid = np.maximum(weights.sum(axis=1), 1.0)
    residual = np.sqrt(np.sum(weights * (dist - radius[:, None]) ** 2, axis=1) / n_valid)
    return center, radius, residual


def _sphere_fit(points: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Batched algebraic sphere fit: centres ``(n, 3)``, radii ``(n,)``, rms residual ``(n,)``."""
    a = np.concatenate([points, np.ones(points.shape[:2] + (1,))], axis=-1) * weights[..., None]
    b = np.sum(points**2, axis=-1) * weights
    ata = np.einsum("nki,nkj->nij", a, a) + 1e-12 * np.eye(4)
    atb = np.einsum("nki,nk->ni", a, b)
    sol = np.linalg.solve(ata, atb[..., None])[..., 0]
    center = 0.5 * sol[:, :3]
    radius = np.sqrt(np.maximum(sol[:, 3] + np.sum(center**2, axis=1), 0.0))
    dist = np.linalg.norm(points - center[:, None, :], axis=-1)
    n_valid = np.maximum(weights.sum(axis=1), 1.0)
    residual = np.sqrt(np.sum(weights * (dist - radius[:, None]) ** 2, axis=1) / n_valid)
    return center, radius, residual


def _surface_classes(
    unit: trimesh.Trimesh, *, n_samples: int = _DEFAULT_SAMPLES, seed: int = 0
) -> dict[str, float]:
    """Planar, cylindrical and rough area fractions of a surface (see the module notes).

    Returns
    -------
    dict
        ``planar_fraction``, ``cylindrical_fraction``, ``rough_fraction``, each in [0, 1]:
        the share of (classifiable) samples in each class.
    """
    points, normals = _samples(unit, n_samples, seed)
    tree = cKDTree(points)
    distances, index = tree.query(points, k=_MAX_NEIGHBOURS, distance_upper_bound=NEIGHBOURHOOD_RADIUS)
    valid = np.isfinite(distances)
    index = np.where(valid, index, 0)
    nbr_points, nbr_normals = points[index], normals[index]
    # only the smooth side: a neighbour whose normal is SMOOTH_SIDE_DEG or more away lies across a
    # sharp edge (or on the far side of a thin wall) and is another surface patch
    same_side = np.einsum("nkj,nj->nk", nbr_normals, normals) > math.cos(math.radians(SMOOTH_SIDE_DEG))
    valid &= same_side
    weights = valid.astype(np.float64)
    n_valid = weights.sum(axis=1)
    usable = n_valid >= _MIN_NEIGHBOURS
    safe_n = np.maximum(n_valid, 1.0)

    # planar: normals agree and points lie on one plane
    mean_normal = np.einsum("nk,nkj->nj", weights, nbr_normals)
    mean_normal /= np.maximum(np.linalg.norm(mean_normal, axis=1, keepdims=True), 1e-12)
    cos_dev = np.einsum("nkj,nj->nk", nbr_normals, mean_normal)
    max_angle = np.degrees(np.arccos(np.clip(np.where(valid, cos_dev, 1.0).min(axis=1), -1.0, 1.0)))
    centroid = np.einsum("nk,nkj->nj", weights, nbr_points) / safe_n[:, None]
    offsets = np.abs(np.einsum("nkj,nj->nk", nbr_points - centroid[:, None, :], mean_normal))
    max_offset = np.where(valid, offsets, 0.0).max(axis=1)
    planar = usable & (max_angle <= PLANAR_ANGLE_DEG) & (max_offset <= PLANAR_DISTANCE)

    # normal second-moment tensor (sign-invariant)
    tensor = np.einsum("nk,nki,nkj->nij", weights, nbr_normals, nbr_normals) / safe_n[:, None, None]
    eigenvalues, eigenvectors = np.linalg.eigh(tensor)  # ascending
    lam_small, lam_mid = eigenvalues[:, 0], eigenvalues[:, 1]
    axis = eigenvectors[:, :, 0]

    # cylindrical: one direction without normal variation, and a circle across it
    helper = np.where(np.abs(axis[:, :1]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]))
    u = np.cross(axis, helper)
    u /= np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-12)
    v = np.cross(axis, u)
    rel = nbr_points - centroid[:, None, :]
    p2 = np.stack([np.einsum("nkj,nj->nk", rel, u), np.einsum("nkj,nj->nk", rel, v)], axis=-1)
    center2, radius2, residual2 = _circle_fit(p2, weights)
    radial2 = p2 - center2[:, None, :]
    radial2 /= np.maximum(np.linalg.norm(radial2, axis=-1, keepdims=True), 1e-12)
    n2 = np.stack([np.einsum("nkj,nj->nk", nbr_normals, u), np.einsum("nkj,nj->nk", nbr_normals, v)], axis=-1)
    n2 /= np.maximum(np.linalg.norm(n2, axis=-1, keepdims=True), 1e-12)
    radial_cos = np.sum(np.abs(np.sum(radial2 * n2, axis=-1)) * weights, axis=1) / safe_n
    cylindrical = (
        usable & ~planar
        & (lam_mid >= CURVED_MIN_EIGEN)
        & (lam_small <= CYLINDER_EIGEN_RATIO * lam_mid)
        & (residual2 <= 0.1 * radius2)
        & (radius2 <= 1.0)
        & (radial_cos >= 0.95)
    )

    # rough: strong normal variation in every direction that a sphere does not explain
    center3, radius3, residual3 = _sphere_fit(nbr_points, weights)
    radial3 = nbr_points - center3[:, None, :]
    radial3 /= np.maximum(np.linalg.norm(radial3, axis=-1, keepdims=True), 1e-12)
    sphere_cos = np.sum(np.abs(np.sum(radial3 * nbr_normals, axis=-1)) * weights, axis=1) / safe_n
    spherical = (residual3 <= 0.1 * radius3) & (sphere_cos >= 0.95)
    own = np.clip(np.einsum("nkj,nj->nk", nbr_normals, normals), -1.0, 1.0)
    median_angle = np.degrees(np.nanmedian(np.where(valid, np.arccos(own), np.nan), axis=1))
    rough = usable & (lam_small >= ROUGH_MIN_EIGEN) & (median_angle >= ROUGH_MEDIAN_ANGLE_DEG) & ~spherical

    total = max(int(usable.sum()), 1)
    return {
        "planar_fraction": float(planar.sum() / total),
        "cylindrical_fraction": float(cylindrical.sum() / total),
        "rough_fraction": float(rough.sum() / total),
    }


def _genus(unit: trimesh.Trimesh) -> int:
    """Total genus (number of handles / through-holes) of a surface.

    For each connected body, ``chi = V - E + F`` and, with ``b`` boundary loops,
    ``genus = (2 - chi - b) / 2`` (orientable surface); a closed body has ``b = 0``.
    Vertices are merged first so seams do not count as boundaries.
    """
    total = 0
    for body in unit.split(only_watertight=False):
        faces = np.asarray(body.faces)
        edges = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
        unique_edges, counts = np.unique(edges, axis=0, return_counts=True)
        n_vertices = len(np.unique(faces))
        chi = n_vertices - len(unique_edges) + len(faces)
        boundary = unique_edges[counts == 1]
        loops = 0
        if len(boundary):
            nodes, inverse = np.unique(boundary, return_inverse=True)
            inverse = inverse.reshape(-1, 2)
            graph = coo_matrix((np.ones(len(inverse)), (inverse[:, 0], inverse[:, 1])), shape=(len(nodes),) * 2)
            loops = connected_components(graph, directed=False)[0]
        total += max(0, (2 - chi - loops) // 2)
    return int(total)


def _solidity(unit: trimesh.Trimesh) -> float:
    """Enclosed volume over convex-hull volume, in (0, 1] (needs a closed surface)."""
    if not unit.is_watertight:
        raise MeshError("solidity needs a closed (watertight) surface; repair the mesh first "
                        "(synth.geometry.usermesh.repair_mesh)")
    hull = unit.convex_hull.volume
    if hull <= 0:
        raise MeshError("the mesh has a flat convex hull (zero volume)")
    return float(min(abs(unit.volume) / hull, 1.0))


def _oriented_aspect_ratio(unit: trimesh.Trimesh) -> float:
    """Shortest over longest side of the minimum-volume oriented bounding box."""
    _, extents = trimesh.bounds.oriented_bounds(unit)
    extents = np.sort(np.asarray(extents))
    return float(extents[0] / extents[-1]) if extents[-1] > 0 else 0.0


def _thin_rod_fraction(unit: trimesh.Trimesh, *, n_samples: int = 500, seed: int = 1) -> float:
    """Share of the surface on rod-like parts thinner than :data:`THIN_THICKNESS` (see module notes)."""
    points, normals = _samples(unit, n_samples, seed)
    eps = 1e-4  # start just inside, so the ray cannot hit the face it starts on (walls are thicker)
    hits = unit.ray.intersects_first(points - eps * normals, -normals)
    locations = np.full(len(points), np.inf)
    hit = hits >= 0
    if hit.any():
        # distance to the first hit along the ray: intersect the ray with the hit triangle's plane
        tri = unit.triangles[hits[hit]]
        plane_n = np.asarray(unit.face_normals)[hits[hit]]
        origin, direction = points[hit] - eps * normals[hit], -normals[hit]
        denom = np.einsum("ij,ij->i", direction, plane_n)
        t = np.einsum("ij,ij->i", tri[:, 0] - origin, plane_n) / np.where(np.abs(denom) > 1e-12, denom, np.nan)
        locations[hit] = np.where(np.isfinite(t) & (t > 0), t + eps, np.inf)
    thin = locations <= THIN_THICKNESS
    if not thin.any():
        return 0.0
    index = np.flatnonzero(thin)
    mid = points[index] - normals[index] * (0.5 * locations[index, None])
    n = normals[index]
    helper = np.where(np.abs(n[:, :1]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]))
    t1 = np.cross(n, helper)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(n, t1)
    widths = []
    for angle in (0.0, math.pi / 3.0, 2.0 * math.pi / 3.0):
        d = math.cos(angle) * t1 + math.sin(angle) * t2
        width = np.zeros(len(index))
        for sign in (1.0, -1.0):
            direction = sign * d
            locs, rays, _ = unit.ray.intersects_location(mid, direction, multiple_hits=False)
            reach = np.full(len(index), np.inf)
            if len(rays):
                reach[rays] = np.linalg.norm(locs - mid[rays], axis=1)
            width = width + reach
        widths.append(width)
    min_width = np.min(np.stack(widths, axis=1), axis=1)
    rod = min_width <= ROD_WIDTH_FACTOR * locations[index]
    return float(rod.sum() / len(points))


def _mirror_symmetry_distance(
    unit: trimesh.Trimesh, *, n_reference: int = 15000, n_query: int = 1000, seed: int = 2
) -> tuple[float, np.ndarray]:
    """Best reflection plane and its mean reflection distance (fraction of the diagonal).

    Returns
    -------
    distance : float
        Mean distance from the reflected query samples to the nearest reference sample,
        minus the same mean for the unreflected samples (the sampling noise), >= 0.
    plane : ndarray of shape (4,)
        ``(nx, ny, nz, d)`` with unit normal, the plane ``n . x = d`` (unit-diagonal frame).
    """
    reference, _ = _samples(unit, n_reference, seed)
    query, _ = _samples(unit, n_query, seed + 1)
    tree = cKDTree(reference)
    centroid = reference.mean(axis=0)
    covariance = np.cov((reference - centroid).T)
    _, axes = np.linalg.eigh(covariance)
    candidates = [axes[:, i] for i in range(3)] + list(np.eye(3))

    def cost(normal: np.ndarray, offset: float) -> float:
        normal = normal / np.linalg.norm(normal)
        signed = query @ normal - offset
        reflected = query - 2.0 * signed[:, None] * normal[None, :]
        return float(tree.query(reflected)[0].mean())

    baseline = float(tree.query(query)[0].mean())  # sampling noise: the unreflected distance
    scored = sorted(((cost(n, float(centroid @ n)), n) for n in candidates), key=lambda item: item[0])
    best_distance, best_plane = math.inf, np.zeros(4)

    def spherical(normal: np.ndarray) -> tuple[float, float]:
        return math.acos(np.clip(normal[2], -1.0, 1.0)), math.atan2(normal[1], normal[0])

    for rank, (_, normal) in enumerate(scored[:3]):
        if rank > 0 and best_distance - baseline <= MIRROR_SYMMETRY_MAX_DISTANCE:
            break  # the best candidate already is a symmetry plane: no need to refine the others
        theta0, phi0 = spherical(normal)
        start = np.array([theta0, phi0, float(centroid @ normal)])

        def objective(x: np.ndarray) -> float:
            n = np.array([math.sin(x[0]) * math.cos(x[1]), math.sin(x[0]) * math.sin(x[1]), math.cos(x[0])])
            return cost(n, x[2])

        result = minimize(objective, start, method="Nelder-Mead",
                          options={"maxiter": 60, "xatol": 1e-4, "fatol": 1e-5,
                                   "initial_simplex": start + np.array([[0, 0, 0], [0.05, 0, 0],
                                                                        [0, 0.05, 0], [0, 0, 0.01]])})
        if result.fun < best_distance:
            x = result.x
            n = np.array([math.sin(x[0]) * math.cos(x[1]), math.sin(x[0]) * math.sin(x[1]), math.cos(x[0])])
            best_distance, best_plane = float(result.fun), np.array([*n, x[2]])
    return max(best_distance - baseline, 0.0), best_plane


# public measurements: each scales the mesh to unit oriented diagonal first


def surface_classes(mesh: trimesh.Trimesh, *, n_samples: int = _DEFAULT_SAMPLES, seed: int = 0) -> dict[str, float]:
    """Planar, cylindrical and rough area fractions (``planar_fraction``, ``cylindrical_fraction``,
    ``rough_fraction``, each in [0, 1]; see the module notes)."""
    return _surface_classes(_unit(mesh), n_samples=n_samples, seed=seed)


def genus(mesh: trimesh.Trimesh) -> int:
    """Total genus (handles, through-holes): ``(2 - chi - b) / 2`` summed over bodies, with
    ``chi = V - E + F`` and ``b`` boundary loops (0 when closed), after merging seams."""
    return _genus(_unit(mesh))


def solidity(mesh: trimesh.Trimesh) -> float:
    """Enclosed volume over convex-hull volume, in (0, 1] (needs a closed surface)."""
    return _solidity(_unit(mesh))


def oriented_aspect_ratio(mesh: trimesh.Trimesh) -> float:
    """Shortest over longest side of the minimum-volume oriented bounding box."""
    return _oriented_aspect_ratio(_unit(mesh))


def thin_rod_fraction(mesh: trimesh.Trimesh, *, n_samples: int = 500, seed: int = 1) -> float:
    """Share of the surface on rod-like parts thinner than :data:`THIN_THICKNESS` (module notes)."""
    return _thin_rod_fraction(_unit(mesh), n_samples=n_samples, seed=seed)


def mirror_symmetry_distance(mesh: trimesh.Trimesh, *, seed: int = 2) -> tuple[float, np.ndarray]:
    """Best reflection plane ``(nx, ny, nz, d)`` of the unit-diagonal mesh and its reflection distance."""
    return _mirror_symmetry_distance(_unit(mesh), seed=seed)


#: Names the measurement code in the disk cache's keys: change it when a measurement changes.
MEASUREMENTS_VERSION = "attribute-measurements-v1"


_MEASUREMENT_NAMES = ("planar_fraction", "cylindrical_fraction", "rough_fraction", "solidity", "genus",
                      "thin_rod_fraction", "symmetry_distance", "aspect_ratio")


def _write_measurements(path, measurements: dict[str, float]) -> None:
    import json

    from ..cache import atomic_write_bytes

    atomic_write_bytes(path, json.dumps(measurements, sort_keys=True).encode())


def _read_measurements(path) -> dict[str, float] | None:
    """Stored measurements, or None when missing or unreadable (then they are measured again)."""
    import json

    try:
        values = json.loads(path.read_text())
        return {name: float(values[name]) for name in _MEASUREMENT_NAMES}
    except (OSError, ValueError, KeyError, TypeError):
        return None


def compute_attributes(mesh: trimesh.Trimesh, *, n_samples: int = _DEFAULT_SAMPLES, seed: int = 0,
                       cache: bool = True, cache_dir=None) -> ShapeAttributes:
    """The nine 3D shape attributes of a closed surface.

    The measurements cost seconds per shape (ray casts, a symmetry search), and every process that labels a
    clip needs them: with ``cache`` they are stored under ``cache_root(cache_dir) / 'attributes'``, keyed by
    the unit-diagonal surface, ``n_samples``, ``seed`` and :data:`MEASUREMENTS_VERSION`, and read back in
    later processes (the thresholds are applied afresh, so changing one needs no recomputation).

    Parameters
    ----------
    mesh : Trimesh
        Any closed surface, in any units (it is scaled to unit diagonal first); repair a
        user's mesh first (:func:`synth.geometry.usermesh.repair_mesh`).
    n_samples : int, default=6000
        Surface samples for the local classes (planar, cylindrical, rough).
    seed : int, default=0
        Seeds every sampling, so the result is reproducible.

    Returns
    -------
    ShapeAttributes
    """
    path = alias = measurements = None
    if cache:
        from ..cache import cache_root, content_hash

        # the mesh as given names the same measurements, so a later process skips _unit (an oriented bounding box,
        # about 30 ms a shape) too; it is written only once the surface passed the checks below
        alias_key = content_hash(MEASUREMENTS_VERSION, "as given", np.asarray(mesh.vertices, dtype=np.float64),
                                 np.asarray(mesh.faces, dtype=np.int64), int(n_samples), int(seed))
        alias = cache_root(cache_dir) / "attributes" / f"given-{alias_key}.json"
        measurements = _read_measurements(alias)
    if measurements is None:
        unit = _unit(mesh)
        if not unit.is_watertight:
            raise MeshError("attributes need a closed (watertight) surface: volume and thickness are undefined "
                            "otherwise; repair it first (synth.geometry.usermesh.repair_mesh)")
        if cache:
            key = content_hash(MEASUREMENTS_VERSION, np.asarray(unit.vertices, dtype=np.float64),
                               np.asarray(unit.faces, dtype=np.int64), int(n_samples), int(seed))
            path = cache_root(cache_dir) / "attributes" / f"{key}.json"
            measurements = _read_measurements(path)
    if measurements is None:
        classes = _surface_classes(unit, n_samples=n_samples, seed=seed)
        measurements = {
            **classes,
            "solidity": _solidity(unit),
            "genus": float(_genus(unit)),
            "thin_rod_fraction": _thin_rod_fraction(unit, seed=seed + 1),
            "symmetry_distance": _mirror_symmetry_distance(unit, seed=seed + 2)[0],
            "aspect_ratio": _oriented_aspect_ratio(unit),
        }
        measurements = {k: float(v) for k, v in measurements.items()}
        if path is not None:
            _write_measurements(path, measurements)
    if alias is not None and path is not None:
        _write_measurements(alias, measurements)
    m = measurements
    return ShapeAttributes(
        has_planarity=m["planar_fraction"] >= HAS_PLANARITY_MIN_FRACTION,
        no_planarity=m["planar_fraction"] <= NO_PLANARITY_MAX_FRACTION,
        has_cylindrical=m["cylindrical_fraction"] >= HAS_CYLINDRICAL_MIN_FRACTION,
        has_roughness=m["rough_fraction"] >= HAS_ROUGHNESS_MIN_FRACTION,
        mainly_empty=m["solidity"] <= MAINLY_EMPTY_MAX_SOLIDITY,
        has_hole=m["genus"] >= 1,
        thin_structures=m["thin_rod_fraction"] >= THIN_STRUCTURES_MIN_FRACTION,
        mirror_symmetry=m["symmetry_distance"] <= MIRROR_SYMMETRY_MAX_DISTANCE,
        cubic_aspect_ratio=m["aspect_ratio"] >= CUBIC_MIN_ASPECT,
        measurements=measurements,
    )
