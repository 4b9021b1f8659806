"""synth.sound.analytic (bar, plate and sphere references, mode-shape classifiers) and synth.sound.partials
(spectrum and peak picking), each against facts independent of the code under test."""

import math

import numpy as np
import pytest
from scipy.optimize import brentq
from scipy.special import jv, spherical_jn

from synth.errors import ConfigError
from synth.sound import analytic
from synth.sound import partials

STEEL = dict(youngs_modulus_pa=2e11, poisson_ratio=0.29, density_kg_m3=7850.0)


# ------------------------------------------------------------------------------------------- free-free bar

def test_free_free_beta_l_solves_the_frequency_equation():
    roots = analytic.free_free_beta_l(5)
    for x in roots:
        assert abs(math.cos(x) * math.cosh(x) - 1.0) < 1e-9 * math.cosh(x), x
    # the classical values (e.g. Blevins, Formulas for Natural Frequency and Mode Shape, table 8-1)
    np.testing.assert_allclose(roots[:4], [4.7300, 7.8532, 10.9956, 14.1372], atol=6e-5)
    assert np.all(np.diff(roots) > 3.0)
    ratios = roots**2 / roots[0] ** 2
    np.testing.assert_allclose(ratios[:4], analytic.EULER_BERNOULLI_RATIOS, atol=1e-4)


def test_free_free_beta_l_classical_values_and_asymptote():
    roots = analytic.free_free_beta_l(8)
    np.testing.assert_allclose(roots[:4], (4.7300, 7.8532, 10.9956, 14.1372), atol=1e-4)
    # cos x cosh x = 1 tends to cos x = 0: β_n L → (n + 1/2) π
    assert roots[-1] == pytest.approx(8.5 * math.pi, abs=1e-6)
    for bad in (0, -1, 2.0, "3"):
        with pytest.raises(ValueError, match="n must be an integer >= 1"):
            analytic.free_free_beta_l(bad)


def test_euler_bernoulli_frequencies_and_ratios():
    e, rho = STEEL["youngs_modulus_pa"], STEEL["density_kg_m3"]
    hz = analytic.euler_bernoulli_free_free_hz(e, rho, 0.4, 0.02, 4)
    np.testing.assert_allclose(hz / hz[0], (1.0, 2.7565, 5.4039, 8.933), atol=1e-3)
    # ω_1 = 22.373 sqrt(E I / (ρ A L⁴)) (Blevins), I / A = h² / 12
    assert hz[0] == pytest.approx(22.3733 / (2 * math.pi * 0.4**2) * math.sqrt(e * 0.02**2 / 12 / rho), rel=1e-5)
    # f ∝ h / L²
    np.testing.assert_allclose(analytic.euler_bernoulli_free_free_hz(e, rho, 0.8, 0.04, 4), hz / 2, rtol=1e-12)


def test_cowper_shear_coefficient():
    assert analytic.cowper_shear_coefficient(0.0) == pytest.approx(10 / 12)
    assert analytic.cowper_shear_coefficient(0.3) == pytest.approx(13 / 15.3)
    assert analytic.cowper_shear_coefficient(0.5) == pytest.approx(15 / 17.5)


def test_timoshenko_tends_to_euler_bernoulli_and_falls_below_it_for_stubby_bars():
    e, nu, rho = 2e11, 0.29, 7850.0
    slender = (analytic.timoshenko_free_free_hz(e, nu, rho, 1.0, 0.01, 3)
               / analytic.euler_bernoulli_free_free_hz(e, rho, 1.0, 0.01, 3))
    # first-order shear + rotary-inertia correction, 1 - (β r)² (1 + E / (κ G)) / 2 with r² = h² / 12
    beta_r_sq = (analytic.free_free_beta_l(3) * 0.01) ** 2 / 12
    expected = 0.5 * beta_r_sq * (1 + 2 * (1 + nu) / analytic.cowper_shear_coefficient(nu))
    np.testing.assert_allclose(1.0 - slender, expected, rtol=0.1)
    stubby = (analytic.timoshenko_free_free_hz(e, nu, rho, 0.1, 0.02, 3)
              / analytic.euler_bernoulli_free_free_hz(e, rho, 0.1, 0.02, 3))
    assert stubby[0] < 0.97 and np.all(np.diff(stubby) < 0), stubby  # higher modes feel shear more
    # converged in the number of Legendre terms
    np.testing.assert_allclose(analytic.timoshenko_free_free_hz(e, nu, rho, 0.4, 0.02, 3, n_terms=24),
                               analytic.timoshenko_free_free_hz(e, nu, rho, 0.4, 0.02, 3, n_terms=40), rtol=1e-8)


