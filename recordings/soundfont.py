"""A small SoundFont 2 (SF2) reader: presets, instruments, zones, sample headers and PCM.

Only what is needed to find and extract recordings is read; nothing is
synthesized (no envelopes, filters or modulators).  The format is the RIFF form
``sfbk`` of the SoundFont 2.04 specification (E-mu / Creative Technology, 2006):

- ``LIST INFO``: metadata strings (``ifil`` is the version, ``INAM`` the name, ...);
- ``LIST sdta``: ``smpl``, every sample as 16-bit little-endian PCM, one after the
  other, and optionally ``sm24``, the low 8 bits of 24-bit samples;
- ``LIST pdta``: the nine tables ``phdr pbag pmod pgen inst ibag imod igen shdr``,
  each ending with a terminal record.

Presets ``(bank, program)`` own preset zones (``pbag`` → ``pgen``); a preset zone
names an instrument (generator 41).  Instruments own instrument zones (``ibag`` →
``igen``); an instrument zone names a sample header (generator 53) and may set the
key range (43), velocity range (44) and ``sampleModes`` (54: 1 or 3 = the sample
loops while the key is held, so the recording's own decay is not heard).  The first
zone of a preset or instrument is a *global* zone when it does not end with that
generator; its generators are defaults for the other zones.

Sample positions (``start``, ``end``, loop points) count sample frames from the
beginning of ``smpl``.  A stereo recording is two mono sample headers, a left and a
right half linked to each other (``sample_link``); :meth:`SoundFont.stereo_partner`
finds the other half.

Examples
--------
>>> sf = read_soundfont("/usr/share/sounds/sf2/FluidR3_GM.sf2")   # doctest: +SKIP
>>> xylophone = sf.preset(bank=0, program=13)                     # doctest: +SKIP
>>> [(z.instrument.name, z.sample.name) for z in sf.zones_reached(xylophone)][:1]  # doctest: +SKIP
"""

from __future__ import annotations

import dataclasses
import functools
import os
import re
import struct
from pathlib import Path
from typing import Iterator

import numpy as np

from synth.errors import ConfigError

__all__ = [
    "SoundFontError",
    "SampleHeader",
    "InstrumentZone",
    "Instrument",
    "PresetZone",
    "Preset",
    "ReachedZone",
    "SoundFont",
    "read_soundfont",
    "stereo_stem",
    "SAMPLE_TYPE_MONO",
    "SAMPLE_TYPE_RIGHT",
    "SAMPLE_TYPE_LEFT",
    "SAMPLE_TYPE_LINKED",
    "SAMPLE_TYPE_ROM",
    "GEN_INSTRUMENT",
    "GEN_KEY_RANGE",
    "GEN_VELOCITY_RANGE",
    "GEN_SAMPLE_ID",
    "GEN_SAMPLE_MODES",
    "GEN_OVERRIDING_ROOT_KEY",
    "PERCUSSION_BANK",
    "GM_PERCUSSIVE_PROGRAMS",
    "GM_PERCUSSION_KEYS",
]


class SoundFontError(ConfigError):
    """A file is not a SoundFont 2, or its structure is broken; the message says where."""


# --- constants of the SF2 2.04 specification -------------------------------------------

#: ``sfSampleType`` bits (spec 7.10).  ROM samples live in a sound ROM, not in the file.
SAMPLE_TYPE_MONO = 1
SAMPLE_TYPE_RIGHT = 2
SAMPLE_TYPE_LEFT = 4
SAMPLE_TYPE_LINKED = 8
SAMPLE_TYPE_ROM = 0x8000

#: Generator operators used here (spec 8.1.2).
GEN_INSTRUMENT = 41
GEN_KEY_RANGE = 43
GEN_VELOCITY_RANGE = 44
GEN_SAMPLE_ID = 53
GEN_SAMPLE_MODES = 54
GEN_OVERRIDING_ROOT_KEY = 58

_FULL_RANGE = (0, 127)

#: General MIDI: the percussion kits are in bank 128 (program 0 = Standard kit).
PERCUSSION_BANK = 128

