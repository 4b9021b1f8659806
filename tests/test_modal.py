"""FEM modal analysis against closed forms, a dense solver and its own scaling laws."""

import math
import warnings

import numpy as np
import pytest
import scipy.linalg
import trimesh

import synth.sound.modal as modal_module
from synth.errors import ModeBudgetWarning, NoAudibleModesWarning
from synth.materials import Material, get_material
from synth.sound.modal import (
    assemble_mass,
    assemble_stiffness,
    lame_parameters,
    modal_model,
    reference_modes,
    solve_generalized_eigenproblem,
)
from synth.geometry.tetmesh import structured_box_tetmesh, tetrahedralize

STEEL = get_material("steel")


def euler_bernoulli_free_free_hz(material, length_m, thickness_m, n=3):
    beta_l = np.array([4.7300, 7.8532, 10.9956, 14.1372])[:n]
    radius_of_gyration_sq = thickness_m**2 / 12.0  # I / A of a square section
    return beta_l**2 / (2 * np.pi * length_m**2) * math.sqrt(
        material.youngs_modulus_pa * radius_of_gyration_sq / material.density_kg_m3
    )


@pytest.fixture(scope="module")
def small_mesh():
    """A chunky solid with a few hundred DOFs, small enough for a dense solve."""
    mesh = tetrahedralize(trimesh.creation.box(extents=(1.0, 0.7, 0.45)), resolution=0.2, cache=False)
    assert 200 < 3 * mesh.n_vertices < 600
    return mesh


def test_lame_parameters():
    lam, mu = lame_parameters(2e11, 0.25)
    assert mu == pytest.approx(8e10)
    assert lam == pytest.approx(8e10)
    with pytest.raises(ValueError, match="poisson_ratio must be in"):
        lame_parameters(1.0, 0.5)


def test_stiffness_annihilates_rigid_motions_and_mass_is_total_mass(small_mesh):
    v, t = small_mesh.vertices, small_mesh.tets
    k = assemble_stiffness(v, t, youngs_modulus_pa=1e9, poisson_ratio=0.3)
    m = assemble_mass(v, t, density_kg_m3=500.0)
    translation = np.tile([1.0, 0.0, 0.0], len(v))
    rotation = np.cross([0.0, 0.0, 1.0], v).ravel()
    assert np.abs(k @ translation).max() < 1e-6 * abs(k).max()
    assert np.abs(k @ rotation).max() < 1e-6 * abs(k).max()
    assert translation @ (m @ translation) == pytest.approx(500.0 * small_mesh.volume, rel=1e-12)
    assert abs(k - k.T).max() < 1e-9 * abs(k).max()


def test_uniform_strain_energy_matches_continuum(small_mesh):
    """u = eps * x (uniaxial strain) stores (lambda + 2 mu) eps^2 / 2 per unit volume, exactly for linear tets."""
    v, t = small_mesh.vertices, small_mesh.tets
    E, nu, eps = 7e10, 0.33, 1e-4
    k = assemble_stiffness(v, t, youngs_modulus_pa=E, poisson_ratio=nu)
    u = np.zeros_like(v)
    u[:, 0] = eps * v[:, 0]
    lam, mu = lame_parameters(E, nu)
    energy = 0.5 * u.ravel() @ (k @ u.ravel())
    assert energy == pytest.approx(0.5 * (lam + 2 * mu) * eps**2 * small_mesh.volume, rel=1e-10)


@pytest.mark.slow
def test_free_free_bar_converges_to_euler_bernoulli():
    """Steel bar 1 m x 20 mm x 20 mm (50:1:1), tetgen at edge 5 mm and 3 mm (~50k and ~230k tets).

    Linear tets are too stiff in bending; the error of the first three bending pairs falls with the
    edge length and is within 2 % at 3 mm (3D shear and rotary inertia lower mode 3 by ~0.7 %).
    """
    length, thickness = 1.0, 0.02
    surface = trimesh.creation.box(extents=(length, thickness, thickness))
    expected = euler_bernoulli_free_free_hz(STEEL, length, thickness)
    errors = []
    for resolution in (0.005, 0.003):
        mesh = tetrahedralize(surface, resolution=resolution)
        model = modal_model(mesh, STEEL, max_freq_hz=1000.0, mode_budget=6)
        assert model.rigid_modes_dropped == 6
        freqs = model.frequencies_hz[:6]
        # each bending frequency of a square bar is a pair (two bending planes)
        rel = np.abs(freqs / np.repeat(expected, 2) - 1.0)
        errors.append(rel.max())
        # the modes are transverse: little axial (x) motion
        shapes = model.mode_shapes[:, :6].reshape(-1, 3, 6)
        assert np.all(np.abs(shapes[:, 0, :]).sum(axis=0) < np.abs(shapes[:, 1:, :]).sum(axis=(0, 1)))
    assert errors[1] < errors[0], errors
    assert errors[1] < 0.02, f"finest mesh error {errors[1]:.2%} (coarse {errors[0]:.2%})"


