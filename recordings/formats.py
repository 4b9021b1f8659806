"""Readers for three sample-file formats: GUS patches, STK rawwaves and C4Group archives.

Only what is needed to extract recordings is read; nothing is synthesized (no
envelopes, tremolo or vibrato).  Every reader reads the whole file, checks it and
raises :class:`RecordingFormatError` (a :class:`~synth.errors.ConfigError`) naming the
file and the problem on truncated or foreign input; it never returns half-read data.

GUS patches (``.pat``, Gravis UltraSound GF1 patch, e.g. the ``freepats`` package)
----------------------------------------------------------------------------------
The layout is "FORTE's patch format, v1.10" (compiled from Francois Dion's PATCHKIT;
Wotsit's format collection), as read by TiMidity++ and WildMIDI (``gus_pat.c``).
All integers are little-endian, all structures packed:

- patch header, 129 bytes: ``"GF1PATCH110\\0"`` (or ``"GF1PATCH100\\0"``, 12 bytes),
  Gravis id ``"ID#000002\\0"`` (10), description (60), instruments (u8), voices (u8),
  channels (u8), wave forms (u16, the number of samples), master volume (u16),
  data size (u32), reserved (36);
- per instrument, 63 bytes: id (u16), name (16), size (u32), layers (u8), reserved (40);
- per layer, 47 bytes: duplicate (u8), layer (u8), size (u32), samples (u8), reserved (40);
- per sample, a 96-byte header followed at once by its PCM: wave name (7), fractions
  (u8: low nibble the loop start's fraction, high nibble the loop end's), data length in
  bytes (u32), loop start and loop end in bytes (u32 each), sample rate in Hz (u16), low,
  high and root frequency in milli-Hz (u32 each), tune (i16), balance (u8, 0-15, 7 =
  centre), envelope rates (6 bytes) and offsets (6 bytes), tremolo sweep, rate and depth,
  vibrato sweep, rate and depth (u8 each), modes (u8), scale frequency (i16), scale factor
  (u16, 1024 = one semitone per key), reserved (36).

The modes byte: bit 0 16-bit samples (else 8-bit), bit 1 unsigned (else two's
complement), bit 2 looping, bit 3 bidirectional loop, bit 4 backward, bit 5 sustain,
bit 6 envelope, bit 7 clamped release.  16-bit PCM is little-endian.  Loop points count
bytes, so they are halved for 16-bit samples.  Checked on every patch of the Debian
``freepats`` package (20060219-4): 128 patches, one instrument and one layer each, the
header's wave-form count equal to the samples read, no bytes after the last sample.

STK rawwaves (``.raw``, the ``stk`` package's ``/usr/share/stk/rawwaves``)
--------------------------------------------------------------------------
Headerless 16-bit big-endian two's-complement mono PCM; STK's ``FileWvIn`` opens a
``.raw`` file as one channel of ``STK_SINT16`` at 22050 Hz (``Stk::rawwavePath``,
``RAWWAVE_PATH``).  The rate is not in the file, so it is a parameter.

C4Group archives (``.ocg``, ``.ocd`` ..., OpenClonk's ``Sound.ocg``)
--------------------------------------------------------------------
After OpenClonk's ``src/c4group/C4Group.h`` / ``C4Group.cpp`` (``OpenRealGrpFile``) and
``src/zlib/gzio.c``: a packed group is one gzip stream whose first two magic bytes are
``1E 8C`` instead of ``1F 8B``.  Its content is

- the header, 204 bytes, obfuscated by ``MemScramble`` (XOR every byte with 237, then
  swap bytes ``i`` and ``i + 2`` for ``i = 0, 3, 6, ...`` while ``i + 2 < 204``; the two
  steps commute, so the same function undoes it): id ``"RedWolf Design GrpFolder"``
  (28 bytes, NUL padded), ``Ver1`` (i32, 1), ``Ver2`` (i32, at most 2), ``Entries`` (i32),
  reserved (164);
- ``Entries`` entry cores of 316 bytes each, not scrambled: file name (260, NUL
  terminated), ``Packed`` (i32), ``ChildGroup`` (i32), ``Size`` (i32), reserved (i32),
  ``Offset`` (i32, from the end of the entry table), reserved (i32), reserved (u8),
  reserved (u32), ``Executable`` (u8), reserved (26);
- the entries' data.  A child group (``ChildGroup`` = 1) is stored unpacked inside its
  parent: header, entries and data again, without a gzip layer.

``Packed`` is not used by this reader (inside a packed group every entry is stored as
is).  Checked on the Debian ``openclonk-data`` 8.1-3 ``Sound.ocg``: the sizes are exactly
those above; in every one of its 53 groups (the root and 52 child groups, 399 files) the
header reads ``Ver1 = 1, Ver2 = 2``, no entry has ``Packed`` set, and the entries' data
tile the group's content area exactly, the last one ending at the group's end.

Examples
--------
>>> patch = read_gus_patch("/usr/share/midi/freepats/Drum_000/075_Claves.pat")  # doctest: +SKIP
>>> [(s.wave_name, s.sample_rate_hz, len(s.samples)) for s in patch.samples]     # doctest: +SKIP
>>> pcm, rate = read_stk_raw("/usr/share/stk/rawwaves/marmstk1.raw")            # doctest: +SKIP
>>> files = read_c4group("/usr/share/games/openclonk/Sound.ocg")                # doctest: +SKIP
>>> sorted(name for name in files if name.startswith("Hits.ocg/Materials.ocg/Wood.ocg/"))  # doctest: +SKIP
"""

