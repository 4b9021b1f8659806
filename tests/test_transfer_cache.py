"""The cached radiation tier (synth.sound.transfer_cache): size-free BEM far fields on a kappa grid.

Needs bempp-cl (the ``bem`` extra) for the solves; shares the process's numba compilation with the other
BEM tests when they run in the same worker.  Spheres of 320 triangles: their polyhedral geometry dominates the
error against the analytic fields (see tests/test_radiation.py).
"""

from __future__ import annotations

import dataclasses
import math
import warnings

import numpy as np
import pytest
import trimesh

from synth.geometry.tetmesh import tetrahedralize
from synth.materials import Material
from synth.sound import radiation as tr
from synth.sound import transfer_cache as tc
from synth.sound.modal import modal_model
from synth.sound.radiation import RadiationError, compute_transfer, fibonacci_directions, sphere_far_field

A = 0.05
SOFT = Material(name="soft-foam", youngs_modulus_pa=1e5, poisson_ratio=0.3, density_kg_m3=1000.0,
                damping_stiffness_s=1e-5)


def _model(size_m=None, material=SOFT):
    mesh = tetrahedralize(trimesh.creation.icosphere(subdivisions=2, radius=A), resolution=0.3)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return modal_model(mesh, material, mode_budget=12, size_m=size_m)


@pytest.fixture(scope="module")
def sphere_model():
    return _model()


def _prescribed(model, ka):
    """The model with two 'modes', uniform radial motion and +z translation, at ka (a: the sphere's radius)."""
    center = (model.corner_vertices.min(axis=0) + model.corner_vertices.max(axis=0)) / 2
    nodes = model.vertices - center
    norms = np.linalg.norm(nodes, axis=1, keepdims=True)
    radial = np.divide(nodes, norms, out=np.zeros_like(nodes), where=norms > 0)  # the centre node does not move
    translation = np.tile([0.0, 0.0, 1.0], (len(nodes), 1))
    radius = float(np.max(norms))
    frequency = ka * tr.SPEED_OF_SOUND_M_S / (2 * math.pi * radius)
    return dataclasses.replace(model, frequencies_hz=np.array([frequency, frequency]),
                               damping_ratios=np.array([0.01, 0.01]),
                               mode_shapes=np.stack([radial.ravel(), translation.ravel()], axis=1)), radius, frequency


@pytest.mark.parametrize("ka", [0.5, 2.0])
def test_cached_tier_matches_analytic_spheres(sphere_model, ka, tmp_path):
    pytest.importorskip("bempp_cl")
    model, radius, frequency = _prescribed(sphere_model, ka)
    transfer = compute_transfer(model, tier="cached", cache_dir=tmp_path)
    assert transfer.tier == "cached"
    directions = fibonacci_directions(64)
    far = transfer.far_field(directions)
    for column, kind, displacement in ((0, "pulsating", 1.0), (1, "oscillating", np.array([0.0, 0.0, 1.0]))):
        reference = sphere_far_field(directions, kind=kind, radius_m=radius, frequency_hz=frequency,
                                     displacement_m=displacement)
        error = np.max(np.abs(far[:, column] - reference)) / np.max(np.abs(reference))
        assert error < 0.05, (kind, ka, error)


