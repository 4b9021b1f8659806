"""Real-clip manifests, audio reading (WAV/FLAC/OGG/MP4), dataset adapters and the FluidR3 benchmark."""

from __future__ import annotations

import fractions
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import soundfile

from experiments.cli import main as cli_main
from recordings.realdata import (
    MANIFEST_COLUMNS,
    ManifestError,
    RealClip,
    fluidr3_benchmark,
    greatest_hits_manifest,
    load_manifest,
    physics101_manifest,
    probe_audio,
    read_clip_audio,
    write_manifest,
)
from synth.errors import ConfigError
from recordings.soundfont import (
    GEN_INSTRUMENT,
    GEN_KEY_RANGE,
    GEN_SAMPLE_ID,
    GEN_SAMPLE_MODES,
    SAMPLE_TYPE_LEFT,
    SAMPLE_TYPE_RIGHT,
)
from test_soundfont import FLUIDR3_PATH, _require_fluidr3, build_sf2, decaying_sine, key_range, sample_spec

RATE_HZ = 16000


def sine_decay(duration_s: float, *, frequency_hz: float = 440.0, rate_hz: int = RATE_HZ, onset_s: float = 0.0,
               decay_per_s: float = 8.0, channels: int = 1) -> np.ndarray:
    """A struck-object stand-in: silence until ``onset_s``, then exp-decaying sines; (n,) or (n, channels)."""
    t = np.arange(int(round(duration_s * rate_hz))) / rate_hz
    local = np.clip(t - onset_s, 0.0, None)
    y = np.where(t >= onset_s, 0.5 * np.exp(-decay_per_s * local) * np.sin(2 * np.pi * frequency_hz * local), 0.0)
    if channels == 1:
        return y.astype(np.float32)
    return np.stack([y * (c + 1) / channels for c in range(channels)], axis=1).astype(np.float32)


def write_mp4(path: Path, samples: np.ndarray | None, *, rate_hz: int = RATE_HZ, video_frames: int = 5) -> Path:
    """A tiny MP4: a 32x32 MPEG-4 video track and (unless ``samples`` is None) a mono AAC track."""
    import av

    with av.open(str(path), "w") as container:
        video = container.add_stream("mpeg4", rate=10)
        video.width, video.height, video.pix_fmt = 32, 32, "yuv420p"
        audio = container.add_stream("aac", rate=rate_hz, layout="mono") if samples is not None else None
        for i in range(video_frames):
            frame = av.VideoFrame.from_ndarray(np.full((32, 32, 3), 40 * i, np.uint8), format="rgb24")
            frame.pts = i
            for packet in video.encode(frame):
                container.mux(packet)
        if audio is not None:
            for start in range(0, len(samples), 1024):
                frame = av.AudioFrame.from_ndarray(samples[None, start:start + 1024].astype(np.float32), format="fltp", layout="mono")
                frame.sample_rate, frame.pts, frame.time_base = rate_hz, start, fractions.Fraction(1, rate_hz)
                for packet in audio.encode(frame):
                    container.mux(packet)
            for packet in audio.encode(None):
                container.mux(packet)
        for packet in video.encode(None):
            container.mux(packet)
    return path