from __future__ import annotations

import dataclasses
import os
import struct
import zlib
from pathlib import Path

import numpy as np

from synth.errors import ConfigError

__all__ = [
    "RecordingFormatError",
    "GusSample",
    "GusLayer",
    "GusInstrument",
    "GusPatch",
    "read_gus_patch",
    "read_stk_raw",
    "read_c4group",
    "parse_c4group",
    "c4group_scramble",
    "GUS_MODE_16BIT",
    "GUS_MODE_UNSIGNED",
    "GUS_MODE_LOOPING",
    "GUS_MODE_BIDIRECTIONAL",
    "GUS_MODE_BACKWARD",
    "GUS_MODE_SUSTAIN",
    "GUS_MODE_ENVELOPE",
    "GUS_MODE_CLAMPED",
    "GUS_PATCH_IDS",
    "STK_RAWWAVE_RATE_HZ",
    "C4GROUP_GZIP_MAGIC",
    "C4GROUP_ID",
    "C4GROUP_HEADER_SIZE",
    "C4GROUP_ENTRY_SIZE",
]


class RecordingFormatError(ConfigError):
    """A file is not in the format its reader expects, or is truncated; the message says where."""


# --- GUS patch ---------------------------------------------------------------------------

GUS_PATCH_IDS = (b"GF1PATCH110\x00", b"GF1PATCH100\x00")
GUS_MODE_16BIT = 0x01
GUS_MODE_UNSIGNED = 0x02
GUS_MODE_LOOPING = 0x04
GUS_MODE_BIDIRECTIONAL = 0x08
GUS_MODE_BACKWARD = 0x10
GUS_MODE_SUSTAIN = 0x20
GUS_MODE_ENVELOPE = 0x40
GUS_MODE_CLAMPED = 0x80

# patch header: id, gravis id, description, instruments, voices, channels, wave forms,
# master volume, data size, reserved
_GUS_HEADER = struct.Struct("<12s10s60sBBBHHI36x")
_GUS_INSTRUMENT = struct.Struct("<H16sIB40x")
_GUS_LAYER = struct.Struct("<BBIB40x")
# sample header: wave name, fractions, data length, loop start, loop end, sample rate, low, high and
# root frequency, tune, balance, envelope rates (6), envelope offsets (6), tremolo sweep/rate/depth,
# vibrato sweep/rate/depth, modes, scale frequency, scale factor, reserved
_GUS_SAMPLE = struct.Struct("<7sBIIIHIIIhB6s6sBBBBBBBhH36x")
assert _GUS_HEADER.size == 129 and _GUS_INSTRUMENT.size == 63 and _GUS_LAYER.size == 47
assert _GUS_SAMPLE.size == 96


