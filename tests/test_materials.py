import numpy as np
import pytest
import yaml

from synth.errors import ConfigError
from synth.materials import SOUND20K_MATERIALS, Material, damping_ratio, decay_time_s, get_material, load_materials

BASE = dict(name="x", youngs_modulus_pa=1e9, poisson_ratio=0.3, density_kg_m3=1000.0)


def test_table_has_sound20k_and_validation_materials():
    table = load_materials()
    expected = set(SOUND20K_MATERIALS) | {"glass", "granite", "slate", "oak", "marble"}
    assert expected <= set(table)
    for m in table.values():
        assert m.source, f"{m.name} has no source"
    assert {n for n, m in table.items() if m.sound20k} == set(SOUND20K_MATERIALS)


def test_sound20k_values_match_original_pipeline():
    steel = get_material("steel")
    assert (steel.youngs_modulus_pa, steel.poisson_ratio, steel.density_kg_m3) == (2e11, 0.29, 7850)
    assert (steel.damping_stiffness_s, steel.damping_mass_per_s) == (3e-8, 5.0)
    assert get_material("MDF").density_kg_m3 == 615  # case-insensitive lookup


@pytest.mark.parametrize(
    "field, value, fragment",
    [
        ("youngs_modulus_pa", 0.0, "'youngs_modulus_pa' of Material 'x' must be > 0"),
        ("youngs_modulus_pa", -5.0, "must be > 0"),
        ("poisson_ratio", 0.5, "'poisson_ratio' of Material 'x' must be in (-1, 0.5)"),
        ("poisson_ratio", -1.0, "must be in (-1, 0.5)"),
        ("density_kg_m3", 0.0, "'density_kg_m3' of Material 'x' must be > 0"),
        ("damping_stiffness_s", -1e-9, "'damping_stiffness_s' of Material 'x' must be >= 0"),
        ("damping_mass_per_s", -1.0, "'damping_mass_per_s' of Material 'x' must be >= 0"),
        ("restitution", 1.5, "'restitution' of Material 'x' must be in [0, 1]"),
        ("youngs_modulus_pa", float("nan"), "must be a finite number"),
        ("density_kg_m3", "heavy", "must be a number"),
    ],
)
def test_invalid_values_name_field_and_range(field, value, fragment):
    with pytest.raises(ConfigError) as info:
        Material(**{**BASE, field: value})
    assert fragment in str(info.value)
    assert repr(value) in str(info.value) or "nan" in str(info.value)


def test_unknown_material_lists_known_ones():
    with pytest.raises(ConfigError, match="unknown material 'unobtainium'; known materials: ceramic"):
        get_material("unobtainium")


def test_unknown_yaml_key_names_dotted_path(tmp_path):
    path = tmp_path / "m.yaml"
    entry = {k: v for k, v in BASE.items() if k != "name"}
    path.write_text(yaml.safe_dump({"materials": {"foo": {**entry, "youngs_modulus": 1.0}}}))
    with pytest.raises(ConfigError, match=r"unknown key 'materials\.foo\.youngs_modulus'"):
        load_materials(path)
    path.write_text(yaml.safe_dump({"materials": {"foo": {"poisson_ratio": 0.3}}}))
    with pytest.raises(ConfigError, match=r"missing required key.*materials\.foo\.youngs_modulus_pa"):
        load_materials(path)


def test_damping_convention_alpha_multiplies_stiffness():
    m = Material(**BASE, damping_stiffness_s=1e-6, damping_mass_per_s=0.0)
    # stiffness-proportional damping grows with frequency: zeta = alpha w / 2
    np.testing.assert_allclose(damping_ratio(m, [100.0, 1000.0]), [5e-5, 5e-4])
    m = Material(**BASE, damping_stiffness_s=0.0, damping_mass_per_s=10.0)
    np.testing.assert_allclose(damping_ratio(m, [100.0, 1000.0]), [0.05, 0.005])


def test_decay_times_are_plausible():
    """A steel object rings for about a second, wood for tens of milliseconds (1-4 kHz, 60 dB)."""
    band = np.array([1000.0, 2000.0, 4000.0])
    steel = decay_time_s(get_material("steel"), band)
    wood = decay_time_s(get_material("wood"), band)
    assert np.all((steel > 0.4) & (steel < 3.0)), steel
    assert np.all((wood > 0.008) & (wood < 0.12)), wood
    assert np.all(decay_time_s(get_material("aluminum"), band) > decay_time_s(get_material("polystyrene"), band))


