"""Real recordings: a CSV manifest of clips, dataset adapters, and the FluidR3 benchmark.

The manifest
------------
A CSV file whose first row names its columns.  ``path`` and ``label`` are required;
the other columns of :data:`MANIFEST_COLUMNS` are optional, any other column is an
error.  Paths are relative to the CSV's folder (absolute paths are kept as they
are).  Audio is read with soundfile (WAV, FLAC, OGG) or, for the audio track of a
video (MP4, M4A, MOV), with PyAV.  ``start_s``/``end_s`` select a segment (empty
cells: the start / the end of the file); ``group`` keeps related clips together
when a data set is split (a video, an object, an instrument).

Row numbers in error messages count the header as row 1, as a spreadsheet does.

Adapters
--------
:func:`greatest_hits_manifest` and :func:`physics101_manifest` write manifests for
The Greatest Hits (Owens et al., CVPR 2016) and Physics 101 (Wu et al., BMVC 2016)
where a user has those data sets; the folder layouts they expect are documented on
each function and in ``docs/realdata.md``.

The FluidR3 benchmark
---------------------
:func:`fluidr3_benchmark` extracts the one-shot recordings of struck instruments
from Debian's ``fluid-soundfont-gm`` SoundFont (FluidR3_GM.sf2, MIT licence) with
:mod:`recordings.soundfont`, and writes them as mono WAV files with a manifest labelled
``wood`` / ``metal`` / ``membrane`` (:data:`FLUIDR3_INSTRUMENTS`).

This module does not import torch (on the torch side torchaudio would resample).
"""

from __future__ import annotations

import collections
import csv
import dataclasses
import io
import math
import os
import re
from fractions import Fraction
from pathlib import Path
from typing import Callable, Iterable, Mapping, Sequence

import numpy as np
import soundfile

from synth.cache import atomic_write_bytes
from synth.errors import ConfigError
from synth.geometry.attributes import ATTRIBUTE_NAMES
from .soundfont import PERCUSSION_BANK, ReachedZone, SampleHeader, SoundFont, read_soundfont, stereo_stem

__all__ = [
    "ManifestError",
    "MANIFEST_COLUMNS",
    "REQUIRED_COLUMNS",
    "SOUNDFILE_SUFFIXES",
    "VIDEO_SUFFIXES",
    "RealClip",
    "ManifestReport",
    "load_manifest",
    "write_manifest",
    "read_clip_audio",
    "probe_audio",
    "greatest_hits_manifest",
    "GREATEST_HITS_AUDIO_SUFFIXES",
    "physics101_manifest",
    "PHYSICS101_VIDEO_NAMES",
    "StruckInstrument",
    "FLUIDR3_INSTRUMENTS",
    "FLUIDR3_LABELS",
    "FLUIDR3_DEFAULT_PATH",
    "SYNTHETIC_KIT_PROGRAMS",
    "fluidr3_benchmark",
]


class ManifestError(ConfigError):
    """A manifest, or one of its rows, cannot be used; the message names the file, row and column.

    Attributes
    ----------
    row : int or None
        Row number in the CSV (header = 1).
    column : str or None
    """

    def __init__(self, message: str, *, row: int | None = None, column: str | None = None):
        super().__init__(message)
        self.row = row
        self.column = column


# --- the manifest's columns: the one place where they are defined ----------------------

#: Every column a manifest may have, in the order :func:`write_manifest` writes them,
#: with its meaning.  ``path`` and ``label`` are required.
MANIFEST_COLUMNS: dict[str, str] = {
    "path": "audio file (WAV, FLAC, OGG, or a video's audio track: MP4, M4A, MOV), relative to the CSV",
    "label": "class label, a non-empty string (e.g. a material)",
    "start_s": "start of the segment in seconds, >= 0 (empty: the start of the file)",
    "end_s": "end of the segment in seconds, > start_s (empty: the end of the file)",
    "group": "clips that must stay on one side of a train/test split (video, object, instrument)",
    "looped": "1 if a SoundFont loops the recording, i.e. its natural decay is cut short; else 0",
    "source": "where the clip comes from: a recording chain (realdata build's source names) or free text (data set, preset, scenario)",
    "object": "what was struck, in words (realdata build: from the source's label table)",
    "origin": "the file, archive member or SoundFont preset and sample(s) inside the source the clip was read from",
    "sample_name": "name of the SoundFont sample header(s) the clip was extracted from",
    "root_key": "MIDI key of the recorded pitch (the zone's overriding root key, else the sample's original pitch)",
    "sample_rate_hz": "sample rate of the file in Hz, > 0 (informative; the file's own rate is used)",
    "duration_s": "length of the clip in seconds, >= 0 (informative)",
    "onset_s": "annotated time of the event (hit) in the file, in seconds",
    "action": "annotated action (The Greatest Hits: hit or scratch)",
    "video": "a video file (MP4, MOV) whose frames are the clip's visual input, relative to the CSV (often the file "
             "of 'path'); the segment start_s..end_s applies to it too",
    "background": "an image (PNG, JPEG) or video of the empty scene behind 'video' (a clean plate), relative to the "
                  "CSV: it primes the background subtraction of silhouettes (recordings/silhouettes.py)",
    **{name: "the shape attribute of the struck object, 0 or 1 (training the attributes task on real clips)"
       for name in ATTRIBUTE_NAMES},
}
REQUIRED_COLUMNS = ("path", "label")
# Columns held in RealClip's own fields (the others go to RealClip.extra).
_CLIP_FIELD_COLUMNS = ("path", "label", "start_s", "end_s", "group")

#: Files read with soundfile, and files whose first audio stream is read with PyAV.
SOUNDFILE_SUFFIXES = (".wav", ".flac", ".ogg")
VIDEO_SUFFIXES = (".mp4", ".m4a", ".mov")

