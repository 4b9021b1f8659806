"""Tests of recordings.formats on fixtures written here (GUS patch, STK rawwave, C4Group archive)."""

from __future__ import annotations

import gzip
import os
import struct
from pathlib import Path

import numpy as np
import pytest

from recordings.formats import (
    C4GROUP_ENTRY_SIZE,
    C4GROUP_HEADER_SIZE,
    GUS_MODE_16BIT,
    GUS_MODE_LOOPING,
    GUS_MODE_UNSIGNED,
    RecordingFormatError,
    c4group_scramble,
    parse_c4group,
    read_c4group,
    read_gus_patch,
    read_stk_raw,
)
from synth.errors import ConfigError

# --- writers following the layouts of recordings/formats.py's docstring ---------------------


def gus_sample_bytes(
    name: bytes,
    pcm: bytes,
    modes: int,
    *,
    rate: int = 22050,
    loop: tuple[int, int] = (0, 0),
    fractions: int = 0,
    root_mhz: int = 261626,
    data_length: int | None = None,
) -> bytes:
    header = struct.pack(
        "<7sBIIIHIIIhB6s6sBBBBBBBhH36x",
        name,
        fractions,
        len(pcm) if data_length is None else data_length,
        loop[0],
        loop[1],
        rate,
        8176,
        12543854,
        root_mhz,
        0,
        7,
        bytes([63, 63, 63, 63, 63, 63]),
        bytes([246, 246, 246, 0, 0, 0]),
        0,
        0,
        0,
        0,
        0,
        0,
        modes,
        60,
        1024,
    )
    assert len(header) == 96
    return header + pcm


def gus_patch_bytes(samples: list[bytes], *, magic: bytes = b"GF1PATCH110\x00", name: bytes = b"Test") -> bytes:
    body = b"".join(samples)
    header = struct.pack("<12s10s60sBBBHHI36x", magic, b"ID#000002\x00", b"tiny test patch", 1, 14, 0,
                         len(samples), 127, len(body))
    instrument = struct.pack("<H16sIB40x", 0, name, len(body), 1)
    layer = struct.pack("<BBIB40x", 0, 0, len(body), len(samples))
    return header + instrument + layer + body


def c4group_raw(entries: dict[str, bytes | dict]) -> bytes:
    """An unpacked group: scrambled header, entry cores, data; a dict value is a child group."""
    blobs: list[bytes] = []
    cores = []
    offset = 0
    for name, value in entries.items():
        child = isinstance(value, dict)
        blob = c4group_raw(value) if child else value
        cores.append(struct.pack("<260siiiiiiBIB26x", name.encode(), 0, int(child), len(blob), 0, offset, 0, 0, 0, 0))
        blobs.append(blob)
        offset += len(blob)
    header = struct.pack("<28siii164x", b"RedWolf Design GrpFolder", 1, 2, len(entries))
    assert len(header) == C4GROUP_HEADER_SIZE and all(len(c) == C4GROUP_ENTRY_SIZE for c in cores)
    return c4group_scramble(header) + b"".join(cores) + b"".join(blobs)


def c4group_file(entries: dict[str, bytes | dict]) -> bytes:
    packed = gzip.compress(c4group_raw(entries))
    return b"\x1e\x8c" + packed[2:]


# --- GUS patch ---------------------------------------------------------------------------


def two_sample_patch() -> bytes:
    eight_unsigned = gus_sample_bytes(b"u8", bytes([0, 128, 255, 64]), GUS_MODE_UNSIGNED, rate=11025)
    pcm16 = np.array([-32768, 0, 16384, 32767, -16384, 100], dtype="<i2").tobytes()
    sixteen_looped = gus_sample_bytes(b"s16loop", pcm16, GUS_MODE_16BIT | GUS_MODE_LOOPING, rate=44100,
                                      loop=(2, 10), fractions=0x53, root_mhz=440000)
    return gus_patch_bytes([eight_unsigned, sixteen_looped])


