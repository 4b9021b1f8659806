"""The recording chain (synth/sound/chain.py): determinism, lever off = identity, each lever does what it says,
no NaN / clipping / silence at extreme knobs, clear config errors; and where the chain plugs in (generate,
the training sources)."""

from __future__ import annotations

import json
import math
import types

import numpy as np
import pytest
from scipy.signal import sosfilt, sosfreqz, welch

from synth.errors import ConfigError
from synth.sound import chain as ch
from synth.sound.chain import ChainConfig, apply_chain, load_chain_config

FS = 22050


def _clip(pre_s: float = 0.3, duration_s: float = 1.0, peak: float = 0.5, dtype=np.float32) -> np.ndarray:
    """A dry-clip stand-in: silence, then two decaying partials (like a struck bar)."""
    t = np.arange(int(duration_s * FS)) / FS
    tone = (np.sin(2 * np.pi * 440.0 * t) + 0.5 * np.sin(2 * np.pi * 1900.0 * t)) * np.exp(-t / 0.15)
    x = np.concatenate([np.zeros(int(pre_s * FS)), tone])
    return (peak * x / np.abs(x).max()).astype(dtype)


#: One config per lever, every other lever off.
SINGLE = {
    "room": {"room": {"kind": "shoebox", "rt60_s": [0.1, 0.3], "length_m": [3, 4], "width_m": [3, 4],
                      "height_m": [2.5, 3], "drr_db": [5, 15], "max_order": 12}},
    "eq": {"eq": {"n_bands": 3, "highpass_hz": [20, 200], "lowpass_hz": [3000, 9000]}},
    "timing": {"timing": {"onset_s": [0.0, 0.02], "length_s": [0.2, 0.8]}},
    "noise": {"noise": {"snr_db": [10, 40]}},
    "level": {"level": {"peak_dbfs": [-20, -1]}},
}


def _config(name: str = "test", **levers) -> ChainConfig:
    return ChainConfig(name=name, **levers)


def test_chain_off_returns_the_dry_clip_itself():
    x = _clip()
    for config in (None, ChainConfig(), load_chain_config("off"), "off"):
        y, params = apply_chain(x, sample_rate_hz=FS, config=config, seed=3)
        assert y is x and params == {"chain": "off", "seed": 3}
    # levers configured but never applied (probability 0) leave the bytes unchanged too
    zero = _config(**{k: {**v[k], "probability": 0.0} for k, v in SINGLE.items()})
    y, params = apply_chain(x, sample_rate_hz=FS, config=zero, seed=3)
    assert y.dtype == x.dtype and y.tobytes() == x.tobytes()
    assert all(params[lever] == {"applied": False} for lever in ch.LEVERS)


@pytest.mark.parametrize("lever", list(SINGLE))
def test_each_lever_is_deterministic_given_its_seed(lever):
    x = _clip()
    config = _config(**SINGLE[lever])
    y1, p1 = apply_chain(x, sample_rate_hz=FS, config=config, seed=11)
    y2, p2 = apply_chain(x, sample_rate_hz=FS, config=config, seed=11)
    y3, p3 = apply_chain(x, sample_rate_hz=FS, config=config, seed=12)
    assert y1.tobytes() == y2.tobytes() and p1 == p2
    assert p1[lever]["applied"] and p1 != p3 and y1.tobytes() != y3.tobytes()
    json.dumps(p1)  # the labels are JSON


def test_a_lever_draws_the_same_whichever_other_levers_are_on():
    x = _clip()
    alone = apply_chain(x, sample_rate_hz=FS, config=_config(**SINGLE["noise"]), seed=5)[1]["noise"]
    every = _config(**{k: v[k] for k, v in SINGLE.items()})
    assert apply_chain(x, sample_rate_hz=FS, config=every, seed=5)[1]["noise"] == alone