#: General MIDI Level 1 bank-0 programs (0-based) of struck and plucked-percussion
#: instruments: Chromatic Percussion (8-15), timpani, kalimba and Percussive (112-119).
GM_PERCUSSIVE_PROGRAMS: dict[int, str] = {
    8: "Celesta",
    9: "Glockenspiel",
    10: "Music Box",
    11: "Vibraphone",
    12: "Marimba",
    13: "Xylophone",
    14: "Tubular Bells",
    15: "Dulcimer",
    47: "Timpani",
    108: "Kalimba",
    112: "Tinkle Bell",
    113: "Agogo",
    114: "Steel Drums",
    115: "Woodblock",
    116: "Taiko Drum",
    117: "Melodic Tom",
    118: "Synth Drum",
    119: "Reverse Cymbal",
}

#: General MIDI Level 1 percussion key map (MIDI key → drum), bank 128.
GM_PERCUSSION_KEYS: dict[int, str] = {
    35: "Acoustic Bass Drum",
    36: "Bass Drum 1",
    37: "Side Stick",
    38: "Acoustic Snare",
    39: "Hand Clap",
    40: "Electric Snare",
    41: "Low Floor Tom",
    42: "Closed Hi-Hat",
    43: "High Floor Tom",
    44: "Pedal Hi-Hat",
    45: "Low Tom",
    46: "Open Hi-Hat",
    47: "Low-Mid Tom",
    48: "Hi-Mid Tom",
    49: "Crash Cymbal 1",
    50: "High Tom",
    51: "Ride Cymbal 1",
    52: "Chinese Cymbal",
    53: "Ride Bell",
    54: "Tambourine",
    55: "Splash Cymbal",
    56: "Cowbell",
    57: "Crash Cymbal 2",
    58: "Vibraslap",
    59: "Ride Cymbal 2",
    60: "Hi Bongo",
    61: "Low Bongo",
    62: "Mute Hi Conga",
    63: "Open Hi Conga",
    64: "Low Conga",
    65: "High Timbale",
    66: "Low Timbale",
    67: "High Agogo",
    68: "Low Agogo",
    69: "Cabasa",
    70: "Maracas",
    71: "Short Whistle",
    72: "Long Whistle",
    73: "Short Guiro",
    74: "Long Guiro",
    75: "Claves",
    76: "Hi Wood Block",
    77: "Low Wood Block",
    78: "Mute Cuica",
    79: "Open Cuica",
    80: "Mute Triangle",
    81: "Open Triangle",
}

# Record layouts of the pdta tables (spec 7.2-7.10), little-endian, packed.
_PHDR = np.dtype(
    [("name", "S20"), ("program", "<u2"), ("bank", "<u2"), ("bag", "<u2"),
     ("library", "<u4"), ("genre", "<u4"), ("morphology", "<u4")]
)
_BAG = np.dtype([("gen", "<u2"), ("mod", "<u2")])
_MOD = np.dtype([("src", "<u2"), ("dest", "<u2"), ("amount", "<i2"), ("amount_src", "<u2"), ("transform", "<u2")])
_GEN = np.dtype([("oper", "<u2"), ("amount", "<u2")])
_INST = np.dtype([("name", "S20"), ("bag", "<u2")])
_SHDR = np.dtype(
    [("name", "S20"), ("start", "<u4"), ("end", "<u4"), ("loop_start", "<u4"), ("loop_end", "<u4"),
     ("sample_rate", "<u4"), ("original_pitch", "u1"), ("pitch_correction", "i1"),
     ("sample_link", "<u2"), ("sample_type", "<u2")]
)
_PDTA_TABLES = {
    b"phdr": _PHDR, b"pbag": _BAG, b"pmod": _MOD, b"pgen": _GEN,
    b"inst": _INST, b"ibag": _BAG, b"imod": _MOD, b"igen": _GEN, b"shdr": _SHDR,
}
assert [d.itemsize for d in _PDTA_TABLES.values()] == [38, 4, 10, 4, 22, 4, 10, 4, 46]