def write_csv(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


@pytest.fixture
def clip_dir(tmp_path):
    """WAV (mono and stereo), FLAC and OGG files of 1 s under tmp/audio/."""
    audio = tmp_path / "audio"
    audio.mkdir()
    soundfile.write(audio / "mono.wav", sine_decay(1.0), RATE_HZ, subtype="FLOAT")
    soundfile.write(audio / "stereo.wav", sine_decay(1.0, channels=2), RATE_HZ, subtype="FLOAT")
    soundfile.write(audio / "tone.flac", sine_decay(1.0, frequency_hz=300), RATE_HZ)
    soundfile.write(audio / "tone.ogg", sine_decay(1.0, frequency_hz=300), RATE_HZ)
    return tmp_path


# --- the manifest loader -----------------------------------------------------------------


def test_load_manifest_reads_paths_relative_to_the_csv(clip_dir):
    csv_path = write_csv(
        clip_dir / "manifest.csv",
        "\ufeffpath,label,start_s,end_s,group,source\n"
        "audio/mono.wav,wood,,,a,\n"
        "\n"
        "audio/tone.flac,metal,0.25,0.75,b,made up\n"
        "audio/tone.ogg,metal,0.5,,,\n",
    )
    clips = load_manifest(csv_path)
    assert [c.path for c in clips] == [(clip_dir / "audio" / n).resolve() for n in ("mono.wav", "tone.flac", "tone.ogg")]
    assert [c.label for c in clips] == ["wood", "metal", "metal"]
    assert [(c.start_s, c.end_s) for c in clips] == [(0.0, None), (0.25, 0.75), (0.5, None)]
    assert [c.group for c in clips] == ["a", "b", None]
    assert [c.row for c in clips] == [2, 4, 5], "rows count the header as row 1 and skip blank lines"
    assert clips[1].extra == {"source": "made up"} and clips[1].duration_s == pytest.approx(0.5)
    assert not any(c.looped for c in clips)


def _error(csv_path: Path, **kwargs) -> ManifestError:
    with pytest.raises(ManifestError) as info:
        load_manifest(csv_path, **kwargs)
    return info.value


def test_unknown_column_names_it_and_the_allowed_ones(clip_dir):
    error = _error(write_csv(clip_dir / "m.csv", "path,label,material,speed\naudio/mono.wav,wood,oak,3\n"))
    message = str(error)
    assert "row 1" in message and "'material', 'speed'" in message
    assert "allowed columns: " + ", ".join(MANIFEST_COLUMNS) in message
    assert (error.row, error.column) == (1, "material")


def test_missing_required_column(clip_dir):
    error = _error(write_csv(clip_dir / "m.csv", "path,group\naudio/mono.wav,a\n"))
    assert "missing required column(s) 'label'" in str(error) and error.row == 1


def test_empty_file_and_repeated_column(clip_dir):
    assert "empty manifest" in str(_error(write_csv(clip_dir / "empty.csv", "")))
    assert "repeated column(s) 'label'" in str(_error(write_csv(clip_dir / "rep.csv", "path,label,label\n")))


@pytest.mark.parametrize(
    "row, column, message",
    [
        ("audio/missing.wav,wood,,", "path", "audio file not found: 'audio/missing.wav'"),
        ("audio/mono.mp3,wood,,", "path", "unsupported audio format '.mp3'"),
        (",wood,,", "path", "empty path"),
        ("audio/mono.wav,,,", "label", "empty label"),
        ("audio/mono.wav,wood,abc,", "start_s", "not a finite number of seconds: 'abc'"),
        ("audio/mono.wav,wood,-1,", "start_s", "must be >= 0 s"),
        ("audio/mono.wav,wood,0.5,0.5", "end_s", "empty segment: start_s=0.5 s is not before end_s=0.5 s"),
        ("audio/mono.wav,wood,0.6,0.2", "end_s", "empty segment"),
        ("audio/mono.wav,wood,,0", "end_s", "empty segment: end_s is 0 s"),
        ("audio/mono.wav,wood,2.5,", "start_s", "empty segment: it starts at 2.5 s, but 'mono.wav' is 1.000 s long"),
        ("audio/mono.wav,wood,0.5,3", "end_s", "after the end of 'mono.wav'"),
    ],
)
def test_bad_rows_name_row_and_column(clip_dir, row, column, message):
    csv_path = write_csv(clip_dir / "m.csv", f"path,label,start_s,end_s\naudio/mono.wav,wood,,\n{row}\n")
    error = _error(csv_path)
    assert (error.row, error.column) == (3, column)
    assert f"m.csv, row 3, column '{column}'" in str(error)
    assert message in str(error)


@pytest.mark.parametrize(
    "header, row, column, message",
    [
        ("path,label,looped", "audio/mono.wav,wood,yes", "looped", "must be 0 or 1"),
        ("path,label,root_key", "audio/mono.wav,wood,C4", "root_key", "got 'C4'"),
        ("path,label,sample_rate_hz", "audio/mono.wav,wood,-5", "sample_rate_hz", "must be > 0"),
    ],
)
def test_bad_optional_columns(clip_dir, header, row, column, message):
    error = _error(write_csv(clip_dir / "m.csv", f"{header}\n{row}\n"))
    assert (error.row, error.column) == (2, column) and message in str(error)


def test_wrong_number_of_cells(clip_dir):
    error = _error(write_csv(clip_dir / "m.csv", "path,label\naudio/mono.wav,wood,extra\n"))
    assert "row 2: 3 cells, but the header has 2 columns" in str(error)


def test_corrupt_audio_names_the_row(clip_dir):
    (clip_dir / "audio" / "broken.wav").write_bytes(b"RIFF\x10\x00\x00\x00WAVEjunkjunkjunk")
    (clip_dir / "audio" / "broken.mp4").write_bytes(b"\x00\x00\x00\x18ftypmp42" + bytes(40))
    csv_path = write_csv(clip_dir / "m.csv", "path,label\naudio/mono.wav,wood\naudio/broken.wav,wood\n")
    error = _error(csv_path)
    assert (error.row, error.column) == (3, "path") and "unreadable or corrupt audio 'broken.wav'" in str(error)
    csv_path = write_csv(clip_dir / "m2.csv", "path,label\naudio/broken.mp4,wood\n")
    assert "row 2, column 'path': unreadable or corrupt audio 'broken.mp4'" in str(_error(csv_path))
    # without the audio check the row loads, and reading it fails with the row
    clip = load_manifest(clip_dir / "m.csv", check_audio=False)[1]
    with pytest.raises(ManifestError, match="m.csv, row 3: cannot read audio"):
        read_clip_audio(clip)


def test_missing_manifest_is_file_not_found(tmp_path):
    with pytest.raises(FileNotFoundError, match="manifest not found"):
        load_manifest(tmp_path / "none.csv")


def test_write_manifest_round_trips_and_leaves_no_temporary_files(clip_dir):
    clips = [
        RealClip(clip_dir / "audio" / "mono.wav", "wood", group="g1", extra={"source": "x"}),
        RealClip(clip_dir / "audio" / "tone.flac", "metal", start_s=0.125, end_s=0.5, looped=True),
    ]
    csv_path = write_manifest(clip_dir / "out" / "manifest.csv", clips)
    text = csv_path.read_text()
    assert text.splitlines()[0] == "path,label,start_s,end_s,group,looped,source"
    assert text.splitlines()[2] == "../audio/tone.flac,metal,0.125,0.5,,1,"
    loaded = load_manifest(csv_path)
    assert [(c.path, c.label, c.start_s, c.end_s, c.group, c.looped) for c in loaded] == [
        (c.path.resolve(), c.label, c.start_s, c.end_s, c.group, c.looped) for c in clips
    ]
    assert sorted(p.name for p in csv_path.parent.iterdir()) == ["manifest.csv"]
    with pytest.raises(ManifestError, match="unknown column"):
        write_manifest(clip_dir / "bad.csv", [RealClip(clip_dir / "audio" / "mono.wav", "wood", extra={"colour": "red"})])
    with pytest.raises(ManifestError, match="'path' is a field of RealClip"):
        write_manifest(clip_dir / "bad.csv", [RealClip(clip_dir / "audio" / "mono.wav", "wood", extra={"path": "x.wav"})])


# --- reading audio -----------------------------------------------------------------------


def test_read_clip_audio_segments_and_mixes_to_mono(clip_dir):
    mono = sine_decay(1.0)
    samples, rate = read_clip_audio(RealClip(clip_dir / "audio" / "mono.wav", "wood", start_s=0.25, end_s=0.5))
    assert rate == RATE_HZ and samples.dtype == np.float32 and samples.shape == (4000,)
    np.testing.assert_array_equal(samples, mono[4000:8000])
    stereo = sine_decay(1.0, channels=2)
    samples, _ = read_clip_audio(RealClip(clip_dir / "audio" / "stereo.wav", "wood"))
    np.testing.assert_allclose(samples, stereo.mean(axis=1), rtol=0, atol=1e-7)
    flac, _ = read_clip_audio(RealClip(clip_dir / "audio" / "tone.flac", "metal", end_s=0.5))
    np.testing.assert_allclose(flac, sine_decay(1.0, frequency_hz=300)[:8000], rtol=0, atol=2.0**-15)
    ogg, _ = read_clip_audio(RealClip(clip_dir / "audio" / "tone.ogg", "metal"))
    assert abs(len(ogg) - RATE_HZ) < 64 and np.corrcoef(ogg[:15000], sine_decay(1.0, frequency_hz=300)[:15000])[0, 1] > 0.95


def test_read_clip_audio_resamples(clip_dir):
    clip = RealClip(clip_dir / "audio" / "mono.wav", "wood", start_s=0.0, end_s=0.5)
    samples, rate = read_clip_audio(clip, sample_rate_hz=22050)
    assert rate == 22050 and samples.shape == (11025,) and samples.dtype == np.float32
    spectrum = np.abs(np.fft.rfft(samples * np.hanning(len(samples))))
    assert np.fft.rfftfreq(len(samples), 1 / 22050)[spectrum.argmax()] == pytest.approx(440, abs=3)
    with pytest.raises(ConfigError, match="'sample_rate_hz' must be a positive integer"):
        read_clip_audio(clip, sample_rate_hz=0)


def test_segment_past_the_end_is_cut_and_an_empty_one_raises(clip_dir):
    samples, _ = read_clip_audio(RealClip(clip_dir / "audio" / "mono.wav", "wood", start_s=0.9, end_s=1.02))
    assert samples.shape == (1600,)
    with pytest.raises(ManifestError, match="empty segment"):
        read_clip_audio(RealClip(clip_dir / "audio" / "mono.wav", "wood", start_s=1.5))


def test_mp4_audio_track(tmp_path):
    signal = sine_decay(1.0, onset_s=0.4, frequency_hz=500)
    video = write_mp4(tmp_path / "hit.mp4", signal)
    duration_s, rate, channels = probe_audio(video)
    assert (rate, channels) == (RATE_HZ, 1) and duration_s == pytest.approx(1.0, abs=0.07)
    whole, rate = read_clip_audio(RealClip(video, "wood"))
    assert rate == RATE_HZ and abs(len(whole) - RATE_HZ) <= 1024
    start, end = int(0.3 * RATE_HZ), int(0.8 * RATE_HZ)
    segment, _ = read_clip_audio(RealClip(video, "wood", start_s=0.3, end_s=0.8))
    assert segment.shape == (end - start,)
    # AAC is lossy; a correctly placed segment matches the source closely (a 1-sample shift at 500 Hz would not)
    error = np.sqrt(np.mean((segment - signal[start:end]) ** 2)) / np.sqrt(np.mean(signal[start:end] ** 2))
    assert error < 0.1, f"relative RMS error {error:.3f}"
    np.testing.assert_allclose(segment, whole[start:end], rtol=0, atol=2e-3)
    # in a manifest
    write_csv(tmp_path / "m.csv", "path,label,start_s,end_s\nhit.mp4,wood,0.3,0.8\n")
    assert load_manifest(tmp_path / "m.csv")[0].path == video.resolve()


def test_video_without_audio_is_reported_with_its_row(tmp_path):
    write_mp4(tmp_path / "silent.mp4", None)
    write_csv(tmp_path / "m.csv", "path,label\nsilent.mp4,wood\n")
    error = _error(tmp_path / "m.csv")
    assert error.row == 2 and "no audio stream" in str(error)


# --- The Greatest Hits -------------------------------------------------------------------


@pytest.fixture
def greatest_hits_root(tmp_path):
    """Two videos in vis-data layout: one with _denoised.wav, one with only _mic.mp4."""
    root = tmp_path / "vis-data"
    root.mkdir()
    hits_a = (0.5, 1.2, 2.0)
    audio_a = sum(sine_decay(3.0, onset_s=t, frequency_hz=700) for t in hits_a)
    soundfile.write(root / "2015-02-16-16-49-06_denoised.wav", audio_a, RATE_HZ, subtype="FLOAT")
    (root / "2015-02-16-16-49-06_times.txt").write_text(
        "0.500000 wood hit static\n"
        "0.900000 wood scratch dynamic\n"
        "1.200000 None hit static\n"
        "2.000000 metal hit static\n"
        "2.950000 metal hit static\n"  # too close to the end of the 3 s audio
    )
    write_mp4(root / "2015-03-01-10-00-00_mic.mp4", sine_decay(1.5, onset_s=0.6, frequency_hz=900))
    (root / "2015-03-01-10-00-00_times.txt").write_text("0.600000 ceramic hit dynamic\n")
    (root / "2015-04-01-00-00-00_times.txt").write_text("0.3 wood hit static\n")  # no audio at all
    return root


def test_greatest_hits_clips_around_each_hit(greatest_hits_root, tmp_path):
    out_csv = tmp_path / "gh" / "manifest.csv"
    report = greatest_hits_manifest(greatest_hits_root, out_csv, window_s=0.4, lead_s=0.05)
    clips = report.clips
    assert [(c.label, c.group, c.start_s, c.end_s) for c in clips] == [
        ("wood", "2015-02-16-16-49-06", 0.45, 0.85),
        ("metal", "2015-02-16-16-49-06", 1.95, 2.35),
        ("ceramic", "2015-03-01-10-00-00", 0.55, 0.95),
    ]
    assert [c.path.name for c in clips] == ["2015-02-16-16-49-06_denoised.wav"] * 2 + ["2015-03-01-10-00-00_mic.mp4"]
    assert [c.extra["onset_s"] for c in clips] == ["0.5", "2", "0.6"]
    assert report.skipped == {
        "events of other actions (kept: hit)": 1,
        "events without a material": 1,
        "events too close to the end of the audio": 1,
        "videos without audio (no _denoised/_mic .wav/.mp4)": 1,
    }
    loaded = load_manifest(out_csv)
    assert [(c.label, c.start_s, c.end_s) for c in loaded] == [(c.label, c.start_s, c.end_s) for c in clips]
    for clip in loaded:  # the hit starts lead_s into the clip
        samples, rate = read_clip_audio(clip)
        envelope = np.abs(samples)
        onset_index = int(np.argmax(envelope > 0.05 * envelope.max()))
        assert onset_index / rate == pytest.approx(0.05, abs=0.01)


def test_greatest_hits_label_map_and_actions(greatest_hits_root, tmp_path):
    report = greatest_hits_manifest(
        greatest_hits_root, tmp_path / "m.csv", actions=("hit", "scratch"), label_map={"wood": "wood"}
    )
    assert [(c.label, c.extra["action"]) for c in report.clips] == [("wood", "hit"), ("wood", "scratch")]
    assert report.skipped["events of materials not in label_map"] == 3  # metal, metal, ceramic


def test_greatest_hits_bad_annotation_line(greatest_hits_root, tmp_path):
    (greatest_hits_root / "2015-03-01-10-00-00_times.txt").write_text("0.6 ceramic hit\nzero ceramic hit\n")
    with pytest.raises(ConfigError, match=r"2015-03-01-10-00-00_times.txt, line 2: time 'zero' is not a number"):
        greatest_hits_manifest(greatest_hits_root, tmp_path / "m.csv")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ConfigError, match="no '\\*_times.txt' annotation files"):
        greatest_hits_manifest(empty, tmp_path / "m.csv")
    with pytest.raises(ConfigError, match="'lead_s' must be in"):
        greatest_hits_manifest(greatest_hits_root, tmp_path / "m.csv", window_s=0.2, lead_s=0.3)


