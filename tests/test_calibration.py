"""Material calibration (synth/sound/calibration.py, `audible-shapes calibrate`): partials and decay rates of
known signals, damping fits of known models, and E/rho, alpha, beta fitted back from a synthesized strike."""

from __future__ import annotations

import json

import numpy as np
import pytest
import soundfile

from experiments.cli import main
from experiments.modal_cmds import default_strike_point
from synth.errors import AudioError
from synth.geometry.tetmesh import tetrahedralize
from synth.materials import get_material
from synth.sound.audio import Impact, synthesize_impacts
from synth.materials import damping_ratio
from synth.sound.calibration import (best_damping_model, calibrate, decay_rates, fit_damping, fit_frequency_scale, fitted_material,
                                     material_damping, measure_partials)
from synth.sound.modal import modal_model

RATE = 44100


def decaying_partials(frequencies, rates, *, seconds=2.0, noise=1e-6):
    t = np.arange(int(seconds * RATE)) / RATE
    x = sum(np.exp(-s * t) * np.sin(2 * np.pi * f * t + k) for k, (f, s) in enumerate(zip(frequencies, rates)))
    x = np.concatenate([np.zeros(300), x])
    return x + noise * np.random.default_rng(0).normal(size=len(x))


def test_partials_and_decay_rates_of_known_signals():
    frequencies, rates = [440.0, 1213.0, 2377.0, 3930.0], [3.0, 6.0, 12.0, 25.0]
    partials = measure_partials(decaying_partials(frequencies, rates), RATE)
    assert [p.frequency_hz for p in partials] == pytest.approx(frequencies, rel=5e-4)
    assert [p.decay_per_s for p in partials] == pytest.approx(rates, rel=0.01)
    assert partials[0].t60_s == pytest.approx(3 * np.log(10) / 3.0, rel=0.01)


@pytest.mark.parametrize("model, parameters", [
    ("rayleigh", {"damping_stiffness_s": 2e-7, "damping_mass_per_s": 8.0}),
    ("loss_factor", {"loss_factor": 0.004}),
    ("power_law", {"zeta_at_1khz": 0.002, "exponent": -0.4}),
])
def test_damping_fits_recover_the_model_that_made_the_rates(model, parameters):
    f = np.array([300.0, 800.0, 1500.0, 3100.0, 6000.0])
    fits = fit_damping(f, decay_rates(model, parameters, f))
    assert fits[model].parameters == pytest.approx(parameters, rel=1e-6)
    assert fits[model].rms_residual < 1e-6
    assert best_damping_model(fits) == model


def test_frequency_scale_matches_modes_despite_an_extra_partial():
    modes = np.array([100.0, 275.0, 540.0, 890.0, 1330.0])
    measured = np.concatenate([1.23 * modes[[0, 1, 3]], [480.0]])  # a partial with no mode near it
    scale, matched = fit_frequency_scale(measured, modes)
    assert scale == pytest.approx(1.23, rel=1e-9)
    assert matched.tolist() == [0, 1, 3, -1]


@pytest.fixture(scope="module")
def bar_mesh():
    return tetrahedralize("bar", resolution=0.1)


def strike_recording(mesh, material, *, seconds=2.5):
    model = modal_model(mesh, material, size_m=0.3)
    impact = Impact(time_s=0.0, impulse_ns=1e-3, direction=(0.0, 0.0, -1.0), point=default_strike_point(model.vertices),
                    contact_duration_s=5e-5)
    return synthesize_impacts(model, [impact], sample_rate_hz=RATE, duration_s=seconds).samples


def test_fits_back_e_over_rho_and_rayleigh_damping_of_a_synthesized_strike(bar_mesh):
    steel = get_material("steel")
    true = steel.with_values(youngs_modulus_pa=1.3 * steel.youngs_modulus_pa, damping_stiffness_s=3e-7,
                             damping_mass_per_s=4.0)
    recording = strike_recording(bar_mesh, true)
    result = calibrate(recording, RATE, modal_model(bar_mesh, steel, size_m=0.3))
    assert result["matched_partials"] >= 2
    assert result["fitted"]["e_over_rho"] == pytest.approx(true.youngs_modulus_pa / true.density_kg_m3, rel=0.01)
    assert result["fitted"]["damping_stiffness_s"] == pytest.approx(3e-7, rel=0.01)
    assert result["fitted"]["damping_mass_per_s"] == pytest.approx(4.0, rel=0.01)
    assert result["table"]["e_over_rho"] == pytest.approx(steel.youngs_modulus_pa / steel.density_kg_m3)
    assert result["best_damping_model"] == "rayleigh"
    for p in result["partials"]:
        assert p["fitted_t60_s"] == pytest.approx(p["measured_t60_s"], rel=0.02)