def test_gus_patch_round_trip(tmp_path):
    path = tmp_path / "tiny.pat"
    path.write_bytes(two_sample_patch())
    patch = read_gus_patch(path)
    assert patch.version == "GF1PATCH110" and patch.gravis_id == "ID#000002"
    assert patch.description == "tiny test patch" and patch.wave_forms == 2 and patch.master_volume == 127
    assert [inst.name for inst in patch.instruments] == ["Test"]
    first, second = patch.samples
    assert first.wave_name == "u8" and first.sample_rate_hz == 11025
    assert first.is_unsigned and not first.is_16bit and not first.is_looping
    assert first.samples.dtype == np.float32
    np.testing.assert_array_equal(first.samples, np.array([-1.0, 0.0, 127 / 128, -0.5], dtype=np.float32))
    assert second.wave_name == "s16loop" and second.sample_rate_hz == 44100
    assert second.is_16bit and second.is_looping and not second.is_unsigned
    assert second.n_frames == 6 and len(second.samples) == 6 and second.data_length_bytes == 12
    assert (second.loop_start, second.loop_end) == (1, 5)
    assert (second.loop_start_fraction, second.loop_end_fraction) == (3, 5)
    assert second.root_frequency_hz == pytest.approx(440.0)
    assert second.envelope_rates == (63,) * 6 and second.scale_factor == 1024 and second.balance == 7
    np.testing.assert_array_equal(
        second.samples, np.array([-1.0, 0.0, 0.5, 32767 / 32768, -0.5, 100 / 32768], dtype=np.float32)
    )
    assert np.abs(second.samples).max() <= 1.0


@pytest.mark.parametrize(
    ("modes", "pcm", "expected"),
    [
        (0, bytes([0x80, 0x00, 0x7F, 0xC0]), [-1.0, 0.0, 127 / 128, -0.5]),
        (GUS_MODE_16BIT | GUS_MODE_UNSIGNED, np.array([0, 32768, 65535], "<u2").tobytes(), [-1.0, 0.0, 32767 / 32768]),
    ],
    ids=["8-bit signed", "16-bit unsigned"],
)
def test_gus_patch_other_encodings(tmp_path, modes, pcm, expected):
    path = tmp_path / "enc.pat"
    path.write_bytes(gus_patch_bytes([gus_sample_bytes(b"x", pcm, modes)], magic=b"GF1PATCH100\x00"))
    patch = read_gus_patch(path)
    assert patch.version == "GF1PATCH100"
    np.testing.assert_array_equal(patch.samples[0].samples, np.array(expected, dtype=np.float32))


@pytest.mark.parametrize("cut", [0, 5, 100, 129 + 30, 129 + 63 + 20, 239 + 50, 239 + 96 + 2, -1])
def test_gus_patch_truncated(tmp_path, cut):
    data = two_sample_patch()
    path = tmp_path / "cut.pat"
    path.write_bytes(data[:cut])
    with pytest.raises(RecordingFormatError, match="cut.pat"):
        read_gus_patch(path)


def test_gus_patch_errors(tmp_path):
    path = tmp_path / "bad.pat"
    path.write_bytes(b"RIFF" + two_sample_patch()[4:])
    with pytest.raises(RecordingFormatError, match="not a GUS patch"):
        read_gus_patch(path)
    path.write_bytes(two_sample_patch() + b"\x00\x00\x00")
    with pytest.raises(RecordingFormatError, match="3 stray bytes"):
        read_gus_patch(path)
    path.write_bytes(gus_patch_bytes([gus_sample_bytes(b"odd", b"\x01\x02\x03", GUS_MODE_16BIT)]))
    with pytest.raises(RecordingFormatError, match="odd"):
        read_gus_patch(path)
    path.write_bytes(gus_patch_bytes([gus_sample_bytes(b"l", b"\x00" * 8, GUS_MODE_LOOPING, loop=(2, 9))]))
    with pytest.raises(RecordingFormatError, match="outside its 8 bytes"):
        read_gus_patch(path)
    path.write_bytes(gus_patch_bytes([gus_sample_bytes(b"long", b"\x00" * 8, 0, data_length=9)]))
    with pytest.raises(RecordingFormatError, match="truncated in the data of sample 0"):
        read_gus_patch(path)
    with pytest.raises(RecordingFormatError, match="cannot read"):
        read_gus_patch(tmp_path / "missing.pat")
    assert issubclass(RecordingFormatError, ConfigError)


