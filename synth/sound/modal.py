"""FEM modal analysis of linear (4-node) and quadratic (10-node) tetrahedral meshes (paper section 3.2, eqs. 1-4).

Pipeline, as in scikit-fem: :func:`lame_parameters` -> :func:`assemble_stiffness`
and :func:`assemble_mass` (vectorized over elements, COO -> CSR once) ->
:func:`solve_generalized_eigenproblem` (shift-invert Lanczos, K phi = w^2 M phi)
-> :func:`modal_model` (rigid modes dropped, band selection, damping).

Scaling.  For a fixed shape and Poisson ratio, K is proportional to E*L and M to
rho*L^3 (L the bounding-box diagonal), so w^2 = lambda_ref * E / (rho * L^2) and the
mass-normalized modes scale as phi = phi_ref / sqrt(rho * L^3).  One eigensolve of
the reference problem (E = 1, rho = 1, L = 1) per (mesh, nu) therefore serves every
material with that nu and every physical size exactly; it is cached on disk.

Element order.  ``order=1`` (the default) uses constant-strain 4-node tets; ``order=2`` the 10-node
tets of :mod:`synth.geometry.quadratic` (mid-edge nodes, curved onto smooth boundaries), assembled
over the same tet mesh: straight elements with the 4-point rule for the stiffness (exact: the
strains are linear) and the exact consistent mass; curved ones with a 64-point rule (degree 7: exact
for the mass, whose det J is cubic, and for the polynomial part of the stiffness).  The reference
length L is the corner vertices' bounding-box diagonal for both orders, so ``size_m`` means the
same object, and the rescaling stays exact.

Damping.  Rayleigh, C = alpha*K + beta*M (see :mod:`synth.materials`), so
zeta_i = (alpha*w_i + beta/w_i)/2.  Modes with zeta_i >= 1 do not oscillate and are
dropped (their count is reported as ``overdamped_dropped``).
"""

from __future__ import annotations

import ctypes
import dataclasses
import math
import os
import sys
import warnings
import weakref
from collections.abc import Callable
from functools import cached_property
from pathlib import Path

import numpy as np
import trimesh
import scipy.linalg
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..cache import MemoryCache, atomic_save_npz, cache_root, content_hash, load_npz
from ..errors import ConfigError, ModalError, ModeBudgetWarning, NoAudibleModesWarning
from ..presets import load_preset
from ..materials import Material, damping_ratio, get_material
from ..geometry.tetmesh import TetMesh, tet_signed_volumes
from ..geometry.quadratic import P2_EDGES, as_order, p2_shape_functions, tet_quadrature

__all__ = [
    "lame_parameters",
    "shape_function_gradients",
    "assemble_stiffness",
    "assemble_mass",
    "solve_generalized_eigenproblem",
    "ShiftedFactorization",
    "factorize_shifted",
    "FACTORIZATION_METHODS",
    "DEFAULT_FACTORIZATION",
    "normalize_mode_signs",
    "ReferenceModes",
    "reference_modes",
    "count_reference_modes",
    "ModeCounter",
    "count_modes",
    "ModalModel",
    "modal_model",
    "DEFAULT_MODE_BUDGET",
    "DEFAULT_MIN_FREQ_HZ",
    "DEFAULT_MAX_FREQ_HZ",
]

#: The `default` preset's mode_budget (configs/presets/default.yaml): one default for the knob everywhere.
DEFAULT_MODE_BUDGET = load_preset("default").mode_budget
DEFAULT_MIN_FREQ_HZ = 20.0
DEFAULT_MAX_FREQ_HZ = 20_000.0
#: Problems with at most this many DOFs are solved densely (LAPACK) when method='auto'.
DENSE_MAX_DOFS = 600
_CACHE_VERSION = "modal-ref-v2"  # v2: mode signs normalized
#: Eigenvalues below this fraction of the (diagonal-normalized) spectrum scale count as rigid.
_RIGID_TOL = 1e-9
#: The shift of the shift-invert Lanczos iteration, in diagonal-scaled units (below every eigenvalue of a free body).
_SIGMA = -1e-7
#: :func:`factorize_shifted`'s methods: 'auto' is 'pardiso' when pypardiso and MKL load, else 'splu'.
FACTORIZATION_METHODS = ("auto", "pardiso", "splu")
#: The factorization the eigensolves use unless told otherwise: PARDISO when it loads (2.7-10x faster eigensolves
#: at 10k-100k DOFs, docs/bench/factorization.md), splu otherwise. ARPACK's eigenvector signs follow its iteration
#: history, so every solve normalizes them (:func:`normalize_mode_signs`): both factorizations then give the same
#: modes to about 1e-8, where before 12 of the 38 reference solves of the audio-digest clips came out of PARDISO
#: with 2-25 of their 100 modes flipped (and transfer='none' audio follows the signs).
DEFAULT_FACTORIZATION = "auto"
#: Seed of the fixed random direction that :func:`normalize_mode_signs` projects every mode onto.
_SIGN_SEED = 20170101
#: At most this many elastic modes in the first eigensolve request (then 2x, 4x, ... while the band needs more).
_FIRST_REQUEST_MODES = 100
_MEMORY = MemoryCache(32)
_SURFACE_LOOKUPS = MemoryCache(64)  # (mesh hash, shapes) -> ModalModel.surface_lookup


def lame_parameters(youngs_modulus_pa: float, poisson_ratio: float) -> tuple[float, float]:
    """Lame's first parameter lambda and the shear modulus mu (Pa) from E and nu."""
    if not youngs_modulus_pa > 0:
        raise ValueError(f"youngs_modulus_pa must be > 0; got {youngs_modulus_pa!r}")
    if not -1.0 < poisson_ratio < 0.5:
        raise ValueError(f"poisson_ratio must be in (-1, 0.5); got {poisson_ratio!r}")
    lam = youngs_modulus_pa * poisson_ratio / ((1.0 + poisson_ratio) * (1.0 - 2.0 * poisson_ratio))
    mu = youngs_modulus_pa / (2.0 * (1.0 + poisson_ratio))
    return lam, mu


