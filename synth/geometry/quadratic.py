"""Quadratic (10-node) tetrahedra built from a linear :class:`~synth.geometry.tetmesh.TetMesh`.

Nodes.  The corner nodes are the linear mesh's vertices, in the same order (node ``i < n_vertices``
is vertex ``i``); one node per unique edge follows, at the edge's midpoint.  A tet's ten nodes are
ordered as VTK's quadratic tetra: corners 0-3, then the edges 01, 12, 02, 03, 13, 23.

Curved boundary.  Where the boundary is smooth (the dihedral angle across a boundary edge is below
``feature_angle_deg``, 30 degrees by default), a boundary edge's mid-node moves off the flat chord
onto the smooth surface through the boundary's vertices that the faceted input approximates: the
midpoint of the cubic Hermite curve between the edge's end points whose tangents are the chord
projected onto the tangent planes of the surface normals at its ends,
``m = (a + b)/2 + ((d.n_b) n_b - (d.n_a) n_a) / 8`` with ``d = b - a``.  The normal at a vertex is
the angle-weighted mean of the normals of the boundary faces around it that the edge's side reaches
without crossing a feature edge (a smoothing group), so the sharp edges and corners of a box stay
straight, as do flat faces.  For a sphere of radius R sampled every ``h`` the mid-node lands within
``~0.4 R (h/2R)^4`` of the sphere (the flat chord misses it by ``h^2 / 8R``).  Interior mid-nodes stay at
the midpoints.  A tet whose curved element would have a Jacobian determinant below 5 % of its straight
value at a node or a quadrature point has its mid-nodes put back on the chords (repeated until every tet
passes; after 8 rounds every mid-node goes back).  Boundary vertices that tetgen inserted on a flat input
facet (Steiner points) stay on it: the curved surface is known only through the boundary's own vertices.

Shape functions and quadrature.  ``N_i = L_i (2 L_i - 1)`` at the corners and ``N_ij = 4 L_i L_j``
at the edges (L the barycentric coordinates); :func:`tet_quadrature` gives the 4-point rule (degree
2) and Stroud's conical-product Gauss-Jacobi rules (any degree, positive weights) on the reference
tet ``{xi, eta, zeta >= 0, xi + eta + zeta <= 1}``.
"""

from __future__ import annotations

import dataclasses
import math
from functools import cached_property, lru_cache

import numpy as np

from ..cache import MemoryCache, content_hash
from ..errors import ConfigError, MeshError

__all__ = [
    "P2_EDGES",
    "QuadraticTetMesh",
    "quadratic_tetmesh",
    "as_order",
    "tet_quadrature",
    "p2_shape_functions",
    "p2_triangle_weights",
    "FEATURE_ANGLE_DEG",
    "TET_ORDERS",
]

#: Local corner pairs of the six mid-edge nodes 4..9 (VTK's quadratic tetra).
P2_EDGES = np.array([[0, 1], [1, 2], [0, 2], [0, 3], [1, 3], [2, 3]])
#: Boundary edges with a dihedral angle below this (degrees) are smooth: their mid-nodes are curved.
FEATURE_ANGLE_DEG = 30.0
TET_ORDERS = (1, 2)
_CACHE_VERSION = "p2-tetmesh-v1"
_MEMORY = MemoryCache(64)


# --------------------------------------------------------------------------------------------- quadrature