@pytest.mark.parametrize("model, changes, fitted", [
    ("loss_factor", dict(damping_model="loss_factor", loss_factor=0.003), {"loss_factor": 0.003}),
    ("power_law", dict(damping_model="power_law", damping_zeta_at_1khz=0.0012, damping_exponent=-0.6),
     {"zeta_at_1khz": 0.0012, "exponent": -0.6}),
    ("rayleigh", dict(damping_stiffness_s=1e-7, damping_mass_per_s=6.0),
     {"damping_stiffness_s": 1e-7, "damping_mass_per_s": 6.0}),
])
def test_fits_back_each_damping_model_of_a_synthesized_strike(bar_mesh, model, changes, fitted):
    """A strike synthesized with a material of each damping model (and E 20 % below the table): calibrate fits its
    parameters and E/rho back within 1 %, names it the best model, and fitted_material rebuilds the material."""
    aluminum = get_material("aluminum")
    true = aluminum.with_values(youngs_modulus_pa=0.8 * aluminum.youngs_modulus_pa, **changes)
    result = calibrate(strike_recording(bar_mesh, true), RATE, modal_model(bar_mesh, aluminum, size_m=0.3))
    assert len(result["partials"]) >= 3
    assert result["fitted"]["e_over_rho"] == pytest.approx(true.youngs_modulus_pa / true.density_kg_m3, rel=0.01)
    assert result["damping_models"][model]["parameters"] == pytest.approx(fitted, rel=0.01)
    assert result["best_damping_model"] == model
    assert result["damping_models"][model]["rms_log_residual"] < 0.01
    rebuilt = fitted_material(aluminum, result)
    assert rebuilt.damping_model == model and material_damping(rebuilt)["model"] == model
    omega = 2 * np.pi * np.array([500.0, 2000.0, 8000.0])
    np.testing.assert_allclose(damping_ratio(rebuilt, omega), damping_ratio(true, omega), rtol=0.02)
    assert rebuilt.youngs_modulus_pa == pytest.approx(true.youngs_modulus_pa, rel=0.01)


def test_decay_rates_agree_with_the_materials_damping_ratio():
    f = np.array([200.0, 1000.0, 5000.0])
    for changes in (dict(damping_stiffness_s=2e-7, damping_mass_per_s=3.0),
                    dict(damping_model="loss_factor", loss_factor=0.01),
                    dict(damping_model="power_law", damping_zeta_at_1khz=0.003, damping_exponent=0.4)):
        m = get_material("wood").with_values(**changes)
        d = material_damping(m)
        np.testing.assert_allclose(decay_rates(d["model"], d["parameters"], f), damping_ratio(m, 2 * np.pi * f) * 2 * np.pi * f)


def test_calibrate_cli_json_and_report(tmp_path, capsys, bar_mesh):
    wood = get_material("wood")
    path = tmp_path / "strike.wav"
    soundfile.write(path, strike_recording(bar_mesh, wood.with_values(damping_stiffness_s=1e-7, damping_mass_per_s=3.0),
                                           seconds=1.5), RATE, subtype="FLOAT")
    args = ["calibrate", str(path), "--mesh", "bar", "--material", "wood", "--size", "0.3", "--resolution", "0.1",
            "--mode-budget", "60"]
    assert main(args + ["--json", "-o", str(tmp_path / "cal")]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out["fitted"]) == {"e_over_rho", "damping_stiffness_s", "damping_mass_per_s"} == set(out["table"])
    assert {"measured_hz", "measured_decay_per_s", "fitted_hz", "fitted_decay_per_s"} <= set(out["partials"][0])
    assert set(out["damping_models"]) == {"rayleigh", "loss_factor", "power_law"}
    assert out["fitted"]["e_over_rho"] == pytest.approx(out["table"]["e_over_rho"], rel=0.01)
    for name in ("calibration.md", "calibration.json", "calibration.png", "command.txt"):
        assert (tmp_path / "cal" / name).is_file()
    assert "| rayleigh" in (tmp_path / "cal" / "calibration.md").read_text()


def test_calibrate_errors(tmp_path, capsys):
    with pytest.raises(AudioError, match="silent"):
        measure_partials(np.zeros(4096), RATE)
    path = tmp_path / "short.wav"
    soundfile.write(path, decaying_partials([500.0], [5.0], seconds=0.5), RATE)
    assert main(["calibrate", str(path), "--mesh", "bar", "--material", "wood", "--start-s", "2"]) == 2
    assert "outside" in capsys.readouterr().err
    assert main(["calibrate", str(tmp_path / "none.wav"), "--mesh", "bar", "--material", "wood"]) == 2
    assert "recording not found" in capsys.readouterr().err