def test_timoshenko_at_slenderness_1000_is_euler_bernoulli():
    e, nu, rho = STEEL["youngs_modulus_pa"], STEEL["poisson_ratio"], STEEL["density_kg_m3"]
    ratio = (analytic.timoshenko_free_free_hz(e, nu, rho, 1.0, 1e-3, 3)
             / analytic.euler_bernoulli_free_free_hz(e, rho, 1.0, 1e-3, 3))
    np.testing.assert_allclose(ratio, 1.0, atol=1e-3)
    assert np.all(ratio <= 1.0 + 1e-9)  # shear and rotary inertia only lower the frequencies
    stubby = (analytic.timoshenko_free_free_hz(e, nu, rho, 0.1, 0.025, 3)
              / analytic.euler_bernoulli_free_free_hz(e, rho, 0.1, 0.025, 3))
    assert np.all(stubby < 0.95), stubby


# ------------------------------------------------------------------------------------------- free square plate

def test_plate_references():
    kirchhoff = analytic.kirchhoff_plate_lambda2(0.3, 5)
    np.testing.assert_allclose(kirchhoff, analytic.LEISSA_FREE_SQUARE_NU03, rtol=5e-5)
    # Rayleigh-Ritz values are upper bounds: converged ones lie below every coarser expansion
    coarse = analytic.kirchhoff_plate_lambda2(0.3, 5, n_terms=6)
    assert np.all(coarse >= kirchhoff - 1e-9)
    thin = analytic.mindlin_plate_lambda2(0.3, 1e-3, 5, n_terms=12)
    np.testing.assert_allclose(thin, kirchhoff, rtol=2e-4)
    thick = analytic.mindlin_plate_lambda2(0.3, 0.1, 5, n_terms=12)
    assert np.all(thick < 0.97 * kirchhoff), thick / kirchhoff


def test_kirchhoff_reproduces_leissa():
    # Leissa, Vibration of Plates (NASA SP-160, 1969), completely free square plate, ν = 0.3
    kirchhoff = analytic.kirchhoff_plate_lambda2(0.3, 5)
    np.testing.assert_allclose(kirchhoff[:4], (13.468, 19.596, 24.270, 34.801), rtol=1e-3)
    assert kirchhoff[4] == pytest.approx(kirchhoff[3], rel=1e-9)  # the fourth mode is a degenerate pair


def test_mindlin_tends_to_kirchhoff_as_the_plate_thins():
    kirchhoff = analytic.kirchhoff_plate_lambda2(0.3, 5, n_terms=12)
    errors = [np.max(np.abs(analytic.mindlin_plate_lambda2(0.3, ratio, 5, n_terms=12) / kirchhoff - 1.0))
              for ratio in (0.1, 0.03, 0.01, 0.003)]
    assert np.all(np.diff(errors) < 0), errors
    assert errors[-1] < 5e-4, errors


# ------------------------------------------------------------------------------------------- Lamb's free sphere

def _sato_usami_determinant(n, eta, nu):
    """Sato & Usami (1962), eq. 2.2: the spheroidal frequency equation in cylindrical Bessel functions,
    written independently of synth.sound.analytic's own derivation."""
    x, y = eta / math.sqrt(2 * (1 - nu) / (1 - 2 * nu)), eta
    a = (0.5 - n * (n - 1) / y**2) * jv(n + 0.5, x) - (2 * x / y**2) * jv(n + 1.5, x)
    b = -2 * n * (n + 1) * (((n - 1) / y**2) * jv(n + 0.5, x) - (x / y**2) * jv(n + 1.5, x))
    c = ((n - 1) / y**2) * jv(n + 0.5, y) - (1 / y) * jv(n + 1.5, y)
    d = (2 / y) * jv(n + 1.5, y) + (2 * (n**2 - 1) / y**2 - 1) * jv(n + 0.5, y)
    return a * d - b * c