@pytest.mark.parametrize("colour", ["white", "pink"])
@pytest.mark.parametrize("snr_db", [10.0, 40.0])
def test_noise_at_snr_is_measured_back(colour, snr_db):
    """SNR = the dry clip's loudest 20 ms against the noise power, measured on the output's silent pre-roll
    (0.5 s, so the estimate of a noise power has about 0.3 dB of spread) and by the fit script's estimator."""
    from experiments.chain_fit import clip_measures

    x = _clip(pre_s=0.5)
    y, params = apply_chain(x, sample_rate_hz=FS, config=_config(noise={"snr_db": snr_db, "colour": colour}), seed=2)
    assert params["noise"]["snr_db"] == snr_db
    pre = y[: int(0.45 * FS)].astype(np.float64)
    measured = 10 * math.log10(ch.peak_window_power(x, sample_rate_hz=FS) / np.mean(pre**2))
    assert abs(measured - snr_db) < 1.0, (colour, snr_db, measured)
    if colour == "white":  # the 10th-percentile frame estimator reads a flat noise floor a little low
        assert abs(clip_measures(y, sample_rate_hz=FS)["snr_db"] - snr_db) < 1.5
    # nothing but noise was added: the output minus the dry clip has the noise's power everywhere
    assert np.allclose(np.mean((y.astype(np.float64) - x) ** 2), np.mean(pre**2), rtol=0.3)


@pytest.mark.parametrize("colour,alpha", [("white", 0.0), ("pink", 1.0), ("brown", 2.0)])
def test_noise_colour_has_its_spectral_slope(colour, alpha):
    noise = ch.coloured_noise(2**16, colour=colour, rng=np.random.default_rng(0))
    assert abs(np.sqrt(np.mean(noise**2)) - 1.0) < 1e-12
    freqs, psd = welch(noise, fs=FS, nperseg=4096)
    band = (freqs > 50) & (freqs < 5000)
    slope = np.polyfit(np.log(freqs[band]), np.log(psd[band]), 1)[0]
    assert abs(slope + alpha) < 0.15, (colour, slope)


@pytest.mark.parametrize("rt60_s,room_m", [(0.3, [5.0, 4.0, 3.0]), (0.6, [7.0, 5.0, 3.0])])
def test_shoebox_rt60_is_near_the_sampled_one(rt60_s, room_m):
    """pyroomacoustics' own RT60 measure (Schroeder, T30 x 2) within 20 % of the Sabine target (the image
    method in a rectangular room decays a little off Sabine's diffuse-field formula)."""
    from pyroomacoustics.experimental import measure_rt60

    h, info = ch.shoebox_impulse_response(room_m=room_m, source_m=[1.0, 1.2, 1.4], mic_m=[3.1, 2.3, 1.2],
                                          rt60_s=rt60_s, sample_rate_hz=16000, max_order=60)
    measured = measure_rt60(h, fs=16000, decay_db=30)
    assert 0 < info["absorption"] < 1
    assert abs(measured - rt60_s) < 0.2 * rt60_s, (rt60_s, measured)


def test_shoebox_bytes_do_not_depend_on_pyroomacoustics_threads():
    import pyroomacoustics as pra

    kwargs = dict(room_m=[4, 3, 2.5], source_m=[1, 1, 1], mic_m=[2.5, 2, 1.2], rt60_s=0.3, sample_rate_hz=8000,
                  max_order=10)
    before = pra.constants.get("num_threads")
    try:
        results = []
        for threads in (1, 4):
            pra.constants.set("num_threads", threads)
            results.append(ch.shoebox_impulse_response(**kwargs)[0].tobytes())
            assert pra.constants.get("num_threads") == threads  # restored
    finally:
        pra.constants.set("num_threads", before)
    assert results[0] == results[1]