# --- the data model ---------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class SampleHeader:
    """One ``shdr`` record: a mono recording inside ``smpl``.

    Attributes
    ----------
    index : int
        Position in the ``shdr`` table (the value of generator 53 that names it).
    name : str
    start, end : int
        First frame and one past the last frame, counted from the start of ``smpl``.
    loop_start, loop_end : int
        Loop points in the same frame count (used only by zones that loop).
    sample_rate_hz : int
    original_pitch : int
        MIDI key of the recorded pitch (255 = unpitched, per the spec).
    pitch_correction_cents : int
    sample_link : int
        Index of the other half of a stereo pair (meaningful for left/right types).
    sample_type : int
        Bit set of ``SAMPLE_TYPE_*``.
    """

    index: int
    name: str
    start: int
    end: int
    loop_start: int
    loop_end: int
    sample_rate_hz: int
    original_pitch: int
    pitch_correction_cents: int
    sample_link: int
    sample_type: int

    @property
    def n_frames(self) -> int:
        """Number of frames, ``end - start``."""
        return self.end - self.start

    @property
    def duration_s(self) -> float:
        """Length of the recording in seconds."""
        return self.n_frames / self.sample_rate_hz if self.sample_rate_hz else 0.0

    @property
    def is_rom(self) -> bool:
        """True if the PCM is in a sound ROM, not in this file."""
        return bool(self.sample_type & SAMPLE_TYPE_ROM)

    @property
    def channel(self) -> str:
        """``'mono'``, ``'left'``, ``'right'`` or ``'linked'``."""
        kind = self.sample_type & ~SAMPLE_TYPE_ROM
        return {SAMPLE_TYPE_LEFT: "left", SAMPLE_TYPE_RIGHT: "right", SAMPLE_TYPE_LINKED: "linked"}.get(kind, "mono")


@dataclasses.dataclass(frozen=True)
class InstrumentZone:
    """One instrument zone, with the instrument's global-zone defaults already applied.

    Attributes
    ----------
    generators : tuple of (int, int)
        The zone's own generators as ``(operator, raw unsigned 16-bit amount)``, in file order.
    key_range, velocity_range : (int, int)
        Inclusive MIDI ranges (``(0, 127)`` when neither this zone nor the global zone sets one).
    sample_index : int or None
        Generator 53; None only for a global zone.
    sample_modes : int
        Generator 54: 0 or 2 = play once to the end, 1 = loop, 3 = loop until key release.
    overriding_root_key : int or None
        Generator 58: the MIDI key at which the sample plays at its recorded pitch,
        replacing the sample header's ``original_pitch``; None if not set (or -1).
    """

    generators: tuple[tuple[int, int], ...]
    key_range: tuple[int, int]
    velocity_range: tuple[int, int]
    sample_index: int | None
    sample_modes: int
    overriding_root_key: int | None = None

    @property
    def looped(self) -> bool:
        """True if the zone loops its sample (``sampleModes`` 1 or 3)."""
        return self.sample_modes in (1, 3)

    def generator(self, operator: int, default: int | None = None) -> int | None:
        """The zone's own raw amount for ``operator`` (the last one if repeated), else ``default``."""
        value = default
        for oper, amount in self.generators:
            if oper == operator:
                value = amount
        return value


@dataclasses.dataclass(frozen=True)
class Instrument:
    """An ``inst`` record: a name, an optional global zone and its local zones."""

    index: int
    name: str
    zones: tuple[InstrumentZone, ...]
    global_zone: InstrumentZone | None = None


@dataclasses.dataclass(frozen=True)
class PresetZone:
    """One preset zone (global-zone defaults applied): key/velocity ranges and an instrument."""

    generators: tuple[tuple[int, int], ...]
    key_range: tuple[int, int]
    velocity_range: tuple[int, int]
    instrument_index: int | None


@dataclasses.dataclass(frozen=True)
class Preset:
    """A ``phdr`` record: what a MIDI ``(bank, program)`` plays."""

    index: int
    name: str
    bank: int
    program: int
    zones: tuple[PresetZone, ...]
    global_zone: PresetZone | None = None