@lru_cache(maxsize=16)
def tet_quadrature(degree: int) -> tuple[np.ndarray, np.ndarray]:
    """A rule exact for polynomials of ``degree`` on the reference tet: points ``(q, 3)``, weights ``(q,)`` (sum 1/6).

    Degree <= 2: the symmetric 4-point rule.  Higher: Stroud's conical product of Gauss-Jacobi rules
    (``n^3`` points with ``n = ceil((degree + 1) / 2)``; 27 points for degree 5, 64 for degree 7).
    """
    degree = int(degree)
    if degree < 0:
        raise ValueError(f"degree must be >= 0; got {degree}")
    if degree <= 2:
        a, b = (5.0 - math.sqrt(5.0)) / 20.0, (5.0 + 3.0 * math.sqrt(5.0)) / 20.0
        bary = np.full((4, 4), a) + np.eye(4) * (b - a)
        points, weights = bary[:, 1:].copy(), np.full(4, 1.0 / 24.0)
    else:
        from scipy.special import roots_jacobi

        n = (degree + 2) // 2
        # u with weight (1-u)^2, v with (1-v), w with 1, each mapped from [-1, 1] to [0, 1]
        rules = []
        for alpha in (2.0, 1.0, 0.0):
            x, w = roots_jacobi(n, alpha, 0.0)
            rules.append(((x + 1.0) / 2.0, w / 2.0 ** (alpha + 1.0)))
        (u, wu), (v, wv), (t, wt) = rules
        uu, vv, tt = (g.ravel() for g in np.meshgrid(u, v, t, indexing="ij"))
        weights = np.einsum("i,j,k->ijk", wu, wv, wt).ravel()
        points = np.stack([uu, vv * (1.0 - uu), tt * (1.0 - uu) * (1.0 - vv)], axis=1)
    points.setflags(write=False)
    weights.setflags(write=False)
    return points, weights