# Tolerance on end_s beyond the end of the audio: container durations of compressed
# audio are rounded to codec frames (1024 samples of AAC = 23 ms at 44.1 kHz).
_END_TOLERANCE_S = 0.05


def _number(text: str, *, integer: bool = False) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise ValueError("not finite")
    if integer and value != int(value):
        raise ValueError("not an integer")
    return value


def _check_nonnegative(text: str) -> str:
    if _number(text) < 0:
        raise ValueError("must be >= 0")
    return text


def _check_positive(text: str) -> str:
    if _number(text) <= 0:
        raise ValueError("must be > 0")
    return text


def _check_key(text: str) -> str:
    if not 0 <= _number(text, integer=True) <= 255:
        raise ValueError("must be an integer in 0..255")
    return text


def _check_finite(text: str) -> str:
    _number(text)
    return text


def _check_bit(text: str) -> str:
    if text not in ("0", "1"):
        raise ValueError("must be 0 or 1")
    return text


#: Checks of the optional informative columns (non-empty cells only).
_EXTRA_COLUMN_CHECKS: dict[str, Callable[[str], str]] = {
    "root_key": _check_key,
    "sample_rate_hz": _check_positive,
    "duration_s": _check_nonnegative,
    "onset_s": _check_finite,
    **{name: _check_bit for name in ATTRIBUTE_NAMES},
}


@dataclasses.dataclass(frozen=True)
class RealClip:
    """One real recording (or a segment of one) and its label.

    Attributes
    ----------
    path : Path
        The audio file (made absolute against the manifest's folder by :func:`load_manifest`).
    label : str
    start_s : float >= 0
        Start of the segment in seconds.
    end_s : float > start_s, or None
        End of the segment in seconds; None = the end of the file.
    group : str or None
        Split group (video, object, instrument).
    row : int or None
        Row of the manifest it was read from (header = 1).
    looped : bool
        True if its decay is cut short by a SoundFont loop (FluidR3 benchmark).
    manifest_path : Path or None
        The manifest it was read from, for error messages.
    extra : dict of str to str
        The other non-empty columns of :data:`MANIFEST_COLUMNS` (``source``, ``onset_s``, ...).
    """

    path: Path
    label: str
    start_s: float = 0.0
    end_s: float | None = None
    group: str | None = None
    row: int | None = None
    looped: bool = False
    manifest_path: Path | None = dataclasses.field(default=None, compare=False)
    extra: Mapping[str, str] = dataclasses.field(default_factory=dict, compare=False, hash=False)

    @property
    def duration_s(self) -> float | None:
        """``end_s - start_s``, or None when the clip runs to the end of its file."""
        return None if self.end_s is None else self.end_s - self.start_s

    def where(self) -> str:
        """``'manifest.csv, row 7'`` (or the audio path for a clip that is not from a manifest)."""
        if self.manifest_path is not None and self.row is not None:
            return f"{self.manifest_path}, row {self.row}"
        return str(self.path)


@dataclasses.dataclass(frozen=True)
class ManifestReport:
    """What a manifest holds (and, for a builder, what it left out and why).

    Attributes
    ----------
    csv_path : Path
    clips : tuple of RealClip
    skipped : dict of str to int
        Reason → number of clips (or files) left out.
    """

    csv_path: Path
    clips: tuple[RealClip, ...]
    skipped: dict[str, int] = dataclasses.field(default_factory=dict, hash=False)

    def counts_by_label(self) -> dict[str, int]:
        return dict(sorted(collections.Counter(c.label for c in self.clips).items()))

    def counts_by_group(self) -> dict[str, int]:
        return dict(sorted(collections.Counter(c.group or "" for c in self.clips).items()))

    def summary_lines(self, *, max_groups_listed: int = 25) -> list[str]:
        """Human-readable lines: totals per label, per group and the skipped counts.

        The groups of a label are listed one per line when there are at most
        ``max_groups_listed`` of them (a data set with a group per video has hundreds).
        """
        lines = [f"{self.csv_path}: {len(self.clips)} clips"]
        for label, count in self.counts_by_label().items():
            groups = collections.Counter(c.group or "" for c in self.clips if c.label == label)
            looped = sum(c.looped for c in self.clips if c.label == label)
            note = f" ({looped} looped)" if looped else ""
            lines.append(f"  {label}: {count}{note} in {len(groups)} groups")
            if len(groups) <= max_groups_listed:
                for group, n in sorted(groups.items()):
                    lines.append(f"    {group or '(no group)'}: {n}")
        for reason, count in self.skipped.items():
            lines.append(f"  left out: {count} {reason}")
        return lines


# --- reading and writing manifests -------------------------------------------------------


def load_manifest(csv_path: str | os.PathLike, *, check_audio: bool = True) -> list[RealClip]:
    """Read and validate a manifest; every problem names its row and column.

    Parameters
    ----------
    csv_path : path
        The CSV file (UTF-8, a BOM is allowed).
    check_audio : bool, default=True
        Also open every audio file's header (soundfile / PyAV) to check it is
        readable audio and that the segment lies inside it.  The samples are not
        decoded, so damage past the header shows only when a clip is read.

    Returns
    -------
    list of RealClip, in file order, with absolute paths.

    Raises
    ------
    FileNotFoundError
        If ``csv_path`` does not exist.
    ManifestError
        For an empty file, a missing required column, an unknown or repeated column
        (naming the allowed ones), and per row: a missing or unsupported audio file,
        an empty label, a bad number, ``start_s >= end_s`` ('empty segment'), or audio
        that cannot be read.
    """
    csv_path = Path(csv_path)
    if not csv_path.is_file():
        raise FileNotFoundError(f"manifest not found: {csv_path}")
    base = csv_path.parent
    with csv_path.open("r", encoding="utf-8-sig", newline="") as handle:
        try:
            records = list(csv.reader(handle))
        except (csv.Error, UnicodeDecodeError) as exc:
            raise ManifestError(f"{csv_path}: not a readable CSV file: {exc}") from exc
    if not records or not any(cell.strip() for cell in records[0]):
        raise ManifestError(f"{csv_path}: empty manifest (the first row must name the columns)", row=1)
    header = [cell.strip() for cell in records[0]]
    _check_header(csv_path, header)

    clips = []
    for row_number, record in enumerate(records[1:], start=2):
        if not any(cell.strip() for cell in record):
            continue  # blank line
        if len(record) != len(header):
            raise ManifestError(
                f"{csv_path}, row {row_number}: {len(record)} cells, but the header has {len(header)} columns",
                row=row_number,
            )
        values = {name: cell.strip() for name, cell in zip(header, record)}
        clip = _parse_row(csv_path, base, row_number, values)
        if check_audio:
            _check_clip_audio(clip)
        clips.append(clip)
    return clips