@pytest.mark.parametrize("changes, fragment", [
    (dict(damping_model="viscous"), "'damping_model' of Material 'x' must be one of rayleigh, loss_factor, power_law; "
                                    "got 'viscous'"),
    (dict(damping_model="loss_factor"), "uses damping_model 'loss_factor', which needs 'loss_factor' > 0; got 0.0"),
    (dict(damping_model="power_law", loss_factor=0.01), "which needs 'damping_zeta_at_1khz' > 0"),
    (dict(damping_model="loss_factor", loss_factor=-0.01), "'loss_factor' of Material 'x' must be in [0, 2)"),
    (dict(damping_model="loss_factor", loss_factor=2.5), "'loss_factor' of Material 'x' must be in [0, 2)"),
    (dict(damping_zeta_at_1khz=1.0), "'damping_zeta_at_1khz' of Material 'x' must be in [0, 1)"),
    (dict(damping_exponent=7.0), "'damping_exponent' of Material 'x' must be in [-3, 3]"),
    (dict(damping_exponent="steep"), "'damping_exponent' of Material 'x' must be a number"),
])
def test_bad_damping_config_is_rejected_with_the_field_named(changes, fragment):
    with pytest.raises(ConfigError) as info:
        Material(**BASE, **changes)
    assert fragment in str(info.value)


def test_bad_damping_model_in_yaml_names_the_material(tmp_path):
    path = tmp_path / "m.yaml"
    entry = {k: v for k, v in BASE.items() if k != "name"}
    path.write_text(yaml.safe_dump({"materials": {"foo": {**entry, "damping_model": "hysteretic"}}}))
    with pytest.raises(ConfigError, match="'damping_model' of Material 'foo' must be one of"):
        load_materials(path)
    path.write_text(yaml.safe_dump({"materials": {"foo": {**entry, "damping_curve": [1, 2]}}}))
    with pytest.raises(ConfigError, match=r"unknown key 'materials\.foo\.damping_curve'.*damping_model"):
        load_materials(path)


def test_damping_models_dispatch_in_damping_ratio():
    omega = 2 * np.pi * np.array([250.0, 1000.0, 4000.0])
    lossy = Material(**BASE, damping_model="loss_factor", loss_factor=0.006, damping_stiffness_s=1e-6)
    np.testing.assert_allclose(damping_ratio(lossy, omega), [0.003, 0.003, 0.003])  # alpha, beta unused
    curve = Material(**BASE, damping_model="power_law", damping_zeta_at_1khz=0.002, damping_exponent=-0.5)
    np.testing.assert_allclose(damping_ratio(curve, omega), [0.004, 0.002, 0.001])
    rayleigh = Material(**BASE, damping_stiffness_s=1e-7, damping_mass_per_s=6.0, loss_factor=0.5)
    np.testing.assert_allclose(damping_ratio(rayleigh, omega), 0.5 * (1e-7 * omega + 6.0 / omega))
    # T60 follows the model: a constant loss factor makes T60 fall as 1/f
    t60 = decay_time_s(lossy, [500.0, 1000.0])
    assert t60[0] == pytest.approx(2 * t60[1])


def test_every_material_names_its_damping_model_and_why():
    for m in load_materials().values():
        assert m.damping_model in ("rayleigh", "loss_factor", "power_law")
        if m.damping_model != "rayleigh":
            assert "calibrat" in m.damping_note, f"{m.name} switched from Rayleigh without saying why"


def test_modal_model_uses_the_materials_damping_model():
    from synth.geometry.tetmesh import tetrahedralize
    from synth.sound.modal import modal_model

    mesh = tetrahedralize("bar", resolution=0.1)
    steel = get_material("steel").with_values(damping_model="loss_factor", loss_factor=0.004)
    model = modal_model(mesh, steel, size_m=0.3, mode_budget=20)
    np.testing.assert_allclose(model.damping_ratios, 0.002)


@pytest.mark.filterwarnings("ignore:mode budget")
def test_clip_fidelity_records_the_damping_model_of_each_material():
    from synth.dataset.generate import generate_clip, load_dataset_config

    clip = generate_clip(load_dataset_config("tiny", preset="fast", mode_budget=8), 0, 0, video=False)
    fidelity = clip.labels()["fidelity"]
    assert fidelity["damping_models"] == {o.material: get_material(o.material).damping_model for o in clip.objects}
    assert fidelity["damping_models"]