def test_room_lever_records_a_feasible_room_and_the_drr_it_applied():
    # RT60 0.05 s cannot be reached in an 8 m room: the room is shrunk until Sabine's absorption is < 1
    lever = {"kind": "shoebox", "rt60_s": 0.05, "length_m": 8.0, "width_m": 6.0, "height_m": 3.0, "drr_db": 12.0,
             "max_order": 8}
    y, params = apply_chain(_clip(), sample_rate_hz=FS, config=_config(room=lever), seed=0)
    room = params["room"]
    assert ch._sabine_absorption(0.05, room["room_m"]) <= 0.99 + 1e-9 and room["room_m"][0] < 8.0
    assert room["drr_db"] == 12.0 and room["distance_m"] > 0
    # the direct-to-reverberant ratio of the impulse response as applied (an impulse in, the response out)
    h, _ = ch.shoebox_impulse_response(room_m=[4, 3, 2.5], source_m=[1, 1, 1], mic_m=[2.5, 2, 1.2], rt60_s=0.4,
                                       sample_rate_hz=FS, max_order=20)
    impulse = np.zeros(FS)
    impulse[100] = 1.0
    out, info = ch.reverberate(impulse, h, sample_rate_hz=FS, drr_db=7.0)
    start = 100 - int(round(0.001 * FS))
    split = 100 + int(round(0.0025 * FS))
    direct, rest = out[start:split], out[split:]
    assert int(np.argmax(np.abs(out))) == 100  # aligned on the direct path: no delay
    assert abs(10 * np.log10(direct @ direct / (rest @ rest)) - 7.0) < 0.01
    assert abs(direct @ direct - 1.0) < 1e-9 and info["ir_drr_db"] is not None


def test_eq_at_zero_gain_is_the_identity_and_a_band_has_its_gain():
    x = _clip()
    sos = ch.peaking_sos(freq_hz=1000.0, gain_db=0.0, q=1.0, sample_rate_hz=FS)
    assert np.array_equal(sos[0, :3], sos[0, 3:])
    assert np.max(np.abs(sosfilt(sos, x.astype(np.float64)) - x)) < 1e-12
    y, _ = apply_chain(x, sample_rate_hz=FS, config=_config(eq={"n_bands": 4, "band_gain_db": 0.0}), seed=1)
    assert y.tobytes() == x.tobytes()
    boost = ch.peaking_sos(freq_hz=1000.0, gain_db=6.0, q=2.0, sample_rate_hz=FS)
    _, response = sosfreqz(boost, worN=[50.0, 1000.0, 9000.0], fs=FS)
    gain_db = 20 * np.log10(np.abs(response))
    assert abs(gain_db[1] - 6.0) < 1e-9 and abs(gain_db[0]) < 0.1 and abs(gain_db[2]) < 0.3


def test_eq_filters_are_stable_at_extreme_draws():
    lever = ch.EqLever(n_bands=8, band_freq_hz=[10.0, 30000.0], band_gain_db=[-40.0, 40.0], band_q=[0.05, 50.0],
                       highpass_hz=[1.0, 30000.0], lowpass_hz=[100.0, 30000.0], filter_order=8)
    for seed in range(20):
        params = ch._draw_eq(lever, np.random.default_rng(seed), FS)
        sos = ch.equalizer_sos(params, sample_rate_hz=FS, filter_order=8)
        poles = np.concatenate([np.roots(section[3:]) for section in sos])
        assert np.all(np.abs(poles) < 1.0), params
        if params["highpass_hz"] is not None:
            assert params["highpass_hz"] < (params["lowpass_hz"] or 0.45 * FS)


def test_timing_moves_the_onset_and_cuts_the_length():
    x = _clip(pre_s=0.3)
    config = _config(timing={"onset_s": 0.01, "length_s": 0.5, "fade_out_s": 0.02})
    y, params = apply_chain(x, sample_rate_hz=FS, config=config, seed=0)
    assert len(y) == round(0.5 * FS) and params["timing"]["cropped"]
    assert abs(ch.onset_index(y) - round(0.01 * FS)) <= 1 and not np.any(y[: round(0.01 * FS) - 1])
    assert abs(params["timing"]["input_onset_s"] - 0.3) < 0.002
    assert y[-1] == 0.0 and abs(y[-round(0.02 * FS)]) > 0  # faded out over the last 20 ms
    pre, onset, kept = round(0.01 * FS), ch.onset_index(x), len(y) - round(0.01 * FS) - round(0.02 * FS)
    assert np.array_equal(y[pre:pre + kept], x[onset:onset + kept])  # the waveform itself is untouched
    # a drawn length longer than the clip never lengthens it; the sound after the onset is kept whole
    y, params = apply_chain(x, sample_rate_hz=FS, config=_config(timing={"onset_s": 0.0, "length_s": 60.0}), seed=0)
    assert len(y) == len(x) - ch.onset_index(x) and not params["timing"]["cropped"]