def _check_header(csv_path: Path, header: list[str]) -> None:
    allowed = ", ".join(MANIFEST_COLUMNS)
    repeated = sorted({name for name in header if header.count(name) > 1})
    if repeated:
        raise ManifestError(f"{csv_path}, row 1: repeated column(s) {', '.join(map(repr, repeated))}", row=1)
    unknown = [name for name in header if name not in MANIFEST_COLUMNS]
    if unknown:
        raise ManifestError(
            f"{csv_path}, row 1: unknown column(s) {', '.join(map(repr, unknown))}; allowed columns: {allowed}",
            row=1,
            column=unknown[0],
        )
    missing = [name for name in REQUIRED_COLUMNS if name not in header]
    if missing:
        raise ManifestError(
            f"{csv_path}, row 1: missing required column(s) {', '.join(map(repr, missing))}; allowed columns: {allowed}",
            row=1,
            column=missing[0],
        )


def _parse_row(csv_path: Path, base: Path, row: int, values: dict[str, str]) -> RealClip:
    def fail(column: str, problem: str) -> ManifestError:
        return ManifestError(f"{csv_path}, row {row}, column '{column}': {problem}", row=row, column=column)

    if not values["path"]:
        raise fail("path", "empty path")
    path = base / values["path"]
    suffix = path.suffix.lower()
    if suffix not in SOUNDFILE_SUFFIXES + VIDEO_SUFFIXES:
        raise fail(
            "path",
            f"unsupported audio format {suffix or '(no suffix)'!r} of {values['path']!r}; "
            f"supported: {', '.join(SOUNDFILE_SUFFIXES + VIDEO_SUFFIXES)}",
        )
    if not path.is_file():
        raise fail("path", f"audio file not found: {values['path']!r} (looked for {path})")
    if not values["label"]:
        raise fail("label", "empty label")

    def seconds(column: str) -> float | None:
        text = values.get(column, "")
        if not text:
            return None
        try:
            value = _number(text)
        except ValueError:
            raise fail(column, f"not a finite number of seconds: {text!r}") from None
        if value < 0:
            raise fail(column, f"must be >= 0 s; got {text!r}")
        return value

    start_s, end_s = seconds("start_s"), seconds("end_s")
    if start_s is not None and end_s is not None and start_s >= end_s:
        raise fail("end_s", f"empty segment: start_s={start_s:g} s is not before end_s={end_s:g} s")
    if end_s == 0.0:
        raise fail("end_s", "empty segment: end_s is 0 s")

    looped_text = values.get("looped", "").lower()
    if looped_text not in ("", "0", "1", "true", "false"):
        raise fail("looped", f"must be 0 or 1; got {values['looped']!r}")

    extra = {}
    if values.get("video"):
        video = base / values["video"]
        if video.suffix.lower() not in (".mp4", ".mov"):
            raise fail("video", f"unsupported video format {video.suffix or '(no suffix)'!r} of {values['video']!r}; "
                                "supported: .mp4, .mov")
        if not video.is_file():
            raise fail("video", f"video file not found: {values['video']!r} (looked for {video})")
        extra["video"] = str(video.resolve())
    if values.get("background"):
        plate = base / values["background"]
        if plate.suffix.lower() not in (".png", ".jpg", ".jpeg", ".mp4", ".mov"):
            raise fail("background", f"unsupported format {plate.suffix or '(no suffix)'!r} of "
                                     f"{values['background']!r}; supported: .png, .jpg, .jpeg, .mp4, .mov")
        if not plate.is_file():
            raise fail("background", f"file not found: {values['background']!r} (looked for {plate})")
        extra["background"] = str(plate.resolve())
    for column, text in values.items():
        if column in _CLIP_FIELD_COLUMNS or column in ("looped", "video", "background") or not text:
            continue
        check = _EXTRA_COLUMN_CHECKS.get(column)
        if check is not None:
            try:
                check(text)
            except ValueError as exc:
                raise fail(column, f"{exc}; got {text!r}") from None
        extra[column] = text

    return RealClip(
        path=path.resolve(),
        label=values["label"],
        start_s=start_s or 0.0,
        end_s=end_s,
        group=values.get("group") or None,
        row=row,
        looped=looped_text in ("1", "true"),
        manifest_path=csv_path,
        extra=extra,
    )


def _check_clip_audio(clip: RealClip) -> None:
    where = clip.where()
    try:
        duration_s, _, _ = probe_audio(clip.path)
    except Exception as exc:  # soundfile / PyAV raise many types for broken files
        raise ManifestError(
            f"{where}, column 'path': unreadable or corrupt audio {clip.path.name!r}: {exc}",
            row=clip.row,
            column="path",
        ) from exc
    if duration_s is None:
        return
    if clip.start_s >= duration_s:
        raise ManifestError(
            f"{where}, column 'start_s': empty segment: it starts at {clip.start_s:g} s, "
            f"but {clip.path.name!r} is {duration_s:.3f} s long",
            row=clip.row,
            column="start_s",
        )
    if clip.end_s is not None and clip.end_s > duration_s + _END_TOLERANCE_S:
        raise ManifestError(
            f"{where}, column 'end_s': the segment ends at {clip.end_s:g} s, after the end of "
            f"{clip.path.name!r} ({duration_s:.3f} s)",
            row=clip.row,
            column="end_s",
        )


