"""Material calibration against a recording (Zhang et al. 2017, Sec. 4): partials, E/rho and damping fitted.

The paper tuned its material parameters by searching for those whose synthesized spectra matched recordings.
Here, for one recording of a struck object whose shape is known:

1. :func:`measure_partials` extracts the recording's partials: the frequency and the decay rate of each.
2. :func:`fit_frequency_scale` matches them to the model's modes (computed with the table's material) by a
   grid search over one frequency scale ``s``: modal frequencies scale as ``sqrt(E / rho)`` at fixed Poisson
   ratio and geometry, so the fitted ``E / rho`` is the table's times ``s**2``.  (Size trades against it:
   ``f ~ sqrt(E / rho) / L``, so with an unknown size the fitted value is ``E / rho`` at the size given.)
3. :func:`fit_damping` fits each damping model to the measured decay rates ``sigma_k`` (1/s, amplitude
   ``exp(-sigma t)``, so ``T60 = 3 ln 10 / sigma``):

   - ``rayleigh``: ``sigma = (alpha w^2 + beta) / 2`` (``C = alpha K + beta M``, the paper's model), least
     squares on the log residuals with ``alpha, beta >= 0`` (as the other two models);
   - ``loss_factor``: ``sigma = eta w / 2`` (one damping ratio ``zeta = eta / 2`` for every mode);
   - ``power_law``: ``zeta(f) = a (f / 1 kHz)^b``, a straight line in log-log (a fitted curve ``zeta(f)``).

   Each model's residual per partial is ``ln(sigma_fitted / sigma_measured)``; the best is the one with the
   smallest root-mean-square residual (:func:`best_damping_model`: a model with fewer parameters within 0.01 of
   it wins).

The same three models are what a material may use (``damping_model`` in ``configs/materials.yaml``,
:func:`synth.materials.damping_ratio`); :func:`fitted_material` turns a calibration into such a material.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Sequence

import numpy as np

from ..errors import AudioError
from ..materials import DAMPING_MODELS, Material, damping_ratio

__all__ = [
    "DAMPING_MODELS",
    "Partial",
    "DampingFit",
    "measure_partials",
    "fit_frequency_scale",
    "fit_damping",
    "decay_rates",
    "calibrate",
    "fitted_material",
    "best_damping_model",
    "material_damping",
]
_LN10 = math.log(10.0)


@dataclasses.dataclass(frozen=True)
class Partial:
    """One partial of a recording: frequency (Hz), decay rate (1/s), level (dB re the strongest), fit quality."""

    frequency_hz: float
    decay_per_s: float
    level_db: float
    fit_points: int
    fit_r2: float

    @property
    def t60_s(self) -> float:
        return 3.0 * _LN10 / self.decay_per_s


def _onset(x: np.ndarray) -> int:
    peak = float(np.max(np.abs(x), initial=0.0))
    if peak == 0:
        raise AudioError("the recording is silent")
    return int(np.argmax(np.abs(x) >= 0.1 * peak))


def measure_partials(
    samples: np.ndarray,
    sample_rate_hz: float,
    *,
    max_partials: int = 10,
    min_freq_hz: float = 50.0,
    max_freq_hz: float | None = None,
    threshold_db: float = -50.0,
    prominence_db: float = 10.0,
    window_s: float = 0.4,
    drop_db: float = 40.0,
    min_spacing: float = 0.0,
) -> list[Partial]:
    """The strongest partials of a struck recording, with their decay rates.

    Method: from the onset (the first sample above a tenth of the peak), the Hann-windowed spectrum of the first
    ``window_s`` (zero-padded 8x) gives the peaks at most ``threshold_db`` below the strongest and at least
    ``prominence_db`` prominent, at most ``max_partials`` of them (strongest first; with ``min_spacing`` > 0 a
    peak within ``min_spacing`` times its frequency of a stronger one is dropped, so that a cluster of beating
    peaks counts as one partial), their frequencies refined by parabolic
    interpolation of the dB spectrum.  Each partial's envelope is measured by complex demodulation: the
    signal times ``exp(-2 pi i f t)``, smoothed by a Hann window long enough (>= 2.5 / gap, at least 5 ms) to
    reject the nearest other partial ``gap`` Hz away; a straight line is fitted to the envelope in dB from its
    maximum until it has dropped ``drop_db`` or reaches 6 dB above the envelope's floor (its median over the
    last tenth of the file), and its slope gives the decay rate ``sigma = -slope ln(10) / 20``.

    Returns
    -------
    list of Partial, by frequency.  Partials whose envelope does not fall (or spans fewer than 5 points) are
    dropped.
    """
    from scipy.signal import find_peaks

    x = np.asarray(samples, dtype=np.float64)
    if x.ndim == 2:
        x = x.mean(axis=1)
    if x.ndim != 1 or len(x) < 64 or not np.all(np.isfinite(x)):
        raise AudioError(f"samples must be a finite mono signal of at least 64 samples; got shape {x.shape}")
    rate = float(sample_rate_hz)
    x = x[_onset(x):]
    top = min(max_freq_hz or 16_000.0, 0.45 * rate)
    n_window = max(64, min(len(x), int(window_s * rate)))
    n_fft = 1 << int(math.ceil(math.log2(8 * n_window)))
    spectrum = np.abs(np.fft.rfft(x[:n_window] * np.hanning(n_window), n_fft))
    freqs = np.fft.rfftfreq(n_fft, 1.0 / rate)
    db = 20 * np.log10(spectrum + 1e-12 * spectrum.max())
    band = (freqs >= min_freq_hz) & (freqs <= top)
    db_band = np.where(band, db, -np.inf)
    height = float(db_band.max()) + threshold_db
    spacing = max(1, int(2.0 * rate / n_window / (freqs[1] - freqs[0])))  # two main-lobe half-widths
    peaks, props = find_peaks(np.where(band, db, db[band].min()), height=height, prominence=prominence_db,
                              distance=spacing)
    if len(peaks) == 0:
        raise AudioError("no partial found in the recording's spectrum")
    strongest: list[int] = []
    for i in peaks[np.argsort(db[peaks])[::-1]]:
        if len(strongest) == max_partials:
            break
        if all(abs(freqs[i] - freqs[j]) > min_spacing * freqs[i] for j in strongest):
            strongest.append(int(i))
    located = []
    for i in sorted(strongest):
        a, b, c = db[i - 1], db[i], db[i + 1]
        offset = 0.5 * (a - c) / (a - 2 * b + c) if (a - 2 * b + c) != 0 else 0.0
        located.append((freqs[i] + offset * (freqs[1] - freqs[0]), float(b)))
    frequencies = np.array([f for f, _ in located])
    top_db = max(level for _, level in located)
    t = np.arange(len(x)) / rate
    partials = []
    for k, (f, level) in enumerate(located):
        others = np.delete(frequencies, k)
        gap = float(np.min(np.abs(others - f))) if len(others) else f
        gap = min(gap, f)
        n_smooth = max(int(0.005 * rate), int(2.5 / gap * rate)) | 1
        kernel = np.hanning(n_smooth + 2)[1:-1]
        kernel /= kernel.sum()
        envelope = np.abs(np.convolve(x * np.exp(-2j * np.pi * f * t), kernel, mode="same"))
        hop = max(1, int(0.002 * rate))
        env_db = 20 * np.log10(envelope[::hop] + 1e-300)
        times = t[::hop]
        start = int(np.argmax(env_db[: max(1, len(env_db) // 2)]))
        floor = float(np.median(env_db[-max(1, len(env_db) // 10):]))
        stop_level = max(env_db[start] - drop_db, floor + 6.0)
        below = np.nonzero(env_db[start:] < stop_level)[0]
        stop = start + (int(below[0]) if len(below) else len(env_db) - start)
        skip = start + int(math.ceil(n_smooth / 2 / hop))  # past the smoothing window's own rise
        if stop - skip < 5:
            continue
        tt, yy = times[skip:stop], env_db[skip:stop]
        slope, intercept = np.polyfit(tt, yy, 1)
        if slope >= 0:
            continue
        residual = yy - (slope * tt + intercept)
        r2 = 1.0 - float(np.sum(residual ** 2) / max(np.sum((yy - yy.mean()) ** 2), 1e-300))
        partials.append(Partial(float(f), float(-slope * _LN10 / 20.0), float(level - top_db), int(stop - skip), r2))
    if not partials:
        raise AudioError("no partial with a measurable decay in the recording")
    return partials


def fit_frequency_scale(measured_hz: Sequence[float], model_hz: Sequence[float], *, low: float = 0.2,
                        high: float = 5.0, max_error: float = 0.08) -> tuple[float, np.ndarray]:
    """The frequency scale ``s`` that best maps the model's modes onto the measured partials.

    A grid search over ``s`` in ``[low, high]`` (log-spaced, 0.05 % steps) scores each ``s`` by the mean over
    partials of the squared log distance to the nearest scaled mode, capped at ``max_error`` (a partial with
    no mode near it costs the same wherever it is); ``s`` is then refined as the geometric mean ratio of the
    matched pairs within the cap.  Returns ``s`` and, per partial, the index of its matched mode (-1: none).
    """
    f = np.log(np.asarray(measured_hz, dtype=np.float64))
    m = np.log(np.asarray(model_hz, dtype=np.float64))
    if f.size == 0 or m.size == 0:
        raise AudioError("frequency matching needs measured partials and model modes")
    scales = np.arange(math.log(low), math.log(high), 5e-4)
    distance = np.abs(f[None, :, None] - (m[None, None, :] + scales[:, None, None])).min(axis=2)
    cost = np.minimum(distance, max_error) ** 2
    best = float(scales[int(np.argmin(cost.mean(axis=1)))])
    nearest = np.abs(f[:, None] - (m[None, :] + best)).argmin(axis=1)
    matched = np.abs(f - m[nearest] - best) <= max_error
    if matched.any():
        best = float(np.mean(f[matched] - m[nearest[matched]]))
        nearest = np.abs(f[:, None] - (m[None, :] + best)).argmin(axis=1)
        matched = np.abs(f - m[nearest] - best) <= max_error
    return math.exp(best), np.where(matched, nearest, -1)


@dataclasses.dataclass(frozen=True)
class DampingFit:
    """A damping model fitted to decay rates: its parameters and the residual ``ln(fitted / measured)``."""

    model: str
    parameters: dict[str, float]
    residuals: np.ndarray

    @property
    def rms_residual(self) -> float:
        return float(np.sqrt(np.mean(self.residuals ** 2)))

    def to_json(self) -> dict[str, Any]:
        return {"parameters": self.parameters, "rms_log_residual": self.rms_residual,
                "residuals": [float(r) for r in self.residuals]}


def decay_rates(model: str, parameters: dict[str, float], frequency_hz: np.ndarray) -> np.ndarray:
    """Decay rates (1/s) of modes at ``frequency_hz`` under a damping model's parameters."""
    omega = 2 * np.pi * np.asarray(frequency_hz, dtype=np.float64)
    if model == "rayleigh":
        return 0.5 * (parameters["damping_stiffness_s"] * omega ** 2 + parameters["damping_mass_per_s"])
    if model == "loss_factor":
        return 0.5 * parameters["loss_factor"] * omega
    if model == "power_law":
        zeta = parameters["zeta_at_1khz"] * (omega / (2 * np.pi * 1000.0)) ** parameters["exponent"]
        return zeta * omega
    raise AudioError(f"unknown damping model {model!r}; choose from {', '.join(DAMPING_MODELS)}")


