"""Acoustic transfer: harmonics, compact moments, sign conventions through synthesis, BEM vs analytic spheres.

The bem tests need bempp-cl (the ``bem`` extra) and are skipped without it; they share one
process-wide numba compilation (~50-100 s) and solve on a 320-triangle icosphere, whose
polyhedral geometry (volume 3.4 % and area 1.9 % below the sphere's) dominates their error.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import warnings

import numpy as np
import pytest
import scipy.special
import trimesh

from synth.sound import radiation as tr
from synth.sound.audio import Impact, Pickup, synthesize_impacts
from synth.materials import Material
from synth.sound.modal import modal_model
from synth.geometry.tetmesh import tetrahedralize
from synth.sound.radiation import (
    TIERS,
    AcousticTransfer,
    RadiationError,
    compact_moments,
    compute_transfer,
    fibonacci_directions,
    mode_transfer_at,
    multipole_degree,
    spherical_harmonics,
    sphere_far_field,
    sphere_pressure,
    surface_of_model,
    transfer_from_surface,
)

RHO, C = tr.AIR_DENSITY_KG_M3, tr.SPEED_OF_SOUND_M_S
A = 0.05  # sphere radius, m
FS = 44_100
#: Polyhedral 320-face icosphere vs the sphere: 3.4 % less volume, 1.9 % less area (see module docstring).
BEM_RTOL = 0.05


def rel_err(x, ref):
    return float(np.max(np.abs(np.asarray(x) - ref)) / np.max(np.abs(ref)))


def icosphere(subdivisions=2):
    ico = trimesh.creation.icosphere(subdivisions=subdivisions, radius=A)
    return np.asarray(ico.vertices), np.asarray(ico.faces)


def prescribed(vertices, kind):
    """Unit-amplitude displacement fields (n_vertices, 3): radial (pulsating) or +z translation."""
    if kind == "pulsating":
        return vertices / np.linalg.norm(vertices, axis=1, keepdims=True)
    return np.tile([0.0, 0.0, 1.0], (len(vertices), 1))


def analytic_args(kind):
    return dict(kind=kind, radius_m=A, displacement_m=1.0 if kind == "pulsating" else np.array([0.0, 0.0, 1.0]))


def select_modes(model, index):
    index = np.atleast_1d(index)
    return dataclasses.replace(
        model, frequencies_hz=model.frequencies_hz[index], damping_ratios=model.damping_ratios[index],
        mode_shapes=model.mode_shapes[:, index],
    )


@pytest.fixture(scope="module")
def soft_sphere():
    """A 5 cm foam-like sphere (c_s = 10 m/s) whose modes have ka ~ 0.1: compact is valid there."""
    mesh = tetrahedralize(trimesh.creation.icosphere(subdivisions=2, radius=A), resolution=0.3)
    soft = Material(name="soft-foam", youngs_modulus_pa=1e5, poisson_ratio=0.3, density_kg_m3=1000.0,
                    damping_stiffness_s=1e-5)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return modal_model(mesh, soft, mode_budget=40)


@pytest.fixture(scope="module")
def breathing_index(soft_sphere):
    v, f, u = surface_of_model(soft_sphere)
    q, _ = compact_moments(v, f, u)
    rms = np.sqrt(np.einsum("vdi,vdi->i", u, u) / len(v))
    ratio = np.abs(q) / (4 * np.pi * A**2 * rms)
    i = int(np.argmax(ratio))
    assert ratio[i] > 0.9, "the sphere should have one nearly uniform breathing mode"
    return i


# ----------------------------------------------------------------------------- directions, harmonics


def test_fibonacci_directions_are_unit_and_balanced():
    d = fibonacci_directions(300)
    assert d.shape == (300, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, rtol=0, atol=1e-12)
    assert np.linalg.norm(d.mean(axis=0)) < 1e-2
    with pytest.raises(RadiationError, match="n_directions"):
        fibonacci_directions(0)


@pytest.mark.parametrize("degree", [0, 1, 7, 30])
def test_spherical_harmonics_match_scipy(degree):
    d = fibonacci_directions(97)
    theta, phi = np.arccos(d[:, 2]), np.mod(np.arctan2(d[:, 1], d[:, 0]), 2 * np.pi)
    ref = np.stack([scipy.special.sph_harm_y(l, m, theta, phi) for l in range(degree + 1) for m in range(-l, l + 1)],
                   axis=1)
    np.testing.assert_allclose(spherical_harmonics(degree, d), ref, rtol=0, atol=1e-12, err_msg=f"degree={degree}")


def test_harmonic_fit_is_exact_for_band_limited_patterns(rng):
    degree = 9
    grid = fibonacci_directions(2 * (degree + 1) ** 2)
    coefficients = rng.normal(size=(3, (degree + 1) ** 2)) + 1j * rng.normal(size=(3, (degree + 1) ** 2))
    values = spherical_harmonics(degree, grid) @ coefficients.T
    fitted, residuals = tr._fit_harmonics(grid, values, np.full(3, degree), degree)
    np.testing.assert_allclose(fitted, coefficients, rtol=0, atol=1e-10)
    assert np.all(residuals < 1e-12)
    assert multipole_degree(0.0) == 2 and multipole_degree(10.0) > 10


# ----------------------------------------------------------------------------- analytic spheres


@pytest.mark.parametrize("kind", ["pulsating", "oscillating"])
@pytest.mark.parametrize("ka", [0.1, 1.0, 3.0])
def test_analytic_spheres_satisfy_helmholtz_neumann_and_radiate(kind, ka):
    f = ka / A * C / (2 * np.pi)
    k, omega = ka / A, 2 * np.pi * f
    args = analytic_args(kind)
    n = np.array([0.48, -0.6, 0.64])  # unit
    # Neumann condition dp/dr(a) = rho w^2 u_n by a one-sided difference (O(h/a) = 1e-6)
    h = 1e-6 * A
    dpdr = (sphere_pressure((A + 2 * h) * n, frequency_hz=f, **args) - sphere_pressure(A * n, frequency_hz=f, **args)) / (2 * h)
    un = 1.0 if kind == "pulsating" else n[2]
    np.testing.assert_allclose(dpdr, RHO * omega**2 * un, rtol=1e-4, err_msg=f"{kind} ka={ka}")
    # Helmholtz equation at x = 2a n: 7-point Laplacian
    x, step = 2 * A * n, 1e-3 * A
    stencil = [x] + [x + s * step * e for e in np.eye(3) for s in (1, -1)]
    p = sphere_pressure(np.array(stencil), frequency_hz=f, **args)
    laplacian = (p[1:].sum() - 6 * p[0]) / step**2
    assert abs(laplacian + k**2 * p[0]) < 1e-4 * k**2 * abs(p[0]) + 1e-6 * abs(p[0]) / A**2
    # far-field limit r e^{ikr} p -> F
    r = 1e7 * A  # the dipole near-field term is 1/(kr) <= 1e-6
    far = sphere_pressure(r * n, frequency_hz=f, **args) * r * np.exp(1j * k * r)
    np.testing.assert_allclose(far, sphere_far_field(n, frequency_hz=f, **args)[0], rtol=1e-5)


def test_sphere_helpers_validate_arguments():
    with pytest.raises(RadiationError, match="kind"):
        sphere_pressure([[1.0, 0, 0]], kind="breathing", radius_m=A, frequency_hz=100.0)
    with pytest.raises(RadiationError, match="radius_m"):
        sphere_far_field([[1.0, 0, 0]], kind="pulsating", radius_m=-1.0, frequency_hz=100.0)
    with pytest.raises(RadiationError, match="outside the sphere"):
        sphere_pressure([[0.01, 0, 0]], kind="pulsating", radius_m=A, frequency_hz=100.0)


# ----------------------------------------------------------------------------- compact tier


def test_compact_moments_of_rigid_motions_and_pulsation():
    v, f = icosphere()
    poly = trimesh.Trimesh(v, f)
    q, d = compact_moments(v, f, np.stack([prescribed(v, "oscillating"), prescribed(v, "pulsating")], axis=2))
    # translation: no net volume change, dipole moment = volume x displacement (divergence theorem)
    assert abs(q[0]) < 1e-15
    np.testing.assert_allclose(d[0], [0, 0, poly.volume], rtol=1e-12, atol=1e-18)
    # radial unit displacement: Q = int r_hat . n dA, below the area (r_hat . n ~ 0.985 on these facets); no dipole
    assert 0.98 * poly.area < q[1] < poly.area
    assert np.max(np.abs(d[1])) < 1e-15
    # a rigid rotation moves no air
    omega_vec = np.array([0.3, -0.2, 0.9])
    q_rot, d_rot = compact_moments(v, f, np.cross(omega_vec, v))
    assert abs(q_rot[0]) < 1e-15 and np.max(np.abs(d_rot)) < 1e-15


def test_compact_far_field_formula_and_sign():
    v, f = icosphere()
    freq = 200.0
    k, omega = 2 * np.pi * freq / C, 2 * np.pi * freq
    fields = np.stack([prescribed(v, "pulsating"), prescribed(v, "oscillating")], axis=2)
    transfer = transfer_from_surface(v, f, fields, [freq, freq], tier="compact")
    q, d = compact_moments(v, f, fields)
    dirs = fibonacci_directions(40)
    expected = -(RHO * omega**2 / (4 * np.pi)) * (q[None, :] + 1j * k * dirs @ d.T)
    np.testing.assert_allclose(transfer.far_field(dirs), expected, rtol=1e-12)
    # pressure follows the volume acceleration: for outward motion (Q > 0) the pressure is negative
    # in phase with displacement (p = rho0 Q''/(4 pi r), Q'' = -w^2 Q)
    assert transfer.far_field(dirs)[0, 0].real < 0
    # low-ka pulsating sphere: compact monopole = analytic up to the polyhedron (Q within 2 % of 4 pi a^2)
    ka = k * A
    assert ka < 0.2
    exact = sphere_far_field(dirs, frequency_hz=freq, **analytic_args("pulsating"))
    assert rel_err(transfer.far_field(dirs)[:, 0], exact) < 0.035 + ka**2
    # translating sphere: the compact dipole is 2/3 of the exact one (it lacks the added mass)
    exact_dipole = sphere_far_field(dirs, frequency_hz=freq, **analytic_args("oscillating"))
    ratio = np.abs(transfer.far_field(dirs)[:, 1]).max() / np.abs(exact_dipole).max()
    assert abs(ratio - 2 / 3 * 0.966) < 0.01  # polyhedral volume 0.966 of the sphere's


def test_far_field_is_referred_to_the_expansion_centre():
    v, f = icosphere()
    fields = np.stack([prescribed(v, "pulsating"), prescribed(v, "oscillating")], axis=2)
    base = transfer_from_surface(v, f, fields, [250.0, 250.0], tier="compact")
    offset = np.array([0.3, -0.1, 0.2])
    moved = transfer_from_surface(v + offset, f, fields, [250.0, 250.0], tier="compact")
    np.testing.assert_allclose(moved.center_m, offset, atol=1e-15)
    dirs = fibonacci_directions(20)
    np.testing.assert_allclose(moved.far_field(dirs), base.far_field(dirs), rtol=1e-9)
    # another centre only shifts the phase, by e^{ik r_hat . (c_old - c_new)} (exact for the l <= 1 terms
    # of a pure monopole only, so check the pulsating field at low ka)
    k = float(base.wavenumbers_rad_m[0])
    shifted = transfer_from_surface(v, f, fields[:, :, :1], [250.0], tier="compact", center_m=[0.0, 0.0, 0.01])
    expected = base.far_field(dirs)[:, 0] * (1 + 1j * k * dirs @ [0.0, 0.0, -0.01])
    np.testing.assert_allclose(shifted.far_field(dirs)[:, 0], expected, rtol=1e-9)


def test_compact_near_field_is_point_monopole_plus_dipole():
    v, f = icosphere()
    freq = 300.0
    k = 2 * np.pi * freq / C
    transfer = transfer_from_surface(v, f, prescribed(v, "oscillating")[:, :, None], [freq], tier="compact")
    dirs = fibonacci_directions(10)
    for r in (2 * A, 10 * A):
        expected = transfer.far_field(dirs)[:, 0] * np.exp(-1j * k * r) / r * (1 + 1 / (1j * k * r))
        np.testing.assert_allclose(transfer.pressure(r * dirs)[:, 0], expected, rtol=1e-10, err_msg=f"r={r}")
    with pytest.raises(RadiationError, match="inside the bounding sphere"):
        transfer.pressure([0.0, 0.0, 0.5 * A])


def test_compact_breathing_mode_through_synthesis(soft_sphere, breathing_index):
    """Impact -> breathing mode -> p(t) r = rho0 a^2 u_n''(t) (low-ka pulsating sphere), with the right sign."""
    model = select_modes(soft_sphere, breathing_index)
    transfer = compute_transfer(model, tier="compact")
    ka = float(transfer.helmholtz_numbers[0])
    assert ka < 0.15
    vertex = int(np.argmax(model.vertices[:, 2]))  # the north pole: on the surface
    impacts = [Impact(time_s=0.001, impulse_ns=1e-3, vertex=vertex)]
    rotation = trimesh.transformations.rotation_matrix(0.7, [1, 2, 3])[:3, :3]
    values, distance = mode_transfer_at(transfer, listener_position_m=[1.0, 2.0, -0.5],
                                        object_position_m=[0.2, 0.1, 0.0], object_rotation=rotation)
    pressure_times_r = synthesize_impacts(model, impacts, quantity="displacement", mode_transfer=values,
                                          duration_s=0.1).samples.astype(np.float64)
    radial = tuple(model.vertex_normals[vertex])
    accel = synthesize_impacts(model, impacts, quantity="acceleration", pickup=Pickup(direction=radial, vertex=vertex),
                               duration_s=0.1).samples.astype(np.float64)
    expected = RHO * A**2 * accel
    # tolerance: polyhedron (2 %), non-uniformity of the FEM breathing mode at one vertex,
    # |1 + ika| - 1 (0.5 %), and 2 zeta (the transfer is evaluated at the undamped w)
    err = np.linalg.norm(pressure_times_r - expected) / np.linalg.norm(expected)
    assert err < 0.06, f"relative error {err:.3f}"
    assert np.dot(pressure_times_r, expected) > 0
    assert distance == pytest.approx(np.linalg.norm(np.array([1.0, 2.0, -0.5]) - [0.2, 0.1, 0.0]), rel=1e-3)


# ----------------------------------------------------------------------------- none tier and the pose


@pytest.fixture(scope="module")
def steel_bar():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return modal_model(tetrahedralize("bar", resolution=0.05), "steel", mode_budget=12)


def test_none_tier_reproduces_modal_acceleration_sum(steel_bar):
    transfer = compute_transfer(steel_bar, tier="none")
    dirs = fibonacci_directions(7)
    np.testing.assert_allclose(transfer.far_field(dirs), np.tile(-steel_bar.angular_frequencies_rad_s**2, (7, 1)),
                               rtol=1e-12)
    values, distance = mode_transfer_at(transfer, listener_position_m=[0, 0, 2.0], object_position_m=[0, 0, 0])
    impacts = [Impact(time_s=0.0, impulse_ns=1e-3, point=tuple(steel_bar.vertices.max(axis=0) * [0.4, 0.3, 1.0])),
               Impact(time_s=0.05, impulse_ns=5e-4, vertex=3)]
    heard = synthesize_impacts(steel_bar, impacts, quantity="displacement", mode_transfer=values, duration_s=0.2)
    accel_sum = synthesize_impacts(steel_bar, impacts, quantity="acceleration", mode_transfer=np.ones(steel_bar.n_modes),
                                   duration_s=0.2)
    x, ref = heard.samples.astype(np.float64), accel_sum.samples.astype(np.float64)
    # -w^2 vs s^2 = (-zeta w + i w_d)^2: |s^2 + w^2| = 2 zeta w^2 per mode
    zeta = float(steel_bar.damping_ratios.max())
    assert np.linalg.norm(x - ref) <= (3 * zeta + 1e-6) * np.linalg.norm(ref)
    assert distance == pytest.approx(2.0 - float(transfer.center_m[2]))


def _dipole_transfer():
    v, f = icosphere()
    return transfer_from_surface(v, f, prescribed(v, "oscillating")[:, :, None], [150.0], tier="compact")


def test_mode_transfer_at_uses_the_pose():
    transfer = _dipole_transfer()  # dipole along the object's z axis
    rot_y = trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0])[:3, :3]  # object z -> world x
    position = np.array([1.0, -2.0, 0.5])
    along, r1 = mode_transfer_at(transfer, listener_position_m=position + [3.0, 0, 0], object_position_m=position,
                                 object_rotation=rot_y)
    across, r2 = mode_transfer_at(transfer, listener_position_m=position + [0, 0, 3.0], object_position_m=position,
                                  object_rotation=rot_y)
    assert r1 == pytest.approx(3.0) and r2 == pytest.approx(3.0)
    np.testing.assert_allclose(along, transfer.far_field([0, 0, 1.0])[0], rtol=1e-12)
    assert abs(across[0]) < 1e-12 * abs(along[0])
    # moving and rotating object and listener together changes nothing
    rng = np.random.default_rng(3)
    rot = trimesh.transformations.random_rotation_matrix(rng.random(3))[:3, :3]
    listener = np.array([0.3, 0.9, -1.2])
    base, rb = mode_transfer_at(transfer, listener_position_m=listener, object_position_m=[0, 0, 0])
    moved, rm = mode_transfer_at(transfer, listener_position_m=rot @ listener + position, object_position_m=position,
                                 object_rotation=rot)
    np.testing.assert_allclose(moved, base, rtol=1e-12)
    assert rm == pytest.approx(rb)


def test_near_field_option():
    transfer = _dipole_transfer()
    k = float(transfer.wavenumbers_rad_m[0])
    far, r = mode_transfer_at(transfer, listener_position_m=[0, 0, 0.2], object_position_m=[0, 0, 0])
    near, _ = mode_transfer_at(transfer, listener_position_m=[0, 0, 0.2], object_position_m=[0, 0, 0], near_field=True)
    np.testing.assert_allclose(near, far * (1 + 1 / (1j * k * r)), rtol=1e-10)
    very_far, _ = mode_transfer_at(transfer, listener_position_m=[0, 0, 1e4], object_position_m=[0, 0, 0],
                                   near_field=True)
    np.testing.assert_allclose(very_far, far, rtol=1e-3)


def test_invalid_arguments_are_named(steel_bar):
    with pytest.raises(RadiationError, match=r"unknown transfer tier 'fmm'.*'none', 'compact', 'bem'"):
        compute_transfer(steel_bar, tier="fmm")
    assert TIERS == ("none", "compact", "bem", "cached")
    with pytest.raises(RadiationError, match=r"unknown option\(s\) \['burton_miller'\] for tier 'compact'"):
        compute_transfer(steel_bar, tier="compact", burton_miller=False)
    with pytest.raises(RadiationError, match="speed_of_sound_m_s"):
        compute_transfer(steel_bar, tier="none", speed_of_sound_m_s=0.0)
    with pytest.raises(RadiationError, match="air_density_kg_m3"):
        compute_transfer(steel_bar, tier="none", air_density_kg_m3=float("nan"))
    with pytest.raises(RadiationError, match="center_m"):
        compute_transfer(steel_bar, tier="none", center_m=[0, 0])
    with pytest.raises(RadiationError, match="model must be a ModalModel"):
        compute_transfer("bar", tier="none")
    transfer = compute_transfer(steel_bar, tier="compact")
    assert isinstance(transfer, AcousticTransfer) and transfer.degree == 1
    with pytest.raises(RadiationError, match="coefficients must have"):
        dataclasses.replace(transfer, coefficients=transfer.coefficients[:, :3])
    with pytest.raises(RadiationError, match="tier must be one of"):
        dataclasses.replace(transfer, tier="exact")
    with pytest.raises(RadiationError, match="unit vectors"):
        transfer.far_field([[1.0, 1.0, 0.0]])
    with pytest.raises(RadiationError, match="NaN"):
        transfer.far_field([[np.nan, 0.0, 1.0]])
    with pytest.raises(RadiationError, match=r"shape \(n, 3\)"):
        transfer.far_field(np.ones((4, 2)))
    with pytest.raises(RadiationError, match="object_rotation must be a rotation"):
        mode_transfer_at(transfer, listener_position_m=[1, 0, 0], object_position_m=[0, 0, 0],
                         object_rotation=np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(RadiationError, match="listener_position_m must be a finite 3-vector"):
        mode_transfer_at(transfer, listener_position_m=[1, 0], object_position_m=[0, 0, 0])
    with pytest.raises(RadiationError, match="coincides"):
        mode_transfer_at(transfer, listener_position_m=transfer.center_m, object_position_m=[0, 0, 0])
    v, f = icosphere()
    with pytest.raises(RadiationError, match="closed surface"):
        transfer_from_surface(v, f[:-1], prescribed(v, "pulsating")[:, :, None], [100.0], tier="compact")
    with pytest.raises(RadiationError, match="frequencies_hz"):
        transfer_from_surface(v, f, prescribed(v, "pulsating")[:, :, None], [-1.0], tier="compact")
    with pytest.raises(RadiationError, match="displacements must be"):
        transfer_from_surface(v, f, np.zeros((3, 3, 1)), [100.0], tier="compact")


def test_bem_without_bempp_says_how_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "bempp_cl", None)
    monkeypatch.setitem(sys.modules, "bempp_cl.api", None)
    v, f = icosphere()
    with pytest.raises(ImportError, match=r"bempp-cl==0\.4\.2"):
        transfer_from_surface(v, f, prescribed(v, "pulsating")[:, :, None], [100.0], tier="bem", cache=False)


def test_bem_refuses_oversized_surfaces():
    v, f = icosphere()
    with pytest.raises(RadiationError, match="max_vertices=100"):
        transfer_from_surface(v, f, prescribed(v, "pulsating")[:, :, None], [100.0], tier="bem", max_vertices=100)
    with pytest.raises(RadiationError, match="n_directions must be an integer >="):
        transfer_from_surface(v, f, prescribed(v, "pulsating")[:, :, None], [100.0], tier="bem", n_directions=10)
    with pytest.raises(RadiationError, match="quadrature_order"):
        transfer_from_surface(v, f, prescribed(v, "pulsating")[:, :, None], [100.0], tier="bem", quadrature_order=0)


# ----------------------------------------------------------------------------- bem tier (needs bempp-cl)

KA_VALUES = (0.5, 1.0, 2.0, math.pi)  # pi: the first interior Dirichlet eigenvalue (j0(ka) = 0)


@pytest.fixture(scope="module")
def bem_spheres():
    """Both analytic problems at all ka values in one call: 4 assemblies, shared by both kinds."""
    pytest.importorskip("bempp_cl.api")
    v, f = icosphere()
    kinds = ("pulsating", "oscillating")
    fields = np.stack([prescribed(v, kind) for kind in kinds for _ in KA_VALUES], axis=2)
    freqs = np.array([ka / A * C / (2 * np.pi) for _ in kinds for ka in KA_VALUES])
    transfer = transfer_from_surface(v, f, fields, freqs, tier="bem", cache=False)
    return transfer, {(kind, ka): j * len(KA_VALUES) + i for j, kind in enumerate(kinds)
                      for i, ka in enumerate(KA_VALUES)}


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["pulsating", "oscillating"])
@pytest.mark.parametrize("ka", KA_VALUES)
def test_bem_matches_analytic_spheres(bem_spheres, kind, ka):
    transfer, column = bem_spheres
    i = column[(kind, ka)]
    f = float(transfer.frequencies_hz[i])
    dirs = fibonacci_directions(60)
    far = transfer.far_field(dirs)[:, i]
    far_exact = sphere_far_field(dirs, frequency_hz=f, **analytic_args(kind))
    assert rel_err(far, far_exact) < BEM_RTOL, f"{kind} ka={ka}: far field"
    for r in (2 * A, 3 * A):  # near field from the multipole expansion
        near_exact = sphere_pressure(r * dirs, frequency_hz=f, **analytic_args(kind))
        assert rel_err(transfer.pressure(r * dirs)[:, i], near_exact) < BEM_RTOL, f"{kind} ka={ka}: near field r={r}"
    assert transfer.fit_residuals[i] < 1e-6


@pytest.mark.slow
def test_bem_surface_pressure_matches_pulsating_sphere():
    pytest.importorskip("bempp_cl.api")
    v, f = icosphere()
    normals = trimesh.Trimesh(v, f).face_normals
    ka = 1.0
    k = ka / A
    omega = k * C
    g = RHO * omega**2 * np.einsum("fcd,fd->fc", prescribed(v, "pulsating")[f], normals)[:, :, None]
    p = tr.solve_exterior_neumann(v, f, g, np.array([k]))[:, 0]
    exact = sphere_pressure(v, kind="pulsating", radius_m=A, frequency_hz=omega / (2 * np.pi))
    assert rel_err(p, exact) < 0.02


@pytest.mark.slow
def test_bem_tier_on_a_modal_model_agrees_with_compact_and_is_cached(soft_sphere, breathing_index, monkeypatch):
    pytest.importorskip("bempp_cl.api")
    model = select_modes(soft_sphere, breathing_index)
    bem = compute_transfer(model, tier="bem")
    compact = compute_transfer(model, tier="compact")
    dirs = fibonacci_directions(50)
    # ka ~ 0.1: the breathing mode is a monopole; bem and compact differ by |1 + ika| ~ 0.5 %
    assert rel_err(bem.far_field(dirs), compact.far_field(dirs)) < 0.015
    assert bem.tier == "bem" and bem.mesh_hash == model.mesh_hash

    def boom(*args, **kwargs):
        raise AssertionError("the cached surface solution was not used")

    monkeypatch.setattr(tr, "solve_exterior_neumann", boom)
    again = compute_transfer(model, tier="bem")  # the finished transfer is cached
    np.testing.assert_array_equal(again.coefficients, bem.coefficients)
    # another centre or direction grid re-integrates the cached surface solution, without solving
    shifted = compute_transfer(model, tier="bem", center_m=bem.center_m + [0.0, 0.0, 0.002], n_directions=300)
    assert shifted.n_directions == 300
    assert rel_err(np.abs(shifted.far_field(dirs)), np.abs(bem.far_field(dirs))) < 1e-3
    # a different speed of sound is a different problem: not a cache hit
    with pytest.raises(AssertionError, match="cached"):
        compute_transfer(model, tier="bem", speed_of_sound_m_s=340.0)


@pytest.mark.slow
def test_bem_warns_when_the_mesh_is_too_coarse():
    pytest.importorskip("bempp_cl.api")
    v, f = icosphere(1)  # 80 triangles, edges ~ 3 cm
    with pytest.warns(tr.TransferAccuracyWarning, match="elements per wavelength"):
        transfer_from_surface(v, f, prescribed(v, "pulsating")[:, :, None], [4000.0], tier="bem", cache=False)
