"""The multi-source real-recording benchmark (recordings/benchmark.py): label tables, the readers of every
source format on small fixtures, de-duplication, the build's outputs, and the bundled label tables against the
installed packages."""

from __future__ import annotations

import csv
import io
import os
import zipfile
from pathlib import Path

import numpy as np
import pytest
import soundfile

from recordings.benchmark import (
    BENCHMARK_CLASSES,
    LABEL_COLUMNS,
    LABELS_DIR,
    SOURCES,
    LabelTableError,
    Recording,
    LabelRow,
    build_benchmark,
    find_duplicates,
    read_label_table,
    read_source,
    source_location,
)
from recordings.formats import GUS_MODE_16BIT, GUS_MODE_LOOPING
from recordings.realdata import load_manifest
from recordings.soundfont import GEN_KEY_RANGE, GEN_SAMPLE_ID, GEN_SAMPLE_MODES, GEN_INSTRUMENT
from synth.errors import ConfigError

from test_recording_formats import c4group_file, gus_patch_bytes, gus_sample_bytes
from test_soundfont import build_sf2, key_range, sample_spec

RATE = 22050


def strike(frequency_hz: float, decay_s: float, *, seconds: float = 0.6, rate: int = RATE, seed: int = 0,
           partials: int = 3) -> np.ndarray:
    """A struck-object stand-in: a contact noise and a few decaying partials (random phases) after 5 ms of silence."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * rate)) / rate
    x = sum(np.exp(-t / decay_s * (1 + k)) * np.sin(2 * np.pi * frequency_hz * (1 + 1.7 * k) * t + rng.uniform(0, 6.28))
            for k in range(partials))
    contact = np.zeros_like(t)
    n_contact = int(0.004 * rate)
    contact[:n_contact] = rng.normal(0, 1.5, n_contact) * np.hanning(n_contact)  # the striker's own noise
    x = np.concatenate([np.zeros(int(0.005 * rate)), x + contact])
    return 0.8 * x / np.max(np.abs(x))


def wav_bytes(pcm: np.ndarray, *, rate: int = RATE, fmt: str = "WAV", subtype: str = "PCM_16") -> bytes:
    buffer = io.BytesIO()
    soundfile.write(buffer, pcm, rate, format=fmt, subtype=subtype)
    return buffer.getvalue()


def write_table(folder: Path, source: str, rows: list[dict]) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / f"{source}.csv", "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=LABEL_COLUMNS)
        writer.writeheader()
        for row in rows:
            writer.writerow({"object": "thing", "provenance": "recorded: test fixture", **row})


def row(member, label, group, **extra) -> dict:
    return {"member": member, "label": label, "group": group, **extra}


def place(root: Path, source: str, relative: str, data: bytes) -> None:
    path = root / SOURCES[source].path / relative
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)


# --- label tables ------------------------------------------------------------------------


def test_label_table_reads_rows_and_cuts(tmp_path):
    write_table(tmp_path, "lmms", [row("drums/a.ogg", "metal", "bell_1"),
                                   row("misc/b.wav", "wood", "block", start_s="0.5", end_s="1.25")])
    rows = read_label_table(tmp_path / "lmms.csv")
    assert [(r.member, r.label, r.group, r.start_s, r.end_s, r.row) for r in rows] == [
        ("drums/a.ogg", "metal", "bell_1", None, None, 2), ("misc/b.wav", "wood", "block", 0.5, 1.25, 3)]


@pytest.mark.parametrize("bad, message", [
    (row("a.wav", "steel", "g"), "'steel' is not a class"),
    (row("a.wav", "metal", "Bad Group"), "not a snake_case id"),
    (row("", "metal", "g"), "column 'member': empty"),
    (row("a.wav", "metal", "g", start_s="1", end_s="0.5"), "must be greater than start_s"),
    (row("a.wav", "metal", "g", start_s="x"), "not a number"),
    (row("a.wav", "metal", "g", start_s="-1"), "finite number >= 0"),
    (row("a.wav", "metal", "g", provenance=""), "column 'provenance': empty"),
])
def test_label_table_errors_name_row_and_column(tmp_path, bad, message):
    write_table(tmp_path, "lmms", [row("first.wav", "wood", "w"), bad])
    with pytest.raises(LabelTableError, match="row 3") as caught:
        read_label_table(tmp_path / "lmms.csv")
    assert message in str(caught.value)


def test_label_table_header_and_repeats(tmp_path):
    (tmp_path / "x.csv").write_text("member,label,colour\na,metal,red\n")
    with pytest.raises(LabelTableError, match=r"unknown column\(s\) \['colour'\].*missing column"):
        read_label_table(tmp_path / "x.csv")
    write_table(tmp_path, "y", [row("a.wav", "metal", "g"), row("a.wav", "wood", "h")])
    with pytest.raises(LabelTableError, match="already labelled in row 2"):
        read_label_table(tmp_path / "y.csv")
    with pytest.raises(LabelTableError, match="not found"):
        read_label_table(tmp_path / "missing.csv")


# --- every format, one build --------------------------------------------------------------


def fixture_soundfont() -> bytes:
    """Bank 0 program 13 (a marimba sample, one-shot), program 9 (a looped glockenspiel), kit 128:0 key 56
    (a cowbell, stereo pair by name) and key 38 (a snare)."""
    pcm = lambda f, d, seed: (strike(f, d, seed=seed) * 20000).astype(np.int16)  # noqa: E731
    samples = [
        sample_spec("Marimba", pcm(400, 0.2, 1)),
        sample_spec("Glock", pcm(1500, 0.8, 2), loop=(3000, 6000)),
        sample_spec("Cowbell L", pcm(800, 0.3, 3), kind=4),
        sample_spec("Cowbell R", pcm(800, 0.3, 4), kind=2),
        sample_spec("Snare", pcm(180, 0.1, 5)),
    ]
    instruments = [
        ("Marimba", [[(GEN_SAMPLE_ID, 0)]]),
        ("Glock", [[(GEN_SAMPLE_MODES, 1), (GEN_SAMPLE_ID, 1)]]),
        ("Kit", [[(GEN_KEY_RANGE, key_range(56, 56)), (GEN_SAMPLE_ID, 2)],
                 [(GEN_KEY_RANGE, key_range(56, 56)), (GEN_SAMPLE_ID, 3)],
                 [(GEN_KEY_RANGE, key_range(38, 38)), (GEN_SAMPLE_ID, 4)]]),
    ]
    presets = [("Marimba", 13, 0, [[(GEN_INSTRUMENT, 0)]]), ("Glockenspiel", 9, 0, [[(GEN_INSTRUMENT, 1)]]),
               ("Standard", 0, 128, [[(GEN_INSTRUMENT, 2)]])]
    return build_sf2(samples=samples, instruments=instruments, presets=presets)


def make_sources(tmp_path: Path) -> tuple[Path, Path, Path]:
    """A Debian root, a wheel folder and label tables with one small source of every format."""
    root, wheels, labels = tmp_path / "debian", tmp_path / "wheels", tmp_path / "labels"
    place(root, "fluidr3", "", fixture_soundfont())
    write_table(labels, "fluidr3", [row("0:13", "wood", "marimba"), row("0:9", "metal", "glockenspiel"),
                                    row("128:0:56", "metal", "cowbell"), row("128:0:38", "membrane", "snare")])
    # TimGM6mb's samples repeated in another package (as csound-soundfont repeats TimGM6mb): counted once
    place(root, "timgm6mb", "", fixture_soundfont())
    write_table(labels, "timgm6mb", [row("128:0:38", "membrane", "snare")])
    pcm16 = lambda x: (x * 30000).astype("<i2").tobytes()  # noqa: E731
    one_shot = gus_sample_bytes(b"tom", pcm16(strike(150, 0.15, seed=6)), GUS_MODE_16BIT)
    looped = gus_sample_bytes(b"bell", pcm16(strike(900, 0.5, seed=7)), GUS_MODE_16BIT | GUS_MODE_LOOPING,
                              loop=(4000, 8000))
    place(root, "freepats", "Drum_000/047_Tom.pat", gus_patch_bytes([one_shot, looped]))
    write_table(labels, "freepats", [row("Drum_000/047_Tom.pat", "membrane", "tom")])
    place(root, "hydrogen", "Kit/Ride-Soft.wav", wav_bytes(strike(2500, 0.9, seed=8)))
    place(root, "hydrogen", "Kit/Ride-Hard.flac", wav_bytes(strike(2500, 0.9, seed=9), fmt="FLAC"))
    write_table(labels, "hydrogen", [row("Kit/Ride-Soft.wav", "metal", "ride"), row("Kit/Ride-Hard.flac", "metal", "ride"),
                                     row("Kit/Ride-Hard.flac", "exclude", "ride", start_s="0", end_s="0.1")])
    two_hits = np.concatenate([strike(300, 0.05, seed=10), strike(320, 0.05, seed=11)])
    place(root, "lmms", "misc/two_hits.ogg", wav_bytes(two_hits, fmt="OGG", subtype="VORBIS"))
    write_table(labels, "lmms", [row("misc/two_hits.ogg", "stone", "slab", start_s="0", end_s="0.6"),
                                 row("misc/two_hits.ogg", "stone", "slab", start_s="0.6", end_s="1.21")])
    place(root, "stk", "marmstk1.raw", (strike(500, 0.1, seed=12) * 30000).astype(">i2").tobytes())
    write_table(labels, "stk", [row("marmstk1.raw", "wood", "marimba_strike")])
    place(root, "csoundqt", "Mug.aiff", wav_bytes(strike(1800, 0.2, seed=13), fmt="AIFF"))
    # the same recording as stk's marmstk1, resampled and quieter: a near-identical duplicate
    from scipy.signal import resample_poly

    copy = 0.5 * resample_poly(strike(500, 0.1, seed=12), 2, 1)
    place(root, "csoundqt", "marmstk1.wav", wav_bytes(copy, rate=2 * RATE))
    write_table(labels, "csoundqt", [row("Mug.aiff", "stone", "mug"), row("marmstk1.wav", "wood", "marimba_strike")])
    archive = c4group_file({"Hits.ocg": {"Materials.ocg": {"Glass.ocg": {
        "GlassHit1.ogg": wav_bytes(strike(3000, 0.15, seed=14), fmt="OGG", subtype="VORBIS")}}}})
    place(root, "openclonk", "", archive)
    write_table(labels, "openclonk", [row("Hits.ocg/Materials.ocg/Glass.ocg/GlassHit1.ogg", "glass", "pane")])
    place(root, "minetest", "default/sounds/default_dig_metal.ogg",
          wav_bytes(strike(1200, 0.3, seed=15), fmt="OGG", subtype="VORBIS"))
    write_table(labels, "minetest", [row("default/sounds/default_dig_metal.ogg", "metal", "steel_block")])
    wheels.mkdir()
    with zipfile.ZipFile(wheels / SOURCES["pyo"].path, "w") as wheel:
        wheel.writestr("pyo/examples/snds/alum1.wav", wav_bytes(strike(700, 0.4, seed=16), rate=44100))
        wheel.writestr("pyo/examples/snds/alum1_copy.wav", wav_bytes(strike(700, 0.4, seed=16), rate=44100))
    write_table(labels, "pyo", [row("pyo/examples/snds/alum1.wav", "metal", "alum_bar"),
                                row("pyo/examples/snds/alum1_copy.wav", "metal", "alum_bar")])
    return root, wheels, labels


def test_build_reads_every_format_and_writes_manifest_and_summary(tmp_path):
    root, wheels, labels = make_sources(tmp_path)
    out = tmp_path / "bench"
    report = build_benchmark(out, debian_root=root, wheel_dir=wheels, labels_dir=labels, progress=False)
    assert report.sources_used == tuple(SOURCES)
    clips = load_manifest(out / "manifest.csv")
    by_source = {}
    for clip in clips:
        by_source.setdefault(clip.extra["source"], []).append(clip)
    # fluidr3: marimba, cowbell (a stereo pair: one clip), snare, and the looped glockenspiel up to its loop start
    assert sorted((c.label, c.group, c.looped) for c in by_source["fluidr3"]) == [
        ("membrane", "fluidr3/snare", False), ("metal", "fluidr3/cowbell", False),
        ("metal", "fluidr3/glockenspiel", True), ("wood", "fluidr3/marimba", False)]
    glock = [c for c in by_source["fluidr3"] if c.looped][0]
    assert float(glock.extra["duration_s"]) == pytest.approx(3000 / RATE, abs=1e-4)
    # freepats: the tom; its looped bell has only 2,000 frames (0.09 s) before the loop: left out
    assert [c.label for c in by_source["freepats"]] == ["membrane"]
    assert report.left_out["freepats"] == {"looped samples with under 0.1 s before the loop start": 1}
    assert len(by_source["hydrogen"]) == 2 and report.left_out["hydrogen"]["excluded by the label table (rows)"] == 1
    # two impacts cut from one file: the file written once, the clips as start_s / end_s into it
    slab = by_source["lmms"]
    assert [(c.start_s, c.end_s) for c in slab] == [(0.0, 0.6), (0.6, pytest.approx(1.21, abs=1e-3))]
    assert slab[0].path == slab[1].path
    assert [c.label for c in by_source["stk"]] == ["wood"]
    # csoundqt's marmstk1 repeats stk's (resampled, -6 dB): dropped; the pyo copy is byte-identical: dropped
    assert [c.extra["object"] for c in by_source["csoundqt"]] == ["thing"] and len(by_source["csoundqt"]) == 1
    assert len(by_source["pyo"]) == 1
    dropped = {(d.dropped.split(":")[0], d.identical) for d in report.duplicates}
    assert dropped == {("timgm6mb", True), ("csoundqt", False), ("pyo", True)}
    assert "timgm6mb" not in by_source
    assert [c.label for c in by_source["openclonk"]] == ["glass"]
    assert [c.label for c in by_source["minetest"]] == ["metal"]
    for clip in clips:  # every clip readable, at its own rate, with its duration recorded
        info = soundfile.info(str(clip.path))
        assert info.samplerate == int(clip.extra["sample_rate_hz"])
        assert float(clip.extra["duration_s"]) > 0.1
    summary = (out / "summary.md").read_text()
    assert f"{len(clips)} clips" in summary and "| **all** |" in summary and "Duplicates dropped (3" in summary
    assert (out / "summary.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".bench.building-")]


def test_build_is_deterministic_and_replaces_a_previous_benchmark(tmp_path):
    root, wheels, labels = make_sources(tmp_path)
    kwargs = dict(debian_root=root, wheel_dir=wheels, labels_dir=labels, progress=False)
    build_benchmark(tmp_path / "a", **kwargs)
    first = {p.relative_to(tmp_path / "a"): p.read_bytes() for p in sorted((tmp_path / "a").rglob("*")) if p.is_file()}
    build_benchmark(tmp_path / "a", **kwargs)  # again, into the same folder
    second = {p.relative_to(tmp_path / "a"): p.read_bytes() for p in sorted((tmp_path / "a").rglob("*")) if p.is_file()}
    assert first.keys() == second.keys()
    assert all(first[k] == second[k] for k in first if k.suffix != ".png")


def test_leave_out_looped(tmp_path):
    root, wheels, labels = make_sources(tmp_path)
    report = build_benchmark(tmp_path / "b", ["fluidr3", "freepats"], debian_root=root, labels_dir=labels,
                             include_looped=False, progress=False)
    assert not [c for c in report.clips if c.looped or c.group == "fluidr3/glockenspiel"]
    assert report.left_out["fluidr3"] == {"looped samples left out (--leave-out-looped)": 1}
    assert report.left_out["freepats"] == {"looped samples left out (--leave-out-looped)": 1}


def test_build_errors(tmp_path):
    root, wheels, labels = make_sources(tmp_path)
    kwargs = dict(debian_root=root, wheel_dir=wheels, labels_dir=labels, progress=False)
    with pytest.raises(ConfigError, match="unknown source"):
        build_benchmark(tmp_path / "x", ["fluidr3", "nope"], **kwargs)
    with pytest.raises(ConfigError, match="pyo: .* not found"):
        build_benchmark(tmp_path / "x", ["pyo"], debian_root=root, wheel_dir=tmp_path / "empty", labels_dir=labels)
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "notes.txt").write_text("mine")
    with pytest.raises(ConfigError, match="holds other things"):
        build_benchmark(tmp_path / "busy", **kwargs)
    assert (tmp_path / "busy" / "notes.txt").read_text() == "mine"
    write_table(labels, "stk", [row("nothere.raw", "wood", "w")])
    with pytest.raises(LabelTableError, match=r"labels/stk.csv, row 2: nothere.raw not found"):
        build_benchmark(tmp_path / "y", ["stk"], **kwargs)
    assert not (tmp_path / "y").exists()
    write_table(labels, "fluidr3", [row("0:99", "wood", "w")])
    with pytest.raises(LabelTableError, match="no preset bank 0 program 99"):
        build_benchmark(tmp_path / "y", ["fluidr3"], **kwargs)
    write_table(labels, "fluidr3", [row("0:13:x", "wood", "w")])
    with pytest.raises(LabelTableError, match="is not BANK:PROGRAM"):
        build_benchmark(tmp_path / "y", ["fluidr3"], **kwargs)
    write_table(labels, "lmms", [row("misc/two_hits.ogg", "stone", "slab", start_s="0", end_s="9")])
    with pytest.raises(LabelTableError, match="beyond the end"):
        build_benchmark(tmp_path / "y", ["lmms"], **kwargs)


def test_missing_sources_are_skipped_and_reported(tmp_path):
    root, wheels, labels = make_sources(tmp_path)
    report = build_benchmark(tmp_path / "c", debian_root=root, wheel_dir=tmp_path / "nowheels", labels_dir=labels,
                             progress=False)
    assert "pyo" not in report.sources_used and "requirements-data.lock" in report.sources_missing["pyo"]
    assert "pyo: not installed" in (tmp_path / "c" / "summary.md").read_text()


# --- de-duplication ------------------------------------------------------------------------


def _recording(pcm, rate=RATE, name="x") -> Recording:
    return Recording(LabelRow("s", 2, name, "metal", "o", "g", "p"), np.asarray(pcm, dtype=np.float64), rate, name, name)


def test_duplicates_identical_resampled_shifted_but_not_other_strikes():
    a = strike(600, 0.3, seed=1)
    shifted = np.concatenate([np.zeros(100), 0.3 * a])  # later onset, -10 dB
    from scipy.signal import resample_poly

    resampled = resample_poly(a, 2, 1)  # the same recording at 44.1 kHz
    other_strike = strike(600, 0.3, seed=2)  # same instrument, another strike (other phases)
    other_note = strike(900, 0.3, seed=1)
    items = [("a", _recording(a)), ("b", _recording(a.copy())), ("c", _recording(shifted)),
             ("d", _recording(resampled, rate=2 * RATE)), ("e", _recording(other_strike)), ("f", _recording(other_note))]
    dropped = find_duplicates(items)
    assert sorted(dropped) == [1, 2, 3]
    assert dropped[1].identical and not dropped[2].identical and dropped[3].correlation > 0.99
    assert all(d.kept.startswith("a:") for d in dropped.values())


# --- the bundled label tables against the installed packages ---------------------------------


def test_bundled_label_tables_are_consistent():
    """Every source has a table; every row parses, names a known class, and groups are used consistently."""
    classes = set()
    for name in SOURCES:
        rows = read_label_table(LABELS_DIR / f"{name}.csv", source=name)
        assert rows, name
        labels_of_group = {}
        for r in rows:
            if r.label != "exclude":
                classes.add(r.label)
                labels_of_group.setdefault(r.group, set()).add(r.label)
        mixed = {g: ls for g, ls in labels_of_group.items() if len(ls) > 1}
        assert not mixed, f"{name}: a group with several materials: {mixed}"
    assert classes <= set(BENCHMARK_CLASSES) and len(classes) >= 4


_ROOT = os.environ.get("AUDIBLE_SHAPES_DEBIAN_ROOT")


@pytest.mark.parametrize("name", list(SOURCES))
def test_bundled_label_rows_name_existing_members(name):
    """Each row's member exists in the installed source (and a SoundFont row reaches samples)."""
    source = SOURCES[name]
    location = source_location(source, debian_root=_ROOT)
    if not location.exists():
        pytest.skip(f"{name} is not installed here ({source.install_hint()})")
    rows = read_label_table(LABELS_DIR / f"{name}.csv", source=name)
    if source.kind in ("soundfont", "gus", "c4group", "wheel"):
        read_source(source, rows, location, include_looped=True)  # raises LabelTableError naming a missing member
    else:
        assert not [r.member for r in rows if not (location / r.member).is_file()]