# --- Physics 101 ------------------------------------------------------------------------


@pytest.fixture
def physics101_root(tmp_path):
    scenarios = tmp_path / "phys101" / "scenarios"
    wood_trial = scenarios / "fall" / "wooden_block" / "0001" / "1_01"
    wood_trial.mkdir(parents=True)
    write_mp4(wood_trial / "Camera_1.mp4", sine_decay(1.0, onset_s=0.3))
    coin_trial = scenarios / "fall" / "metal_coin" / "0002" / "1_01"
    coin_trial.mkdir(parents=True)
    write_mp4(coin_trial / "Camera_1.mp4", None)  # silent video, but a separate audio file
    soundfile.write(coin_trial / "audio.wav", sine_decay(1.0, frequency_hz=2000), RATE_HZ)
    silent_trial = scenarios / "fall" / "metal_coin" / "0002" / "1_02"
    silent_trial.mkdir(parents=True)
    write_mp4(silent_trial / "Camera_1.mp4", None)
    ramp_trial = scenarios / "ramp" / "wooden_block" / "0001" / "10_01"
    ramp_trial.mkdir(parents=True)
    write_mp4(ramp_trial / "Camera_2.mp4", sine_decay(0.5))
    return tmp_path


def test_physics101_trials_labelled_by_material(physics101_root, tmp_path):
    out_csv = tmp_path / "p101.csv"
    report = physics101_manifest(physics101_root, out_csv)
    rows = [(c.label, c.group, c.extra["source"], c.path.name) for c in report.clips]
    assert rows == [
        ("metal_coin", "metal_coin/0002", "physics101/fall", "audio.wav"),
        ("wooden_block", "wooden_block/0001", "physics101/fall", "Camera_1.mp4"),
        ("wooden_block", "wooden_block/0001", "physics101/ramp", "Camera_2.mp4"),
    ]
    assert report.skipped == {"trials without an audio file or a video with an audio track": 1}
    assert len(load_manifest(out_csv)) == 3
    only_fall = physics101_manifest(physics101_root / "phys101", tmp_path / "f.csv", scenarios=["fall"],
                                    label_map={"wooden_block": "wood"})
    assert [(c.label, c.group) for c in only_fall.clips] == [("wood", "wooden_block/0001")]
    with pytest.raises(ConfigError, match=r"no scenario\(s\) \['spring'\]; available: fall, ramp"):
        physics101_manifest(physics101_root, tmp_path / "x.csv", scenarios=["spring"])
    with pytest.raises(ConfigError, match="no 'scenarios' folder"):
        physics101_manifest(tmp_path / "phys101" / "scenarios", tmp_path / "x.csv")