@dataclasses.dataclass(frozen=True)
class ReachedZone:
    """An instrument zone reached from a preset zone, with its sample header."""

    preset_zone: PresetZone
    instrument: Instrument
    zone: InstrumentZone
    sample: SampleHeader

    @property
    def key_range(self) -> tuple[int, int]:
        """Keys for which both the preset zone and the instrument zone sound."""
        return _intersect(self.preset_zone.key_range, self.zone.key_range)

    @property
    def velocity_range(self) -> tuple[int, int]:
        return _intersect(self.preset_zone.velocity_range, self.zone.velocity_range)

    @property
    def root_key(self) -> int:
        """MIDI key of the recorded pitch: the zone's overriding root key, else the sample's."""
        if self.zone.overriding_root_key is not None:
            return self.zone.overriding_root_key
        return self.sample.original_pitch


_STEREO_MARK = re.compile(r"(?:\s*\(\s*[LR]\s*\)?|[\s_\-]+[LR])\s*$")


def stereo_stem(name: str) -> str:
    """``name`` without a trailing left/right mark: ``'Clave(L)'``, ``'Bass Drum 1(L'`` (cut at
    20 characters), ``'Piano C4 R'`` and ``'Piano_C4_R'`` lose it; other names are unchanged."""
    return _STEREO_MARK.sub("", name).strip()


def _intersect(a: tuple[int, int], b: tuple[int, int]) -> tuple[int, int]:
    return (max(a[0], b[0]), min(a[1], b[1]))


