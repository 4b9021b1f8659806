"""The validation experiment: its analytic references, its configs, and one reduced run end to end."""

import argparse
import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.optimize import brentq
from scipy.special import jv

from experiments import validation as v
from synth.errors import ConfigError

SOUNDFONT = Path("/usr/share/sounds/sf2/FluidR3_GM.sf2")


# ------------------------------------------------------------------------------------------- analytic references

def test_free_free_beta_l_solves_the_frequency_equation():
    roots = v.free_free_beta_l(5)
    for x in roots:
        assert abs(math.cos(x) * math.cosh(x) - 1.0) < 1e-9 * math.cosh(x), x
    # the classical values (e.g. Blevins, Formulas for Natural Frequency and Mode Shape, table 8-1)
    np.testing.assert_allclose(roots[:4], [4.7300, 7.8532, 10.9956, 14.1372], atol=6e-5)
    assert np.all(np.diff(roots) > 3.0)
    ratios = roots**2 / roots[0] ** 2
    np.testing.assert_allclose(ratios[:4], v.EULER_BERNOULLI_RATIOS, atol=1e-4)


def test_timoshenko_tends_to_euler_bernoulli_and_falls_below_it_for_stubby_bars():
    e, nu, rho = 2e11, 0.29, 7850.0
    slender = v.timoshenko_free_free_hz(e, nu, rho, 1.0, 0.01, 3) / v.euler_bernoulli_free_free_hz(e, rho, 1.0, 0.01, 3)
    # first-order shear + rotary-inertia correction, 1 - (β r)² (1 + E / (κ G)) / 2 with r² = h² / 12
    beta_r_sq = (v.free_free_beta_l(3) * 0.01) ** 2 / 12
    expected = 0.5 * beta_r_sq * (1 + 2 * (1 + nu) / v.cowper_shear_coefficient(nu))
    np.testing.assert_allclose(1.0 - slender, expected, rtol=0.1)
    stubby = v.timoshenko_free_free_hz(e, nu, rho, 0.1, 0.02, 3) / v.euler_bernoulli_free_free_hz(e, rho, 0.1, 0.02, 3)
    assert stubby[0] < 0.97 and np.all(np.diff(stubby) < 0), stubby  # higher modes feel shear more
    # converged in the number of Legendre terms
    np.testing.assert_allclose(v.timoshenko_free_free_hz(e, nu, rho, 0.4, 0.02, 3, n_terms=24),
                               v.timoshenko_free_free_hz(e, nu, rho, 0.4, 0.02, 3, n_terms=40), rtol=1e-8)


def _sato_usami_determinant(n, eta, nu):
    """Sato & Usami (1962), eq. 2.2: the spheroidal frequency equation in cylindrical Bessel functions,
    written independently of experiments.validation's own derivation."""
    x, y = eta / math.sqrt(2 * (1 - nu) / (1 - 2 * nu)), eta
    a = (0.5 - n * (n - 1) / y**2) * jv(n + 0.5, x) - (2 * x / y**2) * jv(n + 1.5, x)
    b = -2 * n * (n + 1) * (((n - 1) / y**2) * jv(n + 0.5, x) - (x / y**2) * jv(n + 1.5, x))
    c = ((n - 1) / y**2) * jv(n + 0.5, y) - (1 / y) * jv(n + 1.5, y)
    d = (2 / y) * jv(n + 1.5, y) + (2 * (n**2 - 1) / y**2 - 1) * jv(n + 0.5, y)
    return a * d - b * c


@pytest.mark.parametrize("nu", [0.0, 0.25, 0.29, 0.45])
@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_lamb_spheroidal_roots_agree_with_sato_usami(n, nu):
    for eta in v.lamb_sphere_spheroidal(n, nu, 2):
        lo, hi = eta - 0.02, eta + 0.02
        assert _sato_usami_determinant(n, lo, nu) * _sato_usami_determinant(n, hi, nu) < 0
        assert brentq(lambda e: _sato_usami_determinant(n, e, nu), lo, hi, xtol=1e-13) == pytest.approx(eta, abs=1e-9)


def test_lamb_sphere_known_values():
    # Lamb (1882), Poisson ratio 1/4: the gravest spheroidal mode (n = 2) at ωa/c_T = 2.640 and the
    # breathing mode (n = 0) at ωa/c_L = 0.816 π
    assert v.lamb_sphere_spheroidal(2, 0.25)[0] == pytest.approx(2.6399, abs=2e-4)
    assert v.lamb_sphere_spheroidal(0, 0.25)[0] / math.sqrt(3) / math.pi == pytest.approx(0.816, abs=1e-3)
    # torsional modes do not depend on ν: T2 = 2.5011, T1 (above the rigid rotation) = 5.7635 (the first zero of j_2)
    assert v.lamb_sphere_torsional(2)[0] == pytest.approx(2.5011, abs=1e-4)
    assert v.lamb_sphere_torsional(1)[0] == pytest.approx(5.7635, abs=1e-4)
    labels = [m["label"] for m in v.lamb_sphere_multiplets(0.29, 5)]
    assert labels == ["T2", "S2", "S1", "T3", "S3"]
    with pytest.raises(ValueError, match="n must be"):
        v.lamb_sphere_spheroidal(-1, 0.3)