# --- the FluidR3 benchmark on a tiny GM-like SoundFont ------------------------------------


def gm_like_font(path: Path) -> Path:
    """Xylophone (a stereo pair found by names), a looped glockenspiel, a kit with snare and
    claves, and a TR-808 kit (program 25) that must be ignored."""
    samples = [
        sample_spec("Xylo C5(L)", decaying_sine(200, cycles=7), kind=SAMPLE_TYPE_LEFT),    # 0
        sample_spec("Xylo C5(R)", decaying_sine(200, cycles=8), kind=SAMPLE_TYPE_RIGHT),   # 1
        sample_spec("Glock C7", decaying_sine(150, cycles=20), rate=44100, loop=(100, 140)),  # 2
        sample_spec("Snare", decaying_sine(90, cycles=11)),                                 # 3
        sample_spec("Clave", decaying_sine(40, cycles=5)),                                  # 4
        sample_spec("808 Snare", decaying_sine(90, cycles=3)),                              # 5
    ]
    instruments = [
        ("Xylophone", [[(GEN_SAMPLE_ID, 0)], [(GEN_SAMPLE_ID, 1)], [(GEN_SAMPLE_ID, 0)]]),  # velocity layers reuse 0
        ("Glockenspiel", [[(GEN_SAMPLE_MODES, 1), (GEN_SAMPLE_ID, 2)]]),
        ("Kit", [[(GEN_KEY_RANGE, key_range(38, 38)), (GEN_SAMPLE_ID, 3)], [(GEN_KEY_RANGE, key_range(75, 75)), (GEN_SAMPLE_ID, 4)]]),
        ("808", [[(GEN_KEY_RANGE, key_range(38, 38)), (GEN_SAMPLE_ID, 5)]]),
    ]
    presets = [
        ("Xylophone", 13, 0, [[(GEN_INSTRUMENT, 0)]]),
        ("Glockenspiel", 9, 0, [[(GEN_INSTRUMENT, 1)]]),
        ("Standard", 0, 128, [[(GEN_INSTRUMENT, 2)]]),
        ("TR-808", 25, 128, [[(GEN_INSTRUMENT, 3)]]),
    ]
    path.write_bytes(build_sf2(samples=samples, instruments=instruments, presets=presets))
    return path