@dataclasses.dataclass(frozen=True)
class SoundFont:
    """A parsed SoundFont; the PCM stays on disk and is read by :meth:`sample_pcm`.

    Attributes
    ----------
    path : Path
    version : (int, int)
        ``ifil`` (2, 1) for SF 2.01, (2, 4) for 2.04; (0, 0) if absent.
    info : dict of str to str
        The ``INFO`` strings by chunk id (``'INAM'``, ``'ICOP'``, ...).
    presets, instruments, samples : tuples
        The tables without their terminal records; ``samples[i].index == i``.
    sample_data_offset_bytes : int
        File offset of the first byte of the ``smpl`` data.
    n_sample_frames : int
        Number of 16-bit frames in ``smpl``.
    sm24_offset_bytes : int or None
        File offset of ``sm24`` (low bytes of 24-bit samples), if the file has a usable one.
    """

    path: Path
    version: tuple[int, int]
    info: dict[str, str] = dataclasses.field(hash=False)
    presets: tuple[Preset, ...]
    instruments: tuple[Instrument, ...]
    samples: tuple[SampleHeader, ...]
    sample_data_offset_bytes: int
    n_sample_frames: int
    sm24_offset_bytes: int | None = None

    def preset(self, *, bank: int, program: int) -> Preset:
        """The preset for MIDI ``(bank, program)``; KeyError naming both if absent."""
        for preset in self.presets:
            if preset.bank == bank and preset.program == program:
                return preset
        raise KeyError(f"{self.path.name} has no preset bank {bank} program {program}")

    def zones_reached(self, preset: Preset, *, key: int | None = None) -> Iterator[ReachedZone]:
        """Every instrument zone ``preset`` can sound, in file order.

        With ``key`` (MIDI 0-127), only zones whose preset-zone and instrument-zone key
        ranges both contain it (as a percussion kit maps one key to one drum).
        """
        for pzone in preset.zones:
            if pzone.instrument_index is None:
                continue
            if key is not None and not pzone.key_range[0] <= key <= pzone.key_range[1]:
                continue
            instrument = self.instruments[pzone.instrument_index]
            for izone in instrument.zones:
                if izone.sample_index is None:
                    continue
                if key is not None and not izone.key_range[0] <= key <= izone.key_range[1]:
                    continue
                yield ReachedZone(pzone, instrument, izone, self.samples[izone.sample_index])

    def stereo_partner(self, sample: SampleHeader | int, *, match_names: bool = True) -> SampleHeader | None:
        """The other half of a stereo pair, or None for a mono sample or an unpaired half.

        A pair is a left and a right sample header whose ``sample_link`` name each
        other.  Files made with older editors (FluidR3_GM among them) leave the link
        at 0; with ``match_names`` a half with a broken link is paired with the sample
        of the other side whose name differs only in its L/R mark (``'Clave(L)'`` /
        ``'Clave(R)'``, see :func:`stereo_stem`) and that has the same length and rate
        (the nearest in the table if several do).
        """
        sample = self._sample(sample)
        kind = sample.sample_type & ~SAMPLE_TYPE_ROM
        if kind not in (SAMPLE_TYPE_LEFT, SAMPLE_TYPE_RIGHT):
            return None
        other_kind = SAMPLE_TYPE_LEFT if kind == SAMPLE_TYPE_RIGHT else SAMPLE_TYPE_RIGHT
        if 0 <= sample.sample_link < len(self.samples):
            other = self.samples[sample.sample_link]
            if other.sample_link == sample.index and other.sample_type & ~SAMPLE_TYPE_ROM == other_kind:
                return other
        if not match_names:
            return None
        candidates = self._stereo_halves.get(
            (stereo_stem(sample.name), other_kind, sample.n_frames, sample.sample_rate_hz), ()
        )
        if not candidates:
            return None
        return self.samples[min(candidates, key=lambda index: abs(index - sample.index))]

    @functools.cached_property
    def _stereo_halves(self) -> dict[tuple[str, int, int, int], tuple[int, ...]]:
        """(name stem, side, n_frames, rate) → indices of left/right halves, for name pairing."""
        halves: dict[tuple[str, int, int, int], list[int]] = {}
        for s in self.samples:
            kind = s.sample_type & ~SAMPLE_TYPE_ROM
            if kind in (SAMPLE_TYPE_LEFT, SAMPLE_TYPE_RIGHT):
                halves.setdefault((stereo_stem(s.name), kind, s.n_frames, s.sample_rate_hz), []).append(s.index)
        return {key: tuple(value) for key, value in halves.items()}

    def sample_pcm(self, sample: SampleHeader | int) -> np.ndarray:
        """The PCM of one sample header as float32 in [-1, 1), shape ``(n_frames,)``.

        16-bit values are divided by 2**15; with ``sm24`` the 24-bit values by 2**23.
        """
        sample = self._sample(sample)
        if sample.is_rom:
            raise SoundFontError(f"{self.path}: sample {sample.index} ({sample.name!r}) is in a sound ROM, not in the file")
        n = sample.n_frames
        if n == 0:
            return np.zeros(0, dtype=np.float32)
        with open(self.path, "rb") as handle:
            handle.seek(self.sample_data_offset_bytes + 2 * sample.start)
            raw = handle.read(2 * n)
            if len(raw) != 2 * n:
                raise SoundFontError(f"{self.path}: sample {sample.index} ({sample.name!r}) runs past the end of the file")
            high = np.frombuffer(raw, dtype="<i2")
            if self.sm24_offset_bytes is None:
                return (high.astype(np.float32) / np.float32(32768.0)).astype(np.float32)
            handle.seek(self.sm24_offset_bytes + sample.start)
            low = np.frombuffer(handle.read(n), dtype=np.uint8)
        value = high.astype(np.int32) * 256 + low.astype(np.int32)
        return (value / 8388608.0).astype(np.float32)

    def _sample(self, sample: SampleHeader | int) -> SampleHeader:
        if isinstance(sample, SampleHeader):
            return sample
        index = int(sample)
        if not 0 <= index < len(self.samples):
            raise SoundFontError(f"{self.path}: sample index {index} is out of range (the file has {len(self.samples)} samples)")
        return self.samples[index]


# --- parsing -----------------------------------------------------------------------------


