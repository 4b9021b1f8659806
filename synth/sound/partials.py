"""Partials of a recording or a synthesized clip: spectrum and peak picking.

:func:`spectrum_db` is the magnitude spectrum of a clip's attack (from its onset, Hann window);
:func:`pick_partials` finds its partials, the fundamental near an expected pitch first, as set by a
:class:`PeakPicking` config.  ``experiments/validation.py`` runs the same picking on FluidR3 recordings
and on synthesized strikes of modelled bars and compares the ratios f_k / f_1.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..config import check_int, check_range

__all__ = ["PeakPicking", "spectrum_db", "pick_partials"]


@dataclasses.dataclass(frozen=True)
class PeakPicking:
    """Partials of a spectrum: the fundamental near the expected pitch, then the peaks above it."""

    #: analysed length from the onset (Hann window)
    window_s: float = 0.6
    #: peaks at most this far below the spectrum's maximum (between f1 and max_freq_hz) count
    threshold_db: float = -45.0
    prominence_db: float = 10.0
    #: peaks closer than this (relative) to a stronger one are merged into it
    min_spacing: float = 0.1
    #: the fundamental is the strongest peak within this many cents of the expected pitch
    f1_search_cents: float = 100.0
    n_partials: int = 5
    max_freq_hz: float = 18_000.0

    def __post_init__(self) -> None:
        owner = "PeakPicking"
        check_range(owner, "window_s", self.window_s, low=0, low_inclusive=False)
        check_range(owner, "threshold_db", self.threshold_db, high=0)
        check_range(owner, "prominence_db", self.prominence_db, low=0)
        check_range(owner, "min_spacing", self.min_spacing, low=0, high=0.5)
        check_range(owner, "f1_search_cents", self.f1_search_cents, low=0, low_inclusive=False, high=1200)
        object.__setattr__(self, "n_partials", check_int(owner, "n_partials", self.n_partials, low=2))
        check_range(owner, "max_freq_hz", self.max_freq_hz, low=0, low_inclusive=False)


def spectrum_db(samples: np.ndarray, sample_rate_hz: float, *, window_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Magnitude spectrum (dB re its maximum) of ``window_s`` from the onset (first sample above 10 % of the peak),
    Hann window, zero-padded to 4x the next power of two."""
    x = np.asarray(samples, dtype=np.float64).ravel()
    if not len(x) or not np.any(x):
        raise ValueError("the clip is empty or silent")
    onset = int(np.argmax(np.abs(x) >= 0.1 * np.abs(x).max()))
    x = x[onset:onset + max(16, int(round(window_s * sample_rate_hz)))]
    n_fft = 4 * (1 << int(math.ceil(math.log2(len(x)))))
    magnitude = np.abs(np.fft.rfft(x * np.hanning(len(x)), n_fft))
    db = 20 * np.log10(magnitude / magnitude.max() + 1e-12)
    return np.fft.rfftfreq(n_fft, 1.0 / sample_rate_hz), db


def _interpolate_peak(freqs: np.ndarray, db: np.ndarray, i: int) -> float:
    if 0 < i < len(db) - 1:
        a, b, c = db[i - 1], db[i], db[i + 1]
        denom = a - 2 * b + c
        if denom < 0:
            return float(freqs[i] + 0.5 * (a - c) / denom * (freqs[1] - freqs[0]))
    return float(freqs[i])


def pick_partials(freqs: np.ndarray, db: np.ndarray, *, f1_guess_hz: float, peaks: PeakPicking) -> list[dict]:
    """The partials of a spectrum: ``[{hz, db, ratio}]`` by frequency, the fundamental first.

    The fundamental is the strongest peak (``scipy.signal.find_peaks``, prominence
    ``peaks.prominence_db``) within ``peaks.f1_search_cents`` of ``f1_guess_hz``; the others are the peaks
    above it (up to ``peaks.max_freq_hz``) at most ``-peaks.threshold_db`` below the strongest peak of
    that band, a peak within ``peaks.min_spacing`` (relative) of a stronger one merged into it, the
    first ``peaks.n_partials`` kept.  Frequencies are refined by parabolic interpolation.
    """
    from scipy.signal import find_peaks

    found, _ = find_peaks(db, prominence=peaks.prominence_db)
    if not len(found):
        raise ValueError("no spectral peak")
    span = 2 ** (peaks.f1_search_cents / 1200)
    near = [i for i in found if f1_guess_hz / span <= freqs[i] <= f1_guess_hz * span]
    if not near:
        raise ValueError(f"no spectral peak within {peaks.f1_search_cents:g} cents of {f1_guess_hz:.1f} Hz")
    f1_index = max(near, key=lambda i: db[i])
    band = [i for i in found if freqs[f1_index] < freqs[i] <= peaks.max_freq_hz]
    top = max([db[f1_index]] + [db[i] for i in band])
    candidates = [f1_index] + [i for i in band if db[i] >= top + peaks.threshold_db]
    kept: list[int] = []
    for i in sorted(candidates, key=lambda i: -db[i]):  # strongest first, so merging keeps the stronger
        if i == f1_index or all(abs(freqs[i] / freqs[j] - 1) > peaks.min_spacing for j in kept):
            kept.append(i)
    kept = sorted(set(kept), key=lambda i: freqs[i])
    kept = kept[kept.index(f1_index):][: peaks.n_partials]
    f1 = _interpolate_peak(freqs, db, f1_index)
    return [{"hz": (f := _interpolate_peak(freqs, db, i)), "db": float(db[i]), "ratio": f / f1} for i in kept]