def test_fluidr3_extraction_on_a_tiny_font(tmp_path):
    font = gm_like_font(tmp_path / "gm.sf2")
    report = fluidr3_benchmark(tmp_path / "bench", soundfont_path=font)
    assert [(c.label, c.group, c.looped, c.path.name) for c in report.clips] == [
        ("wood", "claves", False, "wood-claves-clave-0004.wav"),
        ("wood", "xylophone", False, "wood-xylophone-xylo_c5-0000.wav"),
        ("membrane", "snares", False, "membrane-snares-snare-0003.wav"),
    ]
    assert report.skipped == {"looped recordings (decay cut short; --include-looped keeps them)": 1}
    csv_path = tmp_path / "bench" / "manifest.csv"
    assert csv_path.read_text().splitlines()[0] == "path,label,group,looped,source,sample_name,root_key,sample_rate_hz,duration_s"
    loaded = load_manifest(csv_path)
    assert [c.extra["sample_name"] for c in loaded] == ["Clave", "Xylo C5(L) + Xylo C5(R)", "Snare"]
    assert loaded[1].extra["source"] == "gm.sf2: bank 0 program 13 Xylophone"
    # the stereo pair is mixed to mono (24-bit WAV keeps the half-integer mean exactly)
    xylophone, rate = read_clip_audio(loaded[1])
    expected = (decaying_sine(200, cycles=7).astype(np.float64) + decaying_sine(200, cycles=8)) / 2 / 32768
    assert rate == 22050
    np.testing.assert_allclose(xylophone, expected, rtol=0, atol=2.0**-23)
    with_looped = fluidr3_benchmark(tmp_path / "bench2", soundfont_path=font, include_looped=True)
    looped = [c for c in with_looped.clips if c.looped]
    assert [(c.label, c.group) for c in looped] == [("metal", "glockenspiel")]
    assert load_manifest(tmp_path / "bench2" / "manifest.csv")[2].looped
    # deterministic: a second run writes the same manifest and clips
    again = fluidr3_benchmark(tmp_path / "bench", soundfont_path=font)
    assert [c.path for c in again.clips] == [c.path for c in report.clips]
    assert csv_path.read_bytes() == (tmp_path / "bench" / "manifest.csv").read_bytes()
    assert not [p for p in (tmp_path / "bench").rglob("*") if p.name.startswith(".")], "temporary files left behind"