def shape_function_gradients(vertices: np.ndarray, tets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Constant gradients of the four linear shape functions and tet volumes.

    Returns
    -------
    gradients : ndarray of shape (n_tets, 4, 3)
    volumes : ndarray of shape (n_tets,), positive for positively oriented tets
    """
    p = vertices[tets]
    edges = p[:, 1:, :] - p[:, :1, :]  # (m, 3 edges, 3 coords)
    volumes = np.linalg.det(edges) / 6.0
    if np.any(volumes <= 0):
        raise ModalError(f"{int(np.sum(volumes <= 0))} tets have non-positive volume")
    # rows of inv(J) with J[:, :, c] = edge c are the gradients of N1..N3
    inv_j = np.linalg.inv(np.transpose(edges, (0, 2, 1)))
    gradients = np.concatenate([-inv_j.sum(axis=1, keepdims=True), inv_j], axis=1)
    return gradients, volumes


# ---------------------------------------------------------------------------------- 10-node (quadratic) tets

#: Elements per block of the quadratic assembly (30 x 30 element matrices: bounds the memory).
_P2_CHUNK = 2048
#: Quadrature degree for curved 10-node tets (det J is cubic: the mass integrand has degree 7).
_P2_CURVED_DEGREE = 7


def _p2_straight(x: np.ndarray) -> np.ndarray:
    """Which 10-node tets ``x (m, 10, 3)`` have every mid-node at its edge's midpoint (to 1e-10 of the edge)."""
    a, b = P2_EDGES[:, 0], P2_EDGES[:, 1]
    off = np.linalg.norm(x[:, 4:] - (x[:, a] + x[:, b]) / 2.0, axis=2)
    return np.all(off <= 1e-10 * np.linalg.norm(x[:, b] - x[:, a], axis=2), axis=1)


def _p2_quadrature_data(x: np.ndarray, degree: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Shape values ``(q, 10)``, physical gradients ``(m, q, 10, 3)`` and weights times det J ``(m, q)``."""
    points, weights = tet_quadrature(degree)
    values, ref_grads = p2_shape_functions(points)
    jac = np.einsum("mai,qac->mqic", x, ref_grads)  # J[i, c] = dx_i / dxi_c
    det = np.linalg.det(jac)
    if np.any(det <= 0):
        raise ModalError(f"{int(np.sum(np.any(det <= 0, axis=1)))} quadratic tets have a non-positive Jacobian")
    grads = np.einsum("qac,mqcj->mqaj", ref_grads, np.linalg.inv(jac))
    return values, grads, det * weights[None, :]


def _p2_blocks(vertices: np.ndarray, tets: np.ndarray):
    """``(element ids, node coordinates (m, 10, 3), straight)`` per block of at most ``_P2_CHUNK`` tets."""
    for start in range(0, len(tets), _P2_CHUNK):
        ids = np.arange(start, min(start + _P2_CHUNK, len(tets)))
        x = vertices[tets[ids]]
        straight = _p2_straight(x)
        for mask, is_straight in ((straight, True), (~straight, False)):
            if mask.any():
                yield ids[mask], x[mask], is_straight


def _p2_assemble(tets: np.ndarray, blocks, n_dofs: int) -> sp.csr_matrix:
    total = sp.csr_matrix((n_dofs, n_dofs))
    for ids, element_matrices in blocks:
        dofs = (3 * tets[ids][:, :, None] + np.arange(3)[None, None, :]).reshape(len(ids), 30)
        rows = np.repeat(dofs, 30, axis=1).ravel()
        cols = np.tile(dofs, (1, 30)).ravel()
        total = total + sp.coo_matrix((element_matrices.ravel(), (rows, cols)), shape=(n_dofs, n_dofs)).tocsr()
    total.sum_duplicates()
    return total


def _p2_stiffness_blocks(vertices, tets, lam, mu):
    eye = np.eye(3)[None, None, :, None, :]
    for ids, x, straight in _p2_blocks(vertices, tets):
        _, grads, wdet = _p2_quadrature_data(x, 2 if straight else _P2_CURVED_DEGREE)
        m, q = wdet.shape
        g = grads.reshape(m, q, 30)
        outer = np.matmul(np.transpose(g * wdet[:, :, None], (0, 2, 1)), g).reshape(m, 10, 3, 10, 3)
        dot = np.einsum("maibi->mab", outer)
        ke = lam * outer + mu * np.swapaxes(outer, 2, 4) + mu * dot[:, :, None, :, None] * eye
        ke = ke.reshape(m, 30, 30)
        yield ids, (ke + np.transpose(ke, (0, 2, 1))) / 2.0


def _p2_reference_mass() -> np.ndarray:
    """``int N_a N_b`` over the reference tet (volume 1/6), exact (degree-5 rule)."""
    points, weights = tet_quadrature(5)
    values, _ = p2_shape_functions(points)
    return (values * weights[:, None]).T @ values


def _p2_mass_blocks(vertices, tets, density):
    reference = _p2_reference_mass()
    eye = np.eye(3)
    for ids, x, straight in _p2_blocks(vertices, tets):
        if straight:
            a = x[:, 1:4] - x[:, :1]
            det = np.linalg.det(a)
            if np.any(det <= 0):
                raise ModalError(f"{int(np.sum(det <= 0))} tets have non-positive volume")
            me = det[:, None, None] * reference[None]
        else:
            values, _, wdet = _p2_quadrature_data(x, _P2_CURVED_DEGREE)
            me = np.matmul(np.transpose(values[None] * wdet[:, :, None], (0, 2, 1)), values[None])
            me = (me + np.transpose(me, (0, 2, 1))) / 2.0
        me = density * np.einsum("mab,ij->maibj", me, eye)
        yield ids, me.reshape(len(ids), 30, 30)


def _element_dofs(tets: np.ndarray) -> np.ndarray:
    return (3 * tets[:, :, None] + np.arange(3)[None, None, :]).reshape(len(tets), 12)


def _assemble(tets: np.ndarray, element_matrices: np.ndarray, n_dofs: int) -> sp.csr_matrix:
    dofs = _element_dofs(tets)
    rows = np.repeat(dofs, 12, axis=1).ravel()
    cols = np.tile(dofs, (1, 12)).ravel()
    matrix = sp.coo_matrix((element_matrices.ravel(), (rows, cols)), shape=(n_dofs, n_dofs)).tocsr()
    matrix.sum_duplicates()
    return matrix


def assemble_stiffness(
    vertices: np.ndarray, tets: np.ndarray, *, youngs_modulus_pa: float, poisson_ratio: float
) -> sp.csr_matrix:
    """Global stiffness matrix K, ``(3 n_vertices, 3 n_vertices)`` CSR, DOF ``3*v + axis``.

    Element matrix of isotropic linear elasticity for constant-strain tets:
    ``K_e[a i, b j] = V (lambda g_ai g_bj + mu g_aj g_bi + mu delta_ij g_a . g_b)``.
    With ``tets`` of shape ``(n, 10)`` (quadratic tets, ``vertices`` all nodes) the same integrand is
    integrated over each element: the 4-point rule for straight tets (exact), 64 points for curved ones.
    """
    lam, mu = lame_parameters(youngs_modulus_pa, poisson_ratio)
    if tets.shape[1] == 10:
        return _p2_assemble(tets, _p2_stiffness_blocks(vertices, tets, lam, mu), 3 * len(vertices))
    g, volumes = shape_function_gradients(vertices, tets)
    outer = np.einsum("mai,mbj->maibj", g, g)
    dot = np.einsum("mak,mbk->mab", g, g)
    ke = lam * outer + mu * np.swapaxes(outer, 2, 4)
    ke += mu * dot[:, :, None, :, None] * np.eye(3)[None, None, :, None, :]
    ke *= volumes[:, None, None, None, None]
    return _assemble(tets, ke.reshape(len(tets), 12, 12), 3 * len(vertices))


def assemble_mass(vertices: np.ndarray, tets: np.ndarray, *, density_kg_m3: float) -> sp.csr_matrix:
    """Consistent mass matrix M: ``M_e[a i, b j] = rho V (1 + delta_ab) / 20 delta_ij``.

    Quadratic tets (``tets`` of shape ``(n, 10)``): ``M_e[a i, b j] = rho delta_ij int N_a N_b``, exact.
    """
    if not density_kg_m3 > 0:
        raise ValueError(f"density_kg_m3 must be > 0; got {density_kg_m3!r}")
    if tets.shape[1] == 10:
        return _p2_assemble(tets, _p2_mass_blocks(vertices, tets, density_kg_m3), 3 * len(vertices))
    volumes = tet_signed_volumes(vertices, tets)
    pattern = (np.ones((4, 4)) + np.eye(4)) / 20.0
    me = np.einsum("ab,ij->aibj", pattern, np.eye(3))
    me = density_kg_m3 * volumes[:, None, None, None, None] * me[None]
    return _assemble(tets, me.reshape(len(tets), 12, 12), 3 * len(vertices))


def _start_vector(n: int) -> np.ndarray:
    # deterministic, excites every DOF (ARPACK's default start vector is random)
    return np.random.default_rng(0).uniform(0.5, 1.5, size=n)


@dataclasses.dataclass(frozen=True, eq=False)
class ShiftedFactorization:
    """A factorization of the shift-invert matrix ``A = K_scaled - sigma M_scaled``.

    ``solve(b)`` returns ``A^-1 b`` for a vector ``b``; ``method`` names the factorization that ran
    ('pardiso' or 'splu') and ``fallback_reason`` says why 'auto' did not get PARDISO (None when it did,
    or when 'splu' was asked for).
    """

    solve: Callable[[np.ndarray], np.ndarray]
    method: str
    fallback_reason: str | None = None


class _PardisoNotAvailable(Exception):
    """pypardiso or the MKL library does not load here."""


class _PardisoFailed(Exception):
    """PARDISO refused the matrix (error -4, a zero or negative pivot, means not positive definite)."""


_PARDISO_MTYPE_SPD = 2  # real symmetric positive definite: Cholesky, upper triangle given
_PARDISO_MTYPE_SYMMETRIC_INDEFINITE = -2  # real symmetric indefinite: Bunch-Kaufman LDL^T (its inertia counts modes)
_PARDISO_NOT_POSITIVE_DEFINITE = -4
_MKL_THREADING_SEQUENTIAL = 1


def _load_pardiso():
    """MKL's runtime library and its ``pardiso`` function (argument types set), as pypardiso loads them.

    Raises :class:`_PardisoNotAvailable` when pypardiso does not import or MKL does not load. pypardiso
    looks for ``libmkl_rt`` by a recursive search of the whole environment at import (2 s in ours); where
    the mkl wheel put it (``<prefix>/lib``) it is named to pypardiso through ``PYPARDISO_MKL_RT`` instead.
    """
    if "PYPARDISO_MKL_RT" not in os.environ:
        found = sorted(Path(sys.prefix, "lib").glob("libmkl_rt.so*"))
        if found:
            os.environ["PYPARDISO_MKL_RT"] = str(found[0])
    try:
        import pypardiso

        solver = pypardiso.ps  # the module's own solver: MKL loaded once, argument types set
        libmkl = solver.libmkl
        # MKL's sequential threading layer: with the OpenMP layers PARDISO's results changed in the last digits
        # with what the process had loaded before (torch's libgomp), even on one thread
        set_layer = getattr(libmkl, "MKL_Set_Threading_Layer", None)
        if set_layer is not None:
            set_layer(_MKL_THREADING_SEQUENTIAL)
        return libmkl, solver._mkl_pardiso
    except (ImportError, OSError, AttributeError) as exc:
        raise _PardisoNotAvailable(f"pypardiso or MKL does not load: {exc}") from exc


class _PardisoCholesky:
    """Sparse Cholesky factorization of a symmetric positive definite matrix by MKL PARDISO.

    pypardiso loads MKL's ``mkl_rt``; the PARDISO calls are made here, with a handle of our own, so that
    the matrix is given once (its upper triangle, zero-based) and each solve is one phase-33 call, without
    pypardiso's per-solve matrix comparison and index copies. Settings (``iparm``, one-based in MKL's
    documentation): own values (1), sequential nested-dissection ordering (2 = 2, the same ordering
    whatever the thread count), no iterative refinement (8 = 0: PARDISO's default of two refinement
    steps makes each solve a slightly different operator, which cost the Lanczos eigenvectors four
    digits in our measurements), zero-based indices (35 = 1). MKL runs single-threaded (its sequential
    layer, and one thread inside each call), as SuperLU does, so the result does not depend on the
    machine's core count nor on the OpenMP runtime the process loaded first.
    """

    def __init__(self, matrix: sp.spmatrix, *, matrix_type: int = _PARDISO_MTYPE_SPD):
        libmkl, pardiso = _load_pardiso()
        upper = sp.triu(matrix, format="csr")
        upper.sum_duplicates()
        upper.sort_indices()
        self._mtype = int(matrix_type)
        if self._mtype == _PARDISO_MTYPE_SPD and (upper.dtype != np.float64 or not np.all(upper.diagonal() > 0)):
            # also keeps empty rows (which crash PARDISO) away from it
            raise _PardisoFailed("the matrix has a diagonal entry that is not positive (not positive definite)")
        if self._mtype != _PARDISO_MTYPE_SPD and (upper.dtype != np.float64 or not np.all(upper.diagonal() != 0)):
            raise _PardisoFailed("the matrix has a zero diagonal entry (PARDISO needs every diagonal entry stored)")
        self.n = upper.shape[0]
        self._data = np.ascontiguousarray(upper.data, dtype=np.float64)
        self._indptr = np.ascontiguousarray(upper.indptr, dtype=np.int32)
        self._indices = np.ascontiguousarray(upper.indices, dtype=np.int32)
        self._pardiso = pardiso
        self._set_threads = getattr(libmkl, "MKL_Set_Num_Threads_Local", None)
        self._pt = np.zeros(64, dtype=np.int64)  # PARDISO's internal handle: 64 pointers, zero before the first call
        self._iparm = np.zeros(64, dtype=np.int32)
        self._iparm[0] = 1  # own settings below, the rest PARDISO's defaults
        self._iparm[1] = 2  # nested dissection (METIS), sequential
        self._iparm[7] = 0  # no iterative refinement
        self._iparm[34] = 1  # zero-based indexing
        self._perm = np.zeros(0, dtype=np.int32)
        self._factorized = False
        self._call(12, np.zeros(self.n))  # analysis and numerical factorization
        self._factorized = True
        weakref.finalize(self, _PardisoCholesky._release, self._pardiso, self._pt, self._iparm, self.n, self._mtype)

    @property
    def inertia(self) -> tuple[int, int, int]:
        """(positive, negative, perturbed) pivot counts of the LDL^T factorization (``iparm`` 22, 23, 14)."""
        return int(self._iparm[21]), int(self._iparm[22]), int(self._iparm[13])

    def _call(self, phase: int, rhs: np.ndarray) -> np.ndarray:
        rhs = np.ascontiguousarray(rhs, dtype=np.float64)
        x = np.zeros_like(rhs)
        error = ctypes.c_int32(0)
        i32 = ctypes.POINTER(ctypes.c_int32)
        f64 = ctypes.POINTER(ctypes.c_double)
        previous = self._set_threads(1) if self._set_threads is not None else None
        try:
            self._pardiso(
                self._pt.ctypes.data_as(ctypes.POINTER(ctypes.c_int64)), ctypes.byref(ctypes.c_int32(1)),
                ctypes.byref(ctypes.c_int32(1)), ctypes.byref(ctypes.c_int32(self._mtype)),
                ctypes.byref(ctypes.c_int32(phase)), ctypes.byref(ctypes.c_int32(self.n)),
                self._data.ctypes.data_as(f64), self._indptr.ctypes.data_as(i32), self._indices.ctypes.data_as(i32),
                self._perm.ctypes.data_as(i32), ctypes.byref(ctypes.c_int32(1)), self._iparm.ctypes.data_as(i32),
                ctypes.byref(ctypes.c_int32(0)), rhs.ctypes.data_as(f64), x.ctypes.data_as(f64), ctypes.byref(error),
            )
        finally:
            if previous is not None:
                self._set_threads(previous)
        if error.value != 0:
            if not self._factorized:
                _PardisoCholesky._release(self._pardiso, self._pt, self._iparm, self.n, self._mtype)
            what = " (not positive definite)" if error.value == _PARDISO_NOT_POSITIVE_DEFINITE else ""
            raise _PardisoFailed(f"PARDISO error {error.value}{what}")
        return x

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        rhs = np.asarray(rhs, dtype=np.float64)
        if rhs.shape != (self.n,):
            rhs = rhs.reshape(self.n)  # ARPACK's operator passes (n,) or (n, 1)
        return self._call(33, rhs)

    @staticmethod
    def _release(pardiso, pt, iparm, n, mtype=_PARDISO_MTYPE_SPD):
        if not np.any(pt):
            return
        error = ctypes.c_int32(0)
        i32 = ctypes.POINTER(ctypes.c_int32)
        dummy = np.zeros(1)
        zero = np.zeros(1, dtype=np.int32)
        pardiso(
            pt.ctypes.data_as(ctypes.POINTER(ctypes.c_int64)), ctypes.byref(ctypes.c_int32(1)),
            ctypes.byref(ctypes.c_int32(1)), ctypes.byref(ctypes.c_int32(mtype)),
            ctypes.byref(ctypes.c_int32(-1)), ctypes.byref(ctypes.c_int32(n)),
            dummy.ctypes.data_as(ctypes.POINTER(ctypes.c_double)), zero.ctypes.data_as(i32), zero.ctypes.data_as(i32),
            zero.ctypes.data_as(i32), ctypes.byref(ctypes.c_int32(1)), iparm.ctypes.data_as(i32),
            ctypes.byref(ctypes.c_int32(0)), dummy.ctypes.data_as(ctypes.POINTER(ctypes.c_double)),
            dummy.ctypes.data_as(ctypes.POINTER(ctypes.c_double)), ctypes.byref(error),
        )
        pt[:] = 0


def factorize_shifted(
    k_scaled: sp.spmatrix, m_scaled: sp.spmatrix, *, sigma: float = _SIGMA, method: str = "auto"
) -> ShiftedFactorization:
    """Factorize ``K_scaled - sigma M_scaled`` for the shift-invert solve.

    With ``sigma`` below the spectrum (the default) the matrix is symmetric positive definite, and
    'auto' factorizes it by MKL PARDISO's sparse Cholesky (pypardiso) when that loads; SciPy's
    ``splu`` (SuperLU) when pypardiso or MKL is missing, or when PARDISO refuses the matrix as not
    positive definite (a shift above the lowest eigenvalue, say). 'pardiso' raises
    :class:`ModalError` instead of falling back; 'splu' is the SciPy path alone. Both give the
    same eigenvalues to about 1e-11 relative and the same mode shapes (their signs normalized by
    :func:`normalize_mode_signs`); PARDISO factorizes 5-25x faster on problems of
    10k-100k DOFs (benchmarks/bench_factorization.py).
    """
    if method not in FACTORIZATION_METHODS:
        raise ValueError(f"method must be one of {FACTORIZATION_METHODS}; got {method!r}")
    matrix = (k_scaled - sigma * m_scaled).tocsc()
    reason = None
    if method in ("auto", "pardiso"):
        try:
            return ShiftedFactorization(_PardisoCholesky(matrix).solve, "pardiso")
        except (_PardisoNotAvailable, _PardisoFailed) as exc:
            if method == "pardiso":
                raise ModalError(f"PARDISO factorization failed: {exc}") from exc
            reason = str(exc)
    return ShiftedFactorization(spla.splu(matrix).solve, "splu", reason)


def _resolved_factorization(method: str) -> str:
    """The factorization that :func:`factorize_shifted` will try first for ``method``."""
    if method not in FACTORIZATION_METHODS:
        raise ValueError(f"factorization_method must be one of {FACTORIZATION_METHODS}; got {method!r}")
    if method != "auto":
        return method
    try:
        _load_pardiso()
    except _PardisoNotAvailable:
        return "splu"
    return "pardiso"


def _scaled(stiffness: sp.spmatrix, mass: sp.spmatrix) -> tuple[sp.csc_matrix, sp.csc_matrix, float, float]:
    """K and M divided by their mean diagonals (CSC), and those means."""
    k_diag = float(stiffness.diagonal().mean())
    m_diag = float(mass.diagonal().mean())
    if not (math.isfinite(k_diag) and math.isfinite(m_diag) and k_diag > 0 and m_diag > 0):
        raise ModalError(f"stiffness/mass diagonals are not positive finite (means {k_diag!r}, {m_diag!r})")
    return (stiffness / k_diag).tocsc(), (mass / m_diag).tocsc(), k_diag, m_diag


def solve_generalized_eigenproblem(
    stiffness: sp.spmatrix,
    mass: sp.spmatrix,
    *,
    n_eigenpairs: int,
    method: str = "auto",
    factorization=None,
    factorization_method: str = DEFAULT_FACTORIZATION,
) -> tuple[np.ndarray, np.ndarray]:
    """The ``n_eigenpairs`` smallest eigenpairs of K phi = lambda M phi, M-orthonormal.

    The problem is first scaled by the mean diagonals of K and M so that the shift
    of the shift-invert Lanczos iteration (``sigma = -1e-7`` in scaled units, below
    every eigenvalue of a free body) means the same for a 1 mm ceramic chip in SI
    units as for a 10 m foam block.

    Parameters
    ----------
    stiffness, mass : sparse matrices of shape (n, n)
    n_eigenpairs : int >= 1
    method : {'auto', 'sparse', 'dense'}, default='auto'
        'auto' is dense up to ``DENSE_MAX_DOFS`` DOFs.
    factorization : ShiftedFactorization or an object with ``solve(b)``, optional
        A factorization of ``K_scaled - sigma M_scaled`` to reuse (sparse path only).
    factorization_method : {'auto', 'pardiso', 'splu'}, default=DEFAULT_FACTORIZATION ('auto')
        How to factorize when ``factorization`` is not given: see :func:`factorize_shifted`
        ('auto' is PARDISO when it loads, splu otherwise).

    Returns
    -------
    eigenvalues : ndarray of shape (k,), ascending (w^2 in the units of K/M)
    eigenvectors : ndarray of shape (n, k), with ``phi.T @ M @ phi = I``
    """
    n = stiffness.shape[0]
    if stiffness.shape != (n, n) or mass.shape != (n, n):
        raise ValueError(f"stiffness and mass must be square and equal in shape; got {stiffness.shape}, {mass.shape}")
    if n_eigenpairs < 1:
        raise ValueError(f"n_eigenpairs must be >= 1; got {n_eigenpairs}")
    if method not in ("auto", "sparse", "dense"):
        raise ValueError(f"method must be 'auto', 'sparse' or 'dense'; got {method!r}")
    if factorization_method not in FACTORIZATION_METHODS:
        raise ValueError(f"factorization_method must be one of {FACTORIZATION_METHODS}; got {factorization_method!r}")
    k_scaled, m_scaled, k_diag, m_diag = _scaled(stiffness, mass)
    k = min(n_eigenpairs, n)
    if method == "dense" or (method == "auto" and n <= DENSE_MAX_DOFS) or k >= n - 1:
        values, vectors = scipy.linalg.eigh(k_scaled.toarray(), m_scaled.toarray(), subset_by_index=[0, k - 1])
    else:
        sigma = _SIGMA
        if factorization is None:
            factorization = factorize_shifted(k_scaled, m_scaled, sigma=sigma, method=factorization_method)
        op_inv = spla.LinearOperator((n, n), matvec=factorization.solve, dtype=np.float64)
        try:
            values, vectors = spla.eigsh(
                k_scaled, k=k, M=m_scaled, sigma=sigma, which="LM", OPinv=op_inv, v0=_start_vector(n),
                ncv=min(n, max(2 * k + 1, k + 32)), tol=1e-12, maxiter=max(1000, 20 * k),
            )
        except spla.ArpackNoConvergence as exc:
            raise ModalError(f"eigensolver did not converge for {k} modes of a {n}-DOF problem") from exc
        order = np.argsort(values)
        values, vectors = values[order], vectors[:, order]
    if not np.all(np.isfinite(values)) or not np.all(np.isfinite(vectors)):
        raise ModalError("eigensolver returned non-finite values")
    # M-orthonormalize (Lanczos leaves ~1e-10 coupling inside clusters of equal eigenvalues)
    gram = vectors.T @ (m_scaled @ vectors)
    if np.max(np.abs(gram - np.eye(len(values)))) > 1e-13:
        chol = np.linalg.cholesky(gram)
        vectors = scipy.linalg.solve_triangular(chol, vectors.T, lower=True).T
    vectors = normalize_mode_signs(vectors / math.sqrt(m_diag))
    return values * (k_diag / m_diag), vectors


def normalize_mode_signs(vectors: np.ndarray) -> np.ndarray:
    """Each column times +-1 so that its projection on a fixed random direction is positive.

    An eigenvector's sign is arbitrary (ARPACK's follows its iteration history, so it changes with the
    factorization). A random direction (seeded, one per DOF count) is orthogonal to no mode but with
    probability zero, and the projection is of order ``|phi| / sqrt(n)``, far above the 1e-8 by which
    two solvers' modes differ, so the choice is stable; a projection that is exactly zero keeps the sign.
    """
    direction = np.random.default_rng(_SIGN_SEED).standard_normal(vectors.shape[0])
    signs = np.where(direction @ vectors < 0, -1.0, 1.0)
    return vectors * signs[None, :]


def _count_rigid(values_scaled: np.ndarray) -> int:
    return int(np.sum(values_scaled < _RIGID_TOL))


@dataclasses.dataclass(frozen=True, eq=False)
class ReferenceModes:
    """Elastic modes of the reference problem: E = 1 Pa, rho = 1 kg/m^3, bbox diagonal 1 m.

    Attributes
    ----------
    eigenvalues : ndarray of shape (n_modes,)
        Dimensionless w^2 (multiply by E / (rho L^2) for rad^2/s^2), ascending.
    mode_shapes : ndarray of shape (3 n_vertices, n_modes)
        Mass-normalized in the reference problem.
    complete_through : float
        Every elastic eigenvalue <= this is in ``eigenvalues`` (inf when all were computed).
    rigid_modes_dropped : int
    """

    eigenvalues: np.ndarray
    mode_shapes: np.ndarray
    complete_through: float
    rigid_modes_dropped: int
    poisson_ratio: float
    mesh_hash: str
    #: The disk-cache key of this solve (mesh, Poisson ratio, request size, solver): what identifies these exact
    #: mode shapes, e.g. for the cached radiation tier (:mod:`synth.sound.transfer_cache`).
    cache_key: str = ""


def _reference_geometry(mesh: TetMesh) -> tuple[np.ndarray, np.ndarray, float]:
    # the corner vertices' bounding box (the quadratic mesh's corners come first): one L for both orders
    corners = mesh.vertices[: getattr(mesh, "n_corners", mesh.n_vertices)]
    lo, hi = corners.min(axis=0), corners.max(axis=0)
    center = (lo + hi) / 2.0
    diagonal = float(np.linalg.norm(hi - lo))
    if not diagonal > 0:
        raise ModalError("mesh has zero extent")
    return (mesh.vertices - center) / diagonal, center, diagonal


def reference_modes(
    mesh: TetMesh,
    *,
    poisson_ratio: float,
    max_eigenvalue: float = math.inf,
    max_modes: int = DEFAULT_MODE_BUDGET,
    min_eigenvalue: float = 0.0,
    method: str = "auto",
    factorization_method: str = DEFAULT_FACTORIZATION,
    cache: bool = True,
    cache_dir: str | Path | None = None,
    order: int | None = None,
) -> tuple[ReferenceModes, bool]:
    """Reference modes covering ``[0, max_eigenvalue]``, or the first ones when the budget stops it.

    The solve asks for ``K = 6 + min(max_modes, 100)`` eigenpairs and, while that falls short of the band
    with fewer than ``max_modes`` modes above ``min_eigenvalue``, for ``2K, 4K, ...`` (one sparse
    factorization, :func:`factorize_shifted` with ``factorization_method``, serves them all).  Each
    ``K`` is its own cache entry, so the result for a request never depends on which other requests
    ran before it (same bytes for the same clip whatever the order or worker count); PARDISO's and
    splu's results have entries of their own.  Returns the modes and whether the budget cut the band short.

    Before its first sparse eigensolve, one symmetric-indefinite factorization counts the modes below
    ``max_eigenvalue`` (Sylvester's inertia, as :class:`ModeCounter` does), and the requests that could not
    stop the doubling (too few modes to reach the band edge, with a margin of ``1e-6`` relative, and fewer
    than ``max_modes``) are skipped: the same request, so the same cache entry and bytes, as walking up from
    ``K``, without solving the smaller ones.

    ``order`` (1 or 2; default: the mesh's own, 1 for a TetMesh) picks linear or quadratic tets; the
    quadratic mesh's hash (a different cache key) and its nodes are used throughout.
    """
    mesh = as_order(mesh, order)
    if not -1.0 < poisson_ratio < 0.5:
        raise ValueError(f"poisson_ratio must be in (-1, 0.5); got {poisson_ratio!r}")
    n_dofs = 3 * mesh.n_vertices
    stiffness = mass = factorization = None
    use_dense = method == "dense" or (method == "auto" and n_dofs <= DENSE_MAX_DOFS)
    # the first request is bounded, so that a large safety budget costs nothing where the band needs few modes
    n_request = min(n_dofs, 6 + min(max_modes, _FIRST_REQUEST_MODES))
    solver = "dense" if use_dense else _resolved_factorization(factorization_method)
    counted = use_dense
    while True:
        key_parts = (_CACHE_VERSION, mesh.content_hash, float(poisson_ratio), int(n_request), use_dense)
        # PARDISO's modes differ from splu's in the last digits: each solver has its own entries
        key = content_hash(*key_parts, solver)
        path = cache_root(cache_dir) / "modal" / f"{key}.npz"
        entry = (_MEMORY.get(str(path)) or load_npz(path, mmap=True)) if cache else None
        if entry is None and not counted:
            counted = True
            vertices, _, _ = _reference_geometry(mesh)
            stiffness = assemble_stiffness(vertices, mesh.tets, youngs_modulus_pa=1.0, poisson_ratio=poisson_ratio)
            mass = assemble_mass(vertices, mesh.tets, density_kg_m3=1.0)
            first_useful = _first_request_that_may_stop(stiffness, mass, n_request=n_request, n_dofs=n_dofs,
                                                        max_eigenvalue=max_eigenvalue, max_modes=max_modes,
                                                        factorization_method=factorization_method)
            if first_useful != n_request:
                n_request = first_useful
                continue
        if entry is not None:
            _MEMORY.put(str(path), entry)
            ref = ReferenceModes(
                entry["eigenvalues"], entry["mode_shapes"], float(entry["complete_through"]),
                int(entry["rigid_modes_dropped"]), float(poisson_ratio), mesh.content_hash, key,
            )
        else:
            if stiffness is None:
                vertices, _, _ = _reference_geometry(mesh)
                stiffness = assemble_stiffness(vertices, mesh.tets, youngs_modulus_pa=1.0, poisson_ratio=poisson_ratio)
                mass = assemble_mass(vertices, mesh.tets, density_kg_m3=1.0)
            if factorization is None and not use_dense:
                k_scaled, m_scaled, _, _ = _scaled(stiffness, mass)
                factorization = factorize_shifted(k_scaled, m_scaled, method=factorization_method)
            values, vectors = solve_generalized_eigenproblem(
                stiffness, mass, n_eigenpairs=n_request, method="dense" if use_dense else "sparse",
                factorization=factorization,
            )
            n_rigid = _count_rigid(values * (float(mass.diagonal().mean()) / float(stiffness.diagonal().mean())))
            elastic_values, elastic_vectors = values[n_rigid:], vectors[:, n_rigid:]
            all_found = n_request >= n_dofs - 1
            complete = math.inf if all_found else float(elastic_values[-1]) if len(elastic_values) else 0.0
            ref = ReferenceModes(elastic_values, elastic_vectors, complete, n_rigid, float(poisson_ratio), mesh.content_hash,
                                 key)
            if n_rigid != 6:
                warnings.warn(
                    f"found {n_rigid} rigid-body modes, expected 6 for one free body "
                    "(a multiple of 6 means several disconnected parts)",
                    stacklevel=2,
                )
            if cache:
                atomic_save_npz(
                    path, eigenvalues=ref.eigenvalues, mode_shapes=ref.mode_shapes,
                    complete_through=np.float64(ref.complete_through), rigid_modes_dropped=np.int64(n_rigid),
                )
        if ref.complete_through >= max_eigenvalue:
            return ref, False
        in_band = int(np.sum(ref.eigenvalues >= min_eigenvalue))
        if in_band >= max_modes:
            return ref, True
        if n_request >= n_dofs:
            return ref, False
        n_request = min(n_dofs, 2 * n_request)


#: How far below ``max_eigenvalue`` the modes are counted for skipping requests: an eigenvalue that close to
#: the band edge (the eigensolver's are good to about 1e-10 relative) cannot make a skipped request stop.
_SKIP_MARGIN = 1e-6


def _first_request_that_may_stop(stiffness, mass, *, n_request: int, n_dofs: int, max_eigenvalue: float,
                                 max_modes: int, factorization_method: str) -> int:
    """The smallest request of the doubling ``n_request, 2 n_request, ...`` (capped at ``n_dofs``) at which
    :func:`reference_modes` may stop: one that holds more eigenpairs (rigid ones included) than lie below
    ``max_eigenvalue (1 - margin)``, or at least ``max_modes``, or all of them (``n_dofs - 1`` or more).  A
    smaller request's largest eigenvalue is below the band edge and it holds fewer than ``max_modes`` modes,
    so walking up through it could not have stopped there."""
    needed = max_modes
    if n_request >= min(needed, n_dofs - 1):
        return n_request  # it may stop already: nothing to count
    if math.isfinite(max_eigenvalue) and max_eigenvalue > 0:
        try:
            below = _negative_eigenvalue_count(stiffness - max_eigenvalue * (1.0 - _SKIP_MARGIN) * mass,
                                               factorization_method)
        except ModalError:  # no exact inertia from this factorization: walk up from n_request as before
            return n_request
        needed = min(needed, below + 1)
    while n_request < n_dofs - 1 and n_request < needed:
        n_request = min(n_dofs, 2 * n_request)
    return n_request


def _omega2_scale(material: Material, diagonal_m: float, size_m: float | None) -> float:
    """``E / (rho L^2)``: w^2 = lambda_ref times this, at size ``size_m`` (default: the mesh's diagonal)."""
    size = diagonal_m if size_m is None else float(size_m)
    if not (math.isfinite(size) and size > 0):
        raise ConfigError(f"size_m must be a positive number of metres; got {size_m!r}")
    return material.youngs_modulus_pa / (material.density_kg_m3 * size**2)


def _rigid_mode_count(mesh) -> int:
    """Six rigid-body modes per connected part of the mesh (tets sharing a node are connected)."""
    from scipy.sparse.csgraph import connected_components

    tets = np.asarray(mesh.tets)
    rows = np.repeat(tets[:, :1], tets.shape[1] - 1, axis=1).ravel()
    graph = sp.coo_matrix((np.ones(rows.size), (rows, tets[:, 1:].ravel())), shape=(mesh.n_vertices,) * 2)
    n_parts, _ = connected_components(graph, directed=False)
    return 6 * int(n_parts)


def _negative_eigenvalue_count(matrix: sp.spmatrix, factorization_method: str) -> int:
    """The number of negative eigenvalues of a symmetric sparse matrix: the negative pivots of its LDL^T
    (Sylvester's law of inertia). PARDISO's Bunch-Kaufman factorization when it loads and no pivot was
    perturbed; else SciPy's SuperLU with a symmetric ordering and diagonal pivots only (then U's diagonal
    is D), which must not have pivoted off the diagonal."""
    method = _resolved_factorization(factorization_method)
    if method == "pardiso":
        try:
            factor = _PardisoCholesky(matrix, matrix_type=_PARDISO_MTYPE_SYMMETRIC_INDEFINITE)
        except (_PardisoNotAvailable, _PardisoFailed) as exc:
            if factorization_method == "pardiso":
                raise ModalError(f"PARDISO LDL^T factorization failed: {exc}") from exc
        else:
            positive, negative, perturbed = factor.inertia
            if perturbed == 0 and positive + negative == factor.n:
                return negative
            if factorization_method == "pardiso":
                raise ModalError(f"PARDISO perturbed {perturbed} pivots: the inertia is not exact")
    lu = spla.splu(sp.csc_matrix(matrix), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                   options={"SymmetricMode": True})
    if not np.array_equal(lu.perm_r, lu.perm_c):
        raise ModalError("SuperLU pivoted off the diagonal: the inertia is not available from its factors")
    pivots = lu.U.diagonal()
    if np.any(pivots == 0):
        raise ModalError("K - lambda M is singular: lambda is an eigenvalue")
    return int(np.sum(pivots < 0))


class ModeCounter:
    """Counts of the elastic reference modes below given eigenvalues, for one mesh and Poisson ratio: K and M
    assembled once, one factorization per value (see :func:`count_reference_modes`), each count kept."""

    def __init__(self, mesh: TetMesh, *, poisson_ratio: float, factorization_method: str = DEFAULT_FACTORIZATION,
                 order: int | None = None):
        mesh = as_order(mesh, order)
        if not -1.0 < poisson_ratio < 0.5:
            raise ValueError(f"poisson_ratio must be in (-1, 0.5); got {poisson_ratio!r}")
        _resolved_factorization(factorization_method)  # checks the name
        vertices, _, _ = _reference_geometry(mesh)
        self._stiffness = assemble_stiffness(vertices, mesh.tets, youngs_modulus_pa=1.0,
                                             poisson_ratio=poisson_ratio).tocsr()
        self._mass = assemble_mass(vertices, mesh.tets, density_kg_m3=1.0).tocsr()
        self._n_rigid = _rigid_mode_count(mesh)
        self._method = factorization_method
        self._counts: dict[float, int] = {}

    @property
    def n_factorizations(self) -> int:
        return len(self._counts)

    def __call__(self, eigenvalue: float) -> int:
        value = float(eigenvalue)
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"eigenvalues must be positive finite numbers; got {eigenvalue!r}")
        if value not in self._counts:
            negative = _negative_eigenvalue_count(self._stiffness - value * self._mass, self._method)
            self._counts[value] = max(0, negative - self._n_rigid)
        return self._counts[value]


def count_reference_modes(
    mesh: TetMesh,
    *,
    poisson_ratio: float,
    eigenvalues,
    factorization_method: str = DEFAULT_FACTORIZATION,
    order: int | None = None,
) -> np.ndarray:
    """How many elastic modes of the reference problem (see :class:`ReferenceModes`) lie below each value
    of ``eigenvalues``, without an eigensolve.

    By Sylvester's law of inertia, the number of negative eigenvalues of ``K - lambda M`` (M positive
    definite) is the number of generalized eigenvalues below ``lambda``; it is read off one sparse
    symmetric-indefinite factorization per value. The rigid-body modes (six per connected part) are
    subtracted. Exact, and the same count :func:`reference_modes` would find for that band: a scene can
    know what a mode budget would cut before it solves for the modes. :class:`ModeCounter` keeps K and M
    for more values.

    Parameters
    ----------
    eigenvalues : array-like of float > 0
        Dimensionless reference eigenvalues ``w^2 rho L^2 / E``.

    Returns
    -------
    ndarray of int, the shape of ``eigenvalues``
    """
    values = np.asarray(eigenvalues, dtype=np.float64)
    if not np.all(np.isfinite(values) & (values > 0)):
        raise ValueError("eigenvalues must be positive finite numbers")
    counter = ModeCounter(mesh, poisson_ratio=poisson_ratio, factorization_method=factorization_method, order=order)
    return np.asarray([counter(v) for v in values.ravel()], dtype=np.int64).reshape(values.shape)


def count_modes(
    mesh: TetMesh,
    material: str | Material,
    *,
    size_m: float | None = None,
    max_freq_hz: float,
    min_freq_hz: float = DEFAULT_MIN_FREQ_HZ,
    order: int | None = None,
    factorization_method: str = DEFAULT_FACTORIZATION,
) -> int:
    """The number of modes of ``mesh`` made of ``material`` at size ``size_m`` in ``[min_freq_hz,
    max_freq_hz)``: the modes :func:`modal_model` keeps for that band before its ``mode_budget`` (so it
    cuts the band exactly when this exceeds the budget). Two factorizations, no eigensolve
    (:func:`count_reference_modes`)."""
    material = get_material(material)
    mesh = as_order(mesh, order)
    if not 0 <= min_freq_hz < max_freq_hz:
        raise ConfigError(f"need 0 <= min_freq_hz < max_freq_hz; got {min_freq_hz!r}, {max_freq_hz!r}")
    _, _, diagonal = _reference_geometry(mesh)
    to_omega2 = _omega2_scale(material, diagonal, size_m)
    edges = [(2.0 * np.pi * f) ** 2 / to_omega2 for f in (min_freq_hz, max_freq_hz) if f > 0]
    counts = count_reference_modes(mesh, poisson_ratio=material.poisson_ratio, eigenvalues=edges,
                                   factorization_method=factorization_method)
    return int(counts[-1] - (counts[0] if len(counts) == 2 else 0))


@dataclasses.dataclass(frozen=True, eq=False)
class ModalModel:
    """The audible vibration modes of one object of one material and size.

    Attributes
    ----------
    frequencies_hz : ndarray of shape (n_modes,)
        Undamped natural frequencies, ascending.
    damping_ratios : ndarray of shape (n_modes,), each in (0, 1)
    mode_shapes : ndarray of shape (3 n_vertices, n_modes)
        Mass-normalized (``phi.T M phi = I`` with M in kg), units kg^-1/2; DOF ``3*v + axis``.
    vertices : ndarray of shape (n_vertices, 3)
        Node positions in metres (the mesh scaled about its corners' bbox centre to ``size_m``); for
        ``tet_order`` 2 every node: the corner vertices first (the linear mesh's ids), then the mid-edge nodes.
    tets : ndarray of shape (n_tets, 4), or (n_tets, 10) for ``tet_order`` 2
    boundary_faces : ndarray of shape (n_faces, 3)
        The corner triangles of the boundary (both orders).
    boundary_face_nodes : ndarray of shape (n_faces, 6) or None
        ``tet_order`` 2: the 6-node boundary triangles (corners as ``boundary_faces``, then the edges 01, 12, 20).
    """

    frequencies_hz: np.ndarray
    damping_ratios: np.ndarray
    mode_shapes: np.ndarray
    vertices: np.ndarray
    tets: np.ndarray
    material: Material
    size_m: float
    band_hz: tuple[float, float]
    rigid_modes_dropped: int
    overdamped_dropped: int
    budget_limited: bool
    mesh_hash: str
    boundary_faces: np.ndarray  # (n_faces, 3) outward triangles of the tet mesh
    tet_order: int = 1
    boundary_face_nodes: np.ndarray | None = None  # (n_faces, 6) for tet_order 2
    #: Where the mode shapes come from: the reference solve's cache key and each mode's column in it
    #: (``mode_shapes = reference[:, reference_indices] / sqrt(rho L^3)``), with a few rows of ``mode_shapes``
    #: as they were built, so that a model whose modes were replaced or subset is recognized
    #: (:meth:`reference_identity`).  Empty for a model built by hand.
    reference_key: str = ""
    reference_indices: np.ndarray | None = None
    reference_probe: np.ndarray | None = None

    @property
    def n_modes(self) -> int:
        return int(self.frequencies_hz.shape[0])

    @property
    def corner_vertices(self) -> np.ndarray:
        """The tet corners' positions ``(n_corners, 3)``: every node for ``tet_order`` 1, the first ones for 2."""
        if self.tet_order == 1:
            return self.vertices
        return self.vertices[: int(self.tets[:, :4].max()) + 1]

    @property
    def angular_frequencies_rad_s(self) -> np.ndarray:
        return 2.0 * np.pi * self.frequencies_hz

    @property
    def damped_frequencies_hz(self) -> np.ndarray:
        return self.frequencies_hz * np.sqrt(1.0 - self.damping_ratios**2)

    @property
    def decay_rates_per_s(self) -> np.ndarray:
        """zeta * w: the amplitude envelope of mode i is exp(-rate_i * t)."""
        return self.damping_ratios * self.angular_frequencies_rad_s

    @cached_property
    def surface(self) -> trimesh.Trimesh:
        """The boundary surface over all nodes (interior nodes unreferenced), metres."""
        return trimesh.Trimesh(self.vertices, self.boundary_faces, process=False)

    @cached_property
    def surface_lookup(self):
        """(KD-tree over surface nodes, their ids, node -> incident faces) for closest-point queries.

        The tree holds the surface nodes in size-free coordinates, ``(x - vertices[0]) / size_m``
        (query with :meth:`to_lookup_coordinates`), so that it is built once per mesh and shared by
        every size and material of it in this process.  The incidence is a padded table
        ``(n_vertices, max_valence)`` of face ids, each row filled up with repeats of its first face
        (interior nodes: face 0), so that gathering rows never needs a ragged structure.
        """
        key = (self.mesh_hash, self.vertices.shape, self.boundary_faces.shape)
        cached = _SURFACE_LOOKUPS.get(key)
        if cached is None:
            cached = self._build_surface_lookup()
            _SURFACE_LOOKUPS.put(key, cached)
        return cached

    def to_lookup_coordinates(self, points_m: np.ndarray) -> np.ndarray:
        """Points in metres ``(n, 3)`` in the coordinates of :attr:`surface_lookup`'s tree."""
        return (np.asarray(points_m, dtype=np.float64) - self.vertices[0]) / self.size_m

    def _build_surface_lookup(self):
        from scipy.spatial import cKDTree

        faces = self.boundary_faces
        nodes = np.unique(faces)
        node_of = faces.ravel()
        face_of = np.repeat(np.arange(len(faces)), 3)
        order = np.argsort(node_of, kind="stable")
        node_of, face_of = node_of[order], face_of[order]
        counts = np.bincount(node_of, minlength=len(self.vertices))
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        rank = np.arange(len(node_of)) - starts[node_of]
        incidence = np.zeros((len(self.vertices), max(int(counts.max()), 1)), dtype=np.int64)
        first = np.zeros(len(self.vertices), dtype=np.int64)
        first[node_of[rank == 0]] = face_of[rank == 0]
        incidence[:] = first[:, None]
        incidence[node_of, rank] = face_of
        return cKDTree(self.to_lookup_coordinates(self.vertices[nodes])), nodes, incidence

    @cached_property
    def vertex_normals(self) -> np.ndarray:
        """Area-weighted outward normals ``(n_vertices, 3)``; zero rows for interior nodes."""
        surface = self.surface
        normals = np.zeros((len(self.vertices), 3))
        weighted = surface.face_normals * surface.area_faces[:, None]
        np.add.at(normals, surface.faces.ravel(), np.repeat(weighted, 3, axis=0))
        if self.boundary_face_nodes is not None:  # mid-edge boundary nodes: the mean of their two faces
            np.add.at(normals, self.boundary_face_nodes[:, 3:].ravel(), np.repeat(weighted, 3, axis=0))
        norm = np.linalg.norm(normals, axis=1, keepdims=True)
        return np.divide(normals, norm, out=np.zeros_like(normals), where=norm > 0)

    def mode_displacements(self, vertex: int) -> np.ndarray:
        """Mode-shape vectors at one vertex, ``(3, n_modes)``."""
        return self.mode_shapes[3 * vertex : 3 * vertex + 3, :]

    def select_modes(self, keep) -> "ModalModel":
        """This model with only the modes ``keep`` (a slice, indices or a boolean mask), its reference identity kept
        (:meth:`reference_identity` still names the reference solve's columns)."""
        kept = np.arange(self.n_modes)[keep]
        return dataclasses.replace(
            self, frequencies_hz=self.frequencies_hz[kept], damping_ratios=self.damping_ratios[kept],
            mode_shapes=self.mode_shapes[:, kept],
            reference_indices=None if self.reference_indices is None else self.reference_indices[kept],
            reference_probe=None if self.reference_probe is None else self.reference_probe[:, kept],
        )

    def reference_identity(self) -> tuple[str, np.ndarray] | None:
        """``(reference_key, reference_indices)`` when the mode shapes are still the reference solve's columns
        (the probe rows match), else None (the caller must identify the modes by their content)."""
        if not self.reference_key or self.reference_indices is None or self.reference_probe is None:
            return None
        if len(self.reference_indices) != self.n_modes:
            return None
        rows = _probe_rows(self.mode_shapes.shape[0])
        if self.reference_probe.shape != (len(rows), self.n_modes):
            return None
        if not np.array_equal(self.mode_shapes[rows], self.reference_probe):
            return None
        return self.reference_key, self.reference_indices

    def summary(self) -> dict:
        return {
            "material": self.material.name,
            "size_m": self.size_m,
            "tet_order": self.tet_order,
            "n_vertices": int(self.vertices.shape[0]),
            "n_tets": int(self.tets.shape[0]),
            "n_modes": self.n_modes,
            "band_hz": list(self.band_hz),
            "rigid_modes_dropped": self.rigid_modes_dropped,
            "overdamped_dropped": self.overdamped_dropped,
            "budget_limited": self.budget_limited,
            "frequencies_hz": self.frequencies_hz.tolist(),
            "damping_ratios": self.damping_ratios.tolist(),
        }


def _probe_rows(n_rows: int) -> np.ndarray:
    """The rows of ``mode_shapes`` kept as :attr:`ModalModel.reference_probe`: 8 spread over the DOFs."""
    return np.unique(np.linspace(0, n_rows - 1, 8).astype(np.int64))


def modal_model(
    mesh: TetMesh,
    material: str | Material,
    *,
    size_m: float | None = None,
    max_freq_hz: float | None = None,
    min_freq_hz: float = DEFAULT_MIN_FREQ_HZ,
    mode_budget: int = DEFAULT_MODE_BUDGET,
    sample_rate_hz: float = 44_100.0,
    method: str = "auto",
    cache: bool = True,
    cache_dir: str | Path | None = None,
    order: int | None = None,
) -> ModalModel:
    """Modes of ``mesh`` made of ``material`` at physical size ``size_m`` within the audible band.

    Parameters
    ----------
    mesh : TetMesh
    material : str or Material
    size_m : float > 0, optional
        Bounding-box diagonal in metres; default: the mesh's own diagonal (mesh units are metres).
    max_freq_hz : float, optional
        Upper band edge; default ``min(20 kHz, sample_rate_hz / 2)``.  Never above Nyquist.
    min_freq_hz : float, default=20
        Modes below it are dropped (inaudible).
    mode_budget : int >= 1, default=200
        At most this many modes are kept; a :class:`ModeBudgetWarning` says when it cut the band short.
    order : {1, 2}, optional
        Tet order: 1 linear (4-node), 2 quadratic (10-node, mid-nodes curved onto smooth boundaries);
        default the mesh's own (1 for a :class:`TetMesh`).

    Warns
    -----
    NoAudibleModesWarning
        When no mode lies in the band (e.g. a tiny, stiff object whose first mode is ultrasonic).
    """
    material = get_material(material)
    mesh = as_order(mesh, order)
    if not (isinstance(mode_budget, (int, np.integer)) and mode_budget >= 1):
        raise ConfigError(f"mode_budget must be an integer >= 1; got {mode_budget!r}")
    if not sample_rate_hz > 0:
        raise ConfigError(f"sample_rate_hz must be > 0; got {sample_rate_hz!r}")
    nyquist = sample_rate_hz / 2.0
    max_freq = min(DEFAULT_MAX_FREQ_HZ, nyquist) if max_freq_hz is None else float(max_freq_hz)
    if not max_freq > 0:
        raise ConfigError(f"max_freq_hz must be > 0; got {max_freq_hz!r}")
    if max_freq > nyquist:
        raise ConfigError(f"max_freq_hz={max_freq:g} exceeds the Nyquist frequency {nyquist:g} Hz")
    if not 0 <= min_freq_hz < max_freq:
        raise ConfigError(f"min_freq_hz must be in [0, max_freq_hz={max_freq:g}); got {min_freq_hz!r}")
    vertices_ref, center, diagonal = _reference_geometry(mesh)
    size = diagonal if size_m is None else float(size_m)
    to_omega2 = _omega2_scale(material, diagonal, size_m)
    lambda_max = (2.0 * np.pi * max_freq) ** 2 / to_omega2
    lambda_min = (2.0 * np.pi * min_freq_hz) ** 2 / to_omega2
    ref, truncated = reference_modes(
        mesh, poisson_ratio=material.poisson_ratio, max_eigenvalue=lambda_max, max_modes=mode_budget,
        min_eigenvalue=lambda_min, method=method, cache=cache, cache_dir=cache_dir,
    )
    omega = np.sqrt(np.maximum(ref.eigenvalues, 0.0) * to_omega2)
    frequencies = omega / (2.0 * np.pi)
    in_band = (frequencies >= min_freq_hz) & (frequencies <= max_freq)
    index = np.flatnonzero(in_band)
    if len(index) > mode_budget:
        index, truncated = index[:mode_budget], True
    elif len(index) == mode_budget and ref.complete_through < lambda_max:
        truncated = True
    reached_hz = float(frequencies[index[-1]]) if len(index) else 0.0
    zeta = damping_ratio(material, omega[index]) if len(index) else np.zeros(0)
    oscillating = zeta < 1.0
    overdamped = int(np.sum(~oscillating))
    index, zeta = index[oscillating], zeta[oscillating]
    if truncated:
        warnings.warn(
            f"mode budget {mode_budget} reached at {reached_hz:.0f} Hz, "
            f"below the band edge {max_freq:.0f} Hz; raise mode_budget to cover the band",
            ModeBudgetWarning,
            stacklevel=2,
        )
    if len(index) == 0:
        lowest = f"{frequencies[0]:.3g} Hz" if len(frequencies) else "none computed"
        warnings.warn(
            f"no vibration mode of this {material.name} object ({size:g} m) lies in "
            f"[{min_freq_hz:g}, {max_freq:g}] Hz (lowest elastic mode: {lowest}, {overdamped} overdamped)",
            NoAudibleModesWarning,
            stacklevel=2,
        )
    if len(index) and index[-1] - index[0] + 1 == len(index):
        index = slice(int(index[0]), int(index[-1]) + 1)  # the usual case: a slice gathers 5x faster, same values
    shapes = ref.mode_shapes[:, index] / math.sqrt(material.density_kg_m3 * size**3)
    reference_indices = np.arange(len(ref.eigenvalues))[index]
    return ModalModel(
        frequencies_hz=frequencies[index],
        damping_ratios=zeta,
        mode_shapes=shapes,
        vertices=center + vertices_ref * size,
        tets=mesh.tets,
        material=material,
        size_m=size,
        band_hz=(float(min_freq_hz), float(max_freq)),
        rigid_modes_dropped=ref.rigid_modes_dropped,
        overdamped_dropped=overdamped,
        budget_limited=bool(truncated),
        mesh_hash=mesh.content_hash,
        boundary_faces=mesh.boundary_faces,
        tet_order=int(getattr(mesh, "order", 1)),
        boundary_face_nodes=getattr(mesh, "boundary_face_nodes", None),
        reference_key=ref.cache_key,
        reference_indices=reference_indices,
        reference_probe=np.array(shapes[_probe_rows(shapes.shape[0])]),
    )