def test_one_solve_serves_every_size_and_the_cache_keys(tmp_path, monkeypatch):
    pytest.importorskip("bempp_cl")
    small, large = _model(size_m=0.1), _model(size_m=0.37)
    assert small.reference_identity()[0] == large.reference_identity()[0]
    small, large = small.select_modes(slice(0, 1)), large.select_modes(slice(0, 1))
    assert small.reference_identity() is not None
    first = tc.cached_transfer(small, cache_dir=tmp_path)
    n_entries = len(list((tmp_path / "transfer_cached").glob("*.npz")))
    assert n_entries == 2  # the two grid points around the mode's kappa
    tc._ENTRIES.clear()

    def no_solve(*args, **kwargs):
        raise AssertionError("a size change must not solve again")

    monkeypatch.setattr(tc, "_solve_grid_point", no_solve)
    reused = tc.cached_transfer(large, cache_dir=tmp_path)  # every entry from disk
    monkeypatch.undo()
    fresh = tc.cached_transfer(large, cache=False)
    directions = fibonacci_directions(32)
    np.testing.assert_allclose(reused.far_field(directions), fresh.far_field(directions), rtol=1e-6,
                               atol=1e-6 * np.max(np.abs(fresh.far_field(directions))))
    # the closed-form size law: F = rho0 w^2 sqrt(L / rho) F_ref, with the same kappa at both sizes
    ratio = large.size_m / small.size_m
    expected = first.coefficients * ratio ** -2 * math.sqrt(ratio)  # w^2 ~ 1 / L^2
    np.testing.assert_allclose(reused.coefficients, expected, rtol=1e-6, atol=1e-6 * np.abs(expected).max())
    # another material moves kappa: new entries, keyed apart from the first ones
    harder = dataclasses.replace(SOFT, name="harder", youngs_modulus_pa=1.3e5)
    other = _model(size_m=0.1, material=harder).select_modes(slice(0, 1))
    tc.cached_transfer(other, cache_dir=tmp_path)
    assert len(list((tmp_path / "transfer_cached").glob("*.npz"))) > n_entries


def test_a_model_whose_modes_were_replaced_is_keyed_by_content(sphere_model):
    assert sphere_model.reference_identity() is not None
    changed = dataclasses.replace(sphere_model, mode_shapes=sphere_model.mode_shapes * 2.0)
    assert changed.reference_identity() is None
    subset = dataclasses.replace(sphere_model, mode_shapes=sphere_model.mode_shapes[:, :2])
    assert subset.reference_identity() is None
    a, b = tc._mode_identities(changed), tc._mode_identities(sphere_model)
    assert len(set(a)) == changed.n_modes and not set(a) & set(b)


def test_kappa_grid_and_polar_interpolation():
    j, t = tc.kappa_grid(np.array([1.0, 1.05 ** 3.5, 0.5]))
    np.testing.assert_array_equal(j, [0, 3, math.floor(math.log(0.5) / math.log(1.05))])
    np.testing.assert_allclose(t[:2], [0.0, 0.5], atol=1e-12)
    a = np.array([[2.0 * np.exp(0.1j)]])
    b = np.array([[8.0 * np.exp(0.5j)]])
    mid = tc._polar_mix(a, b, np.array([0.5]))
    np.testing.assert_allclose(mid, [[4.0 * np.exp(0.3j)]], rtol=1e-12)
    with pytest.raises(RadiationError, match="kappa_grid_ratio"):
        tc.kappa_grid(np.array([1.0]), ratio=1.0)


def test_cached_tier_options_are_checked(sphere_model):
    with pytest.raises(RadiationError, match="unknown option"):
        compute_transfer(sphere_model, tier="cached", n_directions=10)
    with pytest.raises(RadiationError, match="center_m"):
        compute_transfer(sphere_model, tier="cached", center_m=np.zeros(3))
    with pytest.raises(RadiationError, match="max_vertices"):
        compute_transfer(sphere_model, tier="cached", max_vertices=2)


@pytest.mark.parametrize("ka, method", [(8.0, "kirchhoff"), (40.0, "diffuse")])
def test_kirchhoff_and_diffuse_fallbacks_tend_to_the_pulsating_sphere(sphere_model, tmp_path, ka, method):
    model, radius, frequency = _prescribed(sphere_model, ka)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        transfer = tc.cached_transfer(model, max_vertices=4, cache_dir=tmp_path)
        j = int(tc.kappa_grid(model.angular_frequencies_rad_s[:1] * model.size_m / tr.SPEED_OF_SOUND_M_S)[0][0])
        entries = tc.reference_far_fields(model, [(0, j)], max_vertices=4, cache_dir=tmp_path)
    assert entries[(0, j)].method == method
    directions = fibonacci_directions(64)
    reference = sphere_far_field(directions, kind="pulsating", radius_m=radius, frequency_hz=frequency)
    level = 20 * np.log10(np.abs(transfer.far_field(directions)[:, 0]) / np.abs(reference))
    assert np.max(np.abs(level)) < 1.5  # the plane-wave impedance is a relative ~1/(ka) off the sphere's