def _fit_rayleigh(omega: np.ndarray, sigma: np.ndarray) -> tuple[float, float]:
    """alpha, beta >= 0 minimizing the squared log residuals ln((alpha w^2 + beta) / 2 / sigma).

    Started from the non-negative least squares on relative errors (exact when the rates are Rayleigh), then
    refined by bounded nonlinear least squares in the scaled unknowns ``alpha w_ref^2 / 2`` and ``beta / 2``."""
    from scipy.optimize import least_squares, nnls

    design = np.stack([0.5 * omega ** 2, 0.5 * np.ones_like(omega)], axis=1) / sigma[:, None]
    (alpha, beta), _ = nnls(design, np.ones_like(sigma))
    w2 = float(np.median(omega) ** 2)
    floor = 1e-9 * float(np.median(sigma))
    start = np.maximum(np.array([0.5 * alpha * w2, 0.5 * beta]), floor)  # inside the bounds

    def residual(x: np.ndarray) -> np.ndarray:
        return np.log(np.maximum(x[0] * omega ** 2 / w2 + x[1], 1e-300) / sigma)

    if len(omega) >= 2:
        solution = least_squares(residual, start, bounds=(0.0, np.inf), x_scale=np.maximum(start, floor),
                                 xtol=1e-14, ftol=1e-14, gtol=1e-14)
        if np.sum(solution.fun ** 2) < np.sum(residual(start) ** 2):
            start = solution.x
    return float(2 * start[0] / w2), float(2 * start[1])