def test_level_sets_the_peak_and_only_scales():
    x = _clip(peak=3e4)
    y, params = apply_chain(x, sample_rate_hz=FS, config=_config(level={"peak_dbfs": -6.0}), seed=0)
    assert abs(np.abs(y).max() - 10 ** (-6 / 20)) < 1e-6 and "limited_db" not in params
    gain = 10 ** (params["level"]["gain_db"] / 20)
    np.testing.assert_allclose(y, x * gain, rtol=1e-6, atol=1e-7 * np.abs(y).max())


EXTREMES = {
    "loud input, noise": {"noise": {"snr_db": -20.0, "colour": "brown"}},
    "max EQ": {"eq": {"n_bands": 16, "band_freq_hz": 30000.0, "band_gain_db": 40.0, "band_q": 50.0,
                      "highpass_hz": 10000.0, "filter_order": 8}},
    "deep cut EQ": {"eq": {"n_bands": 16, "band_freq_hz": 440.0, "band_gain_db": -40.0, "band_q": 0.05,
                           "highpass_hz": 9000.0, "lowpass_hz": 9500.0, "filter_order": 8}},
    "tiny length, long pre-roll": {"timing": {"onset_s": 5.0, "length_s": 0.001, "fade_out_s": 10.0}},
    "long RT60 in a small room": {"room": {"rt60_s": 10.0, "length_m": 1.0, "width_m": 1.0, "height_m": 1.0,
                                           "distance_m": 50.0, "drr_db": -40.0, "max_order": 4}},
    "everything": {**{k: v[k] for k, v in SINGLE.items()}, "level": {"peak_dbfs": 0.0}},
}


@pytest.mark.parametrize("name", list(EXTREMES))
@pytest.mark.parametrize("peak", [1e-9, 1e4])
def test_never_nan_clipping_or_silence_at_extreme_knobs(name, peak):
    x = _clip(peak=peak)
    y, params = apply_chain(x, sample_rate_hz=FS, config=_config(**EXTREMES[name]), seed=4)
    assert y.dtype == np.float32 and np.all(np.isfinite(y))
    assert np.abs(y).max() <= 1.0 and np.abs(y).max() > 0, (name, peak)
    if "limited_db" in params:  # the full-scale rule scaled the clip as a whole to a peak of exactly 1
        assert params["limited_db"] < 0 and abs(np.abs(y).max() - 1.0) < 1e-6
    if peak > 1 and name != "deep cut EQ":  # 1e4 still exceeds full scale after these levers
        assert "limited_db" in params or "level" in params


def test_a_silent_clip_passes_unchanged():
    x = np.zeros(1000, dtype=np.float32)
    y, params = apply_chain(x, sample_rate_hz=FS, config=_config(**SINGLE["noise"]), seed=0)
    assert y is x and params["skipped"] == "silent input"


@pytest.mark.parametrize("levers,needle", [
    ({"room": {"rt60": 0.3}}, "unknown key 'test.room.rt60'"),
    ({"room": {"probability": 1.5}}, "'probability' of ChainConfig.room must be in [0, 1]"),
    ({"room": {"rt60_s": [0.5, 0.1]}}, "must be ascending"),
    ({"room": {"kind": "cathedral"}}, "['cathedral'] not in ('shoebox', 'real')"),
    ({"room": {"max_order": -1}}, "'max_order' of ChainConfig.room"),
    ({"room": {"impulse_responses": ["big_hall:7"]}}, "big_hall has channels 0..1"),
    ({"eq": {"band_q": {"log_uniform": [0.0, 1.0]}}}, "'band_q' of ChainConfig.eq must be in [0.05, 50]"),
    ({"eq": {"n_bands": {"gaussian": [1, 2]}}}, "'n_bands' of ChainConfig.eq must be a number, [low, high]"),
    ({"noise": {"colour": "purple"}}, "['purple'] not in ('white', 'pink', 'brown')"),
    ({"noise": {"colour": {"choice": ["white"], "weights": [-1]}}}, "weights must be 1 finite numbers"),
    ({"noise": {"snr_db": {"quantiles": [10, 5, 20]}}}, "must be ascending"),
    ({"level": {"peak_dbfs": 3.0}}, "'peak_dbfs' of ChainConfig.level must be in [-120, 0]"),
    ({"timing": "yes"}, "'timing' of ChainConfig 'test' must be a mapping or null"),
])
def test_bad_config_values_raise_clear_errors(levers, needle):
    with pytest.raises(ConfigError) as info:
        _config(**levers)
    assert needle in str(info.value)