@pytest.mark.parametrize(
    "youngs_modulus_pa, density_kg_m3, poisson_ratio, size_m",
    [
        (2e11, 7850.0, 0.29, 1.0),  # steel, SI
        (2e11, 7850.0, 0.29, 1e-3),  # stiff and tiny: w^2 ~ 1e17
        (1e12, 20000.0, 0.0, 1e-3),
        (1e5, 10.0, 0.49, 10.0),  # soft, light, huge, nearly incompressible
        (7.4e10, 2700.0, 0.19, 0.05),
    ],
)
def test_sparse_shift_invert_agrees_with_dense(small_mesh, youngs_modulus_pa, density_kg_m3, poisson_ratio, size_m):
    v = small_mesh.vertices * (size_m / small_mesh.bbox_diagonal)
    k = assemble_stiffness(v, small_mesh.tets, youngs_modulus_pa=youngs_modulus_pa, poisson_ratio=poisson_ratio)
    m = assemble_mass(v, small_mesh.tets, density_kg_m3=density_kg_m3)
    n = 30
    dense = scipy.linalg.eigh(k.toarray(), m.toarray(), eigvals_only=True, subset_by_index=[0, n - 1])
    values, vectors = solve_generalized_eigenproblem(k, m, n_eigenpairs=n, method="sparse")
    scale = dense[-1]
    np.testing.assert_allclose(values[6:], dense[6:], rtol=1e-6, err_msg=f"E={youngs_modulus_pa}, size={size_m}")
    assert np.all(np.abs(values[:6]) < 1e-8 * scale)
    residual = k @ vectors - (m @ vectors) * values
    assert np.abs(residual).max() <= 1e-6 * np.abs(k @ vectors).max()


def test_six_rigid_modes_and_mass_normalization(small_mesh):
    model = modal_model(small_mesh, STEEL, mode_budget=40, max_freq_hz=20000.0, size_m=0.5)
    assert model.rigid_modes_dropped == 6
    m = assemble_mass(model.vertices, model.tets, density_kg_m3=STEEL.density_kg_m3)
    gram = model.mode_shapes.T @ (m @ model.mode_shapes)
    np.testing.assert_allclose(gram, np.eye(model.n_modes), atol=1e-8, rtol=0)
    assert np.all(np.diff(model.frequencies_hz) >= 0)


def test_rescaling_equals_fresh_solve(small_mesh):
    """One reference solve per (mesh, nu) serves every material and size exactly."""
    for material, size in [(STEEL, 0.3), (get_material("mdf"), 2.0), (STEEL, 4e-3)]:
        # a 4 mm steel chip rings in the MHz: widen the band (a 10 MHz "sample rate") to compare
        model = modal_model(small_mesh, material, size_m=size, max_freq_hz=4e6, sample_rate_hz=1e7,
                            mode_budget=25, min_freq_hz=0.0)
        v = small_mesh.vertices * (size / small_mesh.bbox_diagonal)
        k = assemble_stiffness(v, small_mesh.tets, youngs_modulus_pa=material.youngs_modulus_pa,
                               poisson_ratio=material.poisson_ratio)
        m = assemble_mass(v, small_mesh.tets, density_kg_m3=material.density_kg_m3)
        values, vectors = scipy.linalg.eigh(k.toarray(), m.toarray(), subset_by_index=[0, 6 + model.n_modes - 1])
        fresh_hz = np.sqrt(values[6:]) / (2 * np.pi)
        np.testing.assert_allclose(model.frequencies_hz, fresh_hz, rtol=1e-6)
        # the mode shapes agree too (up to sign; the lowest modes of this box are simple)
        for i in range(3):
            a, b = model.mode_shapes[:, i], vectors[:, 6 + i]
            assert min(np.abs(a - b).max(), np.abs(a + b).max()) < 1e-6 * np.abs(b).max()