@pytest.mark.parametrize("nu", [0.0, 0.25, 0.29, 0.45])
@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_lamb_spheroidal_roots_agree_with_sato_usami(n, nu):
    for eta in analytic.lamb_sphere_spheroidal(n, nu, 2):
        lo, hi = eta - 0.02, eta + 0.02
        assert _sato_usami_determinant(n, lo, nu) * _sato_usami_determinant(n, hi, nu) < 0
        assert brentq(lambda e: _sato_usami_determinant(n, e, nu), lo, hi, xtol=1e-13) == pytest.approx(eta, abs=1e-9)


def test_lamb_sphere_known_values():
    # Lamb (1882), Poisson ratio 1/4: the gravest spheroidal mode (n = 2) at ωa/c_T = 2.640 and the
    # breathing mode (n = 0) at ωa/c_L = 0.816 π
    assert analytic.lamb_sphere_spheroidal(2, 0.25)[0] == pytest.approx(2.6399, abs=2e-4)
    assert analytic.lamb_sphere_spheroidal(0, 0.25)[0] / math.sqrt(3) / math.pi == pytest.approx(0.816, abs=1e-3)
    # torsional modes do not depend on ν: T2 = 2.5011, T1 (above the rigid rotation) = 5.7635 (the first zero of j_2)
    assert analytic.lamb_sphere_torsional(2)[0] == pytest.approx(2.5011, abs=1e-4)
    assert analytic.lamb_sphere_torsional(1)[0] == pytest.approx(5.7635, abs=1e-4)
    labels = [m["label"] for m in analytic.lamb_sphere_multiplets(0.29, 5)]
    assert labels == ["T2", "S2", "S1", "T3", "S3"]
    with pytest.raises(ValueError, match="n must be"):
        analytic.lamb_sphere_spheroidal(-1, 0.3)


@pytest.mark.parametrize("n", [1, 2, 3, 5])
def test_torsional_roots_satisfy_their_characteristic_equation(n):
    roots = analytic.lamb_sphere_torsional(n, 4)
    assert np.all(roots > 0) and np.all(np.diff(roots) > 0)
    residual = (n - 1) * spherical_jn(n, roots) - roots * spherical_jn(n + 1, roots)
    np.testing.assert_allclose(residual, 0.0, atol=1e-10)
    for eta in roots:  # simple roots: the function changes sign across each
        left, right = ((n - 1) * spherical_jn(n, x) - x * spherical_jn(n + 1, x) for x in (eta - 1e-3, eta + 1e-3))
        assert left * right < 0
    with pytest.raises(ValueError, match="torsional modes need n >= 1"):
        analytic.lamb_sphere_torsional(0)


@pytest.mark.parametrize("nu", [0.25, 0.3])
@pytest.mark.parametrize("n", [0, 1, 2, 3])
def test_spheroidal_determinant_vanishes_at_the_returned_roots(n, nu):
    roots = analytic.lamb_sphere_spheroidal(n, nu, 3)
    assert np.all(np.diff(roots) > 0)
    for eta in roots:
        nearby = max(abs(analytic._spheroidal_determinant(n, eta + d, nu)) for d in (-0.01, 0.01))
        assert abs(analytic._spheroidal_determinant(n, eta, nu)) < 1e-9 * nearby
        left, right = (analytic._spheroidal_determinant(n, eta + d, nu) for d in (-1e-4, 1e-4))
        assert left * right < 0


def test_multiplets_have_2n_plus_1_members_and_ascend():
    multiplets = analytic.lamb_sphere_multiplets(0.29, 12)
    assert len(multiplets) == 12
    for m in multiplets:
        assert m["multiplicity"] == 2 * m["n"] + 1
        assert m["kind"] in ("S", "T") and m["label"].startswith(f"{m['kind']}{m['n']}")
        root = (analytic.lamb_sphere_spheroidal(m["n"], 0.29, m["overtone"] + 1) if m["kind"] == "S"
                else analytic.lamb_sphere_torsional(m["n"], m["overtone"] + 1))[-1]
        assert m["eta"] == root
    assert [m["eta"] for m in multiplets] == sorted(m["eta"] for m in multiplets)
    with pytest.raises(ValueError, match="raise max_degree"):
        analytic.lamb_sphere_multiplets(0.29, 12, max_degree=2)


# ------------------------------------------------------------------------------------------- mode classification

def _bar_grid(length=0.4, width=0.03, thickness=0.02, n=(41, 5, 5)):
    x, y, z = np.meshgrid(*(np.linspace(-s / 2, s / 2, k) for s, k in zip((length, width, thickness), n)),
                          indexing="ij")
    return np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)