def read_soundfont(path: str | os.PathLike) -> SoundFont:
    """Parse the SoundFont 2 file at ``path`` (the PCM itself is read later, on demand).

    Raises
    ------
    FileNotFoundError
        If ``path`` does not exist.
    SoundFontError
        If it is not a RIFF ``sfbk`` file, a chunk is truncated or missing, a table has
        a size that is not a whole number of records, or an index points outside its table.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"SoundFont not found: {path}")
    file_size = path.stat().st_size
    with open(path, "rb") as handle:
        head = handle.read(12)
        if len(head) < 12 or head[:4] != b"RIFF":
            raise SoundFontError(f"{path}: not a RIFF file (it does not start with 'RIFF')")
        riff_size = struct.unpack("<I", head[4:8])[0]
        if head[8:12] != b"sfbk":
            raise SoundFontError(f"{path}: a RIFF file of form {head[8:12]!r}, not a SoundFont ('sfbk')")
        riff_end = 8 + riff_size
        if riff_end > file_size:
            raise SoundFontError(
                f"{path}: truncated: the RIFF header declares {riff_size} bytes, the file has {file_size - 8} after it"
            )
        lists: dict[bytes, list[tuple[bytes, int, int]]] = {}
        for chunk_id, offset, size in _chunks(handle, path, 12, riff_end):
            if chunk_id != b"LIST":
                continue  # unknown top-level chunks are allowed and skipped
            if size < 4:
                raise SoundFontError(f"{path}: LIST chunk at offset {offset - 8} is too short to have a type")
            handle.seek(offset)
            list_type = handle.read(4)
            lists[list_type] = list(_chunks(handle, path, offset + 4, offset + size))
        for required in (b"sdta", b"pdta"):
            if required not in lists:
                raise SoundFontError(f"{path}: missing the LIST {required.decode()} chunk")

        info: dict[str, str] = {}
        version = (0, 0)
        for chunk_id, offset, size in lists.get(b"INFO", []):
            handle.seek(offset)
            data = handle.read(size)
            if chunk_id == b"ifil" and size >= 4:
                version = struct.unpack("<HH", data[:4])
            else:
                info[chunk_id.decode("latin-1")] = _c_string(data)

        sdta = {chunk_id: (offset, size) for chunk_id, offset, size in lists[b"sdta"]}
        if b"smpl" not in sdta:
            raise SoundFontError(f"{path}: the sdta LIST has no smpl chunk")
        smpl_offset, smpl_size = sdta[b"smpl"]
        n_sample_frames = smpl_size // 2
        sm24_offset = None
        if b"sm24" in sdta and version >= (2, 4):
            offset, size = sdta[b"sm24"]
            if size in (n_sample_frames, n_sample_frames + 1):  # padded to an even size
                sm24_offset = offset

        pdta_chunks = {chunk_id: (offset, size) for chunk_id, offset, size in lists[b"pdta"]}
        tables: dict[bytes, np.ndarray] = {}
        for name, dtype in _PDTA_TABLES.items():
            if name not in pdta_chunks:
                raise SoundFontError(f"{path}: the pdta LIST has no {name.decode()} chunk")
            offset, size = pdta_chunks[name]
            if size % dtype.itemsize:
                raise SoundFontError(
                    f"{path}: the {name.decode()} chunk has {size} bytes, not a multiple of its "
                    f"{dtype.itemsize}-byte records"
                )
            if size == 0:
                raise SoundFontError(f"{path}: the {name.decode()} chunk is empty (it needs at least its terminal record)")
            handle.seek(offset)
            tables[name] = np.frombuffer(handle.read(size), dtype=dtype)

    samples = _samples(path, tables[b"shdr"], n_sample_frames)
    instruments = _instruments(path, tables[b"inst"], tables[b"ibag"], tables[b"igen"], len(samples))
    presets = _presets(path, tables[b"phdr"], tables[b"pbag"], tables[b"pgen"], len(instruments))
    return SoundFont(
        path=path,
        version=(int(version[0]), int(version[1])),
        info=info,
        presets=presets,
        instruments=instruments,
        samples=samples,
        sample_data_offset_bytes=smpl_offset,
        n_sample_frames=n_sample_frames,
        sm24_offset_bytes=sm24_offset,
    )


def _chunks(handle, path: Path, start: int, end: int) -> Iterator[tuple[bytes, int, int]]:
    """``(id, data offset, data size)`` of the RIFF chunks in ``[start, end)``; sizes are checked."""
    position = start
    while position + 8 <= end:
        handle.seek(position)
        header = handle.read(8)
        chunk_id, size = header[:4], struct.unpack("<I", header[4:8])[0]
        data_offset = position + 8
        if data_offset + size > end:
            raise SoundFontError(
                f"{path}: truncated chunk {chunk_id.decode('latin-1')!r} at offset {position}: it declares "
                f"{size} bytes, only {end - data_offset} remain in its parent"
            )
        yield chunk_id, data_offset, size
        position = data_offset + size + (size & 1)  # chunks are padded to an even size
    if position < end and end - position not in (0, 1):
        raise SoundFontError(f"{path}: {end - position} stray bytes at offset {position} (a truncated chunk header)")


def _c_string(raw: bytes) -> str:
    return raw.split(b"\0", 1)[0].decode("latin-1").strip()


def _samples(path: Path, shdr: np.ndarray, n_sample_frames: int) -> tuple[SampleHeader, ...]:
    samples = []
    for index, record in enumerate(shdr[:-1]):  # the last record is the terminal 'EOS'
        sample = SampleHeader(
            index=index,
            name=_c_string(record["name"]),
            start=int(record["start"]),
            end=int(record["end"]),
            loop_start=int(record["loop_start"]),
            loop_end=int(record["loop_end"]),
            sample_rate_hz=int(record["sample_rate"]),
            original_pitch=int(record["original_pitch"]),
            pitch_correction_cents=int(record["pitch_correction"]),
            sample_link=int(record["sample_link"]),
            sample_type=int(record["sample_type"]),
        )
        if not sample.is_rom:
            if not sample.start <= sample.end <= n_sample_frames:
                raise SoundFontError(
                    f"{path}: sample {index} ({sample.name!r}) spans frames {sample.start}..{sample.end}, "
                    f"outside the {n_sample_frames} frames of smpl"
                )
            if sample.n_frames and sample.sample_rate_hz <= 0:
                raise SoundFontError(f"{path}: sample {index} ({sample.name!r}) has sample rate {sample.sample_rate_hz} Hz")
        samples.append(sample)
    return tuple(samples)


def _zone_generators(path: Path, table: str, owner: str, bags: np.ndarray, gens: np.ndarray, first_bag: int, last_bag: int):
    """Generator lists ``[(oper, amount), ...]`` of bags ``first_bag .. last_bag - 1``."""
    n_bag_records = len(bags)
    if not first_bag <= last_bag <= n_bag_records - 1:
        raise SoundFontError(
            f"{path}: {owner} uses {table}bag records {first_bag}..{last_bag}, out of range "
            f"(the table has {n_bag_records - 1} zones plus its terminal record)"
        )
    zones = []
    n_gen_records = len(gens)
    for bag in range(first_bag, last_bag):
        gen_start, gen_end = int(bags[bag]["gen"]), int(bags[bag + 1]["gen"])
        if not gen_start <= gen_end <= n_gen_records - 1:
            raise SoundFontError(
                f"{path}: {table}bag record {bag} of {owner} uses {table}gen records {gen_start}..{gen_end}, "
                f"out of range (the table has {n_gen_records - 1} generators plus its terminal record)"
            )
        zones.append([(int(g["oper"]), int(g["amount"])) for g in gens[gen_start:gen_end]])
    return zones


def _range(amount: int) -> tuple[int, int]:
    return (amount & 0xFF, amount >> 8)


def _lookup(generators, operator: int, default):
    value = default
    for oper, amount in generators:
        if oper == operator:
            value = amount
    return value


def _split_global(generators_per_zone, terminal_operator: int):
    """(global zone generators or None, local zones that end with ``terminal_operator``)."""
    global_generators = None
    local = []
    for position, generators in enumerate(generators_per_zone):
        ends_with_terminal = bool(generators) and generators[-1][0] == terminal_operator
        if ends_with_terminal:
            local.append(generators)
        elif position == 0 and generators:
            global_generators = generators
        # a later zone without the terminal generator is ignored, as the spec says
    return global_generators, local


def _instrument_zone(generators, defaults) -> InstrumentZone:
    def value(operator, fallback):
        return _lookup(generators, operator, _lookup(defaults, operator, fallback))

    key = value(GEN_KEY_RANGE, None)
    velocity = value(GEN_VELOCITY_RANGE, None)
    sample_id = _lookup(generators, GEN_SAMPLE_ID, None)
    root_key = value(GEN_OVERRIDING_ROOT_KEY, None)
    if root_key is not None:
        root_key = root_key - 0x10000 if root_key >= 0x8000 else root_key  # a signed short
    return InstrumentZone(
        generators=tuple(generators),
        key_range=_range(key) if key is not None else _FULL_RANGE,
        velocity_range=_range(velocity) if velocity is not None else _FULL_RANGE,
        sample_index=sample_id,
        sample_modes=value(GEN_SAMPLE_MODES, 0) & 0x3,
        overriding_root_key=root_key if root_key is not None and 0 <= root_key <= 127 else None,
    )


def _instruments(path, inst, ibag, igen, n_samples) -> tuple[Instrument, ...]:
    instruments = []
    for index in range(len(inst) - 1):  # the last record is the terminal 'EOI'
        name = _c_string(inst[index]["name"])
        owner = f"instrument {index} ({name!r})"
        zones_generators = _zone_generators(
            path, "i", owner, ibag, igen, int(inst[index]["bag"]), int(inst[index + 1]["bag"])
        )
        global_generators, local = _split_global(zones_generators, GEN_SAMPLE_ID)
        defaults = global_generators or []
        zones = []
        for generators in local:
            sample_id = generators[-1][1]
            if sample_id >= n_samples:
                raise SoundFontError(
                    f"{path}: {owner} names sample {sample_id}, out of range (the file has {n_samples} samples)"
                )
            zones.append(_instrument_zone(generators, defaults))
        instruments.append(
            Instrument(
                index=index,
                name=name,
                zones=tuple(zones),
                global_zone=_instrument_zone(global_generators, []) if global_generators else None,
            )
        )
    return tuple(instruments)


def _preset_zone(generators, defaults) -> PresetZone:
    key = _lookup(generators, GEN_KEY_RANGE, _lookup(defaults, GEN_KEY_RANGE, None))
    velocity = _lookup(generators, GEN_VELOCITY_RANGE, _lookup(defaults, GEN_VELOCITY_RANGE, None))
    return PresetZone(
        generators=tuple(generators),
        key_range=_range(key) if key is not None else _FULL_RANGE,
        velocity_range=_range(velocity) if velocity is not None else _FULL_RANGE,
        instrument_index=_lookup(generators, GEN_INSTRUMENT, None),
    )


def _presets(path, phdr, pbag, pgen, n_instruments) -> tuple[Preset, ...]:
    presets = []
    for index in range(len(phdr) - 1):  # the last record is the terminal 'EOP'
        record = phdr[index]
        name = _c_string(record["name"])
        owner = f"preset {index} ({name!r}, bank {int(record['bank'])} program {int(record['program'])})"
        zones_generators = _zone_generators(path, "p", owner, pbag, pgen, int(record["bag"]), int(phdr[index + 1]["bag"]))
        global_generators, local = _split_global(zones_generators, GEN_INSTRUMENT)
        defaults = global_generators or []
        zones = []
        for generators in local:
            instrument_id = generators[-1][1]
            if instrument_id >= n_instruments:
                raise SoundFontError(
                    f"{path}: {owner} names instrument {instrument_id}, out of range "
                    f"(the file has {n_instruments} instruments)"
                )
            zones.append(_preset_zone(generators, defaults))
        presets.append(
            Preset(
                index=index,
                name=name,
                bank=int(record["bank"]),
                program=int(record["program"]),
                zones=tuple(zones),
                global_zone=_preset_zone(global_generators, []) if global_generators else None,
            )
        )
    return tuple(presets)
