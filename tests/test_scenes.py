"""Physics scenes -> impacts -> sound at the listener."""

import math

import numpy as np
import pytest
import soundfile

import synth.dataset.clip as clip_module
from experiments.cli import main
from synth.dataset.clip import SPEED_OF_SOUND_M_S, synthesize_clip
from synth.errors import ConfigError
from synth.materials import get_material
from synth.physics.simulation import FRAMEWORKS, GRAVITY_M_S2, build_framework
from synth.physics.scenes import SceneConfig, load_scene, scenario_names, scene_from_mapping

DROP = {
    "name": "drop",
    "framework": "flat_ground",
    "duration_s": 2.0,
    "transfer": "none",
    "tet_order": 1,  # these tests are about scenes; order 2 (the default's) is tested in test_quadratic.py, test_band.py
    "objects": [{"shape": "ball_toy", "material": "steel", "size_m": 0.2, "support": "ground", "xy_m": [0.0, 0.0],
                 "drop_height_m": 1.0}],
}


def scene(**changes) -> SceneConfig:
    data = {**DROP, **changes}
    return scene_from_mapping(data, path=data["name"])


@pytest.fixture(scope="module")
def dropped():
    return synthesize_clip(scene(), seed=0)


def test_bundled_scenarios_cover_the_nine_frameworks():
    names = scenario_names()
    assert len(names) >= 22
    frameworks = {load_scene(n).framework for n in names}
    assert frameworks == set(FRAMEWORKS)
    for name in FRAMEWORKS:
        fw = build_framework(name)
        assert fw.parts and fw.supports


def test_first_impact_time_onset_and_bounces(dropped):
    h, g = 1.0, GRAVITY_M_S2
    ground_hits = [e for e in dropped.events if e.other_name == "ground"]
    t1 = ground_hits[0].time_s
    assert abs(t1 - math.sqrt(2 * h / g)) <= 1.0 / 300 + 1e-9
    # the sound starts when the impact's sound reaches the listener
    listener = np.asarray(scene().listener())
    distance = np.linalg.norm(listener - dropped.simulation.pose_at(t1)[0][0])
    x = np.abs(dropped.audio)
    onset = np.flatnonzero(x > 1e-3 * x.max())[0] / dropped.sample_rate_hz
    assert onset == pytest.approx(t1 + distance / SPEED_OF_SOUND_M_S, abs=2.0 / dropped.sample_rate_hz)
    # the first flight after the bounce follows the combined restitution (Bullet multiplies them)
    e = get_material("steel").restitution * get_material("wood").restitution
    flight = ground_hits[1].time_s - t1
    assert flight == pytest.approx(2 * e * math.sqrt(2 * g * h) / g, rel=0.1)
    # the impulse of the first impact is m (1 + e) v
    mass = dropped.objects[0].mass_kg
    assert ground_hits[0].impulse_ns == pytest.approx(mass * (1 + e) * math.sqrt(2 * g * h), rel=0.1)


def test_labels(dropped):
    label = dropped.objects[0]
    assert label.shape == "ball_toy" and label.category == "ball" and label.material == "steel"
    assert set(label.attributes) == set(clip_module.ATTRIBUTE_NAMES)
    assert label.n_impacts == len(dropped.events) > 0 and label.n_modes > 0
    assert label.mass_kg > 0 and label.size_m == 0.2
    labels = dropped.labels()
    assert labels["events"][0]["other_name"] == "ground" and labels["seed"] == 0


def test_settled_scene_is_silent_and_resting_objects_never_retrigger():
    long = synthesize_clip(scene(duration_s=10.0), seed=0)
    rest = long.simulation.rest_time_s
    assert rest is not None and rest < 3.0
    assert all(e.time_s <= rest + 0.05 for e in long.events)
    tail = long.audio[-2 * long.sample_rate_hz:]
    assert np.abs(tail).max() < 1e-6 * np.abs(long.audio).max()
    resting = dict(DROP["objects"][0], drop_height_m=0.0)
    still = synthesize_clip(scene(objects=[resting], duration_s=2.0), seed=0)
    assert still.events == () and not np.any(still.audio)