def p2_shape_functions(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Values ``(q, 10)`` and reference gradients ``(q, 10, 3)`` of the 10-node tet's shape functions."""
    points = np.atleast_2d(np.asarray(points, dtype=np.float64))
    bary = np.column_stack([1.0 - points.sum(axis=1), points])  # (q, 4)
    d_bary = np.array([[-1.0, -1.0, -1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])  # dL_i / dxi
    a, b = P2_EDGES[:, 0], P2_EDGES[:, 1]
    values = np.concatenate([bary * (2.0 * bary - 1.0), 4.0 * bary[:, a] * bary[:, b]], axis=1)
    grads = np.concatenate([
        (4.0 * bary - 1.0)[:, :, None] * d_bary[None, :, :],
        4.0 * (bary[:, a, None] * d_bary[None, b, :] + bary[:, b, None] * d_bary[None, a, :]),
    ], axis=1)
    return values, grads


def p2_triangle_weights(barycentric: np.ndarray) -> np.ndarray:
    """The 6-node triangle's shape functions ``(n, 6)`` at barycentric coordinates ``(n, 3)``:
    corners ``w_i (2 w_i - 1)``, then the edges 01, 12, 20: ``4 w_i w_j``."""
    w = np.asarray(barycentric, dtype=np.float64)
    return np.concatenate([w * (2.0 * w - 1.0), 4.0 * w[:, [0, 1, 2]] * w[:, [1, 2, 0]]], axis=1)


def p2_jacobian_determinants(nodes: np.ndarray, tets: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``det J`` of each 10-node tet at reference ``points``: ``(n_tets, q)`` (6 x volume for straight tets)."""
    _, grads = p2_shape_functions(points)
    jac = np.einsum("mai,qac->mqic", nodes[tets], grads)
    return np.linalg.det(jac)


# --------------------------------------------------------------------------------------------- the mesh

@dataclasses.dataclass(frozen=True, eq=False)
class QuadraticTetMesh:
    """A 10-node tet mesh over a linear one (see the module docstring).

    Attributes
    ----------
    vertices : ndarray of shape (n_nodes, 3)
        All nodes: the linear mesh's vertices first (same ids), then one mid-edge node per edge.
    tets : ndarray of shape (n_tets, 10)
    linear : TetMesh
        The mesh it was built from (corners, boundary, volume).
    boundary_face_nodes : ndarray of shape (n_faces, 6)
        The 6-node boundary triangles: ``linear.boundary_faces`` (same rows), then the mid-nodes of
        their edges 01, 12, 20.
    curved : bool
        Whether smooth boundary edges were allowed to curve; ``n_curved_nodes`` how many did.
    """

    vertices: np.ndarray
    tets: np.ndarray
    linear: object
    boundary_face_nodes: np.ndarray
    edges: np.ndarray  # (n_edges, 2) corner ids of mid-node n_vertices + e
    curved: bool
    feature_angle_deg: float
    n_curved_nodes: int
    content_hash: str
    order: int = 2

    @property
    def n_vertices(self) -> int:
        """Number of nodes (corners and mid-edge nodes)."""
        return int(self.vertices.shape[0])

    @property
    def n_corners(self) -> int:
        return int(self.linear.n_vertices)

    @property
    def n_tets(self) -> int:
        return int(self.tets.shape[0])

    @property
    def boundary_faces(self) -> np.ndarray:
        """The corner triangles of the boundary, ``(n_faces, 3)`` (the linear mesh's)."""
        return self.linear.boundary_faces

    @property
    def backend(self) -> str:
        return self.linear.backend

    @property
    def resolution(self) -> float:
        return self.linear.resolution

    @cached_property
    def volume(self) -> float:
        """Volume of the (possibly curved) elements, exact (degree-3 rule on a cubic det J)."""
        points, weights = tet_quadrature(3)
        return float((p2_jacobian_determinants(self.vertices, self.tets, points) @ weights).sum())

    @property
    def bbox_diagonal(self) -> float:
        return self.linear.bbox_diagonal


def _edge_table(tets: np.ndarray, n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    pairs = tets[:, P2_EDGES]  # (m, 6, 2)
    keys = pairs.min(axis=2).astype(np.int64) * n_vertices + pairs.max(axis=2)
    unique, inverse = np.unique(keys.ravel(), return_inverse=True)
    edges = np.stack([unique // n_vertices, unique % n_vertices], axis=1)
    return edges, inverse.reshape(len(tets), 6), unique


def _corner_angles(corners: np.ndarray) -> np.ndarray:
    out = np.empty(corners.shape[:2])
    for i in range(3):
        u = corners[:, (i + 1) % 3] - corners[:, i]
        w = corners[:, (i + 2) % 3] - corners[:, i]
        cos = np.einsum("fk,fk->f", u, w) / (np.linalg.norm(u, axis=1) * np.linalg.norm(w, axis=1))
        out[:, i] = np.arccos(np.clip(cos, -1.0, 1.0))
    return out


def _curved_midpoints(vertices, faces, face_edge_ids, n_edges, feature_angle_deg):
    """Displacements ``(n_edges, 3)`` of the mid-nodes off their chords (zero except on smooth boundary edges)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n_faces = len(faces)
    corners = vertices[faces]
    normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    angles = _corner_angles(corners)
    # each boundary edge and its two faces (a closed 2-manifold boundary has exactly two)
    edge_of = face_edge_ids.ravel()  # face f's edge k = (faces[f, k], faces[f, (k+1) % 3]) at row 3 f + k
    order = np.argsort(edge_of, kind="stable")
    counts = np.bincount(edge_of, minlength=n_edges)
    manifold = counts[edge_of[order]] == 2
    rows = order[manifold].reshape(-1, 2)  # (n_boundary_edges, 2) rows 3 f + k of its two face sides
    f1, f2 = rows[:, 0] // 3, rows[:, 1] // 3
    smooth = np.einsum("ek,ek->e", normals[f1], normals[f2]) > math.cos(math.radians(feature_angle_deg))
    rows = rows[smooth]
    # smoothing groups: incidences (face f, local corner c) at index 3 f + c, joined across smooth edges
    # side (f, k) has end points at local corners k and k+1
    k1, k2 = rows[:, 0] % 3, rows[:, 1] % 3
    g1, g2 = rows[:, 0] - k1, rows[:, 1] - k2  # 3 f
    a1, b1 = g1 + k1, g1 + (k1 + 1) % 3  # the edge's end points as seen from face 1
    a2, b2 = g2 + k2, g2 + (k2 + 1) % 3
    # join each end point's incidences in the two faces (opposite traversal when the boundary is oriented)
    vid = faces.ravel()
    same = vid[a2] == vid[a1]
    i = np.concatenate([a1, b1])
    j = np.concatenate([np.where(same, a2, b2), np.where(same, b2, a2)])
    graph = coo_matrix((np.ones(len(i)), (i, j)), shape=(3 * n_faces, 3 * n_faces))
    _, group = connected_components(graph, directed=False)
    weighted = np.repeat(normals, 3, axis=0) * angles.reshape(-1, 1)
    group_normal = np.zeros((group.max() + 1, 3))
    np.add.at(group_normal, group, weighted)
    group_normal /= np.maximum(np.linalg.norm(group_normal, axis=1, keepdims=True), 1e-300)
    start = corners.reshape(-1, 3)[a1]
    end = corners.reshape(-1, 3)[b1]
    n_a, n_b = group_normal[group[a1]], group_normal[group[b1]]
    chord = end - start
    shift = (np.einsum("ek,ek->e", chord, n_b)[:, None] * n_b - np.einsum("ek,ek->e", chord, n_a)[:, None] * n_a) / 8.0
    length = np.linalg.norm(chord, axis=1)
    shift[np.linalg.norm(shift, axis=1) <= 1e-9 * length] = 0.0
    out = np.zeros((n_edges, 3))
    out[edge_of[rows[:, 0]]] = shift
    return out


def quadratic_tetmesh(mesh, *, curved: bool = True, feature_angle_deg: float = FEATURE_ANGLE_DEG) -> QuadraticTetMesh:
    """The 10-node mesh over ``mesh`` (a linear TetMesh), mid-nodes curved onto smooth boundaries when ``curved``.

    Deterministic and cheap (milliseconds for thousands of tets); kept in memory by the linear mesh's
    content hash.
    """
    if getattr(mesh, "order", 1) == 2:
        mesh = mesh.linear
    key = content_hash(_CACHE_VERSION, mesh.content_hash, bool(curved), float(feature_angle_deg))
    cached = _MEMORY.get(key)
    if cached is not None:
        return cached
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    tets = np.asarray(mesh.tets, dtype=np.int64)
    n = len(vertices)
    edges, tet_edges, unique = _edge_table(tets, n)
    faces = np.asarray(mesh.boundary_faces, dtype=np.int64)
    face_pairs = np.stack([faces, np.roll(faces, -1, axis=1)], axis=2)  # edges 01, 12, 20
    face_keys = face_pairs.min(axis=2) * n + face_pairs.max(axis=2)
    face_edge_ids = np.searchsorted(unique, face_keys)
    if not np.array_equal(unique[face_edge_ids], face_keys):
        raise MeshError("a boundary face's edge is not an edge of any tet")
    midpoints = (vertices[edges[:, 0]] + vertices[edges[:, 1]]) / 2.0
    tets10 = np.concatenate([tets, n + tet_edges], axis=1)
    faces6 = np.concatenate([faces, n + face_edge_ids], axis=1)
    n_curved = 0
    if curved and len(faces):
        shift = _curved_midpoints(vertices, faces, face_edge_ids, len(edges), feature_angle_deg)
        points, _ = tet_quadrature(7)
        check_points = np.concatenate([points, [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]],
                                       [[0.5, 0, 0], [0.5, 0.5, 0], [0, 0.5, 0], [0, 0, 0.5], [0.5, 0, 0.5],
                                        [0, 0.5, 0.5]]])
        for _ in range(8):
            moved = np.any(shift != 0.0, axis=1)
            nodes = np.concatenate([vertices, midpoints + shift])
            candidates = np.flatnonzero(np.any(moved[tet_edges], axis=1))
            if len(candidates) == 0:
                break
            det = p2_jacobian_determinants(nodes, tets10[candidates], check_points)
            straight = np.abs(np.linalg.det(vertices[tets[candidates, 1:]] - vertices[tets[candidates, :1]]))  # 6 V
            bad = candidates[np.min(det, axis=1) <= 0.05 * straight]
            if len(bad) == 0:
                break
            shift[tet_edges[bad].ravel()] = 0.0
        else:  # not settled: straight elements are always valid
            shift[:] = 0.0
        n_curved = int(np.sum(np.any(shift != 0.0, axis=1)))
        midpoints = midpoints + shift
    nodes = np.concatenate([vertices, midpoints])
    for array in (nodes, tets10, faces6, edges):
        array.setflags(write=False)
    out = QuadraticTetMesh(nodes, tets10, mesh, faces6, edges, bool(curved), float(feature_angle_deg), n_curved,
                           content_hash("p2-tetmesh", key))
    _MEMORY.put(key, out)
    return out


def as_order(mesh, order: int | None):
    """``mesh`` as a mesh of tet ``order`` (1: the linear TetMesh, 2: its :class:`QuadraticTetMesh`);
    None keeps the mesh's own order."""
    if order is None:
        return mesh
    if isinstance(order, bool) or order not in TET_ORDERS:
        raise ConfigError(f"tet order must be 1 or 2; got {order!r}")
    if int(order) == getattr(mesh, "order", 1):
        return mesh
    return quadratic_tetmesh(mesh) if order == 2 else mesh.linear