def test_bundled_chains_load_and_unknown_ones_fail(tmp_path):
    realistic = load_chain_config("realistic")
    assert not realistic.is_off and all(getattr(realistic, lever) is not None for lever in ch.LEVERS)
    assert load_chain_config("off").is_off
    with pytest.raises(ConfigError, match="recording chain 'nope' is neither a file nor bundled"):
        load_chain_config("nope")
    bad = tmp_path / "bad.yaml"
    bad.write_text("noise: {snr_db: 20, hiss: 1}\n")
    with pytest.raises(ConfigError, match="unknown key 'bad.noise.hiss'"):
        load_chain_config(bad)


def test_realistic_chain_on_clips(monkeypatch):
    monkeypatch.setenv("AUDIBLE_SHAPES_DEBIAN_ROOT", "/nonexistent-root")  # a drawn real IR would fail clearly
    shoebox = load_chain_config("realistic")
    shoebox = ChainConfig(name="realistic-shoebox", room=ch.RoomLever(**{**vars(shoebox.room), "kind": "shoebox"}),
                          eq=shoebox.eq, timing=shoebox.timing, noise=shoebox.noise, level=shoebox.level)
    for seed in range(4):
        y, params = apply_chain(_clip(peak=40.0), sample_rate_hz=44100, config=shoebox, seed=seed)
        assert np.all(np.isfinite(y)) and 0 < np.abs(y).max() <= 1.0
        json.dumps(params)


def test_a_missing_impulse_response_names_its_package(monkeypatch, tmp_path):
    monkeypatch.setenv("AUDIBLE_SHAPES_DEBIAN_ROOT", str(tmp_path))
    monkeypatch.setenv("AUDIBLE_SHAPES_WHEEL_DIR", str(tmp_path))
    ch.load_impulse_response.cache_clear()
    for ir, package in (("big_hall", "apt-get install csoundqt-examples"), ("medium_hall", "pyo==1.1.0")):
        config = _config(room={"kind": "real", "impulse_responses": [ir]})
        with pytest.raises(ConfigError, match="not found") as info:
            apply_chain(_clip(), sample_rate_hz=FS, config=config, seed=0)
        assert package in str(info.value)
    with pytest.raises(ConfigError, match="not found"):
        apply_chain(_clip(), sample_rate_hz=FS, config=_config(room={"kind": "real", "impulse_responses":
                                                                     [str(tmp_path / "my_ir.wav")]}), seed=0)
    ch.load_impulse_response.cache_clear()


def test_real_impulse_responses_load_when_installed():
    from synth.sound.irbank import IMPULSE_RESPONSES, expand_ir_specs, resolve_spec

    ch.load_impulse_response.cache_clear()
    specs = expand_ir_specs(IMPULSE_RESPONSES)
    try:
        responses = [ch.load_impulse_response(spec, FS) for spec in specs]
    except ConfigError as exc:
        pytest.skip(f"the packages with the real impulse responses are not installed: {exc}")
    assert len(specs) == 6 and all(abs(np.abs(h).max() - 1.0) < 1e-12 and h.ndim == 1 for h in responses)
    assert resolve_spec("stairwell:1")[0].endswith("StairwellR.wav")
    y, params = apply_chain(_clip(), sample_rate_hz=FS, config=_config(
        room={"kind": "real", "impulse_responses": ["medium_hall"], "drr_db": 3.0}), seed=0)
    assert params["room"]["impulse_response"].startswith("medium_hall:") and np.all(np.isfinite(y))