def test_two_materials_are_both_heard():
    a = {"shape": "ball_toy", "material": "steel", "size_m": 0.25, "support": "ground", "xy_m": [-0.4, 0.0], "drop_height_m": 0.5}
    b = {"shape": "cylinder_log", "material": "wood", "size_m": 0.2, "support": "ground", "xy_m": [0.4, 0.0], "drop_height_m": 0.3}
    both = synthesize_clip(scene(objects=[a, b]), seed=0)
    assert [o.n_impacts > 0 for o in both.objects] == [True, True]
    n_fft = 1 << 18
    freqs = np.fft.rfftfreq(n_fft, 1 / both.sample_rate_hz)

    def spectrum(x):
        return np.abs(np.fft.rfft(x * np.hanning(len(x)), n_fft))

    mix = spectrum(both.audio)
    for single in (a, b):
        alone = synthesize_clip(scene(objects=[single]), seed=0)
        peak = freqs[np.argmax(spectrum(alone.audio))]
        window = (freqs > peak - 3) & (freqs < peak + 3)
        assert mix[window].max() > 0.3 * spectrum(alone.audio).max(), f"{single['material']} peak at {peak:.0f} Hz"


def test_objects_that_never_collide_get_no_modal_model(monkeypatch):
    calls = []
    monkeypatch.setattr(clip_module, "modal_model", lambda *a, **k: calls.append(1))
    falling = dict(DROP["objects"][0], drop_height_m=3.0)
    clip = synthesize_clip(scene(objects=[falling], duration_s=0.5), seed=0)
    assert clip.events == () and calls == [] and not np.any(clip.audio)
    assert clip.objects[0].n_modes == 0


def test_same_scene_and_seed_give_identical_bytes(tmp_path):
    import yaml

    path = tmp_path / "three.yaml"
    path.write_text(yaml.safe_dump({
        "name": "three", "framework": "flat_ground", "duration_s": 2.0, "transfer": "none", "mode_budget": 40,
        "tet_resolution": 0.1, "sample": {"count": 3, "support": "ground", "drop_height_m": [0.2, 0.8],
                                          "categories": ["ball", "cylinder"]},
    }))
    runs = tmp_path / "runs"
    for run, seed in (("a", "3"), ("b", "3"), ("c", "4")):
        assert main(["scene", str(path), "--seed", seed, "-o", str(runs / run)]) == 0
    assert (runs / "a" / "audio.wav").read_bytes() == (runs / "b" / "audio.wav").read_bytes()
    assert (runs / "a" / "labels.json").read_bytes() == (runs / "b" / "labels.json").read_bytes()
    assert (runs / "c" / "labels.json").read_bytes() != (runs / "a" / "labels.json").read_bytes()
    x, fs = soundfile.read(runs / "a" / "audio.wav", dtype="float32")
    assert fs == 44100 and len(x) == 2 * 44100 and np.all(np.isfinite(x)) and np.abs(x).max() > 0
    assert sorted(p.name for p in runs.iterdir()) == ["a", "b", "c"]


