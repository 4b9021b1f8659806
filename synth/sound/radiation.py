"""Acoustic transfer: the sound pressure each vibration mode radiates to a listener (paper section 3.2).

A mode i vibrating with modal coordinate ``q_i(t)`` (kg^1/2 m; the surface moves by
``u = phi_i q_i`` with the mass-normalized shape ``phi_i`` in kg^-1/2) radiates, far from
the object, the pressure

    p(r r_hat, t) ~= F_i(r_hat) q_i(t - r/c) / r,

(in the complex ``e^{+iwt}`` representation of ``q_i`` that :mod:`synth.sound.audio` uses), so the
heard signal is ``sum_i F_i(r_hat) q_i(t - r/c) / r``: :func:`mode_transfer_at`
returns the ``F_i`` for a listener, :func:`synth.sound.audio.synthesize_impacts` with
``quantity='displacement', mode_transfer=F`` forms the sum, and the caller applies the
``1/r`` and the delay ``r/c``::

    transfer = compute_transfer(model, tier="bem")               # offline, cached
    F, r = mode_transfer_at(transfer, listener_position_m=cam,   # online, per pose
                            object_position_m=pos, object_rotation=rot)
    clip = synthesize_impacts(model, impacts, quantity="displacement", mode_transfer=F)
    pressure_pa = clip.samples / r                               # then delay by r / c

Conventions
-----------
Time dependence ``e^{+i w t}``, as in :mod:`synth.sound.audio` (a mode is ``Im(A e^{s t})``):
an outgoing wave is ``e^{i(w t - k r)}``, ``k = w / c``, the free-space Green's function
is ``G = e^{-ik|x-y|} / (4 pi |x-y|)``.  The linearized Euler equation
``rho0 dv/dt = -grad p`` gives the Neumann data of mode i on the surface S (normal n
pointing out of the object, into the air)::

    dp/dn = -rho0 a_n = rho0 w_i^2 (phi_i . n)        (a_n = -w^2 u_n, harmonic motion)

and the Kirchhoff-Helmholtz integral, with ``|x - y| ~ r - r_hat . y`` far away, the
far-field pattern (Pa m per unit modal coordinate, phase referred to ``center_m``)::

    F(r_hat) = 1/(4 pi) int_S [ i k (r_hat . n) p(y) - dp/dn(y) ] e^{+i k r_hat . (y - c)} dS(y).

Each damped mode is evaluated at its undamped natural frequency ``w_i`` (as in James et
al. 2006); the exact transfer of the damped exponential ``e^{s_i t}`` would use
``k = s_i / (i c)`` and differs by a relative ``2 zeta_i`` (0.02 for zeta = 1 %).

Tiers
-----
``none``
    Unit transfer ``F_i = -w_i^2``, isotropic: the heard signal is the plain sum of
    modal accelerations ``q_i''`` (units s^-2, not Pa; up to the ``2 zeta`` above).
``compact``
    Low-frequency (``k R << 1``) monopole + dipole from the surface normal displacement:
    expanding ``e^{i k r_hat . y} ~ 1 + i k r_hat . y`` in the ``dp/dn`` term only gives::

        Q_i = int_S phi_i . n dA                  (volume displacement, m^3 per unit q)
        D_i = int_S (y - c) (phi_i . n) dA        (dipole moment about c, m^4 per unit q)
        F_i(r_hat) = -rho0 w_i^2 / (4 pi) (Q_i + i k r_hat . D_i)

    i.e. the pressure is ``rho0 / (4 pi r)`` times the retarded volume acceleration (Kinsler
    et al., *Fundamentals of Acoustics*, 4th ed., ch. 7, simple source; Pierce, *Acoustics*,
    ch. 4).  A rigid translation has ``Q = 0`` and the dipole dominates.  Validity: the
    monopole term is off by ``|1 + i k a|`` for a sphere (-0.2 dB at ka = 0.2, -3 dB at
    ka = 1).  The dipole term omits the surface-pressure (``i k (r_hat . n) p``) term, i.e.
    the fluid's added mass: it is 2/3 of the exact low-frequency dipole of a translating
    sphere (-3.5 dB) and far smaller than that of a thin plate moving normal to itself.
    For the elastic modes of a free body of uniform density, mass-orthogonality to the
    rigid translations gives ``int_V phi dV = 0``, so by the divergence theorem
    ``Q = int_V div phi dV`` and ``D = int_V (y - c) div phi dV``: only volume change
    radiates in this tier, and nearly isochoric modes (bending of bars and plates) and
    all modes of angular degree >= 2 come out (nearly) silent.  Elastic modes of stiff
    solids also mostly have ``k R > 1``.  ``benchmarks/bench_transfer.py`` measures the
    error against ``bem`` (tens of dB for bar and plate bending modes).
``bem``
    The exterior Neumann problem of each mode solved with bempp-cl (Betcke & Scroggs
    2021, JOSS 6, 2879): direct Burton-Miller formulation (Burton & Miller 1971), which
    has a unique solution at every real k (no spurious interior resonances), Galerkin
    with piecewise-linear (P1) pressure on the boundary triangles of the model; the
    Neumann data (linear on each triangle, ``rho0 w^2 phi . n_face``) enters the
    right-hand side through its L2 projection onto P1.  The far-field pattern is
    integrated from the surface solution on a Fibonacci grid of directions and stored as
    spherical-harmonic coefficients: the far-field limit of one multipole source at
    ``center_m``, i.e. the offline-online decomposition of James, Barbic & Pai 2006
    ("Precomputed Acoustic Transfer", ACM TOG 25(3)) with a single expansion centre.
    Surface solutions are cached on disk per mode.  Needs about 6 boundary elements per
    wavelength (:class:`TransferAccuracyWarning` otherwise) and dense matrices: memory
    ~ 64 n_vertices^2 bytes, time ~ n_faces^2 per mode (seconds for 300 faces, one to
    two minutes for 2000 on two cores).

Every tier is stored the same way, as far-field spherical-harmonic coefficients
``c_lm`` (``none``: degree 0, ``compact``: degree 1), so :meth:`AcousticTransfer.pressure`
can also give the field near the object: ``p(x) = sum_lm c_lm Y_lm(x_hat) k (-i)^{l+1}
h_l^{(2)}(k |x|)``, exact outside the sphere of radius ``radius_m`` for an exact
expansion (``h_l^{(2)} ~ i^{l+1} e^{-ix}/x``).
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import io
import math
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse.linalg as spla
import scipy.special

from ..cache import atomic_save_npz, cache_root, content_hash, load_npz
from ..errors import AudibleShapesError
from .modal import ModalModel

__all__ = [
    "TIERS",
    "SPEED_OF_SOUND_M_S",
    "AIR_DENSITY_KG_M3",
    "RadiationError",
    "TransferAccuracyWarning",
    "AcousticTransfer",
    "compute_transfer",
    "transfer_from_surface",
    "mode_transfer_at",
    "surface_of_model",
    "compact_moments",
    "solve_exterior_neumann",
    "far_field_from_surface",
    "fibonacci_directions",
    "spherical_harmonics",
    "multipole_degree",
    "sphere_pressure",
    "sphere_far_field",
]

TIERS = ("none", "compact", "bem", "cached")
#: Tiers built outside this module, ``name -> builder(model, *, center_m, cache, cache_dir, ..., **options)``:
#: :mod:`synth.sound.transfer_cache` registers ``'cached'`` when it is imported, which importing ``synth.sound``
#: (and so this module) does.
TIER_BUILDERS: dict[str, Any] = {}
#: Speed of sound in dry air at 20 degC, m/s (Kinsler et al., 4th ed., appendix A10).
SPEED_OF_SOUND_M_S = 343.0
#: Density of air at 20 degC and 1 atm, kg/m^3 (same source).
AIR_DENSITY_KG_M3 = 1.2
#: Boundary elements per wavelength below which the bem tier warns (a common BEM rule of thumb).
MIN_ELEMENTS_PER_WAVELENGTH = 6.0
#: Dense bem matrices beyond this many surface vertices are refused (4 matrices of 16 n^2 bytes).
MAX_BEM_VERTICES = 4000
_BEM_CACHE_VERSION = "transfer-bem-surface-v1"
_BEM_TRANSFER_CACHE_VERSION = "transfer-bem-far-field-v1"
_BEM_OPTIONS = {"burton_miller", "n_directions", "max_vertices", "min_elements_per_wavelength", "quadrature_order"}
#: bempp-cl's default order of the regular (non-touching element pairs) triangle quadrature.
DEFAULT_QUADRATURE_ORDER = 4
_UNIT_TOL = 1e-6

# Dunavant (1985) degree-4 rule on the triangle: barycentric points and weights (sum 1).
_TRI_A, _TRI_B = 0.445948490915965, 0.091576213509771
_TRI_POINTS = np.array([
    [1 - 2 * _TRI_A, _TRI_A, _TRI_A], [_TRI_A, 1 - 2 * _TRI_A, _TRI_A], [_TRI_A, _TRI_A, 1 - 2 * _TRI_A],
    [1 - 2 * _TRI_B, _TRI_B, _TRI_B], [_TRI_B, 1 - 2 * _TRI_B, _TRI_B], [_TRI_B, _TRI_B, 1 - 2 * _TRI_B],
])
_TRI_WEIGHTS = np.array([0.223381589678011] * 3 + [0.109951743655322] * 3)


class RadiationError(AudibleShapesError, ValueError):
    """An acoustic-radiation (transfer) argument is invalid; the message names it."""


class TransferAccuracyWarning(UserWarning):
    """The boundary mesh is too coarse for some modes' wavelengths (bem tier)."""