@dataclasses.dataclass(frozen=True, eq=False)
class GusSample:
    """One wave of a GUS patch: its header fields and its PCM as float32 in [-1, 1].

    ``loop_start`` and ``loop_end`` count sample frames (the file's byte offsets, halved for
    16-bit data); their sixteenths of a frame are ``loop_start_fraction`` and
    ``loop_end_fraction``.  Frequencies are in milli-Hz, as in the file.
    """

    index: int
    wave_name: str
    fractions: int
    data_length_bytes: int
    loop_start: int
    loop_end: int
    sample_rate_hz: int
    low_frequency_mhz: int
    high_frequency_mhz: int
    root_frequency_mhz: int
    tune: int
    balance: int
    envelope_rates: tuple[int, ...]
    envelope_offsets: tuple[int, ...]
    tremolo_sweep: int
    tremolo_rate: int
    tremolo_depth: int
    vibrato_sweep: int
    vibrato_rate: int
    vibrato_depth: int
    modes: int
    scale_frequency: int
    scale_factor: int
    samples: np.ndarray = dataclasses.field(repr=False)

    @property
    def loop_start_fraction(self) -> int:
        return self.fractions & 0x0F

    @property
    def loop_end_fraction(self) -> int:
        return self.fractions >> 4

    @property
    def is_16bit(self) -> bool:
        return bool(self.modes & GUS_MODE_16BIT)

    @property
    def is_unsigned(self) -> bool:
        return bool(self.modes & GUS_MODE_UNSIGNED)

    @property
    def is_looping(self) -> bool:
        return bool(self.modes & GUS_MODE_LOOPING)

    @property
    def is_bidirectional(self) -> bool:
        return bool(self.modes & GUS_MODE_BIDIRECTIONAL)

    @property
    def is_backward(self) -> bool:
        return bool(self.modes & GUS_MODE_BACKWARD)

    @property
    def bytes_per_sample(self) -> int:
        return 2 if self.is_16bit else 1

    @property
    def n_frames(self) -> int:
        return self.data_length_bytes // self.bytes_per_sample

    @property
    def root_frequency_hz(self) -> float:
        return self.root_frequency_mhz / 1000.0

    @property
    def low_frequency_hz(self) -> float:
        return self.low_frequency_mhz / 1000.0

    @property
    def high_frequency_hz(self) -> float:
        return self.high_frequency_mhz / 1000.0

    @property
    def duration_s(self) -> float:
        return self.n_frames / self.sample_rate_hz


@dataclasses.dataclass(frozen=True, eq=False)
class GusLayer:
    index: int
    duplicate: int
    samples: tuple[GusSample, ...]


@dataclasses.dataclass(frozen=True, eq=False)
class GusInstrument:
    instrument_id: int
    name: str
    layers: tuple[GusLayer, ...]


@dataclasses.dataclass(frozen=True, eq=False)
class GusPatch:
    """A GUS patch file: header fields, its instruments and layers, and all their samples."""

    path: Path
    version: str
    gravis_id: str
    description: str
    voices: int
    channels: int
    wave_forms: int
    master_volume: int
    data_size: int
    instruments: tuple[GusInstrument, ...]

    @property
    def samples(self) -> tuple[GusSample, ...]:
        """Every sample of every instrument and layer, in file order."""
        return tuple(s for inst in self.instruments for layer in inst.layers for s in layer.samples)


def _cstr(raw: bytes) -> str:
    return raw.split(b"\x00", 1)[0].decode("latin-1").strip()


def _pcm_to_float(path: Path, index: int, data: bytes, modes: int) -> np.ndarray:
    sixteen = bool(modes & GUS_MODE_16BIT)
    unsigned = bool(modes & GUS_MODE_UNSIGNED)
    if sixteen:
        if len(data) % 2:
            raise RecordingFormatError(
                f"{path}: sample {index} is 16-bit but its data length {len(data)} is odd"
            )
        raw = np.frombuffer(data, dtype="<u2" if unsigned else "<i2").astype(np.float64)
        zero, scale = (32768.0 if unsigned else 0.0), 32768.0
    else:
        raw = np.frombuffer(data, dtype=np.uint8 if unsigned else np.int8).astype(np.float64)
        zero, scale = (128.0 if unsigned else 0.0), 128.0
    return ((raw - zero) / scale).astype(np.float32)