def test_one_eigensolve_serves_materials_with_same_poisson_ratio(small_mesh, monkeypatch, tmp_path):
    calls = []
    real = modal_module.solve_generalized_eigenproblem
    monkeypatch.setattr(modal_module, "solve_generalized_eigenproblem", lambda *a, **k: calls.append(1) or real(*a, **k))
    steel = modal_model(small_mesh, STEEL, size_m=1.0, mode_budget=20, cache_dir=tmp_path)
    assert calls
    n_calls = len(calls)
    mdf = modal_model(small_mesh, "mdf", size_m=0.2, mode_budget=20, cache_dir=tmp_path)  # same nu = 0.29
    assert len(calls) == n_calls, "MDF should reuse steel's cached reference solve"
    ratio = math.sqrt(STEEL.youngs_modulus_pa / STEEL.density_kg_m3) / 1.0
    ratio /= math.sqrt(mdf.material.youngs_modulus_pa / mdf.material.density_kg_m3) / 0.2
    k = min(steel.n_modes, mdf.n_modes)
    # compare the same reference modes: both bands start at the first elastic mode here
    np.testing.assert_allclose(steel.frequencies_hz[:k] / mdf.frequencies_hz[:k], ratio, rtol=1e-12)
    modal_model(small_mesh, "aluminum", size_m=1.0, mode_budget=20, cache_dir=tmp_path)  # nu = 0.334
    assert len(calls) > n_calls


def test_four_times_stiffer_is_an_octave_higher(small_mesh):
    soft = Material(name="a", youngs_modulus_pa=1e9, poisson_ratio=0.3, density_kg_m3=1000.0)
    stiff = soft.with_values(youngs_modulus_pa=4e9)
    fa = modal_model(small_mesh, soft, size_m=1.0, mode_budget=10, min_freq_hz=0.0).frequencies_hz
    fb = modal_model(small_mesh, stiff, size_m=1.0, mode_budget=10, min_freq_hz=0.0).frequencies_hz
    np.testing.assert_allclose(fb, 2 * fa, rtol=1e-12)


def test_band_selection_budget_and_warnings(small_mesh):
    with pytest.warns(ModeBudgetWarning, match="mode budget 5 reached"):
        model = modal_model(small_mesh, STEEL, size_m=1.0, mode_budget=5)
    assert model.n_modes == 5 and model.budget_limited
    model = modal_model(small_mesh, STEEL, size_m=1.0, max_freq_hz=8000.0, mode_budget=200)
    assert not model.budget_limited
    assert model.frequencies_hz.max() <= 8000.0
    # the band is covered: the reference solve reached past the edge
    assert model.n_modes == np.sum(modal_model(small_mesh, STEEL, size_m=1.0, mode_budget=200, max_freq_hz=20000.0).frequencies_hz <= 8000.0)
    with pytest.warns(NoAudibleModesWarning, match="no vibration mode"):
        tiny = modal_model(small_mesh, STEEL, size_m=1e-3)
    assert tiny.n_modes == 0
    with pytest.raises(ValueError, match="exceeds the Nyquist"):
        modal_model(small_mesh, STEEL, max_freq_hz=30000.0, sample_rate_hz=44100.0)
    with pytest.raises(ValueError, match="mode_budget"):
        modal_model(small_mesh, STEEL, mode_budget=0)


@pytest.mark.parametrize("youngs_modulus_pa", [1e5, 1e12])
@pytest.mark.parametrize("density_kg_m3", [10.0, 20000.0])
@pytest.mark.parametrize("poisson_ratio", [0.0, 0.49])
@pytest.mark.parametrize("size_m", [1e-3, 10.0])
def test_extremes_stay_finite(small_mesh, youngs_modulus_pa, density_kg_m3, poisson_ratio, size_m):
    material = Material(name="extreme", youngs_modulus_pa=youngs_modulus_pa, poisson_ratio=poisson_ratio,
                        density_kg_m3=density_kg_m3, damping_stiffness_s=1e-7, damping_mass_per_s=5.0)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        model = modal_model(small_mesh, material, size_m=size_m, mode_budget=30)
    for array in (model.frequencies_hz, model.damping_ratios, model.mode_shapes):
        assert np.all(np.isfinite(array))
    assert model.rigid_modes_dropped == 6
    assert np.all((model.frequencies_hz >= 20.0) & (model.frequencies_hz <= 20000.0))
    assert np.all((model.damping_ratios > 0) & (model.damping_ratios < 1))
    if model.n_modes == 0:
        assert any(issubclass(w.category, NoAudibleModesWarning) for w in caught)


def test_thin_plate_and_overdamping():
    # a plate 1/200 as thick as it is long, meshed with a single layer of structured tets
    plate = structured_box_tetmesh((0.4, 0.4, 0.002), (40, 40, 1))
    model = modal_model(plate, STEEL, mode_budget=20)
    assert model.rigid_modes_dropped == 6
    assert model.n_modes == 20 and np.all(np.isfinite(model.mode_shapes))
    sticky = STEEL.with_values(damping_stiffness_s=1e-3, damping_mass_per_s=2000.0)
    damped = modal_model(plate, sticky, mode_budget=20)
    assert damped.overdamped_dropped > 0
    assert np.all(damped.damping_ratios < 1.0)