# --- STK rawwave -------------------------------------------------------------------------


def test_stk_raw_round_trip(tmp_path):
    path = tmp_path / "tiny.raw"
    path.write_bytes(np.array([0, 16384, -32768, 32767, -1], dtype=">i2").tobytes())
    samples, rate = read_stk_raw(path)
    assert rate == 22050 and samples.dtype == np.float32
    np.testing.assert_array_equal(samples, np.array([0, 0.5, -1, 32767 / 32768, -1 / 32768], dtype=np.float32))
    path.write_bytes(b"\x01\x00")  # big-endian: 256, not 1
    samples, rate = read_stk_raw(path, sample_rate_hz=44100)
    assert rate == 44100 and samples.tolist() == [256 / 32768]


def test_stk_raw_errors(tmp_path):
    path = tmp_path / "bad.raw"
    path.write_bytes(b"\x00\x01\x02")
    with pytest.raises(RecordingFormatError, match="bad.raw.*odd"):
        read_stk_raw(path)
    path.write_bytes(b"")
    with pytest.raises(RecordingFormatError, match="empty"):
        read_stk_raw(path)
    path.write_bytes(b"\x00\x00")
    with pytest.raises(RecordingFormatError, match="sample_rate_hz"):
        read_stk_raw(path, sample_rate_hz=0)
    with pytest.raises(RecordingFormatError, match="cannot read"):
        read_stk_raw(tmp_path / "missing.raw")


# --- C4Group -----------------------------------------------------------------------------

TREE = {
    "Hits.ocg": {
        "Materials.ocg": {"Wood.ocg": {"WoodHit1.ogg": b"OggS wood"}, "Glass.ocg": {"GlassHit1.wav": b"RIFF glass"}},
        "Top.ogg": b"OggS top",
    },
    "Empty.ocg": {},
    "authors.txt": b"somebody",
}


def test_c4group_scramble():
    header = struct.pack("<28siii164x", b"RedWolf Design GrpFolder", 1, 2, 3)
    scrambled = c4group_scramble(header)
    assert scrambled[:3] == bytes([ord("d") ^ 237, ord("e") ^ 237, ord("R") ^ 237])
    assert c4group_scramble(scrambled) == header


def test_c4group_round_trip(tmp_path):
    path = tmp_path / "Sound.ocg"
    path.write_bytes(c4group_file(TREE))
    files = read_c4group(path)
    assert files == {
        "Hits.ocg/Materials.ocg/Wood.ocg/WoodHit1.ogg": b"OggS wood",
        "Hits.ocg/Materials.ocg/Glass.ocg/GlassHit1.wav": b"RIFF glass",
        "Hits.ocg/Top.ogg": b"OggS top",
        "authors.txt": b"somebody",
    }
    assert parse_c4group(c4group_raw(TREE)) == files