def test_plate_references():
    kirchhoff = v.kirchhoff_plate_lambda2(0.3, 5)
    np.testing.assert_allclose(kirchhoff, v.LEISSA_FREE_SQUARE_NU03, rtol=5e-5)
    # Rayleigh-Ritz values are upper bounds: converged ones lie below every coarser expansion
    coarse = v.kirchhoff_plate_lambda2(0.3, 5, n_terms=6)
    assert np.all(coarse >= kirchhoff - 1e-9)
    thin = v.mindlin_plate_lambda2(0.3, 1e-3, 5, n_terms=12)
    np.testing.assert_allclose(thin, kirchhoff, rtol=2e-4)
    thick = v.mindlin_plate_lambda2(0.3, 0.1, 5, n_terms=12)
    assert np.all(thick < 0.97 * kirchhoff), thick / kirchhoff


def test_pick_partials_recovers_a_bar_like_spectrum():
    rate = 44_100
    t = np.arange(int(0.8 * rate)) / rate
    f1 = 523.0
    ratios = (1.0, 2.7565, 5.4039)
    x = sum(a * np.exp(-3 * t) * np.sin(2 * np.pi * f1 * r * t) for a, r in zip((1.0, 0.3, 0.1), ratios))
    freqs, db = v.spectrum_db(x, rate, window_s=0.6)
    partials = v.pick_partials(freqs, db, f1_guess_hz=530.0, peaks=v.PeakPicking())
    assert [p["ratio"] for p in partials] == pytest.approx(ratios, abs=2e-3)
    assert partials[0]["hz"] == pytest.approx(f1, abs=0.5)
    with pytest.raises(ValueError, match="cents"):
        v.pick_partials(freqs, db, f1_guess_hz=800.0, peaks=v.PeakPicking())


# ------------------------------------------------------------------------------------------- configs

def test_bundled_configs_load():
    small, full = v.load_validation_config("small"), v.load_validation_config("full")
    assert small.name == "small" and full.name == "full"
    assert set(small.fem.cases) == set(v.CASES)
    assert min(full.fem.bar.resolutions) < min(small.fem.bar.resolutions)
    assert {i.group for i in small.recordings.instruments} == {"glockenspiel", "xylophone"}


@pytest.mark.parametrize("data, key", [
    ({"fem": {"bar": {"lenght_m": 0.4}}}, "tiny.fem.bar.lenght_m"),
    ({"fem": {"meshes": 3}}, "tiny.fem.meshes"),
    ({"colour": "red"}, "tiny.colour"),
    ({"recordings": {"peaks": {"threshold": -40}}}, "tiny.recordings.peaks.threshold"),
    ({"recordings": {"instruments": {"glockenspiel": {"notes": [84], "bar": {
        "material": "steel", "length_m": 0.2, "width_m": 0.025, "thickness_m": 0.008, "strike_at": [0, 0]}}}}},
     "tiny.recordings.instruments.glockenspiel.bar.strike_at"),
])
def test_unknown_config_key_is_named(data, key):
    with pytest.raises(ConfigError, match=f"unknown key '{key}'"):
        v.config_from_mapping(data, name="tiny")


def test_bad_config_values():
    with pytest.raises(ConfigError, match="'cases' of FEMConfig"):
        v.config_from_mapping({"fem": {"cases": ["bar", "cube"]}}, name="tiny")
    with pytest.raises(ConfigError, match="'resolutions' of BarCase"):
        v.config_from_mapping({"fem": {"bar": {"resolutions": [0.0]}}}, name="tiny")
    with pytest.raises(ConfigError, match="config file not found|neither a file nor bundled"):
        v.load_validation_config("no_such_config")


# ------------------------------------------------------------------------------------------- end to end