def test_reference_solve_does_not_depend_on_earlier_requests(small_mesh, tmp_path):
    """Same request, same bytes, whatever was cached before (determinism across workers and orders)."""
    alone, _ = reference_modes(small_mesh, poisson_ratio=0.3, max_modes=10, method="sparse", cache_dir=tmp_path / "a")
    reference_modes(small_mesh, poisson_ratio=0.3, max_modes=40, method="sparse", cache_dir=tmp_path / "b")
    after, _ = reference_modes(small_mesh, poisson_ratio=0.3, max_modes=10, method="sparse", cache_dir=tmp_path / "b")
    np.testing.assert_array_equal(alone.eigenvalues, after.eigenvalues)
    np.testing.assert_array_equal(alone.mode_shapes, after.mode_shapes)
    large, _ = reference_modes(small_mesh, poisson_ratio=0.3, max_modes=40, method="sparse", cache_dir=tmp_path / "b")
    assert len(large.eigenvalues) >= 40 > len(alone.eigenvalues)
    np.testing.assert_allclose(large.eigenvalues[: len(alone.eigenvalues)], alone.eigenvalues, rtol=1e-9)


def test_sliver_prone_knife_edge_wedge():
    """A 3-degree knife-edge wedge (inverted winding, too): checked tets and finite, positive modes.

    tetgen only: pytetwild's envelope sometimes collapses this wedge (its output varies run to run),
    which tetrahedralize reports as a volume mismatch rather than returning a wrong mesh.
    """
    backend = "tetgen"
    half = math.tan(math.radians(1.5)) * 0.1
    v = np.array([[0, 0, 0], [0.1, half, 0], [0.1, -half, 0], [0, 0, 0.05], [0.1, half, 0.05], [0.1, -half, 0.05]])
    f = np.array([[0, 2, 1], [3, 4, 5], [0, 1, 4], [0, 4, 3], [1, 2, 5], [1, 5, 4], [2, 0, 3], [2, 3, 5]])
    wedge = trimesh.Trimesh(v, f, process=True)
    mesh = tetrahedralize(wedge, backend=backend, resolution=0.05)
    model = modal_model(mesh, STEEL, mode_budget=20)
    assert model.rigid_modes_dropped == 6 and model.n_modes >= 3
    assert np.all(np.isfinite(model.mode_shapes)) and np.all(model.frequencies_hz > 20)


def test_cached_reference_modes_are_memory_maps_equal_to_a_fresh_solve(small_mesh, tmp_path):
    fresh, _ = reference_modes(small_mesh, poisson_ratio=0.3, max_modes=12, cache_dir=tmp_path)
    modal_module._MEMORY.clear()
    mapped, _ = reference_modes(small_mesh, poisson_ratio=0.3, max_modes=12, cache_dir=tmp_path)
    base = mapped.mode_shapes
    while base is not None and not isinstance(base, np.memmap):
        base = base.base
    assert isinstance(base, np.memmap) and not mapped.mode_shapes.flags.writeable
    np.testing.assert_array_equal(mapped.mode_shapes, fresh.mode_shapes)
    np.testing.assert_array_equal(mapped.eigenvalues, fresh.eigenvalues)


def test_corrupt_cache_entry_is_recomputed(small_mesh, tmp_path):
    first, _ = reference_modes(small_mesh, poisson_ratio=0.3, max_modes=12, cache_dir=tmp_path)
    (entry,) = (tmp_path / "modal").glob("*.npz")
    entry.write_bytes(entry.read_bytes()[: entry.stat().st_size // 2])  # a truncated file
    modal_module._MEMORY.clear()
    again, _ = reference_modes(small_mesh, poisson_ratio=0.3, max_modes=12, cache_dir=tmp_path)
    np.testing.assert_array_equal(again.mode_shapes, first.mode_shapes)


def test_surface_lookup_is_shared_across_sizes_and_gives_the_same_closest_points(small_mesh):
    from synth.sound.audio import surface_point_weights

    modal_module._SURFACE_LOOKUPS.clear()
    small = modal_model(small_mesh, STEEL, size_m=0.1, mode_budget=10, cache=False)
    large = modal_model(small_mesh, "aluminum", size_m=3.0, mode_budget=10, cache=False)
    assert small.surface_lookup[0] is large.surface_lookup[0]
    rng = np.random.default_rng(0)
    corner = rng.integers(0, len(small.boundary_faces), 20)
    weights = rng.dirichlet(np.ones(3), 20)
    for model in (small, large):
        points = np.einsum("kc,kcd->kd", weights, model.vertices[model.boundary_faces[corner]])
        tri, w, _ = surface_point_weights(model, points)
        on = np.einsum("kc,kcd->kd", w, model.vertices[tri])
        np.testing.assert_allclose(on, points, atol=1e-9 * model.size_m)