def read_gus_patch(path: str | os.PathLike) -> GusPatch:
    """Read a GUS (GF1) patch: every sample's header fields and PCM as float32 in [-1, 1]."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise RecordingFormatError(f"{path}: cannot read the file ({exc.strerror or exc})") from exc
    if len(data) < 12 or data[:12] not in GUS_PATCH_IDS:
        raise RecordingFormatError(
            f"{path}: not a GUS patch (it starts with {data[:12]!r}, not 'GF1PATCH110' or 'GF1PATCH100')"
        )
    pos = 0

    def take(st: struct.Struct, what: str) -> tuple:
        nonlocal pos
        if pos + st.size > len(data):
            raise RecordingFormatError(
                f"{path}: truncated in the {what} at offset {pos} "
                f"(it needs {st.size} bytes, {len(data) - pos} are left)"
            )
        fields = st.unpack_from(data, pos)
        pos += st.size
        return fields

    version_id, gravis_id, description, n_instruments, voices, channels, wave_forms, master_volume, data_size = take(
        _GUS_HEADER, "patch header"
    )
    if n_instruments < 1:
        raise RecordingFormatError(f"{path}: the patch header declares no instrument")
    instruments = []
    n_samples = 0
    for i in range(n_instruments):
        instrument_id, inst_name, _inst_size, n_layers = take(_GUS_INSTRUMENT, f"header of instrument {i}")
        layers = []
        for j in range(n_layers):
            duplicate, layer_index, _layer_size, n_layer_samples = take(_GUS_LAYER, f"header of layer {j}")
            samples = []
            for _ in range(n_layer_samples):
                where = f"header of sample {n_samples}"
                (wave_name, fractions, length, loop_start, loop_end, rate, low, high, root, tune, balance,
                 env_rates, env_offsets, trem_sweep, trem_rate, trem_depth, vib_sweep, vib_rate, vib_depth,
                 modes, scale_frequency, scale_factor) = take(_GUS_SAMPLE, where)
                if pos + length > len(data):
                    raise RecordingFormatError(
                        f"{path}: truncated in the data of sample {n_samples} ({_cstr(wave_name)!r}) at offset "
                        f"{pos}: it declares {length} bytes, {len(data) - pos} are left"
                    )
                if rate <= 0:
                    raise RecordingFormatError(f"{path}: sample {n_samples} has sample rate {rate} Hz")
                pcm = _pcm_to_float(path, n_samples, data[pos : pos + length], modes)
                pos += length
                width = 2 if modes & GUS_MODE_16BIT else 1
                if modes & GUS_MODE_LOOPING and not loop_start <= loop_end <= length:
                    raise RecordingFormatError(
                        f"{path}: sample {n_samples} loops from byte {loop_start} to {loop_end}, "
                        f"outside its {length} bytes of data"
                    )
                samples.append(
                    GusSample(
                        index=n_samples,
                        wave_name=_cstr(wave_name),
                        fractions=fractions,
                        data_length_bytes=length,
                        loop_start=loop_start // width,
                        loop_end=loop_end // width,
                        sample_rate_hz=rate,
                        low_frequency_mhz=low,
                        high_frequency_mhz=high,
                        root_frequency_mhz=root,
                        tune=tune,
                        balance=balance,
                        envelope_rates=tuple(env_rates),
                        envelope_offsets=tuple(env_offsets),
                        tremolo_sweep=trem_sweep,
                        tremolo_rate=trem_rate,
                        tremolo_depth=trem_depth,
                        vibrato_sweep=vib_sweep,
                        vibrato_rate=vib_rate,
                        vibrato_depth=vib_depth,
                        modes=modes,
                        scale_frequency=scale_frequency,
                        scale_factor=scale_factor,
                        samples=pcm,
                    )
                )
                n_samples += 1
            layers.append(GusLayer(index=layer_index, duplicate=duplicate, samples=tuple(samples)))
        instruments.append(GusInstrument(instrument_id=instrument_id, name=_cstr(inst_name), layers=tuple(layers)))
    if n_samples == 0:
        raise RecordingFormatError(f"{path}: the patch holds no sample")
    if pos != len(data):
        raise RecordingFormatError(
            f"{path}: {len(data) - pos} stray bytes after the last sample (at offset {pos}); "
            "the headers do not account for the whole file"
        )
    return GusPatch(
        path=path,
        version=version_id.rstrip(b"\x00").decode("ascii"),
        gravis_id=_cstr(gravis_id),
        description=_cstr(description),
        voices=voices,
        channels=channels,
        wave_forms=wave_forms,
        master_volume=master_volume,
        data_size=data_size,
        instruments=tuple(instruments),
    )


# --- STK rawwave -------------------------------------------------------------------------

STK_RAWWAVE_RATE_HZ = 22050


def read_stk_raw(path: str | os.PathLike, *, sample_rate_hz: int = STK_RAWWAVE_RATE_HZ) -> tuple[np.ndarray, int]:
    """Read an STK rawwave (headerless 16-bit big-endian signed mono) as float32 in [-1, 1] and its rate."""
    path = Path(path)
    if not isinstance(sample_rate_hz, (int, np.integer)) or isinstance(sample_rate_hz, bool) or sample_rate_hz <= 0:
        raise RecordingFormatError(f"{path}: sample_rate_hz must be a positive integer, got {sample_rate_hz!r}")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise RecordingFormatError(f"{path}: cannot read the file ({exc.strerror or exc})") from exc
    if not data:
        raise RecordingFormatError(f"{path}: empty file (an STK rawwave holds at least one 16-bit sample)")
    if len(data) % 2:
        raise RecordingFormatError(
            f"{path}: {len(data)} bytes, an odd count: not 16-bit mono PCM, or truncated"
        )
    samples = (np.frombuffer(data, dtype=">i2").astype(np.float32) / np.float32(32768.0)).astype(np.float32)
    return samples, int(sample_rate_hz)


# --- C4Group -----------------------------------------------------------------------------

C4GROUP_GZIP_MAGIC = b"\x1e\x8c"
C4GROUP_ID = b"RedWolf Design GrpFolder"
C4GROUP_HEADER_SIZE = 204
C4GROUP_ENTRY_SIZE = 316
_C4_HEADER = struct.Struct("<28siii164x")
# file name, Packed, ChildGroup, Size, reserved, Offset, reserved, reserved (u8), reserved (u32), Executable, reserved
_C4_ENTRY = struct.Struct("<260siiiiiiBIB26x")
assert _C4_HEADER.size == C4GROUP_HEADER_SIZE and _C4_ENTRY.size == C4GROUP_ENTRY_SIZE


def c4group_scramble(buffer: bytes) -> bytes:
    """OpenClonk's ``MemScramble`` (XOR 237, then swap bytes i and i+2 every 3 bytes): its own inverse."""
    out = bytearray(b ^ 237 for b in buffer)
    for i in range(0, len(out) - 2, 3):
        out[i], out[i + 2] = out[i + 2], out[i]
    return bytes(out)