def write_manifest(csv_path: str | os.PathLike, clips: Iterable[RealClip]) -> Path:
    """Write ``clips`` as a manifest (atomically: a temporary file, then a rename).

    Paths are written relative to the CSV's folder with ``/`` separators.  The
    columns are ``path,label`` plus every optional column that some clip uses, in
    the order of :data:`MANIFEST_COLUMNS`; ``extra`` keys must be columns of it.
    """
    csv_path = Path(csv_path)
    base = csv_path.parent.resolve()
    rows = []
    for clip in clips:
        unknown = [key for key in clip.extra if key not in MANIFEST_COLUMNS]
        if unknown:
            raise ManifestError(
                f"{csv_path}: clip {clip.path} has unknown column(s) {unknown}; allowed: {', '.join(MANIFEST_COLUMNS)}"
            )
        for key in clip.extra:
            if key in _CLIP_FIELD_COLUMNS:
                raise ManifestError(f"{csv_path}: clip {clip.path}: '{key}' is a field of RealClip, not an extra column")
        row = {
            "path": Path(os.path.relpath(Path(clip.path).resolve(), base)).as_posix(),
            "label": clip.label,
            "start_s": _format_seconds(clip.start_s) if clip.start_s else "",
            "end_s": _format_seconds(clip.end_s) if clip.end_s is not None else "",
            "group": clip.group or "",
        }
        if clip.looped or "looped" in clip.extra:
            row["looped"] = "1" if clip.looped else "0"
        row.update({k: v for k, v in clip.extra.items() if k != "looped"})
        for column in ("video", "background"):
            if clip.extra.get(column):
                row[column] = Path(os.path.relpath(Path(clip.extra[column]).resolve(), base)).as_posix()
        rows.append(row)
    used = {key for row in rows for key, value in row.items() if value != ""}
    if any("looped" in row for row in rows):
        used.add("looped")
    columns = [name for name in MANIFEST_COLUMNS if name in REQUIRED_COLUMNS or name in used]
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(columns)
    for row in rows:
        writer.writerow([row.get(name, "0" if name == "looped" else "") for name in columns])
    return atomic_write_bytes(csv_path, buffer.getvalue().encode("utf-8"))


def _format_seconds(value: float) -> str:
    return f"{value:.6f}".rstrip("0").rstrip(".") or "0"


# --- reading audio -----------------------------------------------------------------------