def test_classify_bar_modes_labels_synthetic_shapes():
    v = _bar_grid()
    x, y, z = v.T
    profile = np.cos(2 * np.pi * x / 0.4)
    shapes = np.zeros((len(v), 3, 4))
    shapes[:, 2, 0] = profile  # bending across the thickness
    shapes[:, 1, 1] = profile  # lateral bending
    shapes[:, 1, 2], shapes[:, 2, 2] = -z * profile, y * profile  # torsion
    shapes[:, 0, 3] = np.sin(np.pi * x / 0.4)  # axial
    labels, fractions = analytic.classify_bar_modes(v, shapes.reshape(-1, 4))
    assert labels == ["B", "L", "T", "A"]
    np.testing.assert_allclose(np.diag(fractions), 1.0, atol=0.05)
    assert fractions.shape == (4, 4)


def test_radial_and_out_of_plane_fractions():
    rng = np.random.default_rng(1)
    v = rng.normal(size=(200, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    v = np.concatenate([v, -v])  # the classifier centres on the bounding box
    radial = v.copy()  # breathing
    rotation = np.cross([0.0, 0.0, 1.0], v)  # torsional: tangential only
    shapes = np.stack([radial, rotation], axis=2).reshape(-1, 2)
    np.testing.assert_allclose(analytic._radial_fraction(v, shapes), [1.0, 0.0], atol=1e-12)
    flat = np.zeros((50, 3, 2))
    flat[:, 2, 0] = 1.0
    flat[:, 0, 1] = 1.0
    np.testing.assert_allclose(analytic._out_of_plane_fraction(flat.reshape(-1, 2)), [1.0, 0.0])


# ------------------------------------------------------------------------------------------- partials

def test_pick_partials_recovers_a_bar_like_spectrum():
    rate = 44_100
    t = np.arange(int(0.8 * rate)) / rate
    f1 = 523.0
    ratios = (1.0, 2.7565, 5.4039)
    x = sum(a * np.exp(-3 * t) * np.sin(2 * np.pi * f1 * r * t) for a, r in zip((1.0, 0.3, 0.1), ratios))
    freqs, db = partials.spectrum_db(x, rate, window_s=0.6)
    found = partials.pick_partials(freqs, db, f1_guess_hz=530.0, peaks=partials.PeakPicking())
    assert [p["ratio"] for p in found] == pytest.approx(ratios, abs=2e-3)
    assert found[0]["hz"] == pytest.approx(f1, abs=0.5)
    with pytest.raises(ValueError, match="cents"):
        partials.pick_partials(freqs, db, f1_guess_hz=800.0, peaks=partials.PeakPicking())


def test_pick_partials_finds_two_decaying_sinusoids_within_a_bin():
    rate, f_low, f_high = 22_050, 311.0, 1234.5
    t = np.arange(rate) / rate
    x = np.exp(-4 * t) * np.sin(2 * np.pi * f_low * t) + 0.2 * np.exp(-9 * t) * np.sin(2 * np.pi * f_high * t + 1.0)
    freqs, db = partials.spectrum_db(x, rate, window_s=0.5)
    bin_hz = freqs[1] - freqs[0]
    assert db.max() == pytest.approx(0.0, abs=1e-9)  # dB re the maximum
    found = partials.pick_partials(freqs, db, f1_guess_hz=300.0, peaks=partials.PeakPicking())
    assert len(found) == 2
    assert abs(found[0]["hz"] - f_low) < bin_hz and abs(found[1]["hz"] - f_high) < bin_hz
    assert found[0]["ratio"] == 1.0 and found[1]["ratio"] == pytest.approx(f_high / f_low, rel=1e-3)
    assert found[1]["db"] < found[0]["db"]
    with pytest.raises(ValueError, match="silent"):
        partials.spectrum_db(np.zeros(100), rate, window_s=0.5)


def test_peak_picking_config_is_checked():
    assert partials.PeakPicking().n_partials == 5
    with pytest.raises(ConfigError, match="'n_partials' of PeakPicking must be an integer >= 2"):
        partials.PeakPicking(n_partials=1)
    with pytest.raises(ConfigError, match="'threshold_db' of PeakPicking"):
        partials.PeakPicking(threshold_db=3.0)
    with pytest.raises(ConfigError, match="'window_s' of PeakPicking"):
        partials.PeakPicking(window_s=0.0)