def _parse_group(path: Path, data: bytes, start: int, end: int, prefix: str, out: dict[str, bytes], depth: int) -> None:
    where = f"group {prefix.rstrip('/') or '(root)'!r}"
    if depth > 64:
        raise RecordingFormatError(f"{path}: {where} is nested more than 64 groups deep")
    if end - start < C4GROUP_HEADER_SIZE:
        raise RecordingFormatError(
            f"{path}: {where} at offset {start} is truncated: {end - start} bytes, "
            f"less than its {C4GROUP_HEADER_SIZE}-byte header"
        )
    header = c4group_scramble(data[start : start + C4GROUP_HEADER_SIZE])
    group_id, ver1, ver2, n_entries = _C4_HEADER.unpack(header)
    group_id = group_id.split(b"\x00", 1)[0]
    if group_id != C4GROUP_ID:
        raise RecordingFormatError(
            f"{path}: {where} at offset {start} has no C4Group header (its unscrambled id is "
            f"{group_id[:24]!r}, not {C4GROUP_ID.decode()!r})"
        )
    if ver1 != 1 or ver2 > 2:
        raise RecordingFormatError(f"{path}: {where} has C4Group version {ver1}.{ver2} (this reader knows 1.0-1.2)")
    if n_entries < 0:
        raise RecordingFormatError(f"{path}: {where} declares {n_entries} entries")
    table_end = start + C4GROUP_HEADER_SIZE + n_entries * C4GROUP_ENTRY_SIZE
    if table_end > end:
        raise RecordingFormatError(
            f"{path}: {where} is truncated in its entry table: {n_entries} entries of {C4GROUP_ENTRY_SIZE} bytes "
            f"need {table_end - start - C4GROUP_HEADER_SIZE} bytes after the header, {end - start - C4GROUP_HEADER_SIZE} are there"
        )
    seen: set[str] = set()
    for k in range(n_entries):
        offset_k = start + C4GROUP_HEADER_SIZE + k * C4GROUP_ENTRY_SIZE
        raw_name, packed, child, size, _r1, offset, _r2, _r3, _r4, _exe = _C4_ENTRY.unpack_from(data, offset_k)
        if b"\x00" not in raw_name:
            raise RecordingFormatError(f"{path}: entry {k} of {where} has an unterminated file name")
        name = raw_name.split(b"\x00", 1)[0].decode("utf-8", errors="replace")
        if not name or "/" in name or "\\" in name or name in (".", ".."):
            raise RecordingFormatError(f"{path}: entry {k} of {where} has the file name {name!r}")
        if name.lower() in seen:
            raise RecordingFormatError(f"{path}: {where} holds {name!r} twice")
        seen.add(name.lower())
        if size < 0 or offset < 0 or table_end + offset + size > end:
            raise RecordingFormatError(
                f"{path}: entry {name!r} of {where} (offset {offset}, size {size}) runs past the end of its group "
                f"({end - table_end} bytes of data): truncated"
            )
        begin = table_end + offset
        if child:
            _parse_group(path, data, begin, begin + size, f"{prefix}{name}/", out, depth + 1)
        else:
            out[f"{prefix}{name}"] = bytes(data[begin : begin + size])