def test_fluidr3_missing_soundfont_says_what_to_install(tmp_path):
    with pytest.raises(FileNotFoundError, match="apt-get install fluid-soundfont-gm"):
        fluidr3_benchmark(tmp_path / "out", soundfont_path=tmp_path / "none.sf2")


# --- the CLI -----------------------------------------------------------------------------


def test_cli_fluidr3_and_check(tmp_path, capsys):
    font = gm_like_font(tmp_path / "gm.sf2")
    assert cli_main(["realdata", "fluidr3", "-o", str(tmp_path / "b"), "--soundfont", str(font), "--include-looped"]) == 0
    out = capsys.readouterr().out
    assert "4 clips" in out and "metal: 1 (1 looped)" in out
    assert cli_main(["realdata", "check", str(tmp_path / "b" / "manifest.csv")]) == 0
    assert "ok: 4 rows valid" in capsys.readouterr().out
    bad = write_csv(tmp_path / "bad.csv", "path,label,colour\nx.wav,wood,red\n")
    assert cli_main(["realdata", "check", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "error:" in err and "unknown column(s) 'colour'" in err


def test_cli_dataset_adapters(greatest_hits_root, physics101_root, tmp_path, capsys):
    assert cli_main(["realdata", "greatest-hits", str(greatest_hits_root), "-o", str(tmp_path / "gh.csv")]) == 0
    assert "3 clips" in capsys.readouterr().out
    assert cli_main(["realdata", "physics101", str(physics101_root), "-o", str(tmp_path / "p.csv"), "--scenario", "fall"]) == 0
    assert "2 clips" in capsys.readouterr().out


def test_synth_modules_do_not_import_torch():
    code = "import sys, recordings.realdata, recordings.soundfont; sys.exit('torch' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], cwd=Path(__file__).resolve().parents[1]).returncode == 0


# --- the real FluidR3_GM.sf2 ---------------------------------------------------------------


def test_fluidr3_gm_benchmark_counts_are_plausible(tmp_path):
    _require_fluidr3()
    report = fluidr3_benchmark(tmp_path / "fluidr3", soundfont_path=FLUIDR3_PATH, include_looped=True)
    counts = report.counts_by_label()
    # distinct recordings (stereo pairs counted once): about 20 wood, 50 metal, 35 membrane
    assert 15 <= counts["wood"] <= 25 and 40 <= counts["metal"] <= 75 and 25 <= counts["membrane"] <= 60, counts
    looped_groups = {c.group for c in report.clips if c.looped}
    assert {"glockenspiel", "vibraphone", "celesta", "music_box", "tubular_bells"} <= looped_groups
    assert not any(c.looped for c in report.clips if c.label != "metal"), "wood and membranes are one-shots"
    groups = report.counts_by_group()
    assert {"xylophone", "marimba", "woodblock", "claves", "timpani", "toms", "congas", "bongos", "snares",
            "cowbell", "agogo", "triangle", "steel_drum"} <= set(groups)
    default = fluidr3_benchmark(tmp_path / "default", soundfont_path=FLUIDR3_PATH)
    assert len(default.clips) == len(report.clips) - len([c for c in report.clips if c.looped])
    assert not any(c.looped for c in default.clips)
    loaded = load_manifest(tmp_path / "default" / "manifest.csv")
    assert len(loaded) == len(default.clips)
    samples, rate = read_clip_audio(loaded[0], sample_rate_hz=22050)
    assert rate == 22050 and 0.1 < np.abs(samples).max() <= 1.0