# --- where the chain plugs in ---------------------------------------------------------------


def _fake_clip(scene, *, seed):
    from synth.dataset.clip import Clip

    rng = np.random.default_rng(seed)
    audio = (_clip(peak=2.0) * (1 + 0.1 * rng.standard_normal())).astype(np.float32)
    return Clip(audio, FS, (), scene.name, int(seed), (), "none", types.SimpleNamespace(rest_time_s=0.0), {})


def test_generate_applies_a_chain_and_labels_its_draws(monkeypatch):
    import synth.dataset.clip as clip_module
    from synth.dataset.generate import clip_record, generate_clip, load_dataset_config

    monkeypatch.setattr(clip_module, "synthesize_clip", _fake_clip)
    dry_config = load_dataset_config("tiny")
    assert "chain" not in dry_config.to_dict()
    dry = generate_clip(dry_config, 0, 1)
    assert dry.chain is None and "chain" not in dry.labels() and "chain" not in clip_record(dry, 1)
    wet = generate_clip(load_dataset_config("tiny", chain="realistic"), 0, 1)
    expected, params = apply_chain(dry.audio, sample_rate_hz=FS, config="realistic", seed=dry.seed)
    assert wet.audio.tobytes() == expected.tobytes() and wet.labels()["chain"] == params
    assert clip_record(wet, 1)["chain"] == "realistic"
    assert load_dataset_config("tiny", chain=False).chain is None
    with pytest.raises(ConfigError, match="recording chain 'loud' is neither a file nor bundled"):
        load_dataset_config("tiny", chain="loud")


def test_training_sources_apply_the_chain_by_scene_seed(monkeypatch, tmp_path):
    import soundfile

    import synth.dataset.clip as clip_module
    from av_models.data import ClipFolder, DataError, OnTheFlyClips, prepare_audio
    from experiments.train import load_train_config
    from synth.dataset.generate import clip_record, generate_clip, load_dataset_config

    monkeypatch.setattr(clip_module, "synthesize_clip", _fake_clip)
    config = load_dataset_config("tiny")
    stream = OnTheFlyClips(config, seed=0, n_clips=3, materials=list(config.materials), chain="realistic")
    dry_stream = OnTheFlyClips(config, seed=0, n_clips=3, materials=list(config.materials))
    clip = generate_clip(config, 0, 2)
    wet, _ = apply_chain(clip.audio, sample_rate_hz=FS, config="realistic", seed=clip.seed)
    assert len(wet) < len(clip.audio)  # the timing lever cut it ...
    wet = np.concatenate([wet, np.zeros(len(clip.audio) - len(wet), dtype=np.float32)])  # ... the sample pads it back
    sample = stream.sample(2)
    assert sample["audio"].numpy().tobytes() == prepare_audio(wet, sample_rate_hz=FS).numpy().tobytes()
    assert stream.sample(2)["audio"].numpy().tobytes() == sample["audio"].numpy().tobytes()
    assert dry_stream.sample(2)["audio"].numpy().tobytes() == prepare_audio(clip.audio, sample_rate_hz=FS).numpy().tobytes()
    fixed = OnTheFlyClips(config, seed=0, n_clips=3, materials=list(config.materials), chain="realistic",
                          duration_s=0.5)
    assert fixed.sample(2)["audio"].shape == (round(0.5 * 22050),)
    with pytest.raises(DataError, match="already applies the recording chain"):
        OnTheFlyClips(load_dataset_config("tiny", chain="realistic"), seed=0, n_clips=1, chain="realistic")

    # a folder of the same dry clip gives the same chained sample; a chained folder refuses a second chain
    folder = tmp_path / "data"
    (folder / "clip_000002").mkdir(parents=True)
    soundfile.write(folder / "clip_000002" / "audio.wav", clip.audio, FS, subtype="FLOAT")
    (folder / "clip_000002" / "labels.json").write_text(json.dumps({"objects": []}))
    record = clip_record(clip, 2)
    (folder / "manifest.jsonl").write_text(json.dumps(record) + "\n")
    assert ClipFolder(folder, materials=list(config.materials), chain="realistic")[0]["audio"].numpy().tobytes() == \
        sample["audio"].numpy().tobytes()
    (folder / "manifest.jsonl").write_text(json.dumps({**record, "chain": "realistic"}) + "\n")
    with pytest.raises(DataError, match="already went through the recording chain"):
        ClipFolder(folder, materials=list(config.materials), chain="realistic")

    assert load_train_config("ci_material_audio", **{"data.chain": "realistic"}).data.chain == "realistic"
    assert load_train_config("ci_material_audio", **{"data.chain": False}).data.chain is None
    with pytest.raises(ConfigError, match="TrainConfig.data: recording chain 'nope'"):
        load_train_config("ci_material_audio", **{"data.chain": "nope"})