# ----------------------------------------------------------------------------- directions and harmonics


def fibonacci_directions(n_directions: int) -> np.ndarray:
    """Nearly uniform unit vectors on the sphere (golden-angle spiral), ``(n_directions, 3)`` float64.

    Point j has ``z = 1 - (2j + 1)/n`` and azimuth ``j * pi (3 - sqrt 5)`` (Gonzalez 2010,
    "Measurement of areas on a sphere using Fibonacci and latitude-longitude lattices").
    """
    if not (isinstance(n_directions, (int, np.integer)) and n_directions >= 1):
        raise RadiationError(f"n_directions must be an integer >= 1; got {n_directions!r}")
    j = np.arange(n_directions, dtype=np.float64)
    z = 1.0 - (2.0 * j + 1.0) / n_directions
    rho = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    azimuth = j * math.pi * (3.0 - math.sqrt(5.0))
    return np.stack([rho * np.cos(azimuth), rho * np.sin(azimuth), z], axis=1)


def spherical_harmonics(degree: int, directions: np.ndarray) -> np.ndarray:
    """Orthonormal complex spherical harmonics ``Y_l^m`` at unit ``directions``, ``(n, (degree+1)^2)``.

    Column ``l^2 + l + m`` holds ``Y_l^m`` (``-l <= m <= l``), with the Condon-Shortley phase,
    equal to ``scipy.special.sph_harm_y(l, m, theta, phi)``; computed by the standard
    three-term recurrences of the fully normalized associated Legendre functions
    (stable to high degree, and independent of the SciPy version).
    """
    if not (isinstance(degree, (int, np.integer)) and degree >= 0):
        raise RadiationError(f"degree must be an integer >= 0; got {degree!r}")
    d = _check_directions(directions)
    x = np.clip(d[:, 2], -1.0, 1.0)
    sin_theta = np.sqrt(np.maximum(0.0, 1.0 - x * x))
    azimuth = np.arctan2(d[:, 1], d[:, 0])
    n_pts = d.shape[0]
    out = np.empty((n_pts, (degree + 1) ** 2), dtype=np.complex128)
    p_mm = np.full(n_pts, 1.0 / math.sqrt(4.0 * math.pi))
    for m in range(degree + 1):
        if m > 0:
            p_mm = -math.sqrt((2.0 * m + 1.0) / (2.0 * m)) * sin_theta * p_mm
        phase = np.exp(1j * m * azimuth)
        p_prev2, p_prev = None, p_mm
        for l in range(m, degree + 1):
            if l == m:
                p_l = p_mm
            elif l == m + 1:
                p_l = math.sqrt(2.0 * m + 3.0) * x * p_mm
            else:
                a = math.sqrt((4.0 * l * l - 1.0) / (l * l - m * m))
                b = math.sqrt(((l - 1.0) ** 2 - m * m) / (4.0 * (l - 1.0) ** 2 - 1.0))
                p_l = a * (x * p_prev - b * p_prev2)
            if l > m:
                p_prev2, p_prev = p_prev, p_l
            y = p_l * phase
            out[:, l * l + l + m] = y
            if m > 0:
                out[:, l * l + l - m] = (-1.0) ** m * np.conj(y)
    return out


def multipole_degree(helmholtz_number: float) -> int:
    """Spherical-harmonic degree kept for a source of ``k R = helmholtz_number`` (dimensionless).

    ``L = ceil(kR + 4 (kR)^(1/3)) + 2``: the excess-bandwidth rule for truncating plane-wave
    / multipole expansions, ``L ~ kR + 1.8 d^(2/3) (kR)^(1/3)`` for d correct digits (Chew et
    al., *Fast and Efficient Algorithms in Computational Electromagnetics*, 2001, ch. 2),
    with d ~ 3 and a margin of 2.
    """
    kr = float(helmholtz_number)
    if not (math.isfinite(kr) and kr >= 0):
        raise RadiationError(f"helmholtz_number must be finite and >= 0; got {helmholtz_number!r}")
    return int(math.ceil(kr + 4.0 * kr ** (1.0 / 3.0))) + 2


def _check_directions(directions: Any, name: str = "directions") -> np.ndarray:
    d = np.asarray(directions, dtype=np.float64)
    if d.ndim == 1 and d.shape == (3,):
        d = d[None, :]
    if d.ndim != 2 or d.shape[1] != 3:
        raise RadiationError(f"{name} must have shape (n, 3); got {np.shape(directions)}")
    if not np.all(np.isfinite(d)):
        raise RadiationError(f"{name} contain NaN or Inf")
    norms = np.linalg.norm(d, axis=1)
    bad = np.abs(norms - 1.0) > _UNIT_TOL
    if np.any(bad):
        raise RadiationError(
            f"{name} must be unit vectors (|d| = 1 within {_UNIT_TOL:g}); row {int(np.argmax(bad))} has norm "
            f"{norms[bad][0]:.6g}"
        )
    return d