REDUCED = {
    "name": "reduced",
    "description": "test_validation's reduced run",
    "fem": {
        "cases": ["bar", "sphere", "plate"],
        "bar": {"length_m": 0.4, "thickness_m": 0.02, "resolutions": [0.0175, 0.01], "n_bending": 2},
        "sphere": {"radius_m": 0.1, "resolutions": [0.1, 0.05], "n_multiplets": 3},
        "plate": {"side_m": 0.3, "thickness_m": 0.03, "resolutions": [0.035, 0.025], "n_modes": 3},
    },
    "recordings": {
        "enabled": True,
        "soundfont": str(SOUNDFONT),
        "instruments": {
            "glockenspiel": {"notes": [84, 87], "bar": {"material": "steel", "length_m": 0.2, "width_m": 0.025,
                                                         "thickness_m": 0.008, "resolution": 0.02}},
            "xylophone": {"notes": [72, 66], "bar": {"material": "wood", "length_m": 0.4, "width_m": 0.04,
                                                      "thickness_m": 0.022, "resolution": 0.02}},
        },
    },
}


@pytest.fixture(scope="module")
def reduced_run(tmp_path_factory):
    if not SOUNDFONT.is_file():  # the setup script installs it: a missing SoundFont is a broken setup, not a skip
        pytest.fail("FluidR3_GM.sf2 is not installed (apt-get install fluid-soundfont-gm)")
    root = tmp_path_factory.mktemp("validation")
    config_path = root / "reduced.yaml"
    config_path.write_text(yaml.safe_dump(REDUCED))
    out = root / "out"
    parser = argparse.ArgumentParser(prog="audible-shapes")
    v.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["validation", "--config", str(config_path), "-o", str(out)])
    assert args.func(args) == 0
    return out, config_path, json.loads((out / "results.json").read_text())


def _case(result, name):
    return next(c for c in result["fem"] if c["case"] == name)


def test_reduced_run_writes_every_file(reduced_run):
    out, config_path, result = reduced_run
    for name in ("results.md", "results.json", "convergence.png", "spectra.png", "command.txt", "config.yaml"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    for png in ("convergence.png", "spectra.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "command.txt").read_text().strip() == f"audible-shapes validation --config {config_path} -o {out}"
    markdown = (out / "results.md").read_text()
    for text in ("bending 1 (pair)", "T2", "flexural 1", "glockenspiel", "xylophone", "f2/f1"):
        assert text in markdown
    assert result["plots"] == ["convergence.png", "spectra.png"]
    assert not list(out.glob(".*.tmp"))  # atomic writes left no temporary file


def test_reduced_run_fem_errors(reduced_run):
    _, _, result = reduced_run
    bar = _case(result, "bar")
    coarse, fine = bar["runs"]
    for m_coarse, m_fine in zip(coarse["modes"], fine["modes"]):
        # linear tets are stiff in bending: positive errors that fall with the edge length
        assert 0 < m_fine["error_pct"] < m_coarse["error_pct"]
    assert fine["modes"][0]["error_pct"] < 3.5, fine["modes"][0]  # about 2.5 % at edge = h / 5
    assert fine["modes"][0]["hz"] == pytest.approx(fine["modes"][0]["timoshenko_hz"])
    sphere = _case(result, "sphere")
    assert [m["label"] for m in sphere["runs"][-1]["modes"]] == ["T2", "S2", "S1"]
    for m in sphere["runs"][-1]["modes"]:
        assert 0 < m["error_pct"] < 2.0, m  # about 1.3 % at edge = R / 6
        assert m["split_pct"] < 0.5, m
    plate = _case(result, "plate")
    first = plate["runs"][-1]["modes"][0]
    assert 0 < first["error_pct"] < 13.0, first  # about 10 % at edge = h / 3 (linear tets lock in thin bending)
    assert first["kirchhoff_hz"] > first["mindlin_hz"]


def test_reduced_run_partials_against_recordings(reduced_run):
    _, _, result = reduced_run
    by_group = {i["group"]: i for i in result["recordings"]["instruments"]}
    glock, xylo = by_group["glockenspiel"], by_group["xylophone"]
    # the FluidR3 glockenspiel rings at 1 : 2.74 : 5.29 (plain bars); the xylophone is tuned to 1 : 3 : 5.8
    assert glock["summary"]["f2/f1"]["measured"] == pytest.approx(2.74, abs=0.04)
    assert xylo["summary"]["f2/f1"]["measured"] == pytest.approx(2.995, abs=0.01)
    assert xylo["summary"]["f3/f1"]["measured"] == pytest.approx(5.80, abs=0.02)
    # the plain steel bar matches the glockenspiel's bending series within 1 %
    for key in ("bending2/bending1", "bending3/bending1"):
        row = glock["summary"][key]
        assert row["notes"] == 2 and abs(row["difference_pct"]) < 1.0, (key, row)
    b2 = glock["model"]["bending_ratios"][1]
    assert b2 == pytest.approx(glock["model"]["theory_ratios"]["timoshenko"][1], rel=0.01)
    # a plain wooden bar is not undercut: its second partial falls well short of the xylophone's 3 f1
    assert xylo["summary"]["f2/f1"]["difference_pct"] < -5.0
    assert xylo["model"]["partials"][1]["mode"] == "B"
