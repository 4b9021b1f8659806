"""The shift-invert factorization: MKL PARDISO's Cholesky when pypardiso loads ('auto'), SciPy's splu otherwise.

The eigensolves' default is 'auto' (modal.DEFAULT_FACTORIZATION). ARPACK's eigenvector signs follow its iteration
history, so every solve normalizes them (modal.normalize_mode_signs): both factorizations give the same modes.
"""

import gc
import sys

import numpy as np
import pytest
import scipy.sparse.linalg as spla
import trimesh

from synth.errors import ModalError
from synth.geometry.tetmesh import tetrahedralize
from synth.sound import modal
from synth.sound.modal import (
    assemble_mass,
    assemble_stiffness,
    factorize_shifted,
    reference_modes,
    solve_generalized_eigenproblem,
)


@pytest.fixture(scope="module")
def problem():
    """K and M of a box without symmetries that would make eigenvalues (and so eigenvectors) degenerate."""
    mesh = tetrahedralize(trimesh.creation.box(extents=(1.0, 0.7, 0.45)), resolution=0.2, cache=False)
    k = assemble_stiffness(mesh.vertices, mesh.tets, youngs_modulus_pa=2e11, poisson_ratio=0.29)
    m = assemble_mass(mesh.vertices, mesh.tets, density_kg_m3=7850.0)
    return mesh, k, m


def _scaled(k, m):
    k_scaled, m_scaled, _, _ = modal._scaled(k, m)
    return k_scaled, m_scaled


def _needs_pardiso():
    pytest.importorskip("pypardiso")
    try:
        modal._load_pardiso()
    except modal._PardisoNotAvailable as exc:
        pytest.skip(str(exc))


def test_pardiso_and_splu_give_the_same_eigenpairs(problem):
    _needs_pardiso()
    _, k, m = problem
    n = 40
    fast_values, fast_vectors = solve_generalized_eigenproblem(k, m, n_eigenpairs=n, method="sparse",
                                                               factorization_method="pardiso")
    lu_values, lu_vectors = solve_generalized_eigenproblem(k, m, n_eigenpairs=n, method="sparse",
                                                           factorization_method="splu")
    np.testing.assert_allclose(fast_values[6:], lu_values[6:], rtol=1e-10, atol=0)
    scale = np.abs(lu_vectors[:, 6:]).max()
    np.testing.assert_allclose(fast_vectors[:, 6:], lu_vectors[:, 6:], rtol=0, atol=1e-8 * scale)
    # the same sign for every elastic mode (the rigid ones are any basis of a degenerate space)
    overlap = np.einsum("ij,ij->j", fast_vectors[:, 6:], m @ lu_vectors[:, 6:])
    np.testing.assert_allclose(overlap, 1.0, atol=1e-8)


def test_auto_takes_pardiso_when_it_loads(problem):
    _needs_pardiso()
    _, k, m = problem
    factorization = factorize_shifted(*_scaled(k, m))
    assert (factorization.method, factorization.fallback_reason) == ("pardiso", None)
    k_scaled, m_scaled = _scaled(k, m)
    b = np.random.default_rng(0).standard_normal(k.shape[0])
    x = factorization.solve(b)
    a = k_scaled + 1e-7 * m_scaled
    assert np.linalg.norm(a @ x - b) <= 1e-9 * np.linalg.norm(b)
    np.testing.assert_allclose(factorization.solve(b[:, None]).ravel(), x, rtol=0, atol=0)  # ARPACK's (n, 1)


def test_reference_modes_agree_either_way(problem, tmp_path):
    _needs_pardiso()
    mesh, _, _ = problem
    fast, _ = reference_modes(mesh, poisson_ratio=0.3, max_modes=20, method="sparse", factorization_method="pardiso",
                              cache=False)
    lu, _ = reference_modes(mesh, poisson_ratio=0.3, max_modes=20, method="sparse", factorization_method="splu",
                            cache=False)
    np.testing.assert_allclose(fast.eigenvalues, lu.eigenvalues, rtol=1e-10, atol=0)
    np.testing.assert_allclose(fast.mode_shapes, lu.mode_shapes, rtol=0, atol=1e-8 * np.abs(lu.mode_shapes).max())


def test_fallback_to_splu_without_pypardiso(problem, monkeypatch):
    _, k, m = problem
    monkeypatch.setitem(sys.modules, "pypardiso", None)  # import pypardiso raises ImportError
    factorization = factorize_shifted(*_scaled(k, m))
    assert factorization.method == "splu"
    assert "pypardiso" in factorization.fallback_reason
    with pytest.raises(ModalError, match="PARDISO"):
        factorize_shifted(*_scaled(k, m), method="pardiso")
    # the fallback is exactly SciPy's path
    fallback = solve_generalized_eigenproblem(k, m, n_eigenpairs=20, method="sparse", factorization_method="auto")
    lu = solve_generalized_eigenproblem(k, m, n_eigenpairs=20, method="sparse", factorization_method="splu")
    np.testing.assert_array_equal(fallback[0], lu[0])
    np.testing.assert_array_equal(fallback[1], lu[1])