def fit_damping(frequency_hz: Sequence[float], decay_per_s: Sequence[float]) -> dict[str, DampingFit]:
    """Fit every damping model of :data:`DAMPING_MODELS` to measured decay rates (see the module docstring)."""
    f = np.asarray(frequency_hz, dtype=np.float64)
    sigma = np.asarray(decay_per_s, dtype=np.float64)
    if f.shape != sigma.shape or f.size == 0 or np.any(f <= 0) or np.any(sigma <= 0):
        raise AudioError("damping fits need positive frequencies and decay rates of equal length")
    omega = 2 * np.pi * f
    alpha, beta = _fit_rayleigh(omega, sigma)
    fits = {"rayleigh": {"damping_stiffness_s": float(alpha), "damping_mass_per_s": float(beta)},
            "loss_factor": {"loss_factor": float(np.exp(np.mean(np.log(2 * sigma / omega))))}}
    zeta = sigma / omega
    if f.size >= 2 and np.ptp(np.log(f)) > 0:
        b, log_a = np.polyfit(np.log(f / 1000.0), np.log(zeta), 1)
    else:
        b, log_a = 0.0, float(np.mean(np.log(zeta)))
    fits["power_law"] = {"zeta_at_1khz": float(np.exp(log_a)), "exponent": float(b)}
    out = {}
    for name, parameters in fits.items():
        fitted = decay_rates(name, parameters, f)
        with np.errstate(divide="ignore"):
            residuals = np.log(np.maximum(fitted, 1e-300) / sigma)
        out[name] = DampingFit(name, parameters, residuals)
    return out