def _check_positive(name: str, value: Any) -> float:
    if not (isinstance(value, (int, float, np.integer, np.floating)) and math.isfinite(value) and value > 0):
        raise RadiationError(f"{name} must be a finite number > 0; got {value!r}")
    return float(value)


# ----------------------------------------------------------------------------- the transfer object


@dataclasses.dataclass(frozen=True, eq=False)
class AcousticTransfer:
    """Far-field radiation of every mode of one object, as spherical-harmonic coefficients.

    Attributes
    ----------
    tier : {'none', 'compact', 'bem'}
    frequencies_hz : ndarray of shape (n_modes,)
        The frequencies at which each mode's radiation was solved (undamped, Hz).
    coefficients : complex ndarray of shape (n_modes, (degree+1)^2)
        ``F_i(r_hat) = sum_j coefficients[i, j] Y_j(r_hat)`` (column order of
        :func:`spherical_harmonics`), in Pa m per unit modal coordinate (kg^-1/2 Pa; for
        tier 'none' s^-2).  Rows are zero above each mode's own degree ``mode_degrees[i]``.
    mode_degrees : int ndarray of shape (n_modes,)
    center_m : ndarray of shape (3,)
        Expansion centre in the object (model) frame, metres: distances and directions
        are measured from it.
    radius_m : float
        Radius of the smallest sphere about ``center_m`` containing the surface.
    speed_of_sound_m_s, air_density_kg_m3 : float
    fit_residuals : ndarray of shape (n_modes,)
        Relative rms residual of the harmonic fit on the direction grid (0 when exact).
    n_directions : int
        Size of the direction grid the far field was sampled on (0 when not sampled).
    mesh_hash : str
    """

    tier: str
    frequencies_hz: np.ndarray
    coefficients: np.ndarray
    mode_degrees: np.ndarray
    center_m: np.ndarray
    radius_m: float
    speed_of_sound_m_s: float = SPEED_OF_SOUND_M_S
    air_density_kg_m3: float = AIR_DENSITY_KG_M3
    fit_residuals: np.ndarray | None = None
    n_directions: int = 0
    mesh_hash: str = ""

    def __post_init__(self) -> None:
        if self.tier not in TIERS:
            raise RadiationError(f"tier must be one of {TIERS}; got {self.tier!r}")
        n = self.frequencies_hz.shape[0]
        if self.coefficients.ndim != 2 or self.coefficients.shape[0] != n:
            raise RadiationError(f"coefficients must have shape ({n}, (degree+1)^2); got {self.coefficients.shape}")
        side = math.isqrt(self.coefficients.shape[1])
        if side * side != self.coefficients.shape[1] or side == 0:
            raise RadiationError(f"coefficients must have (degree+1)^2 columns; got {self.coefficients.shape[1]}")
        if self.mode_degrees.shape != (n,) or (n and int(self.mode_degrees.max()) > side - 1):
            raise RadiationError(f"mode_degrees must have shape ({n},) with values <= {side - 1}; got {self.mode_degrees!r}")
        if self.fit_residuals is None:
            object.__setattr__(self, "fit_residuals", np.zeros(n))

    @property
    def n_modes(self) -> int:
        return int(self.frequencies_hz.shape[0])

    @property
    def degree(self) -> int:
        """Highest spherical-harmonic degree stored."""
        return math.isqrt(self.coefficients.shape[1]) - 1

    @property
    def wavenumbers_rad_m(self) -> np.ndarray:
        """``k_i = 2 pi f_i / c``, rad/m, shape (n_modes,)."""
        return 2.0 * np.pi * self.frequencies_hz / self.speed_of_sound_m_s

    @property
    def helmholtz_numbers(self) -> np.ndarray:
        """``k_i R`` (R = ``radius_m``): the compact tier needs it ``<~ 1``, shape (n_modes,)."""
        return self.wavenumbers_rad_m * self.radius_m

    def far_field(self, directions: np.ndarray) -> np.ndarray:
        """Far-field amplitudes ``F_i(r_hat)`` at unit ``directions`` (object frame).

        Parameters
        ----------
        directions : array-like of shape (n, 3) or (3,)
            Unit vectors from ``center_m`` towards the listener, in the object frame.

        Returns
        -------
        complex ndarray of shape (n, n_modes)
            Pressure times distance per unit modal coordinate, Pa m / (kg^1/2 m), phase
            referred to ``center_m`` (``p ~ F e^{-ikr} / r``).
        """
        d = _check_directions(directions)
        return spherical_harmonics(self.degree, d) @ self.coefficients.T

    def pressure(self, points_m: np.ndarray) -> np.ndarray:
        """Complex pressure amplitude at ``points_m`` (object frame) per unit modal coordinate.

        The multipole field ``sum_lm c_lm Y_lm k (-i)^{l+1} h_l^{(2)}(k r)`` including the near
        field; for tier 'compact' it is exactly the point monopole + dipole field, for 'bem'
        the expansion of the exterior solution, accurate for ``r >~ 1.5 radius_m`` (the
        truncation degree is chosen for the far field).  Tier 'none' gives ``F e^{-ikr}/r``.

        Parameters
        ----------
        points_m : array-like of shape (n, 3) or (3,)
            Positions in metres, in the object frame, all outside the sphere of radius
            ``radius_m`` about ``center_m``.

        Returns
        -------
        complex ndarray of shape (n, n_modes), Pa per unit modal coordinate.
        """
        x = np.asarray(points_m, dtype=np.float64)
        if x.ndim == 1 and x.shape == (3,):
            x = x[None, :]
        if x.ndim != 2 or x.shape[1] != 3 or not np.all(np.isfinite(x)):
            raise RadiationError(f"points_m must be finite, of shape (n, 3); got shape {np.shape(points_m)}")
        rel = x - self.center_m
        r = np.linalg.norm(rel, axis=1)
        inside = r <= self.radius_m * (1.0 + 1e-9)
        if np.any(inside):
            raise RadiationError(
                f"points_m row {int(np.argmax(inside))} is {r[inside][0]:.4g} m from the centre, inside the "
                f"bounding sphere (radius_m={self.radius_m:.4g}) where the multipole field does not converge"
            )
        y = spherical_harmonics(self.degree, rel / r[:, None])
        k = self.wavenumbers_rad_m
        kr = r[:, None] * k[None, :]  # (n, modes)
        out = np.zeros((x.shape[0], self.n_modes), dtype=np.complex128)
        for l in range(self.degree + 1):
            cols = slice(l * l, (l + 1) * (l + 1))
            active = self.mode_degrees >= l
            if not np.any(active):
                break
            radial = k[None, active] * (-1j) ** (l + 1) * (
                scipy.special.spherical_jn(l, kr[:, active]) - 1j * scipy.special.spherical_yn(l, kr[:, active])
            )
            out[:, active] += (y[:, cols] @ self.coefficients[active][:, cols].T) * radial
        return out


