"""Fidelity presets: loading, validation, how scenes and datasets take them, and what clips record."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from synth.errors import ConfigError
from synth.dataset.generate import DatasetConfig, generate_clip, generate_dataset, load_dataset_config
from synth.physics.simulation import DEFAULT_TIME_STEP_S
from synth.presets import KNOBS, PRESET_NAMES, SCENE_KNOBS, FidelityPreset, load_preset
from synth.physics.scenes import SceneConfig, load_scene, scene_from_mapping


def test_bundled_presets_load_and_order_cost():
    fast, default, accurate = (load_preset(n) for n in PRESET_NAMES)
    assert [p.name for p in (fast, default, accurate)] == list(PRESET_NAMES)
    # each step from fast to accurate refines every knob it changes (never the other way)
    assert fast.tet_resolution >= default.tet_resolution >= accurate.tet_resolution
    assert fast.mode_budget <= default.mode_budget <= accurate.mode_budget
    assert fast.time_step_s >= default.time_step_s >= accurate.time_step_s
    assert fast.sample_rate_hz <= default.sample_rate_hz <= accurate.sample_rate_hz
    assert fast.video_fps <= default.video_fps <= accurate.video_fps
    assert np.prod(fast.video_resolution) <= np.prod(default.video_resolution) <= np.prod(accurate.video_resolution)
    assert fast.tet_resolution > accurate.tet_resolution and fast.sample_rate_hz < accurate.sample_rate_hz


def test_default_preset_is_what_scenes_and_datasets_use_without_one():
    default = load_preset("default")
    scene = SceneConfig(name="s", framework="flat_ground", objects=(), sample=load_scene("flat_ground_drop_one").sample)
    for knob in SCENE_KNOBS:
        assert getattr(scene, knob) == getattr(default, knob), knob
    assert default.time_step_s == pytest.approx(DEFAULT_TIME_STEP_S, rel=1e-12)
    dataset = DatasetConfig(name="d")
    assert dataset.fidelity().knobs() == default.knobs()
    assert dataset.preset == "default"


def test_preset_errors_name_the_problem(tmp_path):
    with pytest.raises(ConfigError, match="neither a file nor bundled.*accurate"):
        load_preset("ultra")
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: bad\ntet_resolutoin: 0.1\n")
    with pytest.raises(ConfigError, match="unknown key 'bad.yaml.tet_resolutoin'"):
        load_preset(bad)
    with pytest.raises(ConfigError, match="max_freq_hz.*Nyquist"):
        FidelityPreset("x", sample_rate_hz=16000, max_freq_hz=10000)
    with pytest.raises(ConfigError, match="tet_backend"):
        FidelityPreset("x", tet_backend="gmsh")
    with pytest.raises(ConfigError, match="video_resolution"):
        FidelityPreset("x", video_resolution=(100, 7))
    with pytest.raises(ConfigError, match="unknown fidelity knob"):
        load_preset("fast").replace(tet_size=3)


def test_scene_takes_a_preset_and_its_own_values_win():
    fast = load_preset("fast")
    scene = load_scene("steel_ball_drop", preset="fast")
    assert scene.preset == "fast"
    assert {k: getattr(scene, k) for k in SCENE_KNOBS} == {k: getattr(fast, k) for k in SCENE_KNOBS}
    data = {"framework": "flat_ground", "preset": "fast", "mode_budget": 7,
            "objects": [{"shape": "ball_toy", "material": "steel", "support": "ground"}]}
    scene = scene_from_mapping(data, name="mine")
    assert scene.mode_budget == 7 and scene.sample_rate_hz == fast.sample_rate_hz and scene.preset == "fast"
    with pytest.raises(ConfigError, match="max_freq_hz.*Nyquist"):
        dataclasses.replace(scene, max_freq_hz=15000.0)


def test_dataset_preset_override_replaces_the_files_knobs():
    tiny = load_dataset_config("tiny")
    assert tiny.preset == "default" and tiny.tet_resolution == 0.1 and tiny.mode_budget == 40  # the file's values
    fast = load_dataset_config("tiny", preset="fast")
    assert fast.fidelity().knobs() == load_preset("fast").knobs()
    mixed = load_dataset_config("tiny", preset="fast", mode_budget=12)
    assert mixed.mode_budget == 12 and mixed.sample_rate_hz == 22050
    with pytest.raises(ConfigError, match="DatasetConfig 'tiny'.*sample_rate_hz"):
        load_dataset_config("tiny", sample_rate_hz=1000)


def test_clip_labels_record_the_preset_and_knobs():
    config = load_dataset_config("tiny", preset="fast", mode_budget=12)
    clip = generate_clip(config, 0, 0, video=False)
    fidelity = clip.labels()["fidelity"]
    fast = load_preset("fast")
    assert fidelity["preset"] == "fast"
    for knob in SCENE_KNOBS:
        expected = 12 if knob == "mode_budget" else getattr(fast, knob)
        assert fidelity[knob] == expected, knob
    assert fidelity["differs_from_preset"] == ["mode_budget"]
    assert clip.sample_rate_hz == fast.sample_rate_hz
    assert len(clip.audio) == round(config.duration_s * fast.sample_rate_hz)
    assert clip.simulation.time_step_s == pytest.approx(fast.time_step_s)
    assert all(o.n_modes <= 12 for o in clip.objects)
    with_video = clip.with_frames(fps=fast.video_fps, resolution=fast.video_resolution, appearance="silhouette",
                                  frame_indices=[0])
    video_fidelity = with_video.labels()["fidelity"]
    assert video_fidelity["video_fps"] == fast.video_fps
    assert video_fidelity["video_resolution"] == list(fast.video_resolution)
    assert set(KNOBS) <= set(video_fidelity)


def test_generated_labels_json_has_the_fidelity(tmp_path):
    config = load_dataset_config("tiny", preset="fast")
    generate_dataset(config, tmp_path / "d", n_clips=2, seed=0, workers=1, video=False)
    labels = json.loads((tmp_path / "d" / "clip_000000" / "labels.json").read_text())
    assert labels["fidelity"]["preset"] == "fast"
    assert labels["fidelity"]["differs_from_preset"] == []
    assert labels["fidelity"]["sample_rate_hz"] == 22050