def test_a_chain_drawn_every_epoch(monkeypatch):
    """chain_draws='per_epoch': the stream yields dry samples; epoch 0 hears the clip's own draw (the per-clip
    sample, byte for byte), later epochs other draws, each the same every time it is asked for."""
    import synth.dataset.clip as clip_module
    from av_models.data import DRY_FIELDS, DataError, OnTheFlyClips, chain_draw_seed
    from synth.dataset.generate import load_dataset_config

    monkeypatch.setattr(clip_module, "synthesize_clip", _fake_clip)
    config = load_dataset_config("tiny")
    options = dict(seed=0, n_clips=3, materials=list(config.materials), chain="realistic")
    per_clip = OnTheFlyClips(config, **options)
    per_epoch = OnTheFlyClips(config, chain_draws="per_epoch", **options)
    dry = per_epoch.sample(1)
    assert set(DRY_FIELDS) <= set(dry) and "audio" not in dry
    once = per_clip.sample(1)
    epoch0, epoch1, epoch2 = (per_epoch.wet(dry, e) for e in (0, 1, 2))
    assert epoch0["audio"].numpy().tobytes() == once["audio"].numpy().tobytes()
    assert set(epoch0) == set(once) and torch_equal(epoch0["material"], once["material"])
    assert epoch1["audio"].numpy().tobytes() != epoch0["audio"].numpy().tobytes()
    assert epoch2["audio"].numpy().tobytes() != epoch1["audio"].numpy().tobytes()
    assert per_epoch.wet(per_epoch.sample(1), 1)["audio"].numpy().tobytes() == epoch1["audio"].numpy().tobytes()
    for sample in (epoch1, epoch2):
        audio = sample["audio"].numpy()
        assert np.isfinite(audio).all() and np.abs(audio).max() > 0
    assert chain_draw_seed(7, 0) == 7 and len({chain_draw_seed(7, e) for e in range(50)}) == 50

    with pytest.raises(DataError, match="chain_draws='per_epoch' draws a recording chain every epoch; it needs"):
        OnTheFlyClips(config, seed=0, n_clips=3, chain_draws="per_epoch")
    with pytest.raises(ValueError, match="chain_draws"):
        OnTheFlyClips(config, seed=0, n_clips=3, chain="realistic", chain_draws="sometimes")
    with pytest.raises(DataError, match="not a dry sample"):
        per_epoch.wet(once, 1)
    with pytest.raises(ValueError, match="'epoch' parameter"):
        per_epoch.wet(dry, -1)

    # a second view of an epoch: another draw, the same every time, not any epoch's first view
    view1 = per_epoch.wet(dry, 1, view=1)
    assert view1["audio"].numpy().tobytes() not in {s["audio"].numpy().tobytes() for s in (epoch0, epoch1, epoch2)}
    assert per_epoch.wet(dry, 1, view=1)["audio"].numpy().tobytes() == view1["audio"].numpy().tobytes()
    assert per_epoch.wet(dry, 0, view=1)["audio"].numpy().tobytes() != view1["audio"].numpy().tobytes()
    assert chain_draw_seed(7, 3, 0) == chain_draw_seed(7, 3) and chain_draw_seed(7, 0, 1) != 7
    with pytest.raises(ValueError, match="'view' parameter"):
        per_epoch.wet(dry, 1, view=-1)