def probe_audio(path: str | os.PathLike) -> tuple[float | None, int, int]:
    """``(duration_s, sample_rate_hz, n_channels)`` of an audio file or a video's first audio stream.

    Only headers are read.  ``duration_s`` is None if a video container does not say.
    Raises whatever soundfile / PyAV raise for unreadable files, and ValueError for a
    video without an audio stream or an unsupported suffix.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix in SOUNDFILE_SUFFIXES:
        info = soundfile.info(str(path))
        return info.frames / info.samplerate, int(info.samplerate), int(info.channels)
    if suffix in VIDEO_SUFFIXES:
        import av

        with av.open(str(path)) as container:
            stream = _audio_stream(container, path)
            rate = int(stream.codec_context.sample_rate or stream.rate)
            n_channels = len(stream.codec_context.layout.channels)
            if stream.duration is not None and stream.time_base is not None:
                duration = float(stream.duration * stream.time_base)
            elif container.duration is not None:
                duration = container.duration / 1_000_000  # AV_TIME_BASE
            else:
                duration = None
            return duration, rate, n_channels
    raise ValueError(f"unsupported audio format {suffix!r}; supported: {', '.join(SOUNDFILE_SUFFIXES + VIDEO_SUFFIXES)}")


def _audio_stream(container, path: Path):
    streams = list(container.streams.audio)
    if not streams:
        raise ValueError(f"{path.name} has no audio stream")
    return streams[0]


def read_clip_audio(clip: RealClip, *, sample_rate_hz: int | None = None) -> tuple[np.ndarray, int]:
    """The clip's samples, mixed to mono.

    Parameters
    ----------
    clip : RealClip
    sample_rate_hz : int > 0, optional
        Resample to this rate with ``scipy.signal.resample_poly`` (polyphase,
        Kaiser-windowed anti-aliasing); default: the file's own rate.

    Returns
    -------
    samples : ndarray of float32, shape (n,)
        Mean of the channels, nominally in [-1, 1].  A segment reaching past the end
        of the file is cut at the end.
    sample_rate_hz : int

    Raises
    ------
    ManifestError
        If the file cannot be read (naming the manifest row) or the segment is empty.
    """
    if sample_rate_hz is not None and (
        isinstance(sample_rate_hz, bool) or int(sample_rate_hz) != sample_rate_hz or sample_rate_hz <= 0
    ):
        raise ConfigError(f"'sample_rate_hz' must be a positive integer number of Hz; got {sample_rate_hz!r}")
    where = clip.where()
    suffix = clip.path.suffix.lower()
    try:
        if suffix in SOUNDFILE_SUFFIXES:
            samples, rate = _read_soundfile(clip.path, clip.start_s, clip.end_s)
        elif suffix in VIDEO_SUFFIXES:
            samples, rate = _read_av(clip.path, clip.start_s, clip.end_s)
        else:
            raise ValueError(f"unsupported audio format {suffix!r}")
    except ManifestError:
        raise
    except Exception as exc:
        raise ManifestError(f"{where}: cannot read audio {clip.path}: {exc}", row=clip.row, column="path") from exc
    if samples.size == 0:
        end = "the end" if clip.end_s is None else f"{clip.end_s:g} s"
        raise ManifestError(
            f"{where}: empty segment: no samples between {clip.start_s:g} s and {end} in {clip.path.name!r}",
            row=clip.row,
            column="start_s",
        )
    if sample_rate_hz is not None and int(sample_rate_hz) != rate:
        samples, rate = _resample(samples, rate, int(sample_rate_hz)), int(sample_rate_hz)
    return samples, rate


def _read_soundfile(path: Path, start_s: float, end_s: float | None) -> tuple[np.ndarray, int]:
    with soundfile.SoundFile(str(path)) as handle:
        rate = int(handle.samplerate)
        first = min(int(round(start_s * rate)), handle.frames)
        last = handle.frames if end_s is None else min(int(round(end_s * rate)), handle.frames)
        handle.seek(first)
        data = handle.read(max(last - first, 0), dtype="float32", always_2d=True)
    return data.mean(axis=1, dtype=np.float32).astype(np.float32), rate


def _frame_to_float(frame) -> np.ndarray:
    """A decoded PyAV AudioFrame as float32 of shape (n_samples, n_channels)."""
    array = frame.to_ndarray()
    n_channels = len(frame.layout.channels)
    if frame.format.is_planar:
        array = array.T
    else:
        array = array.reshape(-1, n_channels)
    if array.dtype == np.int16:
        return array.astype(np.float32) / np.float32(2**15)
    if array.dtype == np.int32:
        return (array / 2.0**31).astype(np.float32)
    if array.dtype == np.uint8:
        return (array.astype(np.float32) - 128.0) / np.float32(128.0)
    return array.astype(np.float32)


def _read_av(path: Path, start_s: float, end_s: float | None) -> tuple[np.ndarray, int]:
    """Decode the first audio stream of a video between ``start_s`` and ``end_s``.

    Samples are placed by the decoded frames' presentation timestamps, so seeking
    to a packet before ``start_s`` does not shift the segment.
    """
    import av

    def decode(seek: bool):
        with av.open(str(path)) as container:
            stream = _audio_stream(container, path)
            rate = int(stream.codec_context.sample_rate or stream.rate)
            first = int(round(start_s * rate))
            last = None if end_s is None else int(round(end_s * rate))
            if seek and start_s > 0:
                container.seek(int(start_s / stream.time_base), stream=stream, backward=True, any_frame=False)
            pieces = []
            position = 0  # running sample count, used only without timestamps
            for frame in container.decode(stream):
                if frame.pts is None:
                    if seek and start_s > 0:
                        return None  # cannot place samples after a seek: start over from 0
                    frame_first = position
                else:
                    time_base = frame.time_base or stream.time_base
                    frame_first = int(round(float(frame.pts * time_base) * rate))
                data = _frame_to_float(frame)
                position = frame_first + len(data)
                if last is not None and frame_first >= last:
                    break
                lo = max(first - frame_first, 0)
                hi = len(data) if last is None else min(last - frame_first, len(data))
                if hi > lo:
                    pieces.append(data[lo:hi])
            if not pieces:
                return np.zeros(0, dtype=np.float32), rate
            samples = np.concatenate(pieces, axis=0)
            return samples.mean(axis=1, dtype=np.float32).astype(np.float32), rate

    result = decode(seek=True)
    if result is None:
        result = decode(seek=False)
    return result


def _resample(samples: np.ndarray, rate_in: int, rate_out: int) -> np.ndarray:
    from scipy.signal import resample_poly

    ratio = Fraction(rate_out, rate_in)
    return resample_poly(samples.astype(np.float64), ratio.numerator, ratio.denominator).astype(np.float32)


# --- The Greatest Hits -----------------------------------------------------------------

#: Audio of a Greatest Hits video, in order of preference (denoised before raw microphone).
GREATEST_HITS_AUDIO_SUFFIXES = ("_denoised.wav", "_mic.wav", "_denoised.mp4", "_mic.mp4")


def greatest_hits_manifest(
    root: str | os.PathLike,
    out_csv: str | os.PathLike,
    *,
    window_s: float = 0.5,
    lead_s: float = 0.05,
    actions: Sequence[str] = ("hit",),
    label_map: Mapping[str, str] | None = None,
) -> ManifestReport:
    """Write a manifest of clips cropped around each annotated hit of The Greatest Hits.

    Layout assumed (the released ``vis-data`` folder, searched recursively under
    ``root``): for each video ``ID`` (a time stamp such as ``2015-02-16-16-49-06``)

    - ``ID_times.txt``: one event per line, whitespace-separated
      ``time_s material action [reaction]`` (``None`` where unannotated), e.g.
      ``3.3120 wood hit static``;
    - its audio: the first of ``ID_denoised.wav``, ``ID_mic.wav``, ``ID_denoised.mp4``,
      ``ID_mic.mp4`` that exists.

    Parameters
    ----------
    root, out_csv : paths
    window_s : float > 0, default=0.5
        Length of each clip in seconds.
    lead_s : float in [0, window_s), default=0.05
        Seconds kept before the annotated time (annotations are placed to a video frame).
    actions : sequence of str, default=('hit',)
        Actions kept (scratches are continuous sounds, not impacts).
    label_map : mapping of str to str, optional
        Material → label; materials not in it are left out.  Default: the material itself.

    Returns
    -------
    ManifestReport
        Clips with ``group`` = video ID, ``onset_s`` and ``action``; ``skipped`` counts
        events without a material, of other actions, unmapped, or outside the audio.
    """
    root, out_csv = Path(root), Path(out_csv)
    if not root.is_dir():
        raise FileNotFoundError(f"The Greatest Hits folder not found: {root}")
    if not window_s > 0:
        raise ConfigError(f"'window_s' must be > 0 s; got {window_s!r}")
    if not 0 <= lead_s < window_s:
        raise ConfigError(f"'lead_s' must be in [0, window_s={window_s:g}) s; got {lead_s!r}")
    wanted_actions = {a.lower() for a in actions}
    annotation_files = sorted(root.rglob("*_times.txt"))
    if not annotation_files:
        raise ConfigError(f"{root}: no '*_times.txt' annotation files (is this The Greatest Hits' vis-data folder?)")

    clips: list[RealClip] = []
    skipped: collections.Counter[str] = collections.Counter()
    for times_path in annotation_files:
        video_id = times_path.name[: -len("_times.txt")]
        audio_path = next(
            (times_path.with_name(video_id + s) for s in GREATEST_HITS_AUDIO_SUFFIXES if times_path.with_name(video_id + s).is_file()),
            None,
        )
        if audio_path is None:
            skipped["videos without audio (no _denoised/_mic .wav/.mp4)"] += 1
            continue
        try:
            duration_s, _, _ = probe_audio(audio_path)
        except Exception as exc:
            raise ConfigError(f"{audio_path}: unreadable audio: {exc}") from exc
        for _line_number, time_s, material, action in _greatest_hits_events(times_path):
            if material is None:
                skipped["events without a material"] += 1
                continue
            if (action or "").lower() not in wanted_actions:
                skipped[f"events of other actions (kept: {', '.join(sorted(wanted_actions))})"] += 1
                continue
            label = material if label_map is None else label_map.get(material)
            if label is None:
                skipped["events of materials not in label_map"] += 1
                continue
            start_s = max(time_s - lead_s, 0.0)
            end_s = start_s + window_s
            if duration_s is not None:
                end_s = min(end_s, duration_s)
            if end_s - start_s < window_s / 2:
                skipped["events too close to the end of the audio"] += 1
                continue
            clips.append(
                RealClip(
                    path=audio_path.resolve(),
                    label=label,
                    start_s=round(start_s, 6),
                    end_s=round(end_s, 6),
                    group=video_id,
                    extra={"onset_s": _format_seconds(time_s), "action": action or "", "source": "greatest-hits"},
                )
            )
    write_manifest(out_csv, clips)
    return ManifestReport(out_csv, tuple(clips), dict(skipped))


def _greatest_hits_events(times_path: Path):
    """``(line number, time_s, material or None, action or None)`` for each annotation line."""
    with times_path.open("r", encoding="utf-8", errors="replace") as handle:
        for line_number, line in enumerate(handle, start=1):
            fields = line.split()
            if not fields or fields[0].startswith("#"):
                continue
            if len(fields) < 3:
                raise ConfigError(
                    f"{times_path}, line {line_number}: expected 'time material action [reaction]'; got {line.strip()!r}"
                )
            try:
                time_s = _number(fields[0])
            except ValueError:
                raise ConfigError(f"{times_path}, line {line_number}: time {fields[0]!r} is not a number of seconds") from None
            if time_s < 0:
                raise ConfigError(f"{times_path}, line {line_number}: negative time {fields[0]!r}")
            material = None if fields[1] == "None" else fields[1]
            action = None if fields[2] == "None" else fields[2]
            yield line_number, time_s, material, action


# --- Physics 101 --------------------------------------------------------------------------

#: Media of a Physics 101 trial, in order of preference: audio files, then these videos.
PHYSICS101_VIDEO_NAMES = ("Camera_1.mp4", "Camera_2.mp4", "Kinect_RGB_1.mp4")


def physics101_manifest(
    root: str | os.PathLike,
    out_csv: str | os.PathLike,
    *,
    scenarios: Sequence[str] | None = None,
    label_map: Mapping[str, str] | None = None,
) -> ManifestReport:
    """Write a manifest of Physics 101 trials labelled by material.

    Layout assumed (the released ``phys101`` archive): ``ROOT/scenarios`` or
    ``ROOT/phys101/scenarios``, then ``<scenario>/<material>/<object>/<trial>/``
    (e.g. ``scenarios/fall/wooden_block/0003/2_01/``) holding the trial's media.
    The clip of a trial is its first audio file (``*.wav``, ``*.flac``, ``*.ogg``, by
    name), else the first video with an audio track among ``Camera_1.mp4``,
    ``Camera_2.mp4``, ``Kinect_RGB_1.mp4``, then other ``*.mp4`` / ``*.mov``.
    Media directly in the object folder count as one trial.

    Parameters
    ----------
    root, out_csv : paths
    scenarios : sequence of str, optional
        Scenario folders to keep (e.g. ``('fall',)``); default: all.
    label_map : mapping of str to str, optional
        Material folder → label; materials not in it are left out.  Default: the folder name.

    Returns
    -------
    ManifestReport
        Clips with ``group`` = ``material/object`` (one physical object) and
        ``source`` = ``physics101/<scenario>``; ``skipped`` counts trials without audio.
    """
    root, out_csv = Path(root), Path(out_csv)
    scenarios_dir = next((d for d in (root / "scenarios", root / "phys101" / "scenarios") if d.is_dir()), None)
    if scenarios_dir is None:
        if not root.is_dir():
            raise FileNotFoundError(f"Physics 101 folder not found: {root}")
        raise ConfigError(f"{root}: no 'scenarios' folder (expected ROOT/scenarios or ROOT/phys101/scenarios)")
    available = sorted(d.name for d in scenarios_dir.iterdir() if d.is_dir())
    if scenarios is not None:
        unknown = sorted(set(scenarios) - set(available))
        if unknown:
            raise ConfigError(f"{scenarios_dir}: no scenario(s) {unknown}; available: {', '.join(available)}")
    chosen = available if scenarios is None else sorted(scenarios)

    clips: list[RealClip] = []
    skipped: collections.Counter[str] = collections.Counter()
    for scenario in chosen:
        for material_dir in sorted(d for d in (scenarios_dir / scenario).iterdir() if d.is_dir()):
            label = material_dir.name if label_map is None else label_map.get(material_dir.name)
            for object_dir in sorted(d for d in material_dir.iterdir() if d.is_dir()):
                trial_dirs = [object_dir] + sorted(p.parent for p in object_dir.rglob("*") if p.is_file() and p.parent != object_dir)
                for trial_dir in sorted(set(trial_dirs)):
                    media = _physics101_media(trial_dir)
                    if media is None:
                        if trial_dir != object_dir:
                            skipped["trials without an audio file or a video with an audio track"] += 1
                        continue
                    if label is None:
                        skipped["trials of materials not in label_map"] += 1
                        continue
                    clips.append(
                        RealClip(
                            path=media.resolve(),
                            label=label,
                            group=f"{material_dir.name}/{object_dir.name}",
                            extra={"source": f"physics101/{scenario}"},
                        )
                    )
    write_manifest(out_csv, clips)
    return ManifestReport(out_csv, tuple(clips), dict(skipped))


def _physics101_media(trial_dir: Path) -> Path | None:
    files = sorted(p for p in trial_dir.iterdir() if p.is_file())
    for candidate in files:
        if candidate.suffix.lower() in SOUNDFILE_SUFFIXES:
            return candidate
    by_name = {p.name: p for p in files}
    videos = [by_name[n] for n in PHYSICS101_VIDEO_NAMES if n in by_name]
    videos += [p for p in files if p.suffix.lower() in VIDEO_SUFFIXES and p not in videos]
    for video in videos:
        try:
            probe_audio(video)
        except Exception:
            continue  # no audio track (or unreadable): try the next video
        return video
    return None


# --- The FluidR3 benchmark ---------------------------------------------------------------

#: Where Debian's ``fluid-soundfont-gm`` package installs the SoundFont.
FLUIDR3_DEFAULT_PATH = Path("/usr/share/sounds/sf2/FluidR3_GM.sf2")

FLUIDR3_LABELS = ("wood", "metal", "membrane")

#: Bank-128 kits whose sounds are synthesized, not recorded drums (GS numbering):
#: they are not searched for percussion keys.
SYNTHETIC_KIT_PROGRAMS: dict[int, str] = {24: "Electronic", 25: "TR-808", 56: "SFX", 127: "CM-64/32L"}

#: Sample names (without the L/R mark) of recordings that are not strikes.
_NOT_STRUCK_SAMPLES = frozenset({"Brush Swirl"})  # a brush swept round the snare head


@dataclasses.dataclass(frozen=True)
class StruckInstrument:
    """A struck instrument in a General MIDI SoundFont and its material label.

    Attributes
    ----------
    group : str
        Manifest ``group`` (snake_case instrument name).
    label : {'wood', 'metal', 'membrane'}
    program : int or None
        Bank-0 GM program (0-based) for a melodic instrument.
    keys : tuple of int, optional
        GM percussion keys, searched in every recorded kit of bank 128 (all bank-128
        presets except :data:`SYNTHETIC_KIT_PROGRAMS`).
    """

    group: str
    label: str
    program: int | None = None
    keys: tuple[int, ...] = ()

    def __post_init__(self):
        if self.label not in FLUIDR3_LABELS:
            raise ConfigError(f"'label' of StruckInstrument must be one of {FLUIDR3_LABELS}; got {self.label!r}")
        if (self.program is None) == (not self.keys):
            raise ConfigError(f"StruckInstrument {self.group!r} needs either a bank-0 program or percussion keys")


#: What the benchmark extracts, in the order recordings are claimed: a recording reached
#: by several entries (High Agogo: program 113 and key 67) belongs to the first.
#: GM program numbers and percussion keys: General MIDI Level 1 (see recordings.soundfont).
FLUIDR3_INSTRUMENTS: tuple[StruckInstrument, ...] = (
    StruckInstrument("xylophone", "wood", program=13),
    StruckInstrument("marimba", "wood", program=12),
    StruckInstrument("woodblock", "wood", program=115),
    StruckInstrument("woodblock", "wood", keys=(76, 77)),  # Hi / Low Wood Block
    StruckInstrument("claves", "wood", keys=(75,)),
    StruckInstrument("glockenspiel", "metal", program=9),
    StruckInstrument("vibraphone", "metal", program=11),
    StruckInstrument("celesta", "metal", program=8),
    StruckInstrument("music_box", "metal", program=10),
    StruckInstrument("tubular_bells", "metal", program=14),
    StruckInstrument("steel_drum", "metal", program=114),
    StruckInstrument("agogo", "metal", program=113),
    StruckInstrument("agogo", "metal", keys=(67, 68)),  # High / Low Agogo
    StruckInstrument("cowbell", "metal", keys=(56,)),
    StruckInstrument("triangle", "metal", keys=(80, 81)),  # Mute / Open Triangle
    StruckInstrument("timpani", "membrane", program=47),
    StruckInstrument("toms", "membrane", keys=(41, 43, 45, 47, 48, 50)),
    StruckInstrument("congas", "membrane", keys=(62, 63, 64)),  # Mute Hi / Open Hi / Low Conga
    StruckInstrument("bongos", "membrane", keys=(60, 61)),
    StruckInstrument("snares", "membrane", keys=(38, 40)),  # Acoustic / Electric Snare
)

@dataclasses.dataclass
class _Recording:
    samples: tuple[SampleHeader, ...]  # one (mono) or a left/right pair
    instrument: StruckInstrument
    source: str
    root_key: int  # of the first zone that reached it


def fluidr3_benchmark(
    out_dir: str | os.PathLike,
    *,
    soundfont_path: str | os.PathLike = FLUIDR3_DEFAULT_PATH,
    include_looped: bool = False,
    instruments: Sequence[StruckInstrument] = FLUIDR3_INSTRUMENTS,
) -> ManifestReport:
    """Extract the struck-instrument recordings of a GM SoundFont into WAV clips and a manifest.

    For each entry of ``instruments``, every distinct recording reached through the
    preset's zones (all keys and velocity layers; for percussion keys, in every
    recorded kit) is written once as ``out_dir/clips/<label>-<group>-<name>-<index>.wav``
    (mono, 24-bit PCM, at the sample's own rate) and listed in ``out_dir/manifest.csv``
    with columns ``path,label,group,looped,source,sample_name,root_key,sample_rate_hz,duration_s``.

    A recording is one mono sample header, or the left and right halves of a stereo
    pair mixed to mono (their mean).  Pairs are found by ``sample_link`` or, where
    the file leaves links at 0 (FluidR3 does), by the L/R mark of the names
    (:meth:`SoundFont.stereo_partner`).  A recording is *looped* when any instrument
    zone in the file loops it (``sampleModes`` 1 or 3): the SoundFont's author looped
    it because the recording stops before the sound has died away.  Looped
    recordings are left out unless ``include_looped``; when kept they have ``looped=1``.

    Output is deterministic: recordings are sorted by label, group and sample index.

    Returns
    -------
    ManifestReport
        ``skipped`` holds the number of looped recordings left out.

    Raises
    ------
    FileNotFoundError
        If the SoundFont is missing (with the Debian package that provides it).
    SoundFontError
        If it cannot be parsed.
    """
    soundfont_path = Path(soundfont_path)
    if not soundfont_path.is_file():
        raise FileNotFoundError(
            f"SoundFont not found: {soundfont_path}; install Debian's fluid-soundfont-gm package "
            "(apt-get install fluid-soundfont-gm) or pass another GM SoundFont"
        )
    soundfont = read_soundfont(soundfont_path)
    recordings = _collect_recordings(soundfont, instruments)
    looped_samples = {
        zone.sample_index for instrument in soundfont.instruments for zone in instrument.zones if zone.looped
    }

    out_dir = Path(out_dir)
    clips_dir = out_dir / "clips"
    clips_dir.mkdir(parents=True, exist_ok=True)
    label_order = {label: i for i, label in enumerate(FLUIDR3_LABELS)}
    ordered = sorted(
        recordings.values(),
        key=lambda r: (label_order[r.instrument.label], r.instrument.group, r.samples[0].index),
    )
    clips = []
    n_looped_left_out = 0
    for recording in ordered:
        looped = any(s.index in looped_samples for s in recording.samples)
        if looped and not include_looped:
            n_looped_left_out += 1
            continue
        first = recording.samples[0]
        stem = stereo_stem(first.name) if len(recording.samples) == 2 else first.name
        name = f"{recording.instrument.label}-{recording.instrument.group}-{_slug(stem)}-{first.index:04d}.wav"
        pcm = np.mean([soundfont.sample_pcm(s) for s in recording.samples], axis=0, dtype=np.float64)
        buffer = io.BytesIO()
        soundfile.write(buffer, pcm, first.sample_rate_hz, format="WAV", subtype="PCM_24")
        atomic_write_bytes(clips_dir / name, buffer.getvalue())
        clips.append(
            RealClip(
                path=(clips_dir / name).resolve(),
                label=recording.instrument.label,
                group=recording.instrument.group,
                looped=looped,
                extra={
                    "looped": "1" if looped else "0",
                    "source": f"{soundfont_path.name}: {recording.source}",
                    "sample_name": " + ".join(s.name for s in recording.samples),
                    "root_key": str(recording.root_key),
                    "sample_rate_hz": str(first.sample_rate_hz),
                    "duration_s": _format_seconds(first.duration_s),
                },
            )
        )
    csv_path = write_manifest(out_dir / "manifest.csv", clips)
    skipped = {"looped recordings (decay cut short; --include-looped keeps them)": n_looped_left_out}
    return ManifestReport(csv_path, tuple(clips), skipped if not include_looped else {})


def _collect_recordings(soundfont: SoundFont, instruments: Sequence[StruckInstrument]) -> dict[tuple[int, ...], _Recording]:
    kits = [
        p for p in sorted(soundfont.presets, key=lambda p: p.program)
        if p.bank == PERCUSSION_BANK and p.program not in SYNTHETIC_KIT_PROGRAMS
    ]
    recordings: dict[tuple[int, ...], _Recording] = {}

    def claim(reached: ReachedZone, instrument: StruckInstrument, source: str) -> None:
        sample = reached.sample
        if sample.is_rom or sample.n_frames == 0:
            return
        partner = soundfont.stereo_partner(sample)
        pair = (sample,) if partner is None else tuple(sorted((sample, partner), key=lambda s: s.index))
        if stereo_stem(pair[0].name) in _NOT_STRUCK_SAMPLES:
            return
        key = tuple(s.index for s in pair)
        if key not in recordings:
            recordings[key] = _Recording(pair, instrument, source, reached.root_key)

    for instrument in instruments:
        if instrument.program is not None:
            try:
                preset = soundfont.preset(bank=0, program=instrument.program)
            except KeyError:
                continue  # a SoundFont without this program contributes nothing to it
            for reached in soundfont.zones_reached(preset):
                claim(reached, instrument, f"bank 0 program {preset.program} {preset.name}")
        for key in instrument.keys:
            for kit in kits:
                for reached in soundfont.zones_reached(kit, key=key):
                    claim(reached, instrument, f"bank {kit.bank} program {kit.program} {kit.name} key {key}")
    return recordings


def _slug(text: str, empty: str = "sample") -> str:
    return re.sub(r"[^a-z0-9]+", "_", text.lower().replace("#", "sharp")).strip("_") or empty