@pytest.mark.parametrize(
    "changes, message",
    [
        ({"objects": [{"shape": "no_such_shape", "support": "ground"}]}, "no_such_shape"),
        ({"objects": [{"shape": "ball_toy", "position_m": [0, 0, 0.0]}]}, "interpenetrates 'ground'"),
        ({"objects": [{"shape": "ball_toy", "size_m": -0.2, "support": "ground"}]}, "'size_m' of ObjectConfig 'ball_toy' must be > 0"),
        ({"duration_s": 0.0}, "'duration_s' of SceneConfig 'drop' must be in (0, 600]"),
        ({"gravity": 3.0}, "unknown key 'bad.gravity'"),
        ({"objects": [{"shape": "ball_toy", "support": "ground", "spin": 1}]}, "unknown key 'bad.objects[0].spin'"),
        ({"objects": [{"shape": "ball_toy", "support": "roof"}]}, "support' must be one of"),
    ],
)
def test_bad_scenes_fail_clearly_and_write_nothing(tmp_path, changes, message, capsys):
    import yaml

    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump({**DROP, **changes}))
    out = tmp_path / "out"
    assert main(["scene", str(path), "-o", str(out)]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists() and [p.name for p in tmp_path.iterdir()] == ["bad.yaml"]


def test_sampled_objects_share_a_size_class_realistic_for_the_support():
    from synth.physics.scenes import resolve_objects

    for seed in range(5):
        objects = resolve_objects(load_scene("table_drop_three"), seed=seed)
        classes = {o.shape.size_class for o in objects}
        assert classes == {"small"}
        assert all(o.material.name in o.shape.materials for o in objects)
    big = scene_from_mapping({"name": "x", "framework": "table_on_ground",
                              "sample": {"count": 1, "support": "table", "size_classes": ["large"]}})
    with pytest.raises(ConfigError, match="not realistic on 'table'"):
        resolve_objects(big, seed=0)


def test_elevated_supports_hold_only_objects_of_a_realistic_size():
    """The paper's relative-size constraint: chairs, tables and shelves do not start on a ramp top or a stair step."""
    from synth.physics.scenes import resolve_objects

    assert build_framework("ramp").supports["ramp_top"].size_classes == ("small", "medium")
    assert build_framework("staircase").supports["top_step"].size_classes == ("small",)
    for name in ("ramp_roll_one", "ramp_steep_two", "ramp_toss_three", "staircase_drop_two", "staircase_tumble_one"):
        allowed = set(build_framework(load_scene(name).framework).supports[load_scene(name).sample.support].size_classes)
        for seed in range(20):
            assert {o.shape.size_class for o in resolve_objects(load_scene(name), seed=seed)} <= allowed, name


def test_impact_order():
    from synth.physics.events import impact_order

    # body 2 first; bodies 0 and 1 tie at 0.1 s and body 1 hits harder; body 3 is never hit
    bodies, times, impulses = [0, 1, 2, 0, 1], [0.1, 0.1, 0.05, 0.02, 0.3], [1.0, 2.0, 0.1, 5.0, 9.0]
    assert impact_order(4, bodies[:3], times[:3], impulses[:3]) == (2, 1, 0, 3)
    assert impact_order(4, bodies, times, impulses) == (0, 2, 1, 3)  # body 0's earlier impact counts
    assert impact_order(2, [1, 0], [0.1, 0.1], [1.0, 1.0]) == (0, 1)  # a full tie: by index
    assert impact_order(3, [], [], []) == (0, 1, 2)
    with pytest.raises(ValueError, match="impact on body 5, but there are 2 bodies"):
        impact_order(2, [5], [0.0], [1.0])
    with pytest.raises(ValueError, match="one entry per impact"):
        impact_order(2, [0, 1], [0.0], [1.0])


def test_scene_video_is_written_only_when_asked(tmp_path):
    import av
    import yaml

    path = tmp_path / "drop.yaml"
    path.write_text(yaml.safe_dump({**DROP, "duration_s": 1.0}))
    assert main(["scene", str(path), "-o", str(tmp_path / "audio_only")]) == 0
    assert sorted(p.name for p in (tmp_path / "audio_only").iterdir()) == ["audio.wav", "labels.json"]
    assert main(["scene", str(path), "--video", "--appearance", "textureless", "-o", str(tmp_path / "av")]) == 0
    assert sorted(p.name for p in (tmp_path / "av").iterdir()) == ["audio.wav", "labels.json", "video.mp4"]
    with av.open(str(tmp_path / "av" / "video.mp4")) as container:
        frames = [f for f in container.decode(video=0)]
    assert len(frames) == 30 and frames[0].width == 224
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_compact_transfer_gives_sound_pressure(dropped):
    """The compact tier gives pascals at the listener: far below the 'none' tier's accelerations, same timing."""
    clip = synthesize_clip(scene(transfer="compact"), seed=0)
    assert clip.transfer == "compact" and np.all(np.isfinite(clip.audio))
    peak = np.abs(clip.audio).max()
    assert 1e-5 < peak < 1e3  # a steel ball dropped 1 m, heard from about 3 m
    onset = np.flatnonzero(np.abs(clip.audio) > 1e-3 * peak)[0]
    reference = np.flatnonzero(np.abs(dropped.audio) > 1e-3 * np.abs(dropped.audio).max())[0]
    assert abs(int(onset) - int(reference)) <= 2


def test_simulation_does_not_depend_on_what_ran_before_in_the_process():
    """The pybullet client is reused between clips (reset, not reconnected): a clip computed after
    others must equal the same clip computed in a fresh interpreter."""
    import hashlib
    import subprocess
    import sys

    data = {"name": "history", "framework": "flat_ground", "duration_s": 1.0, "transfer": "none", "mode_budget": 20,
            "tet_resolution": 0.1, "sample": {"count": 3, "support": "ground", "drop_height_m": [0.2, 0.8],
                                              "categories": ["ball", "cylinder"]}}
    code = (
        "import hashlib, json, sys, warnings; warnings.simplefilter('ignore');"
        "from synth.physics.scenes import scene_from_mapping; from synth.dataset.clip import synthesize_clip;"
        "s = scene_from_mapping(json.loads(sys.argv[1]), path='history');"
        "print(hashlib.sha256(synthesize_clip(s, seed=5).audio.tobytes()).hexdigest())"
    )
    import json

    fresh = subprocess.run([sys.executable, "-c", code, json.dumps(data)], capture_output=True, text=True, check=True)
    history = scene_from_mapping(data, path="history")
    synthesize_clip(history, seed=6)
    synthesize_clip(scene(), seed=0)
    after = synthesize_clip(history, seed=5)
    assert hashlib.sha256(after.audio.tobytes()).hexdigest() == fresh.stdout.strip().splitlines()[-1]