def torch_equal(a, b) -> bool:
    import torch

    return bool(torch.equal(a, b))


def test_training_with_a_chain_drawn_every_epoch(tmp_path):
    """One epoch of per-epoch draws trains exactly as per-clip draws (epoch 0 is the per-clip draw); a second
    epoch differs; the weights do not depend on the worker count; configs that cannot draw per epoch fail."""
    from experiments.train import load_train_config, train

    base = {"data.dataset": "tiny", "data.n_clips": 16, "data.test_fraction": 0.25, "data.chain": "realistic",
            "optim.batch_size": 4, "threads": 1}

    def digest(name, **changes):
        config = load_train_config("ci_material_audio", **{**base, **changes})
        metrics = train(config, tmp_path / name, show_progress=False)
        return metrics["replica_weight_digests"][0]

    assert digest("clip1", **{"optim.epochs": 1}) == digest("epoch1", **{"optim.epochs": 1,
                                                                         "data.chain_draws": "per_epoch"})
    two = digest("epoch2", **{"optim.epochs": 2, "data.chain_draws": "per_epoch"})
    assert two != digest("clip2", **{"optim.epochs": 2})
    assert two == digest("epoch2w", **{"optim.epochs": 2, "data.chain_draws": "per_epoch", "data.num_workers": 2})

    for changes, message in (({"data.chain": None}, "needs source 'on_the_fly', keep_in_memory and a chain"),
                             ({"data.keep_in_memory": False}, "keep_in_memory"),
                             ({"data.chain_draws": "hourly"}, "'chain_draws' of TrainConfig.data must be one of")):
        with pytest.raises(ConfigError, match=message):
            load_train_config("ci_material_audio", **{**base, "data.chain_draws": "per_epoch", **changes})


def test_training_with_a_consistency_loss_between_two_chain_draws(tmp_path):
    """consistency: the loss is logged, finite and below its no-information value log(2 batch - 1); the weights
    differ from per-epoch draws without it and do not depend on the worker count; configs that have no second
    draw to compare, or no audio to draw it for, fail."""
    import math

    from experiments.train import ConsistencySpec, load_train_config, train

    base = {"data.dataset": "tiny", "data.n_clips": 16, "data.test_fraction": 0.25, "data.chain": "realistic",
            "optim.batch_size": 4, "optim.epochs": 2, "threads": 1, "data.chain_draws": "per_epoch"}
    consistency = {"consistency": {"weight": 0.5, "temperature": 0.1}}

    def run(name, **changes):
        config = load_train_config("ci_material_audio", **{**base, **changes})
        return train(config, tmp_path / name, show_progress=False)

    metrics = run("c0", **consistency)
    losses = [row["aux_loss_consistency"] for row in metrics["history"]]
    assert len(losses) == 2 and all(math.isfinite(v) and 0 < v < math.log(2 * 4 - 1) for v in losses)
    digest = metrics["replica_weight_digests"][0]
    assert digest != run("plain")["replica_weight_digests"][0]
    assert digest == run("c2", **consistency, **{"data.num_workers": 2})["replica_weight_digests"][0]

    assert load_train_config("ci_material_audio", **{**base, **consistency}).consistency == ConsistencySpec(0.5, 0.1)
    assert load_train_config("ci_material_audio", **{**base, "consistency": {}}).consistency is None
    for changes, message in (({"data.chain_draws": "per_clip"}, "needs data.chain_draws 'per_epoch' and modality"),
                             ({"modality": "av"}, "needs data.chain_draws 'per_epoch' and modality 'audio'"),
                             ({"consistency": {"weight": 0}}, "weight"),
                             ({"consistency": {"temperature": -1.0}}, "temperature"),
                             ({"consistency": {"margin": 1.0}}, "margin")):
        with pytest.raises(ConfigError, match=message):
            load_train_config("ci_material_audio", **{**base, **consistency, **changes})
