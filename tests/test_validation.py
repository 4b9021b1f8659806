"""The validation experiment: its configs and one reduced run end to end (its analytic references and peak
picking, in synth.sound.analytic and synth.sound.partials, are tested in test_analytic.py)."""

import argparse
import json
from pathlib import Path

import pytest
import yaml

from experiments import validation as v
from synth.errors import ConfigError
from synth.presets import load_preset

SOUNDFONT = Path("/usr/share/sounds/sf2/FluidR3_GM.sf2")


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
        "at_default_cases": ["bar"],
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


def test_reduced_run_compares_both_orders_at_the_default_resolution(reduced_run):
    out, _, result = reduced_run
    (bar,) = result["at_default"]
    assert bar["case"] == "bar" and bar["resolution"] == load_preset("default").tet_resolution
    one, two = (bar["orders"][o]["error_pct"] for o in ("1", "2"))
    assert len(one) == len(two) == 2 and min(one) > 5.0  # linear tets lock in bending at this mesh
    assert max(abs(e) for e in two) < 1.0 and bar["acceptance"]["met"] == (bar["default_order"] == 2)
    assert "Both tet orders at the default preset's resolution" in (out / "results.md").read_text()


def test_reduced_run_lists_decay_times_against_the_recordings(reduced_run):
    out, _, result = reduced_run
    for inst in result["recordings"]["instruments"]:
        rows = [r for r in inst["decay_times"] if "error" not in r]
        assert rows, inst["group"]
        for row in rows:
            assert 1 <= len(row["partials"]) <= 3 and row["best_model"] in ("rayleigh", "loss_factor", "power_law")
            for p in row["partials"]:
                assert p["measured_t60_s"] > 0 and p["table_t60_s"] > 0 and p["best_t60_s"] > 0
    assert "Decay times against the recordings" in (out / "results.md").read_text()
