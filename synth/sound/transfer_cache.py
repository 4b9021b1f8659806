"""The ``cached`` acoustic-transfer tier: each mode's radiation solved once, in size-free units (paper section 3.2).

Scaling
-------
A model of size L (the bounding-box diagonal of its tet corners, :mod:`synth.sound.modal`'s reference length)
and density rho has the mass-normalized modes ``phi = phi_ref / sqrt(rho L^3)`` on the geometry
``y = c0 + L y_ref`` (c0 the corners' bounding-box centre).  The exterior problem of mode i, Neumann data
``dp/dn = rho0 w^2 phi . n`` at wavenumber k, is in reference coordinates the problem at ``kappa = k L`` with the
data ``g_ref = phi_ref . n``, so its far field (:mod:`synth.sound.radiation`'s ``F``, phase referred to c0) is::

    F(r_hat) = rho0 w^2 sqrt(L / rho) F_ref(r_hat; kappa),
    F_ref(r_hat; kappa) = 1/(4 pi) int_S_ref [i kappa (r_hat . n) p_ref - g_ref] e^{i kappa r_hat . y_ref} dS_ref.

``kappa_i = w_i L / c = sqrt(lambda_i E / rho) / c`` (lambda_i the reference eigenvalue) does not depend on the
size, only on the material's E / rho: one solve per (mode, kappa) serves every size exactly.

The kappa grid
--------------
``F_ref`` is solved at the points ``kappa_j = ratio^j`` of one global grid (``kappa_grid_ratio``, default
:data:`KAPPA_GRID_RATIO`) on either side of each mode's kappa and interpolated per spherical-harmonic coefficient,
log-magnitude and phase linear in log kappa.  So any E / rho (material variation moves kappa continuously) is
served from the same entries, and a clip never depends on which materials were built before it.

Surfaces
--------
A grid point is solved on the model's boundary remeshed for its wavelength: simplified (manifold3d, tolerance
:data:`SIMPLIFY_TOLERANCE` of the diagonal) and refined to edges of at most ``2 pi / (kappa n_epw)`` (n_epw
= ``min_elements_per_wavelength``; never longer than :data:`MAX_EDGE`), edge lengths taken from a ladder of
factors of sqrt 2 so that neighbouring grid points share a surface.  The modes' displacements are carried over
by closest-point interpolation (quadratic shape functions on quadratic tets).  Where that surface would have
more than ``max_vertices`` vertices (the dense BEM costs memory ~ 64 n^2 bytes and time ~ n^2), the grid point
uses the Kirchhoff approximation instead, the local plane-wave impedance ``p = (i / kappa) dp/dn`` on the
surface: no solve, exact only as kappa R grows, and blind to the cancellation between neighbouring regions
that move in opposite phase (its error is measured in ``benchmarks/bench_radiation_cached.py``).  Where even the
far-field integral would be costly (degree above :data:`KIRCHHOFF_MAX_DEGREE`, kappa R ~ 9), the ``diffuse``
model keeps only the Kirchhoff approximation's radiated power, the same in every direction (radiation
efficiency 1, no directivity).  Each entry records which ``method`` it used.

Cache
-----
One entry per (reference solve, mode, grid point, options) under ``cache_root(cache_dir) / 'transfer_cached'``.
The reference solve is named by :meth:`ModalModel.reference_identity` (its cache key and the mode's column);
a model built by hand is named by the content of its reference surface data instead.  The solve's inputs are
rounded to float32 after the rescaling to reference units, so that models of every size feed it the same numbers.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ..cache import MemoryCache, atomic_save_npz, cache_root, content_hash, load_npz
from .modal import ModalModel
from .radiation import (
    AIR_DENSITY_KG_M3,
    TIER_BUILDERS,
    DEFAULT_QUADRATURE_ORDER,
    MIN_ELEMENTS_PER_WAVELENGTH,
    SPEED_OF_SOUND_M_S,
    AcousticTransfer,
    RadiationError,
    TransferAccuracyWarning,
    _corner_normal_values,
    _face_geometry,
    _fit_harmonics,
    far_field_from_surface,
    fibonacci_directions,
    multipole_degree,
    solve_exterior_neumann,
    surface_of_model,
)

__all__ = [
    "KAPPA_GRID_RATIO",
    "DEFAULT_MAX_VERTICES",
    "METHODS",
    "CachedEntry",
    "cached_transfer",
    "kappa_grid",
    "remeshed_surface",
    "reference_far_fields",
]

#: Spacing of the global grid of size-free wavenumbers ``kappa_j = ratio^j`` (5 %).
KAPPA_GRID_RATIO = 1.05
#: Vertices above which a grid point uses the Kirchhoff approximation instead of a dense BEM solve.
DEFAULT_MAX_VERTICES = 1500
#: The Kirchhoff approximation's surfaces stop refining here (its far-field integral costs ~ n_vertices).
KIRCHHOFF_MAX_VERTICES = 3000
#: Above this spherical-harmonic degree (kappa R ~ 9) the far-field integral on a direction grid costs more than
#: a BEM solve: such grid points use the ``diffuse`` model instead (the Kirchhoff power, evenly spread).
KIRCHHOFF_MAX_DEGREE = 20
#: manifold3d's simplification tolerance, in units of the bounding-box diagonal.
SIMPLIFY_TOLERANCE = 2e-3
#: The longest edge of any remeshed surface, in units of the diagonal (the geometry, not the wavelength, decides).
MAX_EDGE = 0.1
METHODS = ("bem", "kirchhoff", "diffuse")
_VERSION = "transfer-cached-v1"
_ENTRIES = MemoryCache(4096)  # entry key -> CachedEntry
_SURFACES = MemoryCache(64)  # (surface identity, edge) -> remeshed surface and its interpolation


@dataclasses.dataclass(frozen=True)
class CachedEntry:
    """The size-free far field ``F_ref`` of one mode at one grid point, as spherical-harmonic coefficients."""

    coefficients: np.ndarray  # complex, ((degree + 1)^2,)
    degree: int
    method: str  # 'bem', 'kirchhoff' or 'diffuse'
    n_vertices: int  # of the surface it was solved on
    fit_residual: float


def kappa_grid(kappa: np.ndarray, ratio: float = KAPPA_GRID_RATIO) -> tuple[np.ndarray, np.ndarray]:
    """The grid interval of each size-free wavenumber: ``(j, t)`` with ``kappa = ratio^(j + t)``, ``0 <= t < 1``."""
    if not (math.isfinite(ratio) and ratio > 1.0):
        raise RadiationError(f"kappa_grid_ratio must be a finite number > 1; got {ratio!r}")
    kappa = np.asarray(kappa, dtype=np.float64)
    if not np.all(np.isfinite(kappa) & (kappa > 0)):
        raise RadiationError("kappa must be finite and > 0")
    position = np.log(kappa) / math.log(ratio)
    j = np.floor(position).astype(np.int64)
    return j, position - j


def _edge_for(kappa: float, min_elements_per_wavelength: float, max_edge: float = MAX_EDGE) -> float:
    """The ladder edge ``MAX_EDGE 2^(-n/2)`` at or below ``2 pi / (kappa n_epw)`` and ``max_edge``."""
    wanted = min(2.0 * math.pi / (kappa * min_elements_per_wavelength), max_edge)
    if wanted >= MAX_EDGE:
        return MAX_EDGE
    n = math.ceil(2.0 * math.log2(MAX_EDGE / wanted) - 1e-9)
    return MAX_EDGE * 2.0 ** (-n / 2.0)


def _frame(model: ModalModel) -> tuple[np.ndarray, float]:
    corners = model.corner_vertices
    return (corners.min(axis=0) + corners.max(axis=0)) / 2.0, float(model.size_m)


def _surface_identity(model: ModalModel) -> str:
    return content_hash("surface", model.mesh_hash, int(model.tet_order), int(model.vertices.shape[0]))


def remeshed_surface(model: ModalModel, edge: float):
    """The model's boundary in reference units remeshed to edges of about ``edge`` (<= 2 edge).

    Returns ``(vertices, faces, nodes, weights)``: the surface (reference coordinates, float32-exact) and, per
    vertex, the model's nodes and weights that interpolate a field given at the nodes.
    """
    import manifold3d

    from .audio import surface_point_weights

    key = (_surface_identity(model), float(edge))
    cached = _SURFACES.get(str(key))
    if cached is not None:
        return cached
    center, size = _frame(model)
    vertices, faces, _ = surface_of_model(model)
    reference = ((vertices - center) / size).astype(np.float32)
    solid = manifold3d.Manifold(manifold3d.Mesh(vert_properties=np.ascontiguousarray(reference),
                                                tri_verts=np.ascontiguousarray(faces, dtype=np.uint32)))
    if solid.status() != manifold3d.Error.NoError:
        raise RadiationError(f"the model's boundary is not a closed manifold for manifold3d: {solid.status()}")
    mesh = solid.simplify(SIMPLIFY_TOLERANCE).refine_to_length(float(edge)).to_mesh()
    new_vertices = np.asarray(mesh.vert_properties, dtype=np.float32)[:, :3]
    new_faces = np.asarray(mesh.tri_verts, dtype=np.int64)
    # a canonical order (manifold3d's output order is an implementation detail)
    order = np.lexsort(new_vertices.T[::-1])
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    new_vertices, new_faces = new_vertices[order].astype(np.float64), rank[new_faces]
    roll = np.argmin(new_faces, axis=1)
    new_faces = np.take_along_axis(new_faces, (roll[:, None] + np.arange(3)[None, :]) % 3, axis=1)
    new_faces = new_faces[np.lexsort(new_faces.T[::-1])]
    nodes, weights, _ = surface_point_weights(model, center + size * new_vertices)
    result = (new_vertices, new_faces, nodes, weights)
    _SURFACES.put(str(key), result)
    return result


def _solve_grid_point(model: ModalModel, modes: np.ndarray, kappa: float, *, min_elements_per_wavelength: float,
                      max_vertices: int, quadrature_order: int, max_edge: float = MAX_EDGE) -> list[CachedEntry]:
    """``F_ref`` of the model's ``modes`` at one size-free wavenumber (``max_edge`` below :data:`MAX_EDGE`: a finer
    surface than the tier's, for references)."""
    edge = _edge_for(kappa, min_elements_per_wavelength, max_edge)
    vertices, faces, nodes, weights = remeshed_surface(model, edge)
    method = "bem"
    radius = float(np.max(np.linalg.norm(vertices, axis=1)))
    degree = multipole_degree(kappa * radius)
    if vertices.shape[0] > max_vertices:
        method = "kirchhoff" if degree <= KIRCHHOFF_MAX_DEGREE else "diffuse"
        while vertices.shape[0] > KIRCHHOFF_MAX_VERTICES and edge < MAX_EDGE:
            edge = min(MAX_EDGE, edge * math.sqrt(2.0))
            vertices, faces, nodes, weights = remeshed_surface(model, edge)
        if method == "kirchhoff" and edge > 2.0 * math.pi / (kappa * min_elements_per_wavelength):
            warnings.warn(f"the Kirchhoff surface at kappa={kappa:.3g} has fewer than {min_elements_per_wavelength:g} "
                          "elements per wavelength", TransferAccuracyWarning, stacklevel=3)
    _, size = _frame(model)
    per_node = model.mode_shapes.reshape(model.vertices.shape[0], 3, model.n_modes)[:, :, modes]
    scale = math.sqrt(model.material.density_kg_m3 * size**3)
    displacement = (np.einsum("vc,vcdi->vdi", weights, per_node[nodes]) * scale).astype(np.float32).astype(np.float64)
    normals, areas = _face_geometry(vertices, faces)
    g_corner = _corner_normal_values(faces, normals, displacement)  # (faces, 3, modes)
    if method == "diffuse":
        # the Kirchhoff approximation's radiated power, spread evenly over directions: (1/2 rho0 c) int |F|^2 dOmega
        # = (rho0 c / 2) int |v_n|^2 dS, i.e. |F_ref| = sqrt(int g_ref^2 dS / 4 pi) / kappa (linear g per face:
        # int_T g^2 = A (sum g_a^2 + (sum g_a)^2) / 12)
        power = np.einsum("f,fi->i", areas, (np.sum(g_corner**2, axis=1) + np.sum(g_corner, axis=1) ** 2) / 12.0)
        magnitude = np.sqrt(power / (4.0 * math.pi)) / kappa
        return [CachedEntry(np.array([-magnitude[n] * math.sqrt(4.0 * math.pi)], dtype=np.complex128), 0, method,
                            int(vertices.shape[0]), 0.0) for n in range(len(modes))]
    wavenumbers = np.full(len(modes), float(kappa))
    if method == "bem":
        pressure = solve_exterior_neumann(vertices, faces, g_corner, wavenumbers, quadrature_order=quadrature_order)
    else:
        summed = np.zeros((vertices.shape[0], len(modes)))
        counts = np.zeros(vertices.shape[0])
        np.add.at(summed, faces.ravel(), g_corner.reshape(-1, len(modes)))
        np.add.at(counts, faces.ravel(), 1.0)
        pressure = (1j / kappa) * summed / counts[:, None]
    grid = fibonacci_directions(max(256, 2 * (degree + 1) ** 2))
    values = far_field_from_surface(vertices, faces, pressure, g_corner, wavenumbers, grid, center_m=np.zeros(3))
    coefficients, residuals = _fit_harmonics(grid, values, np.full(len(modes), degree), degree)
    return [CachedEntry(coefficients[n], degree, method, int(vertices.shape[0]), float(residuals[n]))
            for n in range(len(modes))]