# ----------------------------------------------------------------------------- surface data


def surface_of_model(model: ModalModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The model's boundary as compact arrays.

    Returns
    -------
    vertices_m : ndarray of shape (n_surface_vertices, 3)
    faces : int ndarray of shape (n_faces, 3), outward oriented, indexing ``vertices_m``
    displacements : ndarray of shape (n_surface_vertices, 3, n_modes)
        Mode shapes at the surface vertices, kg^-1/2.
    """
    faces_all = np.asarray(model.surface.faces, dtype=np.int64)
    used = np.unique(faces_all)
    remap = np.full(model.vertices.shape[0], -1, dtype=np.int64)
    remap[used] = np.arange(used.size)
    per_node = model.mode_shapes.reshape(model.vertices.shape[0], 3, model.n_modes)
    return model.vertices[used], remap[faces_all], per_node[used]


def _face_geometry(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    tri = vertices[faces]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    twice_area = np.linalg.norm(cross, axis=1)
    if np.any(twice_area <= 0):
        raise RadiationError(f"faces contain {int(np.sum(twice_area <= 0))} degenerate (zero-area) triangles")
    return cross / twice_area[:, None], 0.5 * twice_area


def _corner_normal_values(faces: np.ndarray, normals: np.ndarray, displacements: np.ndarray) -> np.ndarray:
    """``phi(v) . n_face`` at each corner of each face, ``(n_faces, 3, n_modes)``."""
    return np.einsum("fcdi,fd->fci", displacements[faces], normals)


def _check_closed(faces: np.ndarray) -> None:
    edges = np.sort(faces[:, [[0, 1], [1, 2], [2, 0]]].reshape(-1, 2), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    if np.any(counts != 2):
        raise RadiationError(
            f"faces must form a closed surface (every edge in exactly two triangles); "
            f"{int(np.sum(counts != 2))} edges are not"
        )


def compact_moments(
    vertices_m: np.ndarray, faces: np.ndarray, displacements: np.ndarray, *, center_m: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Volume displacement ``Q`` and dipole moment ``D`` of surface displacement fields.

    ``Q_i = int_S phi_i . n dA`` and ``D_i = int_S (y - c)(phi_i . n) dA``, with ``phi``
    interpolated linearly on each triangle and n its face normal; integrated exactly
    (``int_T lambda_a lambda_b dA = A (1 + delta_ab) / 12``).

    Parameters
    ----------
    vertices_m : ndarray of shape (n_vertices, 3)
    faces : int ndarray of shape (n_faces, 3), outward oriented
    displacements : ndarray of shape (n_vertices, 3, n_modes)
    center_m : ndarray of shape (3,), optional
        Default: the bounding-box centre of the vertices.

    Returns
    -------
    Q : ndarray of shape (n_modes,), m^2 per unit displacement scale (m^3 for displacements in m)
    D : ndarray of shape (n_modes, 3), m^4 for displacements in m
    """
    vertices_m, faces, displacements, center = _check_surface(vertices_m, faces, displacements, center_m)
    normals, areas = _face_geometry(vertices_m, faces)
    un = _corner_normal_values(faces, normals, displacements)  # (f, 3, m)
    q = np.einsum("f,fci->i", areas / 3.0, un)
    pattern = (np.ones((3, 3)) + np.eye(3)) / 12.0
    y = vertices_m[faces] - center  # (f, 3, 3)
    d = np.einsum("f,ab,fad,fbi->id", areas, pattern, y, un)
    return q, d


def _check_surface(vertices_m, faces, displacements, center_m):
    v = np.asarray(vertices_m, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] < 4 or not np.all(np.isfinite(v)):
        raise RadiationError(f"vertices_m must be finite, of shape (n_vertices >= 4, 3); got shape {np.shape(vertices_m)}")
    f = np.asarray(faces)
    if f.ndim != 2 or f.shape[1] != 3 or f.shape[0] < 4 or not np.issubdtype(f.dtype, np.integer):
        raise RadiationError(f"faces must be an integer array of shape (n_faces >= 4, 3); got {f.dtype} {np.shape(faces)}")
    if f.min() < 0 or f.max() >= v.shape[0]:
        raise RadiationError(f"faces index vertices out of range [0, {v.shape[0]})")
    u = np.asarray(displacements, dtype=np.float64)
    if u.ndim == 2:
        u = u[:, :, None]
    if u.ndim != 3 or u.shape[:2] != (v.shape[0], 3) or not np.all(np.isfinite(u)):
        raise RadiationError(
            f"displacements must be finite, of shape (n_vertices={v.shape[0]}, 3, n_modes); got shape {np.shape(displacements)}"
        )
    if center_m is None:
        center = (v.min(axis=0) + v.max(axis=0)) / 2.0
    else:
        center = np.asarray(center_m, dtype=np.float64)
        if center.shape != (3,) or not np.all(np.isfinite(center)):
            raise RadiationError(f"center_m must be a finite 3-vector; got {center_m!r}")
    return v, f.astype(np.int64), u, center


# ----------------------------------------------------------------------------- bem


def _import_bempp():
    """bempp-cl's API module, imported on first use (its Gmsh notice silenced)."""
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            import bempp_cl.api as bempp
            from bempp_cl.api.operators.boundary import helmholtz, sparse
    except ImportError as exc:  # pragma: no cover - exercised through a monkeypatched import
        raise ImportError(
            "the 'bem' transfer tier needs bempp-cl: pip install 'bempp-cl==0.4.2' numba "
            "(or the project's [bem] extra)"
        ) from exc
    return bempp, helmholtz, sparse


def _dense(operator) -> np.ndarray:
    """The Galerkin matrix of a bempp boundary operator, numba's performance notes silenced."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r".*faster on contiguous arrays")
        return np.asarray(operator.weak_form().to_dense())


def solve_exterior_neumann(
    vertices_m: np.ndarray,
    faces: np.ndarray,
    normal_derivative: np.ndarray,
    wavenumbers_rad_m: np.ndarray,
    *,
    burton_miller: bool = True,
    quadrature_order: int = DEFAULT_QUADRATURE_ORDER,
) -> np.ndarray:
    """Surface pressure of exterior Helmholtz problems with given Neumann data (e^{+iwt} convention).

    Solves ``(lap + k^2) p = 0`` outside the closed surface, ``dp/dn = g`` on it (n outward)
    and the outgoing (``e^{-ikr}``) radiation condition, by the direct boundary integral
    equations (exterior Calderon identities, with bempp's operators V, K, K', W)::

        (I/2 - K) p = -V g,      W p = -(I/2 + K') g,

    combined as ``(I/2 - K + eta W) p = -V g - eta (I/2 + K') g`` with ``eta = i/k``
    (Burton & Miller 1971, Proc. R. Soc. A 323), whose solution is unique for every real
    k.  bempp-cl uses ``e^{-iwt}`` (Green's function ``e^{+ikr}``); for real g the solution
    in this module's convention is the complex conjugate of bempp's, which is returned.

    Parameters
    ----------
    vertices_m : ndarray of shape (n_vertices, 3)
    faces : int ndarray of shape (n_faces, 3), a closed, outward-oriented surface
    normal_derivative : real ndarray of shape (n_faces, 3, n_problems)
        ``g`` at the three corners of each face (linear on the face, may jump between faces), Pa/m.
    wavenumbers_rad_m : ndarray of shape (n_problems,), each > 0
        Problems with equal wavenumbers share one assembly.
    burton_miller : bool, default=True
        False solves only ``(I/2 - K) p = -V g`` (fails near interior Dirichlet eigenvalues; for tests).
    quadrature_order : int in [1, 20], default=4
        Order of bempp's quadrature for non-touching element pairs.  Thin objects (thickness
        below the element size, e.g. a 5 mm plate with 2 cm triangles) need more: order 4
        is ~0.4 dB off there against order 8 or 12 (16 and 33 points per triangle instead of
        6, so the regular part of the assembly costs ~7x and ~30x).

    Returns
    -------
    complex ndarray of shape (n_vertices, n_problems)
        Pressure at the vertices (P1 coefficients), Pa.
    """
    bempp, helmholtz, sparse = _import_bempp()
    if not (isinstance(quadrature_order, (int, np.integer)) and 1 <= quadrature_order <= 20):
        raise RadiationError(f"quadrature_order must be an integer in [1, 20]; got {quadrature_order!r}")
    parameters = copy.deepcopy(bempp.GLOBAL_PARAMETERS)
    parameters.quadrature.regular = int(quadrature_order)
    v = np.asarray(vertices_m, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    g = np.asarray(normal_derivative, dtype=np.float64)
    k_all = np.atleast_1d(np.asarray(wavenumbers_rad_m, dtype=np.float64))
    if g.ndim != 3 or g.shape[:2] != (f.shape[0], 3) or g.shape[2] != k_all.shape[0]:
        raise RadiationError(
            f"normal_derivative must have shape (n_faces={f.shape[0]}, 3, n_problems={k_all.shape[0]}); got {g.shape}"
        )
    if not np.all(np.isfinite(g)):
        raise RadiationError("normal_derivative contains NaN or Inf")
    if not np.all(np.isfinite(k_all) & (k_all > 0)):
        raise RadiationError(f"wavenumbers_rad_m must be finite and > 0; got {k_all!r}")
    used = np.unique(f)
    if used.size != v.shape[0]:
        raise RadiationError(f"vertices_m has {v.shape[0] - used.size} vertices no face uses; pass the compact surface")

    grid = bempp.Grid(np.ascontiguousarray(v.T), np.ascontiguousarray(f.T.astype(np.uint32)))
    p1 = bempp.function_space(grid, "P", 1)
    dp1 = bempp.function_space(grid, "DP", 1)
    # P1 dof of each vertex, and DP1 dof of each (face, corner): local dof j sits at the element's vertex j
    p1_dof = np.empty(v.shape[0], dtype=np.int64)
    p1_dof[f.ravel()] = np.asarray(p1.local2global).ravel()
    dp1_dof = np.asarray(dp1.local2global, dtype=np.int64)  # (n_faces, 3)

    mass = sparse.identity(p1, p1, p1).weak_form().to_sparse().tocsc()
    mixed = sparse.identity(dp1, p1, p1).weak_form().to_sparse().tocsr()
    g_dp1 = np.zeros((dp1.global_dof_count, g.shape[2]))
    g_dp1[dp1_dof.ravel()] = g.reshape(-1, g.shape[2])
    g_p1 = spla.splu(mass).solve(np.asarray(mixed @ g_dp1))  # L2 projection onto P1
    mass_dense = mass.toarray()

    result = np.empty((p1.global_dof_count, g.shape[2]), dtype=np.complex128)
    keys = np.round(k_all, 12)
    for k_value in np.unique(keys):
        cols = np.flatnonzero(keys == k_value)
        k = float(k_all[cols[0]])
        dlp = _dense(helmholtz.double_layer(p1, p1, p1, k, parameters=parameters))
        slp = _dense(helmholtz.single_layer(p1, p1, p1, k, parameters=parameters))
        lhs = 0.5 * mass_dense - dlp
        rhs = -slp @ g_p1[:, cols]
        del slp, dlp
        if burton_miller:
            eta = 1j / k
            hyp = _dense(helmholtz.hypersingular(p1, p1, p1, k, parameters=parameters))
            lhs = lhs + eta * hyp
            del hyp
            adlp = _dense(helmholtz.adjoint_double_layer(p1, p1, p1, k, parameters=parameters))
            rhs = rhs - eta * (0.5 * (mass_dense @ g_p1[:, cols]) + adlp @ g_p1[:, cols])
            del adlp
        result[:, cols] = np.linalg.solve(lhs, rhs)
    return np.conj(result[p1_dof])


def far_field_from_surface(
    vertices_m: np.ndarray,
    faces: np.ndarray,
    pressure: np.ndarray,
    normal_derivative: np.ndarray,
    wavenumbers_rad_m: np.ndarray,
    directions: np.ndarray,
    *,
    center_m: np.ndarray,
) -> np.ndarray:
    """Far-field pattern from surface pressure and normal derivative (Kirchhoff-Helmholtz).

    ``F(r_hat) = 1/(4 pi) int_S [i k (r_hat . n) p - dp/dn] e^{i k r_hat . (y - c)} dS``, with p
    linear (P1) and dp/dn linear per face, integrated with a 6-point degree-4 rule per triangle.

    Parameters
    ----------
    pressure : complex ndarray of shape (n_vertices, n)
    normal_derivative : ndarray of shape (n_faces, 3, n)
    wavenumbers_rad_m : ndarray of shape (n,)
    directions : ndarray of shape (n_directions, 3), unit vectors
    center_m : ndarray of shape (3,)

    Returns
    -------
    complex ndarray of shape (n_directions, n), Pa m
    """
    d = _check_directions(directions)
    v = np.asarray(vertices_m, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    normals, areas = _face_geometry(v, f)
    points = np.einsum("qc,fcd->fqd", _TRI_POINTS, v[f]).reshape(-1, 3) - np.asarray(center_m)
    weights = (areas[:, None] * _TRI_WEIGHTS[None, :]).ravel()
    p_q = np.einsum("qc,fci->fqi", _TRI_POINTS, pressure[f]).reshape(-1, pressure.shape[1])
    g_q = np.einsum("qc,fci->fqi", _TRI_POINTS, normal_derivative).reshape(-1, pressure.shape[1])
    dn = np.repeat(d @ normals.T, len(_TRI_WEIGHTS), axis=1)  # (n_dir, n_points)
    proj = d @ points.T
    out = np.empty((d.shape[0], pressure.shape[1]), dtype=np.complex128)
    for i, k in enumerate(np.atleast_1d(wavenumbers_rad_m)):
        phase = np.exp(1j * k * proj) * weights[None, :]
        out[:, i] = (1j * k * (phase * dn)) @ p_q[:, i] - phase @ g_q[:, i]
    return out / (4.0 * np.pi)


def _fit_harmonics(directions: np.ndarray, values: np.ndarray, degrees: np.ndarray, max_degree: int):
    """Least-squares spherical-harmonic coefficients per column of ``values`` (n_dir, n)."""
    basis = spherical_harmonics(max_degree, directions)
    coefficients = np.zeros((values.shape[1], (max_degree + 1) ** 2), dtype=np.complex128)
    residuals = np.zeros(values.shape[1])
    for degree in np.unique(degrees):
        cols = np.flatnonzero(degrees == degree)
        n_c = (int(degree) + 1) ** 2
        sol, *_ = np.linalg.lstsq(basis[:, :n_c], values[:, cols], rcond=None)
        coefficients[np.ix_(cols, np.arange(n_c))] = sol.T
        fitted = basis[:, :n_c] @ sol
        scale = np.linalg.norm(values[:, cols], axis=0)
        residuals[cols] = np.linalg.norm(fitted - values[:, cols], axis=0) / np.where(scale > 0, scale, 1.0)
    return coefficients, residuals


def _bem_surface_pressure(vertices, faces, g_corner, wavenumbers, *, burton_miller, quadrature_order, cache, cache_dir):
    """Per-mode cached wrapper around :func:`solve_exterior_neumann`."""
    n = g_corner.shape[2]
    out = np.empty((vertices.shape[0], n), dtype=np.complex128)
    todo, paths = [], {}
    root = cache_root(cache_dir) / "transfer"
    for i in range(n):
        key = content_hash(_BEM_CACHE_VERSION, vertices, faces, np.ascontiguousarray(g_corner[:, :, i]),
                           float(wavenumbers[i]), bool(burton_miller), int(quadrature_order))
        paths[i] = root / f"{key}.npz"
        entry = load_npz(paths[i]) if cache else None
        if entry is not None and entry.get("pressure", np.zeros(0)).shape == (vertices.shape[0],):
            out[:, i] = entry["pressure"]
        else:
            todo.append(i)
    if todo:
        solved = solve_exterior_neumann(vertices, faces, g_corner[:, :, todo], wavenumbers[todo],
                                        burton_miller=burton_miller, quadrature_order=quadrature_order)
        for j, i in enumerate(todo):
            out[:, i] = solved[:, j]
            if cache:
                atomic_save_npz(paths[i], pressure=solved[:, j])
    return out, n - len(todo)


# ----------------------------------------------------------------------------- public builders


def transfer_from_surface(
    vertices_m: np.ndarray,
    faces: np.ndarray,
    displacements: np.ndarray,
    frequencies_hz: np.ndarray,
    *,
    tier: str = "compact",
    speed_of_sound_m_s: float = SPEED_OF_SOUND_M_S,
    air_density_kg_m3: float = AIR_DENSITY_KG_M3,
    center_m: np.ndarray | None = None,
    cache: bool = True,
    cache_dir: str | Path | None = None,
    mesh_hash: str = "",
    **tier_options: Any,
) -> AcousticTransfer:
    """Acoustic transfer of vibration fields given on a closed surface (see :func:`compute_transfer`).

    Parameters
    ----------
    vertices_m : ndarray of shape (n_vertices, 3)
        Surface vertices, metres, object frame; every vertex used by a face.
    faces : int ndarray of shape (n_faces, 3)
        Closed surface, outward-oriented (counter-clockwise seen from outside).
    displacements : ndarray of shape (n_vertices, 3, n_modes)
        Displacement of each vertex per unit modal coordinate (mode shapes, kg^-1/2; or
        metres for a prescribed unit-amplitude motion).
    frequencies_hz : ndarray of shape (n_modes,), each > 0
    tier, speed_of_sound_m_s, air_density_kg_m3, center_m, cache, cache_dir, tier_options :
        As in :func:`compute_transfer`.
    """
    if tier not in TIERS:
        raise RadiationError(f"unknown transfer tier {tier!r}; choose one of {TIERS}")
    allowed = _BEM_OPTIONS if tier == "bem" else set()
    unknown = sorted(set(tier_options) - allowed)
    if unknown:
        raise RadiationError(
            f"unknown option(s) {unknown} for tier {tier!r}; it accepts {sorted(allowed) if allowed else 'none'}"
        )
    c = _check_positive("speed_of_sound_m_s", speed_of_sound_m_s)
    rho = _check_positive("air_density_kg_m3", air_density_kg_m3)
    v, f, u, center = _check_surface(vertices_m, faces, displacements, center_m)
    freq = np.asarray(frequencies_hz, dtype=np.float64).reshape(-1)
    if freq.shape[0] != u.shape[2]:
        raise RadiationError(f"frequencies_hz must have shape (n_modes={u.shape[2]},); got {np.shape(frequencies_hz)}")
    if not np.all(np.isfinite(freq) & (freq > 0)):
        raise RadiationError("frequencies_hz must be finite and > 0")
    _check_closed(f)
    radius = float(np.max(np.linalg.norm(v - center, axis=1)))
    omega = 2.0 * np.pi * freq
    k = omega / c
    n_modes = freq.shape[0]
    common = dict(frequencies_hz=freq, center_m=center, radius_m=radius, speed_of_sound_m_s=c,
                  air_density_kg_m3=rho, mesh_hash=mesh_hash)

    if tier == "none":
        coefficients = (-(omega**2) * math.sqrt(4.0 * math.pi)).astype(np.complex128)[:, None]
        return AcousticTransfer(tier="none", coefficients=coefficients, mode_degrees=np.zeros(n_modes, dtype=np.int64),
                                **common)

    if tier == "compact":
        q, d = compact_moments(v, f, u, center_m=center)
        grid = fibonacci_directions(16)
        values = -(rho * omega**2 / (4.0 * np.pi))[None, :] * (q[None, :] + 1j * k[None, :] * (grid @ d.T))
        coefficients, residuals = _fit_harmonics(grid, values, np.ones(n_modes, dtype=np.int64), 1)
        return AcousticTransfer(tier="compact", coefficients=coefficients, mode_degrees=np.ones(n_modes, dtype=np.int64),
                                fit_residuals=residuals, **common)

    # bem
    burton_miller = bool(tier_options.get("burton_miller", True))
    quadrature_order = tier_options.get("quadrature_order", DEFAULT_QUADRATURE_ORDER)
    if not (isinstance(quadrature_order, (int, np.integer)) and 1 <= quadrature_order <= 20):
        raise RadiationError(f"quadrature_order must be an integer in [1, 20]; got {quadrature_order!r}")
    max_vertices = tier_options.get("max_vertices", MAX_BEM_VERTICES)
    if not (isinstance(max_vertices, (int, np.integer)) and max_vertices >= 4):
        raise RadiationError(f"max_vertices must be an integer >= 4; got {max_vertices!r}")
    min_epw = _check_positive("min_elements_per_wavelength",
                              tier_options.get("min_elements_per_wavelength", MIN_ELEMENTS_PER_WAVELENGTH))
    if v.shape[0] > max_vertices:
        raise RadiationError(
            f"the bem tier's dense matrices would need ~{64 * v.shape[0] ** 2 / 2**30:.1f} GiB for {v.shape[0]} surface "
            f"vertices (max_vertices={max_vertices}); use a coarser surface or raise max_vertices"
        )
    edges = v[f[:, [1, 2, 0]]] - v[f]
    h = float(np.max(np.linalg.norm(edges, axis=2)))
    coarse = c / freq / h < min_epw
    if np.any(coarse):
        warnings.warn(
            f"{int(coarse.sum())} of {n_modes} modes (from {freq[coarse].min():.0f} Hz) have fewer than {min_epw:g} "
            f"boundary elements per wavelength (longest edge {h * 1e3:.1f} mm, resolved up to "
            f"{c / (min_epw * h):.0f} Hz); their bem transfer is inaccurate",
            TransferAccuracyWarning,
            stacklevel=3,
        )
    degrees = np.array([multipole_degree(kr) for kr in k * radius], dtype=np.int64)
    max_degree = int(degrees.max()) if n_modes else 0
    needed = 2 * (max_degree + 1) ** 2
    n_directions = tier_options.get("n_directions")
    if n_directions is None:
        n_directions = max(256, needed)
    elif not (isinstance(n_directions, (int, np.integer)) and n_directions >= needed):
        raise RadiationError(
            f"n_directions must be an integer >= {needed} (2 (L+1)^2 for degree L={max_degree} at the highest mode, "
            f"kR={float(np.max(k * radius)):.2f}); got {n_directions!r}"
        )
    normals, _ = _face_geometry(v, f)
    g_corner = rho * omega[None, None, :] ** 2 * _corner_normal_values(f, normals, u)
    # the finished transfer is cached too: the far-field integration and fit cost ~0.1-1 s per mode
    key = content_hash(_BEM_TRANSFER_CACHE_VERSION, v, f, g_corner, k, center, int(n_directions), bool(burton_miller),
                       int(quadrature_order))
    path = cache_root(cache_dir) / "transfer" / f"{key}.npz"
    entry = load_npz(path) if cache else None
    if entry is not None and entry.get("coefficients", np.zeros((0, 0))).shape[0] == n_modes:
        return AcousticTransfer(tier="bem", coefficients=entry["coefficients"], mode_degrees=entry["mode_degrees"],
                                fit_residuals=entry["fit_residuals"], n_directions=int(n_directions), **common)
    if n_modes == 0:
        pressure = np.zeros((v.shape[0], 0), dtype=np.complex128)
    else:
        pressure, _ = _bem_surface_pressure(v, f, g_corner, k, burton_miller=burton_miller,
                                            quadrature_order=quadrature_order, cache=cache, cache_dir=cache_dir)
    grid = fibonacci_directions(int(n_directions))
    values = far_field_from_surface(v, f, pressure, g_corner, k, grid, center_m=center)
    coefficients, residuals = _fit_harmonics(grid, values, degrees, max_degree)
    if cache:
        atomic_save_npz(path, coefficients=coefficients, mode_degrees=degrees, fit_residuals=residuals)
    return AcousticTransfer(tier="bem", coefficients=coefficients, mode_degrees=degrees, fit_residuals=residuals,
                            n_directions=int(n_directions), **common)


def compute_transfer(
    model: ModalModel,
    *,
    tier: str = "compact",
    speed_of_sound_m_s: float = SPEED_OF_SOUND_M_S,
    air_density_kg_m3: float = AIR_DENSITY_KG_M3,
    center_m: np.ndarray | None = None,
    cache: bool = True,
    cache_dir: str | Path | None = None,
    **tier_options: Any,
) -> AcousticTransfer:
    """Far-field acoustic transfer of every mode of ``model`` (the offline stage).

    Parameters
    ----------
    model : ModalModel
    tier : {'none', 'compact', 'bem'}, default='compact'
        See the module docstring: unit transfer, monopole + dipole (``kR <~ 1``), or a
        Burton-Miller BEM solve per mode (needs bempp-cl).
    speed_of_sound_m_s : float > 0, default=343
    air_density_kg_m3 : float > 0, default=1.2
    center_m : ndarray of shape (3,), optional
        Expansion centre in the model frame; default the bounding-box centre of the surface.
    cache : bool, default=True
        bem only: reuse and store, under ``cache_root(cache_dir) / 'transfer'``, each mode's
        surface solution (keyed by the content hash of the surface, the mode's Neumann data,
        its wavenumber and the formulation) and the finished transfer (keyed by all of them
        plus the centre and the direction grid).
    cache_dir : str or Path, optional
    **tier_options
        bem only: ``burton_miller`` (bool, default True); ``n_directions`` (int, default
        ``max(256, 2 (L+1)^2)`` with L = :func:`multipole_degree` of the highest mode);
        ``max_vertices`` (default 4000); ``min_elements_per_wavelength`` (default 6, for
        :class:`TransferAccuracyWarning`); ``quadrature_order`` (default 4; raise it to 8 for
        objects thinner than their boundary elements, see :func:`solve_exterior_neumann`).
        Any other option raises RadiationError.

    Returns
    -------
    AcousticTransfer
        ``far_field(directions)`` gives ``F_i`` of shape (n, n_modes) in Pa m per unit
        modal coordinate (tier 'none': s^-2).
    """
    if not isinstance(model, ModalModel):
        raise RadiationError(f"model must be a ModalModel; got {type(model).__name__}")
    if tier in TIER_BUILDERS:
        return TIER_BUILDERS[tier](model, speed_of_sound_m_s=speed_of_sound_m_s, air_density_kg_m3=air_density_kg_m3,
                                   center_m=center_m, cache=cache, cache_dir=cache_dir, **tier_options)
    vertices, faces, displacements = surface_of_model(model)
    return transfer_from_surface(
        vertices, faces, displacements, model.frequencies_hz, tier=tier, speed_of_sound_m_s=speed_of_sound_m_s,
        air_density_kg_m3=air_density_kg_m3, center_m=center_m, cache=cache, cache_dir=cache_dir,
        mesh_hash=model.mesh_hash, **tier_options,
    )


def mode_transfer_at(
    transfer: AcousticTransfer,
    *,
    listener_position_m: np.ndarray,
    object_position_m: np.ndarray,
    object_rotation: np.ndarray | None = None,
    near_field: bool = False,
) -> tuple[np.ndarray, float]:
    """Per-mode transfer to a listener for one object pose (the online stage).

    A point ``x`` of the model frame is at ``object_position_m + object_rotation @ x`` in the
    world.  The distance r and direction are measured from the world position of
    ``transfer.center_m``.

    Parameters
    ----------
    transfer : AcousticTransfer
    listener_position_m : (3,) array-like, world frame, metres
    object_position_m : (3,) array-like
        World position of the model frame's origin (the point its vertex coordinates are
        measured from; not necessarily the centre of mass).
    object_rotation : (3, 3) array-like, optional
        Rotation matrix (orthonormal, det +1) from model to world frame; default identity.
    near_field : bool, default=False
        False: the far-field amplitude ``F_i(r_hat)``.  True: ``p_i(x) r e^{+ikr}`` from
        :meth:`AcousticTransfer.pressure`, which tends to ``F_i`` far away and includes the
        near field, so the caller's ``1/r`` and delay stay the same (needs r > radius_m).

    Returns
    -------
    transfer_values : complex ndarray of shape (n_modes,)
        Multiply the modal displacement (``synthesize_impacts(..., quantity='displacement',
        mode_transfer=transfer_values)``), divide by ``distance_m``, delay by
        ``distance_m / speed_of_sound_m_s``: pressure in Pa (tier 'none': s^-2).
    distance_m : float
    """
    if not isinstance(transfer, AcousticTransfer):
        raise RadiationError(f"transfer must be an AcousticTransfer; got {type(transfer).__name__}")
    listener = _vector3("listener_position_m", listener_position_m)
    position = _vector3("object_position_m", object_position_m)
    if object_rotation is None:
        rotation = np.eye(3)
    else:
        rotation = np.asarray(object_rotation, dtype=np.float64)
        if rotation.shape != (3, 3) or not np.all(np.isfinite(rotation)):
            raise RadiationError(f"object_rotation must be a finite (3, 3) matrix; got shape {np.shape(object_rotation)}")
        if np.max(np.abs(rotation.T @ rotation - np.eye(3))) > 1e-6 or np.linalg.det(rotation) < 0:
            raise RadiationError("object_rotation must be a rotation matrix (R^T R = I within 1e-6, det R = +1)")
    center_world = position + rotation @ transfer.center_m
    offset = listener - center_world
    distance = float(np.linalg.norm(offset))
    if not distance > 0:
        raise RadiationError("listener_position_m coincides with the object's centre; the transfer is undefined there")
    local = rotation.T @ offset
    if near_field:
        k = transfer.wavenumbers_rad_m
        values = transfer.pressure(transfer.center_m + local)[0] * distance * np.exp(1j * k * distance)
    else:
        values = transfer.far_field(local / distance)[0]
    return values, distance


def _vector3(name: str, value: Any) -> np.ndarray:
    x = np.asarray(value, dtype=np.float64)
    if x.shape != (3,) or not np.all(np.isfinite(x)):
        raise RadiationError(f"{name} must be a finite 3-vector; got {value!r}")
    return x


# ----------------------------------------------------------------------------- analytic spheres


def _sphere_args(radius_m, frequency_hz, speed_of_sound_m_s, air_density_kg_m3, kind):
    if kind not in ("pulsating", "oscillating"):
        raise RadiationError(f"kind must be 'pulsating' or 'oscillating'; got {kind!r}")
    a = _check_positive("radius_m", radius_m)
    omega = 2.0 * np.pi * _check_positive("frequency_hz", frequency_hz)
    c = _check_positive("speed_of_sound_m_s", speed_of_sound_m_s)
    rho = _check_positive("air_density_kg_m3", air_density_kg_m3)
    return a, omega, omega / c, rho


def sphere_pressure(
    points_m: np.ndarray,
    *,
    kind: str,
    radius_m: float,
    frequency_hz: float,
    displacement_m: float | np.ndarray = 1.0,
    speed_of_sound_m_s: float = SPEED_OF_SOUND_M_S,
    air_density_kg_m3: float = AIR_DENSITY_KG_M3,
) -> np.ndarray:
    """Exact pressure radiated by a sphere of radius a centred at the origin (e^{+iwt}).

    ``kind='pulsating'``: uniform radial displacement ``u`` (scalar ``displacement_m``),
    ``dp/dr(a) = rho0 w^2 u``::

        p = -rho0 w^2 u a^2 e^{-ik(r-a)} / ((1 + ika) r)

    ``kind='oscillating'``: rigid translation by the vector ``U = displacement_m``, normal
    displacement ``U . r_hat``::

        p = -B (U_hat . r_hat) e^{-ikr} (1 + ikr) / r^2,   B = rho0 w^2 |U| a^3 e^{ika} / (2 + 2ika - (ka)^2)

    (Kinsler et al., *Fundamentals of Acoustics*, 4th ed., ch. 7, pulsating sphere;
    Pierce, *Acoustics*, ch. 4, radially and transversely oscillating spheres; signs for
    the e^{+iwt} convention).

    Parameters
    ----------
    points_m : ndarray of shape (n, 3), each with r >= radius_m
    kind : {'pulsating', 'oscillating'}
    radius_m, frequency_hz : float > 0
    displacement_m : float (pulsating) or (3,) array (oscillating), metres

    Returns
    -------
    complex ndarray of shape (n,), Pa
    """
    a, omega, k, rho = _sphere_args(radius_m, frequency_hz, speed_of_sound_m_s, air_density_kg_m3, kind)
    x = np.atleast_2d(np.asarray(points_m, dtype=np.float64))
    if x.ndim != 2 or x.shape[1] != 3 or not np.all(np.isfinite(x)):
        raise RadiationError(f"points_m must be finite, of shape (n, 3); got shape {np.shape(points_m)}")
    r = np.linalg.norm(x, axis=1)
    if np.any(r < a * (1 - 1e-9)):
        raise RadiationError(f"points_m must lie on or outside the sphere (radius_m={a:g})")
    if kind == "pulsating":
        u = float(displacement_m)
        return -rho * omega**2 * u * a**2 * np.exp(-1j * k * (r - a)) / ((1.0 + 1j * k * a) * r)
    vec = _vector3("displacement_m", displacement_m)
    amp = float(np.linalg.norm(vec))
    if amp == 0:
        return np.zeros(x.shape[0], dtype=np.complex128)
    cos = (x @ (vec / amp)) / r
    b = rho * omega**2 * amp * a**3 * np.exp(1j * k * a) / (2.0 + 2j * k * a - (k * a) ** 2)
    return -b * cos * np.exp(-1j * k * r) * (1.0 + 1j * k * r) / r**2


def sphere_far_field(
    directions: np.ndarray,
    *,
    kind: str,
    radius_m: float,
    frequency_hz: float,
    displacement_m: float | np.ndarray = 1.0,
    speed_of_sound_m_s: float = SPEED_OF_SOUND_M_S,
    air_density_kg_m3: float = AIR_DENSITY_KG_M3,
) -> np.ndarray:
    """Far-field pattern ``F = lim r e^{ikr} p`` of :func:`sphere_pressure`, Pa m, shape (n,).

    Pulsating: ``F = -rho0 w^2 u a^2 e^{ika} / (1 + ika)`` (-> ``-rho0 w^2 Q / 4 pi``,
    ``Q = 4 pi a^2 u``, as ka -> 0).  Oscillating: ``F = -i k B (U_hat . r_hat)`` (-> ``-i k
    rho0 w^2 (3/2) V U . r_hat / 4 pi`` with V the sphere's volume: 3/2 of the compact
    tier's dipole, the difference being the added mass).
    """
    a, omega, k, rho = _sphere_args(radius_m, frequency_hz, speed_of_sound_m_s, air_density_kg_m3, kind)
    d = _check_directions(directions)
    if kind == "pulsating":
        u = float(displacement_m)
        return np.full(d.shape[0], -rho * omega**2 * u * a**2 * np.exp(1j * k * a) / (1.0 + 1j * k * a))
    vec = _vector3("displacement_m", displacement_m)
    b = rho * omega**2 * a**3 * np.exp(1j * k * a) / (2.0 + 2j * k * a - (k * a) ** 2)
    return -1j * k * b * (d @ vec)