def test_c4group_magic_and_gzip_errors(tmp_path):
    path = tmp_path / "g.ocg"
    path.write_bytes(gzip.compress(c4group_raw(TREE)))
    with pytest.raises(RecordingFormatError, match="g.ocg.*plain gzip"):
        read_c4group(path)
    path.write_bytes(b"PK\x03\x04")
    with pytest.raises(RecordingFormatError, match="not a packed C4Group"):
        read_c4group(path)
    good = c4group_file(TREE)
    path.write_bytes(good[: len(good) // 2])
    with pytest.raises(RecordingFormatError, match="truncated"):
        read_c4group(path)
    path.write_bytes(good[:2] + b"\xff" * 20)
    with pytest.raises(RecordingFormatError, match="gzip stream is broken"):
        read_c4group(path)
    path.write_bytes(good + b"junk")
    with pytest.raises(RecordingFormatError, match="stray bytes"):
        read_c4group(path)
    with pytest.raises(RecordingFormatError, match="cannot read"):
        read_c4group(tmp_path / "missing.ocg")


def packed(raw: bytes) -> bytes:
    return b"\x1e\x8c" + gzip.compress(raw)[2:]


def test_c4group_structure_errors(tmp_path):
    path = tmp_path / "s.ocg"
    raw = c4group_raw(TREE)
    path.write_bytes(packed(b"x" * 300))
    with pytest.raises(RecordingFormatError, match="no C4Group header"):
        read_c4group(path)
    path.write_bytes(packed(raw[:100]))
    with pytest.raises(RecordingFormatError, match="less than its 204-byte header"):
        read_c4group(path)
    path.write_bytes(packed(raw[: C4GROUP_HEADER_SIZE + C4GROUP_ENTRY_SIZE]))
    with pytest.raises(RecordingFormatError, match="entry table"):
        read_c4group(path)
    path.write_bytes(packed(raw[:-3]))  # the last file's data is cut
    with pytest.raises(RecordingFormatError, match="'authors.txt'.*runs past the end"):
        read_c4group(path)
    bad_version = c4group_scramble(struct.pack("<28siii164x", b"RedWolf Design GrpFolder", 2, 0, 0))
    path.write_bytes(packed(bad_version))
    with pytest.raises(RecordingFormatError, match="version 2.0"):
        read_c4group(path)
    # a child group whose own data is cut short: the parent's entry claims fewer bytes than it needs
    child = c4group_raw({"a.ogg": b"OggS" * 10})
    core = struct.pack("<260siiiiiiBIB26x", b"Child.ocg", 0, 1, len(child) - 5, 0, 0, 0, 0, 0, 0)
    header = c4group_scramble(struct.pack("<28siii164x", b"RedWolf Design GrpFolder", 1, 2, 1))
    path.write_bytes(packed(header + core + child[:-5]))
    with pytest.raises(RecordingFormatError, match="'a.ogg' of group 'Child.ocg'"):
        read_c4group(path)


# --- the real Debian files, when installed ----------------------------------------------

_ROOT = Path(os.environ.get("AUDIBLE_SHAPES_DEBIAN_ROOT", "/"))
_FREEPATS = _ROOT / "usr/share/midi/freepats"
_RAWWAVES = _ROOT / "usr/share/stk/rawwaves"
_SOUND_OCG = _ROOT / "usr/share/games/openclonk/Sound.ocg"


@pytest.mark.skipif(
    not (_FREEPATS.is_dir() and _RAWWAVES.is_dir() and _SOUND_OCG.is_file()),
    reason=f"the Debian packages freepats, stk and openclonk-data are not installed under {_ROOT}",
)
def test_real_debian_files():
    patches = sorted(_FREEPATS.rglob("*.pat"))
    assert patches
    for pat in patches:
        patch = read_gus_patch(pat)
        assert patch.wave_forms == len(patch.samples)
        for sample in patch.samples:
            assert len(sample.samples) * sample.bytes_per_sample == sample.data_length_bytes
    raws = sorted(_RAWWAVES.glob("*.raw"))
    assert raws
    for raw in raws:
        samples, rate = read_stk_raw(raw)
        assert rate == 22050 and 2 * len(samples) == raw.stat().st_size
    files = read_c4group(_SOUND_OCG)
    for material in ("Glass", "Metal", "Rock", "Wood"):
        group = f"Hits.ocg/Materials.ocg/{material}.ocg/"
        members = [name for name in files if name.startswith(group)]
        assert members, material
        assert all(files[name][:4] in (b"OggS", b"RIFF") for name in members)
