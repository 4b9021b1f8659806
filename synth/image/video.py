"""Video files: frames and a mono audio track muxed into an mp4 (H.264 yuv420p + AAC) with PyAV."""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import numpy as np

from ..cache import atomic_write
from ..config import check_positive
from ..errors import RenderError

__all__ = ["AAC_SAMPLE_RATES_HZ", "write_video"]

#: Sampling rates the AAC encoder accepts (ISO/IEC 14496-3 sampling frequency index table).
AAC_SAMPLE_RATES_HZ = (96000, 88200, 64000, 48000, 44100, 32000, 24000, 22050, 16000, 12000, 11025, 8000, 7350)


def _fps_fraction(fps: float) -> Fraction:
    return Fraction(fps).limit_denominator(1001)


def write_video(path: str | Path, frames: np.ndarray, *, fps: float, audio: np.ndarray | None = None,
                sample_rate_hz: int | None = None, crf: int = 18) -> Path:
    """Write frames (and optionally a mono audio track) to an mp4: H.264 yuv420p + AAC, muxed with PyAV.

    Parameters
    ----------
    path : str or Path
        Output file (``.mp4``); parent folders are created.  Written to a temporary name in the same
        folder and renamed, so the file is either complete or absent.
    frames : (n_frames, height, width, 3) uint8
        RGB frames; height and width must be even (yuv420p halves the chroma resolution).
    fps : float > 0
        Frame rate (30 in the paper).
    audio : (n_samples,) float, optional
        Mono samples in [-1, 1] (for example ``synth.sound.audio.normalize_peak`` output); encoded as AAC.
        The streams are not trimmed to each other.
    sample_rate_hz : int, required with ``audio``
        One of :data:`AAC_SAMPLE_RATES_HZ`.
    crf : int in [0, 51], default=18
        x264 constant rate factor (lower = better quality, larger file).

    Returns
    -------
    Path
        ``path``.  All inputs are checked before anything is written.
    """
    import av

    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.shape[0] < 1:
        raise RenderError(f"'frames' must have shape (n_frames, height, width, 3) with n_frames >= 1; "
                          f"got {frames.shape}")
    if frames.dtype != np.uint8:
        raise RenderError(f"'frames' must be uint8; got {frames.dtype}")
    n_frames, height, width, _ = frames.shape
    if height % 2 or width % 2:
        raise RenderError(f"'frames' height and width must be even for H.264 yuv420p; got {height}x{width}")
    fps = check_positive("fps", fps, error=RenderError)
    if isinstance(crf, bool) or not isinstance(crf, (int, np.integer)) or not 0 <= crf <= 51:
        raise RenderError(f"'crf' must be an integer in [0, 51]; got {crf!r}")
    samples = None
    if audio is not None:
        samples = np.asarray(audio)
        if samples.ndim != 1 or samples.size == 0:
            raise RenderError(f"'audio' must be mono with shape (n_samples,), n_samples >= 1; got {samples.shape}")
        if not np.issubdtype(samples.dtype, np.floating):
            raise RenderError(f"'audio' must be floating point in [-1, 1]; got dtype {samples.dtype}")
        if not np.all(np.isfinite(samples)):
            raise RenderError("'audio' contains NaN or Inf")
        peak = float(np.max(np.abs(samples)))
        if peak > 1.0:
            raise RenderError(f"'audio' must lie in [-1, 1] (it would clip); peak |x| = {peak:.4g}; "
                              f"scale it, e.g. with synth.sound.audio.normalize_peak")
        samples = samples.astype(np.float32)
        if sample_rate_hz is None or isinstance(sample_rate_hz, bool) or int(sample_rate_hz) != sample_rate_hz \
                or int(sample_rate_hz) not in AAC_SAMPLE_RATES_HZ:
            raise RenderError(f"'sample_rate_hz' must be one of {AAC_SAMPLE_RATES_HZ} with 'audio'; "
                              f"got {sample_rate_hz!r}")
        sample_rate_hz = int(sample_rate_hz)
    elif sample_rate_hz is not None:
        raise RenderError("'sample_rate_hz' given without 'audio'")

    path = Path(path)
    with atomic_write(path, ".mp4.tmp") as tmp:
        with av.open(tmp, mode="w", format="mp4", options={"movflags": "+faststart"}) as container:
            video = container.add_stream("libx264", rate=_fps_fraction(fps))
            video.width, video.height, video.pix_fmt = width, height, "yuv420p"
            video.options = {"crf": str(int(crf))}
            sound = None
            if samples is not None:
                sound = container.add_stream("aac", rate=sample_rate_hz, layout="mono")
            for k in range(n_frames):
                frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(frames[k]), format="rgb24")
                container.mux(video.encode(frame))
            container.mux(video.encode(None))
            if sound is not None:
                block = 1024  # one AAC frame
                for start in range(0, samples.size, block):
                    chunk = samples[None, start:start + block]
                    frame = av.AudioFrame.from_ndarray(np.ascontiguousarray(chunk), format="fltp", layout="mono")
                    frame.sample_rate = sample_rate_hz
                    frame.time_base = Fraction(1, sample_rate_hz)
                    frame.pts = start
                    container.mux(sound.encode(frame))
                container.mux(sound.encode(None))
    return path