def _mode_identities(model: ModalModel) -> list[str]:
    identity = model.reference_identity()
    if identity is not None:
        key, indices = identity
        return [f"{key}:{int(i)}" for i in indices]
    # a model built by hand: its modes' content in reference units (rounded as the solve rounds them)
    center, size = _frame(model)
    vertices, faces, displacements = surface_of_model(model)
    scale = math.sqrt(model.material.density_kg_m3 * size**3)
    reference = ((vertices - center) / size).astype(np.float32)
    base = content_hash(reference, faces)
    data = (displacements * scale).astype(np.float32)
    return [content_hash(base, np.ascontiguousarray(data[:, :, i])) for i in range(model.n_modes)]


def reference_far_fields(
    model: ModalModel,
    grid_points: list[tuple[int, int]],
    *,
    kappa_grid_ratio: float = KAPPA_GRID_RATIO,
    min_elements_per_wavelength: float = MIN_ELEMENTS_PER_WAVELENGTH,
    max_vertices: int = DEFAULT_MAX_VERTICES,
    quadrature_order: int = DEFAULT_QUADRATURE_ORDER,
    cache: bool = True,
    cache_dir: str | Path | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> dict[tuple[int, int], CachedEntry]:
    """``F_ref`` of ``(mode, j)`` pairs (model mode index, grid index), from the cache or solved (one batch per j)."""
    identities = _mode_identities(model)
    options = (float(kappa_grid_ratio), float(min_elements_per_wavelength), int(max_vertices), int(quadrature_order),
               SIMPLIFY_TOLERANCE, MAX_EDGE, KIRCHHOFF_MAX_VERTICES, KIRCHHOFF_MAX_DEGREE)
    root = cache_root(cache_dir) / "transfer_cached"
    found: dict[tuple[int, int], CachedEntry] = {}
    todo: dict[int, list[int]] = {}
    keys = {}
    for mode, j in sorted(set(grid_points)):
        memory_key = f"{identities[mode]}|{int(j)}|{options}"
        keys[(mode, j)] = memory_key
        entry = _ENTRIES.get(memory_key) if cache else None
        if entry is None and cache:
            stored = load_npz(root / f"{_disk_key(memory_key)}.npz")
            if stored is not None and "coefficients" in stored:
                entry = CachedEntry(np.asarray(stored["coefficients"]), int(stored["degree"]), str(stored["method"]),
                                    int(stored["n_vertices"]), float(stored["fit_residual"]))
                _ENTRIES.put(memory_key, entry)
        if entry is None:
            todo.setdefault(int(j), []).append(mode)
        else:
            found[(mode, j)] = entry
    done, total = 0, len(todo)
    for j, modes in sorted(todo.items()):
        entries = _solve_grid_point(model, np.asarray(modes), float(kappa_grid_ratio) ** j,
                                    min_elements_per_wavelength=min_elements_per_wavelength,
                                    max_vertices=max_vertices, quadrature_order=quadrature_order)
        for mode, entry in zip(modes, entries):
            found[(mode, j)] = entry
            if cache:
                _ENTRIES.put(keys[(mode, j)], entry)
                atomic_save_npz(root / f"{_disk_key(keys[(mode, j)])}.npz", coefficients=entry.coefficients,
                                degree=np.int64(entry.degree), method=np.str_(entry.method),
                                n_vertices=np.int64(entry.n_vertices), fit_residual=np.float64(entry.fit_residual))
        done += 1
        if progress is not None:
            progress(done, total)
    return found


def _disk_key(memory_key: str) -> str:
    return content_hash(_VERSION, memory_key)


def _polar_mix(a: np.ndarray, b: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Per element: log-magnitude and phase linear from ``a`` (t = 0) to ``b`` (t = 1); linear where either is 0."""
    t = t[:, None]
    both = (a != 0) & (b != 0)
    out = (1.0 - t) * a + t * b
    safe_a, safe_b = np.where(both, a, 1.0), np.where(both, b, 1.0)
    magnitude = np.exp((1.0 - t) * np.log(np.abs(safe_a)) + t * np.log(np.abs(safe_b)))
    phase = np.angle(safe_a) + t * np.angle(safe_b / safe_a)
    return np.where(both, magnitude * np.exp(1j * phase), out)


def cached_transfer(
    model: ModalModel,
    *,
    kappa_grid_ratio: float = KAPPA_GRID_RATIO,
    min_elements_per_wavelength: float = MIN_ELEMENTS_PER_WAVELENGTH,
    max_vertices: int = DEFAULT_MAX_VERTICES,
    quadrature_order: int = DEFAULT_QUADRATURE_ORDER,
    speed_of_sound_m_s: float = SPEED_OF_SOUND_M_S,
    air_density_kg_m3: float = AIR_DENSITY_KG_M3,
    cache: bool = True,
    cache_dir: str | Path | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> AcousticTransfer:
    """The far field of every mode of ``model`` from the size-free cache (solving what is missing).

    Parameters
    ----------
    model : ModalModel
    kappa_grid_ratio : float > 1, default=:data:`KAPPA_GRID_RATIO`
    min_elements_per_wavelength : float > 0, default=6
    max_vertices : int >= 4, default=:data:`DEFAULT_MAX_VERTICES`
        Grid points whose surface would need more vertices use the Kirchhoff approximation.
    quadrature_order : int, default=4
        bempp's regular quadrature order (see :func:`synth.sound.radiation.solve_exterior_neumann`).
    cache, cache_dir
        Reuse and store the entries (see the module docstring).
    progress : callable(done, total), optional
        Called after each solved grid point.

    Returns
    -------
    AcousticTransfer
        Tier ``'cached'``, phase referred to ``center_m`` = the corners' bounding-box centre (model frame); Pa m
        per unit modal coordinate, like tier ``'bem'``.
    """
    if not isinstance(model, ModalModel):
        raise RadiationError(f"model must be a ModalModel; got {type(model).__name__}")
    if not (isinstance(max_vertices, (int, np.integer)) and max_vertices >= 4):
        raise RadiationError(f"max_vertices must be an integer >= 4; got {max_vertices!r}")
    if not (math.isfinite(min_elements_per_wavelength) and min_elements_per_wavelength > 0):
        raise RadiationError(f"min_elements_per_wavelength must be > 0; got {min_elements_per_wavelength!r}")
    center, size = _frame(model)
    omega = model.angular_frequencies_rad_s
    kappa = omega * size / speed_of_sound_m_s
    n_modes = model.n_modes
    common = dict(frequencies_hz=np.asarray(model.frequencies_hz, dtype=np.float64), center_m=center,
                  speed_of_sound_m_s=speed_of_sound_m_s, air_density_kg_m3=air_density_kg_m3,
                  mesh_hash=model.mesh_hash)
    radius = float(np.max(np.linalg.norm(model.vertices - center, axis=1)))  # attained on the boundary
    if n_modes == 0:
        return AcousticTransfer(tier="cached", coefficients=np.zeros((0, 1), dtype=np.complex128),
                                mode_degrees=np.zeros(0, dtype=np.int64), radius_m=radius, **common)
    j, t = kappa_grid(kappa, kappa_grid_ratio)
    pairs = [(i, int(j[i])) for i in range(n_modes)] + [(i, int(j[i]) + 1) for i in range(n_modes)]
    entries = reference_far_fields(model, pairs, kappa_grid_ratio=kappa_grid_ratio,
                                   min_elements_per_wavelength=min_elements_per_wavelength, max_vertices=max_vertices,
                                   quadrature_order=quadrature_order, cache=cache, cache_dir=cache_dir,
                                   progress=progress)
    degrees = np.array([max(entries[(i, j[i])].degree, entries[(i, j[i] + 1)].degree) for i in range(n_modes)])
    width = (int(degrees.max()) + 1) ** 2
    low = np.zeros((n_modes, width), dtype=np.complex128)
    high = np.zeros((n_modes, width), dtype=np.complex128)
    for i in range(n_modes):
        a, b = entries[(i, j[i])].coefficients, entries[(i, j[i] + 1)].coefficients
        low[i, : a.shape[0]], high[i, : b.shape[0]] = a, b
    scale = air_density_kg_m3 * omega**2 * math.sqrt(size / model.material.density_kg_m3)
    coefficients = _polar_mix(low, high, t) * scale[:, None]
    residuals = np.array([max(entries[(i, j[i])].fit_residual, entries[(i, j[i] + 1)].fit_residual)
                          for i in range(n_modes)])
    return AcousticTransfer(tier="cached", coefficients=coefficients, mode_degrees=degrees.astype(np.int64),
                            radius_m=radius, fit_residuals=residuals, **common)


_OPTIONS = {"kappa_grid_ratio", "min_elements_per_wavelength", "max_vertices", "quadrature_order", "progress"}


def _build_for_compute_transfer(model, *, center_m=None, **options) -> AcousticTransfer:
    """``compute_transfer(model, tier='cached', ...)``: :func:`cached_transfer`, its options checked."""
    unknown = sorted(set(options) - _OPTIONS - {"speed_of_sound_m_s", "air_density_kg_m3", "cache", "cache_dir"})
    if unknown:
        raise RadiationError(f"unknown option(s) {unknown} for tier 'cached'; it accepts {sorted(_OPTIONS)}")
    if center_m is not None:
        raise RadiationError("tier 'cached' is referred to the bounding-box centre: leave center_m unset and "
                             "shift the phase (F_c = F e^{-ik r_hat . (c - center_m)})")
    return cached_transfer(model, **options)


TIER_BUILDERS["cached"] = _build_for_compute_transfer