def parse_c4group(raw: bytes, *, source: str | os.PathLike = "<bytes>") -> dict[str, bytes]:
    """Parse an already gunzipped C4Group (header, entries, data) into ``{path: bytes}``."""
    out: dict[str, bytes] = {}
    _parse_group(Path(source), raw, 0, len(raw), "", out, 0)
    return out


def read_c4group(path: str | os.PathLike) -> dict[str, bytes]:
    """Read a packed C4Group file: every file in it, nested groups flattened as ``"Group.ocg/name"``.

    A child group itself is not an entry of the result, only the files inside it; an empty
    child group leaves no trace.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise RecordingFormatError(f"{path}: cannot read the file ({exc.strerror or exc})") from exc
    if data[:2] != C4GROUP_GZIP_MAGIC:
        hint = " (a plain gzip file, not a C4Group)" if data[:2] == b"\x1f\x8b" else ""
        raise RecordingFormatError(
            f"{path}: not a packed C4Group: it starts with {data[:2].hex(' ')}, not 1e 8c{hint}"
        )
    decomp = zlib.decompressobj(wbits=16 + zlib.MAX_WBITS)
    try:
        raw = decomp.decompress(b"\x1f\x8b" + data[2:])
    except zlib.error as exc:
        raise RecordingFormatError(f"{path}: the gzip stream is broken ({exc})") from exc
    if not decomp.eof:
        raise RecordingFormatError(f"{path}: the gzip stream is truncated (it ends before its end marker)")
    if decomp.unused_data:
        raise RecordingFormatError(f"{path}: {len(decomp.unused_data)} stray bytes after the gzip stream")
    out: dict[str, bytes] = {}
    _parse_group(path, raw, 0, len(raw), "", out, 0)
    return out
