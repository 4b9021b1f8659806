"""The SF2 reader on tiny SoundFonts written here byte by byte (struct), and on FluidR3_GM.

``build_sf2`` is also used by ``test_realdata.py`` for the FluidR3 extraction.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

from recordings.soundfont import (
    GEN_INSTRUMENT,
    GEN_KEY_RANGE,
    GEN_OVERRIDING_ROOT_KEY,
    GEN_SAMPLE_ID,
    GEN_SAMPLE_MODES,
    GEN_VELOCITY_RANGE,
    GM_PERCUSSION_KEYS,
    SAMPLE_TYPE_LEFT,
    SAMPLE_TYPE_MONO,
    SAMPLE_TYPE_RIGHT,
    SoundFontError,
    read_soundfont,
    stereo_stem,
)

FLUIDR3_PATH = Path("/usr/share/sounds/sf2/FluidR3_GM.sf2")
_PAD_FRAMES = 46  # the spec asks for 46 zero frames after each sample


# --- writing SF2 files -----------------------------------------------------------------


def chunk(chunk_id: bytes, data: bytes) -> bytes:
    """A RIFF chunk: id, little-endian size, data, a pad byte if the size is odd."""
    return chunk_id + struct.pack("<I", len(data)) + data + (b"\0" if len(data) % 2 else b"")


def list_chunk(list_type: bytes, *chunks: bytes) -> bytes:
    return chunk(b"LIST", list_type + b"".join(chunks))


def key_range(low: int, high: int) -> int:
    """Generator amount of a key or velocity range (low byte first)."""
    return low | (high << 8)


def decaying_sine(n: int, *, cycles: float = 5.0, peak: int = 20000) -> np.ndarray:
    t = np.arange(n)
    return np.round(peak * np.exp(-4.0 * t / n) * np.sin(2 * np.pi * cycles * t / n)).astype(np.int16)


def sample_spec(name, pcm, *, rate=22050, pitch=60, link=0, kind=SAMPLE_TYPE_MONO, loop=None, correction=0):
    """One sample for :func:`build_sf2`; ``loop`` is (start, end) relative to the sample."""
    return dict(name=name, pcm=np.asarray(pcm, dtype=np.int16), rate=rate, pitch=pitch, link=link, kind=kind,
                loop=loop, correction=correction)


def build_sf2(
    *,
    samples,
    instruments,
    presets,
    version=(2, 1),
    name="tiny test font",
    low_bytes=None,
    omit=(),
    replace=None,
) -> bytes:
    """Bytes of a SoundFont 2 file.

    ``instruments``: ``[(name, [zone generators, ...]), ...]``; ``presets``:
    ``[(name, program, bank, [zone generators, ...]), ...]``; zone generators are
    ``[(operator, amount), ...]`` written in that order.  ``low_bytes`` (uint8 per
    frame of smpl) adds an ``sm24`` chunk.  ``omit`` drops pdta sub-chunks by id and
    ``replace`` maps a pdta id to raw bytes, to make broken files.
    """
    smpl = bytearray()
    shdr = bytearray()
    position = 0
    for spec in samples:
        pcm = spec["pcm"]
        start, end = position, position + len(pcm)
        loop_start, loop_end = spec["loop"] if spec["loop"] is not None else (0, len(pcm))
        shdr += struct.pack(
            "<20sIIIIIBbHH",
            spec["name"].encode("latin-1"), start, end, start + loop_start, start + loop_end,
            spec["rate"], spec["pitch"], spec["correction"], spec["link"], spec["kind"],
        )
        smpl += pcm.astype("<i2").tobytes() + bytes(2 * _PAD_FRAMES)
        position = end + _PAD_FRAMES
    shdr += struct.pack("<20sIIIIIBbHH", b"EOS", 0, 0, 0, 0, 0, 0, 0, 0, 0)

    def zones_tables(owners, terminal_name_record):
        bags, gens = bytearray(), bytearray()
        headers = []
        n_bags = n_gens = 0
        for owner_zones in owners:
            headers.append(n_bags)
            for generators in owner_zones:
                bags += struct.pack("<HH", n_gens, 0)
                n_bags += 1
                for oper, amount in generators:
                    gens += struct.pack("<HH", oper, amount & 0xFFFF)
                    n_gens += 1
        bags += struct.pack("<HH", n_gens, 0)
        gens += struct.pack("<HH", 0, 0)
        headers.append(n_bags)
        return headers, bytes(bags), bytes(gens)

    inst_bag_starts, ibag, igen = zones_tables([zones for _, zones in instruments], b"EOI")
    inst = b"".join(struct.pack("<20sH", n.encode(), b) for (n, _), b in zip(instruments, inst_bag_starts))
    inst += struct.pack("<20sH", b"EOI", inst_bag_starts[-1])
    preset_bag_starts, pbag, pgen = zones_tables([zones for *_, zones in presets], b"EOP")
    phdr = b"".join(
        struct.pack("<20sHHHIII", n.encode(), program, bank, b, 0, 0, 0)
        for (n, program, bank, _), b in zip(presets, preset_bag_starts)
    )
    phdr += struct.pack("<20sHHHIII", b"EOP", 0, 0, preset_bag_starts[-1], 0, 0, 0)
    pdta = {
        b"phdr": phdr, b"pbag": pbag, b"pmod": bytes(10), b"pgen": pgen,
        b"inst": inst, b"ibag": ibag, b"imod": bytes(10), b"igen": igen, b"shdr": bytes(shdr),
    }
    pdta.update(replace or {})
    sdta = [chunk(b"smpl", bytes(smpl))]
    if low_bytes is not None:
        sdta.append(chunk(b"sm24", np.asarray(low_bytes, dtype=np.uint8).tobytes()))
    body = b"sfbk" + list_chunk(
        b"INFO", chunk(b"ifil", struct.pack("<HH", *version)), chunk(b"isng", b"EMU8000\0"), chunk(b"INAM", name.encode() + b"\0")
    ) + list_chunk(b"sdta", *sdta) + list_chunk(b"pdta", *(chunk(k, v) for k, v in pdta.items() if k not in omit))
    return b"RIFF" + struct.pack("<I", len(body)) + body


def tiny_font_spec():
    """A melodic instrument with a global zone (looped by default, one zone overrides it)
    and a two-key drum kit of stereo pairs: one linked, one linked only by name."""
    samples = [
        sample_spec("Bar C5", decaying_sine(120), pitch=72),                                   # 0
        sample_spec("Drum(L)", decaying_sine(80, cycles=3), link=2, kind=SAMPLE_TYPE_LEFT),      # 1
        sample_spec("Drum(R)", decaying_sine(80, cycles=4), link=1, kind=SAMPLE_TYPE_RIGHT),     # 2
        sample_spec("Bell", decaying_sine(100, cycles=9), rate=44100, pitch=84, loop=(60, 90)),  # 3
        sample_spec("Clap(L)", decaying_sine(64, cycles=2), link=0, kind=SAMPLE_TYPE_LEFT),      # 4
        sample_spec("Clap(R)", decaying_sine(64, cycles=6), link=0, kind=SAMPLE_TYPE_RIGHT),     # 5
    ]
    instruments = [
        ("Bells", [
            [(GEN_SAMPLE_MODES, 1)],                                                          # global: loop
            [(GEN_KEY_RANGE, key_range(0, 72)), (GEN_SAMPLE_ID, 3)],                          # inherits the loop
            [(GEN_KEY_RANGE, key_range(73, 127)), (GEN_SAMPLE_MODES, 0), (GEN_OVERRIDING_ROOT_KEY, 70), (GEN_SAMPLE_ID, 0)],
        ]),
        ("Kit", [
            [(GEN_KEY_RANGE, key_range(38, 38)), (GEN_VELOCITY_RANGE, key_range(0, 63)), (GEN_SAMPLE_ID, 1)],
            [(GEN_KEY_RANGE, key_range(38, 38)), (GEN_VELOCITY_RANGE, key_range(0, 63)), (GEN_SAMPLE_ID, 2)],
            [(GEN_KEY_RANGE, key_range(38, 38)), (GEN_VELOCITY_RANGE, key_range(64, 127)), (GEN_SAMPLE_ID, 1)],
            [(GEN_KEY_RANGE, key_range(39, 39)), (GEN_SAMPLE_ID, 4)],
            [(GEN_KEY_RANGE, key_range(39, 39)), (GEN_SAMPLE_ID, 5)],
            [(GEN_KEY_RANGE, key_range(50, 50))],  # a local zone without a sample: ignored
        ]),
    ]
    presets = [
        ("Glockenspiel", 9, 0, [[(GEN_INSTRUMENT, 0)]]),
        ("Standard", 0, 128, [[(GEN_KEY_RANGE, key_range(30, 60))], [(GEN_INSTRUMENT, 1)]]),  # global key range
    ]
    return samples, instruments, presets


@pytest.fixture
def tiny_font(tmp_path):
    samples, instruments, presets = tiny_font_spec()
    path = tmp_path / "tiny.sf2"
    path.write_bytes(build_sf2(samples=samples, instruments=instruments, presets=presets))
    return path, samples


# --- reading the tables -----------------------------------------------------------------


def test_reads_info_presets_instruments_and_sample_headers_exactly(tiny_font):
    path, specs = tiny_font
    sf = read_soundfont(path)
    assert sf.version == (2, 1)
    assert sf.info["INAM"] == "tiny test font" and sf.info["isng"] == "EMU8000"
    assert [(p.bank, p.program, p.name) for p in sf.presets] == [(0, 9, "Glockenspiel"), (128, 0, "Standard")]
    assert [i.name for i in sf.instruments] == ["Bells", "Kit"]
    assert len(sf.samples) == len(specs)
    position = 0
    for index, (header, spec) in enumerate(zip(sf.samples, specs)):
        n = len(spec["pcm"])
        loop = spec["loop"] or (0, n)
        assert header.index == index
        assert header.name == spec["name"]
        assert (header.start, header.end) == (position, position + n)
        assert (header.loop_start, header.loop_end) == (position + loop[0], position + loop[1])
        assert header.sample_rate_hz == spec["rate"] and header.original_pitch == spec["pitch"]
        assert header.sample_link == spec["link"] and header.sample_type == spec["kind"]
        assert header.n_frames == n and header.duration_s == pytest.approx(n / spec["rate"])
        position += n + _PAD_FRAMES
    assert sf.n_sample_frames == position
    assert [s.channel for s in sf.samples] == ["mono", "left", "right", "mono", "left", "right"]


def test_sample_pcm_is_int16_over_32768(tiny_font):
    path, specs = tiny_font
    sf = read_soundfont(path)
    for header, spec in zip(sf.samples, specs):
        pcm = sf.sample_pcm(header)
        assert pcm.dtype == np.float32 and pcm.shape == (len(spec["pcm"]),)
        np.testing.assert_array_equal(pcm, spec["pcm"].astype(np.float32) / 32768.0)
    assert np.abs(sf.sample_pcm(0)).max() <= 1.0
    np.testing.assert_array_equal(sf.sample_pcm(3), sf.sample_pcm(sf.samples[3]))


def test_global_zone_gives_defaults_and_local_zones_override(tiny_font):
    sf = read_soundfont(tiny_font[0])
    bells = sf.instruments[0]
    assert bells.global_zone is not None and bells.global_zone.sample_modes == 1
    inherits, overrides = bells.zones
    assert (inherits.sample_index, inherits.looped, inherits.key_range) == (3, True, (0, 72))
    assert (overrides.sample_index, overrides.looped, overrides.key_range) == (0, False, (73, 127))
    assert overrides.overriding_root_key == 70 and inherits.overriding_root_key is None
    assert overrides.generator(GEN_SAMPLE_MODES) == 0 and inherits.generator(GEN_SAMPLE_MODES) is None
    kit = sf.instruments[1]
    assert kit.global_zone is None
    assert len(kit.zones) == 5, "the local zone without a sampleID must be ignored"
    assert kit.zones[0].velocity_range == (0, 63) and kit.zones[3].velocity_range == (0, 127)
    standard = sf.preset(bank=128, program=0)
    assert standard.global_zone is not None and standard.zones[0].key_range == (30, 60)


def test_zones_reached_follows_preset_and_instrument_key_ranges(tiny_font):
    sf = read_soundfont(tiny_font[0])
    glock = sf.preset(bank=0, program=9)
    reached = list(sf.zones_reached(glock))
    assert [(r.sample.index, r.zone.looped, r.root_key) for r in reached] == [(3, True, 84), (0, False, 70)]
    kit = sf.preset(bank=128, program=0)
    assert [r.sample.index for r in sf.zones_reached(kit, key=38)] == [1, 2, 1]
    assert [r.velocity_range for r in sf.zones_reached(kit, key=38)] == [(0, 63), (0, 63), (64, 127)]
    assert [r.sample.index for r in sf.zones_reached(kit, key=39)] == [4, 5]
    assert list(sf.zones_reached(kit, key=61)) == [], "key 61 is outside the preset zone's range 30-60"
    with pytest.raises(KeyError, match="bank 0 program 13"):
        sf.preset(bank=0, program=13)


def test_stereo_partner_by_link_and_by_name(tiny_font):
    sf = read_soundfont(tiny_font[0])
    assert sf.stereo_partner(1).index == 2 and sf.stereo_partner(2).index == 1
    assert sf.stereo_partner(0) is None and sf.stereo_partner(3) is None
    # Clap(L)/Clap(R) have sample_link 0 (as in FluidR3_GM): paired by their names
    assert sf.stereo_partner(4).index == 5 and sf.stereo_partner(5).index == 4
    assert sf.stereo_partner(4, match_names=False) is None
    with pytest.raises(SoundFontError, match="sample index 6 is out of range"):
        sf.stereo_partner(6)


@pytest.mark.parametrize(
    "name, stem",
    [("Clave(L)", "Clave"), ("Celesta C 4(R)", "Celesta C 4"), ("Power Bass Drum 1(L", "Power Bass Drum 1"),
     ("Piano C4 L", "Piano C4"), ("Piano_C4_R", "Piano_C4"), ("Triangle", "Triangle"), ("Tom FLR", "Tom FLR")],
)
def test_stereo_stem(name, stem):
    assert stereo_stem(name) == stem


def test_sm24_gives_24_bit_samples(tmp_path):
    pcm = np.array([1000, -2000, 32767, -32768], dtype=np.int16)
    low = np.array([0, 128, 255, 1] + [0] * _PAD_FRAMES, dtype=np.uint8)
    path = tmp_path / "24bit.sf2"
    path.write_bytes(
        build_sf2(samples=[sample_spec("s", pcm)], instruments=[("i", [[(GEN_SAMPLE_ID, 0)]])],
                  presets=[("p", 0, 0, [[(GEN_INSTRUMENT, 0)]])], version=(2, 4), low_bytes=low)
    )
    sf = read_soundfont(path)
    assert sf.sm24_offset_bytes is not None
    expected = (pcm.astype(np.int64) * 256 + low[:4]) / 2.0**23
    np.testing.assert_allclose(sf.sample_pcm(0), expected, rtol=0, atol=1e-7)


def test_gm_percussion_map_has_the_struck_drums():
    assert GM_PERCUSSION_KEYS[38] == "Acoustic Snare" and GM_PERCUSSION_KEYS[75] == "Claves"
    assert GM_PERCUSSION_KEYS[56] == "Cowbell" and GM_PERCUSSION_KEYS[81] == "Open Triangle"
    assert sorted(GM_PERCUSSION_KEYS) == list(range(35, 82))


# --- broken files ----------------------------------------------------------------------


def _tiny_bytes(*, sample_id=None, instrument_id=None, **kwargs) -> bytes:
    samples, instruments, presets = tiny_font_spec()
    if sample_id is not None:
        instruments[0][1][1][-1] = (GEN_SAMPLE_ID, sample_id)
    if instrument_id is not None:
        presets[0][3][0][-1] = (GEN_INSTRUMENT, instrument_id)
    return build_sf2(samples=samples, instruments=instruments, presets=presets, **kwargs)


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda: b"MThd" + bytes(40), "not a RIFF file"),
        (lambda: b"RIFF" + struct.pack("<I", 4) + b"WAVE", "form b'WAVE', not a SoundFont"),
        (lambda: _tiny_bytes()[:-100], "truncated"),
        (lambda: _tiny_bytes(omit=(b"shdr",)), "no shdr chunk"),
        (lambda: _tiny_bytes(replace={b"shdr": bytes(45)}), "not a multiple of its 46-byte records"),
        (lambda: _tiny_bytes(sample_id=99), r"instrument 0 \('Bells'\) names sample 99, out of range"),
        (lambda: _tiny_bytes(instrument_id=7), r"preset 0 \('Glockenspiel'.*names instrument 7, out of range"),
        (lambda: _tiny_bytes(replace={b"ibag": struct.pack("<HH", 0, 0)}), "ibag records"),
        (lambda: _tiny_bytes(replace={b"pbag": struct.pack("<HH", 0, 0) + struct.pack("<HH", 900, 0) * 3}), "pgen records"),
    ],
    ids=["not-riff", "riff-wave", "truncated", "missing-shdr", "bad-record-size", "sample-id", "instrument-id",
         "ibag-index", "pgen-index"],
)
def test_broken_files_raise_clear_errors(tmp_path, make, message):
    path = tmp_path / "broken.sf2"
    path.write_bytes(make())
    with pytest.raises(SoundFontError, match=message) as info:
        read_soundfont(path)
    assert str(path) in str(info.value)


def test_truncated_chunk_names_the_chunk(tmp_path):
    data = bytearray(_tiny_bytes())
    at = data.index(b"smpl")
    data[at + 4:at + 8] = struct.pack("<I", 10**8)  # declares far more than the file holds
    path = tmp_path / "bad-smpl.sf2"
    path.write_bytes(bytes(data))
    with pytest.raises(SoundFontError, match="truncated chunk 'smpl'"):
        read_soundfont(path)


def test_sample_beyond_smpl_is_reported(tmp_path):
    bad_shdr = struct.pack("<20sIIIIIBbHH", b"far", 0, 10**6, 0, 0, 22050, 60, 0, 0, 1) + bytes(46)
    path = tmp_path / "bad-sample.sf2"
    path.write_bytes(
        build_sf2(samples=[sample_spec("s", decaying_sine(10))], instruments=[("i", [[(GEN_SAMPLE_ID, 0)]])],
                  presets=[("p", 0, 0, [[(GEN_INSTRUMENT, 0)]])], replace={b"shdr": bad_shdr})
    )
    with pytest.raises(SoundFontError, match=r"sample 0 \('far'\) spans frames 0\.\.1000000, outside"):
        read_soundfont(path)


def test_missing_file_is_file_not_found(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.sf2"):
        read_soundfont(tmp_path / "nope.sf2")


# --- the real SoundFont ------------------------------------------------------------------


def _require_fluidr3() -> Path:
    if not FLUIDR3_PATH.is_file():
        pytest.fail(
            f"{FLUIDR3_PATH} is missing: run the project's setup script, which installs the Debian "
            "package fluid-soundfont-gm (apt-get install fluid-soundfont-gm)"
        )
    return FLUIDR3_PATH


def test_fluidr3_gm_structure():
    sf = read_soundfont(_require_fluidr3())
    assert sf.info["INAM"] == "Fluid R3 GM"
    assert {p.program for p in sf.presets if p.bank == 0} == set(range(128))
    assert sf.preset(bank=0, program=13).name == "Xylophone"
    assert sf.preset(bank=128, program=0).name == "Standard"
    claves = [r.sample.name for r in sf.zones_reached(sf.preset(bank=128, program=0), key=75)]
    assert claves == ["Clave(L)", "Clave(R)"]
    clave = next(s for s in sf.samples if s.name == "Clave(L)")
    assert sf.stereo_partner(clave).name == "Clave(R)"
    pcm = sf.sample_pcm(clave)
    assert pcm.shape == (clave.n_frames,) and 0.5 < np.abs(pcm).max() <= 1.0