def material_damping(material: Material) -> dict[str, Any]:
    """The damping model a material uses and its parameters, in :func:`decay_rates`' terms."""
    parameters = {
        "rayleigh": {"damping_stiffness_s": material.damping_stiffness_s, "damping_mass_per_s": material.damping_mass_per_s},
        "loss_factor": {"loss_factor": material.loss_factor},
        "power_law": {"zeta_at_1khz": material.damping_zeta_at_1khz, "exponent": material.damping_exponent},
    }[material.damping_model]
    return {"model": material.damping_model, "parameters": parameters}


def fitted_material(material: Material, result: dict[str, Any], model: str | None = None) -> Material:
    """``material`` with the E (at its density) and the damping model ``model`` (default: the best one) that
    :func:`calibrate` fitted in ``result``; the other models' parameters are set to their fits too."""
    model = model or result["best_damping_model"]
    if model not in DAMPING_MODELS:
        raise AudioError(f"unknown damping model {model!r}; choose from {', '.join(DAMPING_MODELS)}")
    fits = {name: result["damping_models"][name]["parameters"] for name in DAMPING_MODELS}
    return material.with_values(
        youngs_modulus_pa=result["fitted"]["e_over_rho"] * material.density_kg_m3,
        damping_model=model,
        damping_stiffness_s=fits["rayleigh"]["damping_stiffness_s"],
        damping_mass_per_s=fits["rayleigh"]["damping_mass_per_s"],
        loss_factor=fits["loss_factor"]["loss_factor"],
        damping_zeta_at_1khz=fits["power_law"]["zeta_at_1khz"],
        damping_exponent=float(np.clip(fits["power_law"]["exponent"], -3.0, 3.0)),
    )