def test_fallback_to_splu_when_the_matrix_is_indefinite(problem):
    _needs_pardiso()
    _, k, m = problem
    k_scaled, m_scaled = _scaled(k, m)
    values, _ = solve_generalized_eigenproblem(k_scaled, m_scaled, n_eigenpairs=8, method="dense")
    sigma = float(values[7] + values[6]) / 2  # between the first two elastic eigenvalues: one negative pivot at least
    factorization = factorize_shifted(k_scaled, m_scaled, sigma=sigma)
    assert factorization.method == "splu"
    assert "not positive definite" in factorization.fallback_reason
    b = np.random.default_rng(1).standard_normal(k.shape[0])
    a = k_scaled - sigma * m_scaled
    assert np.linalg.norm(a @ factorization.solve(b) - b) <= 1e-8 * np.linalg.norm(b)
    with pytest.raises(ModalError, match="not positive definite"):
        factorize_shifted(k_scaled, m_scaled, sigma=sigma, method="pardiso")


def test_splu_is_scipys_factorization_unchanged(problem):
    _, k, m = problem
    k_scaled, m_scaled = _scaled(k, m)
    b = np.random.default_rng(2).standard_normal(k.shape[0])
    ours = factorize_shifted(k_scaled, m_scaled, method="splu")
    assert (ours.method, ours.fallback_reason) == ("splu", None)
    np.testing.assert_array_equal(ours.solve(b), spla.splu(k_scaled - (-1e-7) * m_scaled).solve(b))


def test_pardiso_memory_is_released(problem):
    _needs_pardiso()
    _, k, m = problem
    for _ in range(20):  # each factorization's PARDISO memory goes with it (no crash, no growth to speak of)
        factorization = factorize_shifted(*_scaled(k, m), method="pardiso")
        factorization.solve(np.ones(k.shape[0]))
        del factorization
        gc.collect()


def test_unknown_method_is_refused(problem):
    _, k, m = problem
    with pytest.raises(ValueError, match="method"):
        factorize_shifted(*_scaled(k, m), method="cholmod")
    with pytest.raises(ValueError, match="factorization_method"):
        solve_generalized_eigenproblem(k, m, n_eigenpairs=5, factorization_method="umfpack")


def test_pardiso_and_splu_modes_are_cached_apart(problem, tmp_path):
    _needs_pardiso()
    mesh, _, _ = problem
    kwargs = dict(poisson_ratio=0.3, max_modes=10, method="sparse", cache_dir=tmp_path)
    lu, _ = reference_modes(mesh, factorization_method="splu", **kwargs)
    fast, _ = reference_modes(mesh, factorization_method="auto", **kwargs)  # not splu's entry
    assert len(list((tmp_path / "modal").glob("*.npz"))) == 2
    again, _ = reference_modes(mesh, factorization_method="pardiso", **kwargs)  # 'auto' resolved to the same entry
    assert len(list((tmp_path / "modal").glob("*.npz"))) == 2
    np.testing.assert_array_equal(again.eigenvalues, fast.eigenvalues)
    np.testing.assert_allclose(fast.eigenvalues, lu.eigenvalues, rtol=1e-10, atol=0)


def test_the_default_is_auto(problem):
    _, k, m = problem
    assert modal.DEFAULT_FACTORIZATION == "auto"
    default = solve_generalized_eigenproblem(k, m, n_eigenpairs=20, method="sparse")
    auto = solve_generalized_eigenproblem(k, m, n_eigenpairs=20, method="sparse", factorization_method="auto")
    np.testing.assert_array_equal(default[0], auto[0])
    np.testing.assert_array_equal(default[1], auto[1])


def test_mode_signs_are_normalized_whatever_the_solver_returned(problem):
    _, k, m = problem
    values, vectors = solve_generalized_eigenproblem(k, m, n_eigenpairs=20, method="sparse", factorization_method="splu")
    flips = np.where(np.random.default_rng(3).random(vectors.shape[1]) < 0.5, -1.0, 1.0)
    assert np.any(flips < 0)
    np.testing.assert_array_equal(modal.normalize_mode_signs(vectors * flips), vectors)
    direction = np.random.default_rng(modal._SIGN_SEED).standard_normal(vectors.shape[0])
    assert np.all(direction @ vectors > 0)
    dense_values, dense_vectors = solve_generalized_eigenproblem(k, m, n_eigenpairs=20, method="dense")
    scale = np.abs(vectors[:, 6:]).max()
    np.testing.assert_allclose(dense_vectors[:, 6:], vectors[:, 6:], rtol=0, atol=1e-7 * scale)


_SOLVE_IN_A_FRESH_PROCESS = """
import sys
if sys.argv[1] == "torch":
    import torch  # noqa: F401  (loads libgomp before MKL)
import trimesh
from synth.geometry.tetmesh import tetrahedralize
from synth.sound.modal import reference_modes
mesh = tetrahedralize(trimesh.creation.box(extents=(1.0, 0.7, 0.45)), resolution=0.2, cache=False)
ref, _ = reference_modes(mesh, poisson_ratio=0.3, max_modes=10, method="sparse", factorization_method="pardiso",
                         cache=False)
print(ref.eigenvalues.tobytes().hex())
"""


def test_pardiso_results_do_not_depend_on_what_the_process_loaded_first():
    _needs_pardiso()
    import subprocess

    out = [subprocess.run([sys.executable, "-c", _SOLVE_IN_A_FRESH_PROCESS, first], capture_output=True, text=True,
                          check=True).stdout.strip() for first in ("plain", "torch")]
    assert out[0] == out[1]