def best_damping_model(fits: dict[str, DampingFit], *, tolerance: float = 0.01) -> str:
    """The model with the smallest RMS log residual, except that one with fewer parameters wins when its RMS is
    within ``tolerance`` of the smallest (``power_law`` with exponent 0 is ``loss_factor``: on rates with one
    loss factor both fit, and the simpler one is named)."""
    smallest = min(fit.rms_residual for fit in fits.values())
    close = [name for name, fit in fits.items() if fit.rms_residual <= smallest + tolerance]
    return min(close, key=lambda name: (len(fits[name].parameters), fits[name].rms_residual))


def calibrate(samples: np.ndarray, sample_rate_hz: float, model, **partial_options: Any) -> dict[str, Any]:
    """Calibrate ``model``'s material (a :class:`~synth.sound.modal.ModalModel` made with the table's values)
    against a recording; returns what ``audible-shapes calibrate --json`` prints.

    ``fitted`` holds ``e_over_rho`` (m^2/s^2) and the Rayleigh ``damping_stiffness_s``, ``damping_mass_per_s``;
    ``table`` the same keys for the material as tabulated (``table_damping``: the model the material uses and
    its parameters); ``partials`` per measured partial its measured and fitted frequency and decay rate
    (Rayleigh), the table's decay rate at that frequency (the material's own model), the matched mode and the
    T60s (``fitted_t60_s``: Rayleigh; ``fitted_t60_s_by_model``: each model); ``damping_models`` every model's
    parameters and residuals, and ``best_damping_model``.
    """
    partials = measure_partials(samples, sample_rate_hz, **partial_options)
    material = model.material
    measured_hz = np.array([p.frequency_hz for p in partials])
    measured_decay = np.array([p.decay_per_s for p in partials])
    scale, matched = fit_frequency_scale(measured_hz, model.frequencies_hz)
    fits = fit_damping(measured_hz, measured_decay)
    rayleigh = fits["rayleigh"].parameters
    table = {"e_over_rho": material.youngs_modulus_pa / material.density_kg_m3,
             "damping_stiffness_s": material.damping_stiffness_s, "damping_mass_per_s": material.damping_mass_per_s}
    omega = 2 * np.pi * measured_hz
    table_decay = damping_ratio(material, omega) * omega  # the material's own model (Rayleigh unless switched)
    fitted_decay = decay_rates("rayleigh", rayleigh, measured_hz)
    by_model = {name: 3 * _LN10 / decay_rates(name, fit.parameters, measured_hz) for name, fit in fits.items()}
    rows = []
    for k, p in enumerate(partials):
        mode = int(matched[k])
        rows.append({
            "measured_hz": p.frequency_hz, "measured_decay_per_s": p.decay_per_s,
            "fitted_hz": float(scale * model.frequencies_hz[mode]) if mode >= 0 else None,
            "fitted_decay_per_s": float(fitted_decay[k]), "table_decay_per_s": float(table_decay[k]),
            "table_hz": float(model.frequencies_hz[mode]) if mode >= 0 else None, "mode": mode,
            "level_db": p.level_db, "measured_t60_s": p.t60_s, "fitted_t60_s": float(3 * _LN10 / fitted_decay[k]),
            "fit_r2": p.fit_r2, "fitted_t60_s_by_model": {name: float(t60[k]) for name, t60 in by_model.items()},
            "table_t60_s": float(3 * _LN10 / table_decay[k]),
        })
    best = best_damping_model(fits)
    return {
        "fitted": {"e_over_rho": table["e_over_rho"] * scale ** 2, **rayleigh},
        "table": table,
        "table_damping": material_damping(material),
        "frequency_scale": scale,
        "matched_partials": int(np.sum(matched >= 0)),
        "partials": rows,
        "damping_models": {name: fit.to_json() for name, fit in fits.items()},
        "best_damping_model": best,
        "material": material.name,
        "size_m": model.size_m,
    }
