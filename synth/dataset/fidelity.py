"""What each fidelity knob costs in time and buys in accuracy: the measurements behind ``audible-shapes bench``
(:mod:`experiments.bench` writes the tables and plots).

For each knob in turn, with every other knob at the ``accurate`` preset, it times the stage the
knob affects and measures the error against the ``accurate`` reference on a fixed set of shapes
and scenes:

============ ========================== ================================================ ==========
stage        knobs                      error against the accurate reference             unit
============ ========================== ================================================ ==========
tets         tet_resolution, backend,   modal frequency error: mean over the first 10    %
                                        reference modes of |f - f_ref| / f_ref, modes
             tet_order                  matched by linear_sum_assignment on |log f/f_ref|
modes        mode_budget, max_freq_hz,  log-spectral distance of the clip (below)        dB
             sample_rate_hz
physics      time_step_s,               impact timing error: mean |t - t_ref| of the     ms
             hull_max_vertices
                                        first 5 impacts matched per body (strong ones:
                                        impulse >= 1 % of the clip's largest)
transfer     transfer                   transfer magnitude error: RMS over modes and     dB
                                        directions of 20 log10 |F| / |F_bem| after
                                        removing the mean offset (the tiers' units
                                        differ), directions within 20 dB of each mode's
                                        maximum
render       video_resolution,          image error: mean |I - I_ref| of the frames      % of 255
             video_fps                  upsampled (bilinear) to the reference size and
                                        held to the reference frame times, over the
                                        pixels an object covers in some reference frame
============ ========================== ================================================ ==========

Log-spectral distance: STFT power (Hann, 2048 samples at 48 kHz, hop 512) in dB, floored at
80 dB below the reference's peak, RMS over frequency bins, mean over frames; a clip at another
sample rate is resampled (``scipy.signal.resample_poly``) to the reference rate first, so what a
lower rate loses above its Nyquist frequency counts.

Scaling: the growth exponent ``k`` of ``time ~ x^k`` (least squares in log-log) against tet
count (the eigensolve), mode count, number of impacts and clip duration (synthesis) and number
of objects (a whole clip).

Timings are single-threaded (one BLAS thread) and exclude the on-disk caches (each timed computation runs
with ``cache=False``).
"""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
from typing import Any, Callable

import numpy as np

__all__ = ["STAGES", "BenchPlan", "QUICK", "FULL", "log_spectral_distance_db", "matched_frequency_error",
           "impact_timing_error_ms", "transfer_magnitude_error_db", "image_error", "growth_exponent", "pareto_front",
           "format_knob_value", "bench_band", "bench_tets", "bench_modes", "bench_physics", "bench_transfer", "bench_render", "bench_objects"]

STAGES = ("tets", "modes", "physics", "transfer", "render")
ERROR_UNITS = {"tets": "%", "modes": "dB", "physics": "ms", "transfer": "dB", "render": "% of 255"}
ERROR_NAMES = {"tets": "modal frequency error", "modes": "log-spectral distance", "physics": "impact timing error",
               "transfer": "transfer magnitude error", "render": "image error"}
LSD_FLOOR_DB = 80.0
N_MATCHED_MODES = 10
N_MATCHED_IMPACTS = 5
#: Shapes of the object-count scaling: quick to decompose and solve on a fresh cache.
SCALING_CATEGORIES = ("ball", "block", "cylinder", "rock")


# --------------------------------------------------------------------------------------------- metrics

def log_spectral_distance_db(audio: np.ndarray, sample_rate_hz: int, reference: np.ndarray,
                             reference_rate_hz: int, *, floor_db: float = LSD_FLOOR_DB) -> float:
    """Log-spectral distance (dB) of ``audio`` against ``reference`` (see the module docstring).

    ``audio`` (n,) at ``sample_rate_hz`` is resampled to ``reference_rate_hz`` and cut or zero-padded to the
    reference's length.  0 for identical signals.
    """
    from scipy.signal import resample_poly, stft

    audio = np.asarray(audio, dtype=np.float64)
    reference = np.asarray(reference, dtype=np.float64)
    if audio.ndim != 1 or reference.ndim != 1 or not len(reference):
        raise ValueError("audio and reference must be non-empty 1-D arrays")
    if sample_rate_hz != reference_rate_hz:
        g = math.gcd(int(sample_rate_hz), int(reference_rate_hz))
        audio = resample_poly(audio, int(reference_rate_hz) // g, int(sample_rate_hz) // g)
    aligned = np.zeros_like(reference)
    n = min(len(audio), len(reference))
    aligned[:n] = audio[:n]
    n_fft = max(256, int(2 ** round(math.log2(2048 * reference_rate_hz / 48_000))))
    spectra = []
    for x in (aligned, reference):
        _, _, z = stft(x, fs=reference_rate_hz, nperseg=n_fft, noverlap=n_fft - n_fft // 4, boundary=None)
        spectra.append(10 * np.log10(np.abs(z) ** 2 + 1e-300))
    top = spectra[1].max()
    a, r = (np.maximum(s, top - floor_db) for s in spectra)
    return float(np.mean(np.sqrt(np.mean((a - r) ** 2, axis=0))))


def matched_frequency_error(frequencies_hz: np.ndarray, reference_hz: np.ndarray,
                            n_modes: int = N_MATCHED_MODES) -> float:
    """Mean relative error (%) of the first ``n_modes`` reference frequencies, each matched to one
    candidate mode (``scipy.optimize.linear_sum_assignment`` on ``|log f / f_ref|``)."""
    from scipy.optimize import linear_sum_assignment

    reference = np.sort(np.asarray(reference_hz, dtype=np.float64))[:n_modes]
    candidate = np.sort(np.asarray(frequencies_hz, dtype=np.float64))
    if not len(reference) or not len(candidate):
        raise ValueError("both frequency lists need at least one mode")
    cost = np.abs(np.log(candidate[None, :] / reference[:, None]))
    rows, cols = linear_sum_assignment(cost)
    errors = np.full(len(reference), 1.0)  # a reference mode with no partner counts as 100 % off
    errors[rows] = np.abs(candidate[cols] - reference[rows]) / reference[rows]
    return float(100.0 * errors.mean())


def _strong(events, fraction: float = 0.01):
    if not events:
        return []
    top = max(e.impulse_ns for e in events)
    return [e for e in events if e.impulse_ns >= fraction * top]


def impact_timing_error_ms(events, reference_events, n_impacts: int = N_MATCHED_IMPACTS) -> float:
    """Mean |t - t_ref| (ms) over the first ``n_impacts`` strong impacts of each body of the reference,
    matched one to one to the candidate's strong impacts on the same body (linear_sum_assignment);
    an unmatched reference impact counts as the clip's length."""
    from scipy.optimize import linear_sum_assignment

    errors = []
    reference, candidate = _strong(reference_events), _strong(events)
    horizon = max([e.time_s for e in reference + candidate] + [1.0])
    for body in sorted({e.body for e in reference}):
        t_ref = np.array(sorted(e.time_s for e in reference if e.body == body))[:n_impacts]
        t = np.array(sorted(e.time_s for e in candidate if e.body == body))
        body_errors = np.full(len(t_ref), horizon)
        if len(t):
            cost = np.abs(t[None, :] - t_ref[:, None])
            rows, cols = linear_sum_assignment(cost)
            body_errors[rows] = cost[rows, cols]
        errors.extend(body_errors)
    if not errors:
        raise ValueError("the reference has no impacts")
    return float(1000.0 * np.mean(errors))


def transfer_magnitude_error_db(far_field: np.ndarray, reference: np.ndarray, *, window_db: float = 20.0) -> float:
    """RMS (dB) over modes and directions of ``20 log10 |F| / |F_ref|`` minus its mean, on the directions
    where ``|F_ref|`` is within ``window_db`` of that mode's maximum; arrays (n_directions, n_modes)."""
    magnitude = 20 * np.log10(np.abs(far_field) + 1e-300)
    magnitude_ref = 20 * np.log10(np.abs(reference) + 1e-300)
    keep = magnitude_ref >= magnitude_ref.max(axis=0, keepdims=True) - window_db
    difference = (magnitude - magnitude_ref)[keep]
    difference = np.clip(difference, -300.0, 300.0)
    return float(np.sqrt(np.mean((difference - difference.mean()) ** 2)))


def image_error(frames: np.ndarray, times_s: np.ndarray, reference: np.ndarray, reference_times_s: np.ndarray,
                *, mask: np.ndarray | None = None) -> float:
    """Mean absolute difference (% of 255) of ``frames`` (n, h, w, 3) uint8, upsampled bilinearly to the
    reference size and held (the latest frame at or before each reference frame time), against ``reference``;
    over the pixels where ``mask`` (h, w) is true, if given."""
    from scipy.ndimage import zoom

    frames = np.asarray(frames, dtype=np.float32)
    reference = np.asarray(reference, dtype=np.float32)
    h, w = reference.shape[1:3]
    if frames.shape[1:3] != (h, w):
        factors = (1.0, h / frames.shape[1], w / frames.shape[2], 1.0)
        frames = np.clip(zoom(frames, factors, order=1, grid_mode=True, mode="nearest"), 0, 255)
    index = np.searchsorted(np.asarray(times_s), np.asarray(reference_times_s) + 1e-9, side="right") - 1
    held = frames[np.clip(index, 0, len(frames) - 1)]
    difference = np.abs(held - reference)
    if mask is not None:
        if not np.any(mask):
            raise ValueError("mask selects no pixel")
        difference = difference[:, np.asarray(mask, dtype=bool)]
    return float(100.0 * np.mean(difference) / 255.0)


def growth_exponent(x, t) -> float:
    """``k`` of ``t ~ x^k``: the least-squares slope of log t against log x."""
    x, t = np.asarray(x, dtype=np.float64), np.asarray(t, dtype=np.float64)
    keep = (x > 0) & (t > 0)
    if keep.sum() < 2 or np.ptp(np.log(x[keep])) == 0:
        return float("nan")
    return float(np.polyfit(np.log(x[keep]), np.log(t[keep]), 1)[0])


def pareto_front(times, errors) -> list[int]:
    """Indices of the points no other point beats in both time and error, by increasing time."""
    order = sorted(range(len(times)), key=lambda i: (times[i], errors[i]))
    front, best = [], math.inf
    for i in order:
        if errors[i] < best:
            front.append(i)
            best = errors[i]
    return front


# --------------------------------------------------------------------------------------------- helpers

def _timed(function: Callable[[], Any], repeats: int = 1) -> tuple[Any, float]:
    best, result = math.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = function()
        best = min(best, time.perf_counter() - t0)
    return result, best


def format_knob_value(knob: str, value: Any) -> str:
    """A knob value as the tables print it."""
    if knob == "time_step_s":
        return f"1/{1 / value:.0f} s"
    if knob == "hull_max_vertices" and value == 0:
        return "all"
    if knob == "video_resolution":
        return f"{value[0]}x{value[1]}"
    if isinstance(value, float) and value.is_integer():
        return f"{value:.0f}"
    return str(value)


def _with_reference(values, reference) -> list:
    """``values`` with the reference value added (if it is a number or tuple and missing), ascending."""
    if reference is None:
        return list(values)
    return sorted(set(values) | {reference}, key=lambda v: np.prod(v) if isinstance(v, tuple) else v)


def _preset_marks(knob: str, value: Any, presets) -> list[str]:
    marks = []
    for p in presets:
        v = getattr(p, knob)
        if (list(v) if isinstance(v, tuple) else v) == (list(value) if isinstance(value, tuple) else value):
            marks.append(p.name)
    return marks


def _row(stage: str, knob: str, value: Any, time_s: float, error: float, presets, **extra) -> dict:
    value = list(value) if isinstance(value, tuple) else value
    return {"stage": stage, "knob": knob, "value": value, "time_s": float(time_s), "error": float(error),
            "presets": _preset_marks(knob, value, presets), **extra}


def _impacts_on(model, n_impacts: int, duration_s: float, seed: int = 0):
    """``n_impacts`` reproducible unit impacts spread over the first half of the clip on random surface vertices."""
    from synth.sound.audio import Impact

    rng = np.random.default_rng(seed)
    surface = np.unique(model.boundary_faces)
    vertices = rng.choice(surface, size=n_impacts)
    times = np.sort(rng.uniform(0.0, duration_s / 2, size=n_impacts))
    times[0] = 0.0
    return [Impact(time_s=float(t), impulse_ns=1e-3, vertex=int(v), direction=tuple(rng.normal(size=3)),
                   contact_duration_s=1e-4) for t, v in zip(times, vertices)]


# --------------------------------------------------------------------------------------------- stages

@dataclasses.dataclass(frozen=True)
class BenchPlan:
    tet_shapes: tuple[str, ...]
    tet_resolutions: tuple[float, ...]
    pytetwild: bool
    mode_budgets: tuple[int, ...]
    max_freqs_hz: tuple[float, ...]
    sample_rates_hz: tuple[int, ...]
    synthesis_shape: str
    physics_scenes: tuple[tuple[str, int], ...]
    time_steps_s: tuple[float, ...]
    hull_vertices: tuple[int, ...]
    transfer_shape: str
    transfer_modes: int
    render_resolutions: tuple[tuple[int, int], ...]
    render_fps: tuple[float, ...]
    render_duration_s: float
    scaling_objects: tuple[int, ...]
    scaling_impacts: tuple[int, ...]
    scaling_durations_s: tuple[float, ...]
    scaling_modes: tuple[int, ...]
    scaling_shape: str
    scaling_size_m: float
    clip_duration_s: float
    tet_orders: tuple[int, ...] = (1, 2)
    band_datasets: tuple[str, ...] = ("single_object",)
    band_clips: int = 4
    band_presets: tuple[str, ...] = ("fast", "default")
    #: The preset of the whole-clip scaling against the object count.
    scaling_preset: str = "default"


QUICK = BenchPlan(
    tet_shapes=("block_brick", "wrench_open"), tet_resolutions=(0.12, 0.08, 0.06, 0.045, 0.035), pytetwild=False,
    mode_budgets=(5, 10, 20, 30, 100, 400), max_freqs_hz=(4000.0, 8000.0, 10000.0, 16000.0, 20000.0),
    sample_rates_hz=(16000, 22050, 32000, 44100, 48000), synthesis_shape="wrench_open",
    physics_scenes=(("steel_ball_drop", 0),), time_steps_s=(1 / 60, 1 / 150, 1 / 300, 1 / 600),
    hull_vertices=(16, 32, 64, 128), transfer_shape="wrench_open", transfer_modes=4,
    render_resolutions=((64, 64), (112, 112), (224, 224), (448, 448)), render_fps=(10.0, 15.0, 30.0, 60.0),
    render_duration_s=0.5, scaling_objects=(1, 2, 4, 8), scaling_impacts=(1, 10, 100, 1000),
    scaling_durations_s=(1.0, 4.0, 16.0), scaling_modes=(5, 10, 20, 30), scaling_shape="wrench_open",
    scaling_size_m=0.55, clip_duration_s=2.0,
)
FULL = dataclasses.replace(
    QUICK, tet_shapes=("block_brick", "bowl_round", "bell_hand", "wrench_open"),
    tet_resolutions=(0.2, 0.16, 0.12, 0.1, 0.08, 0.06, 0.05, 0.045, 0.04, 0.035), pytetwild=True,
    mode_budgets=(5, 10, 15, 20, 30, 40, 100, 400), max_freqs_hz=(2000.0, 4000.0, 6000.0, 8000.0, 10000.0, 12000.0,
                                                                    16000.0, 20000.0),
    sample_rates_hz=(8000, 16000, 22050, 32000, 44100, 48000), synthesis_shape="bell_hand",
    physics_scenes=(("steel_ball_drop", 0), ("table_drop_one", 1), ("ramp_roll_one", 2), ("flat_ground_drop_three", 3)),
    time_steps_s=(1 / 60, 1 / 100, 1 / 150, 1 / 200, 1 / 300, 1 / 450, 1 / 600), transfer_modes=8,
    hull_vertices=(16, 32, 48, 64, 96, 128, 256),
    render_resolutions=((64, 64), (112, 112), (160, 160), (224, 224), (320, 320), (448, 448)),
    render_fps=(5.0, 10.0, 15.0, 24.0, 30.0, 60.0), render_duration_s=2.0, scaling_objects=(1, 2, 4, 8, 16),
    scaling_impacts=(1, 10, 100, 1000, 10000), scaling_durations_s=(1.0, 4.0, 16.0, 60.0),
    scaling_modes=(10, 25, 50, 100, 200, 400), scaling_shape="bowl_round", scaling_size_m=1.2,
    band_datasets=("single_object", "sound20k"), band_clips=40, band_presets=("fast", "default", "accurate"),
)


def _reference_modal(shape_name: str, accurate, *, cache: bool = True, resolution: float | None = None,
                     backend: str | None = None, material: str = "steel"):
    from synth.sound.modal import modal_model
    from synth.geometry.shapes import get_shape
    from synth.geometry.tetmesh import tetrahedralize

    shape = get_shape(shape_name)
    tet = tetrahedralize(shape.mesh, backend=backend or accurate.tet_backend,
                         resolution=resolution or accurate.tet_resolution, cache=cache)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return modal_model(tet, material, size_m=shape.default_size_m, max_freq_hz=accurate.max_freq_hz,
                           mode_budget=accurate.mode_budget, sample_rate_hz=accurate.sample_rate_hz, cache=cache,
                           order=accurate.tet_order), tet


def bench_tets(plan: BenchPlan, presets, accurate, progress) -> tuple[list[dict], list[dict]]:
    from synth.sound.modal import modal_model
    from synth.geometry.shapes import get_shape
    from synth.geometry.tetmesh import tetrahedralize

    rows, scaling = [], []
    per_value: dict[tuple[str, Any], list[tuple[float, float, int]]] = {}
    for shape_name in plan.tet_shapes:
        shape = get_shape(shape_name)
        resolutions = sorted(set(plan.tet_resolutions) | {accurate.tet_resolution}, reverse=True)
        order = accurate.tet_order
        settings = [("tet_resolution", r, accurate.tet_backend, r, order) for r in resolutions]
        settings += [("tet_order", o, accurate.tet_backend, accurate.tet_resolution, o)
                     for o in plan.tet_orders if o != order]
        if plan.pytetwild:
            settings += [("tet_backend", "pytetwild", "pytetwild", accurate.tet_resolution, order)]
        results = {}
        for knob, value, backend, resolution, order in settings:
            progress(f"tets: {shape_name} {knob}={value}")

            def solve(shape=shape, backend=backend, resolution=resolution, order=order):
                tet = tetrahedralize(shape.mesh, backend=backend, resolution=resolution, cache=False)
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    model = modal_model(tet, "steel", size_m=shape.default_size_m, max_freq_hz=accurate.max_freq_hz,
                                        mode_budget=accurate.mode_budget, sample_rate_hz=accurate.sample_rate_hz,
                                        cache=False, order=order)
                return tet, model

            (tet, model), seconds = _timed(solve)
            results[(knob, value)] = (model, seconds, tet.n_tets)
            if knob == "tet_resolution":
                scaling.append({"x": tet.n_tets, "time_s": seconds, "shape": shape_name})
        reference = results[("tet_resolution", accurate.tet_resolution)][0]
        for key, (model, seconds, n_tets) in results.items():
            error = matched_frequency_error(model.frequencies_hz, reference.frequencies_hz)
            per_value.setdefault(key, []).append((seconds, error, n_tets))
    for (knob, value), values in per_value.items():
        rows.append(_row("tets", knob, value, sum(v[0] for v in values), float(np.mean([v[1] for v in values])),
                         presets, n_tets=int(sum(v[2] for v in values)), shapes=list(plan.tet_shapes)))
    return rows, scaling


def bench_modes(plan: BenchPlan, presets, accurate, progress) -> tuple[list[dict], dict]:
    from synth.sound.audio import synthesize_impacts

    progress(f"modes: reference modal model of {plan.synthesis_shape}")
    model, _ = _reference_modal(plan.synthesis_shape, accurate)
    duration = plan.clip_duration_s
    impacts = _impacts_on(model, 8, duration)

    def clip(sub, rate):
        return synthesize_impacts(sub, impacts, sample_rate_hz=rate, duration_s=duration).samples

    reference = clip(model, accurate.sample_rate_hz)
    rows = []
    for knob, values in (("mode_budget", plan.mode_budgets), ("max_freq_hz", plan.max_freqs_hz),
                         ("sample_rate_hz", plan.sample_rates_hz)):
        for value in _with_reference(values, getattr(accurate, knob)):
            progress(f"modes: {knob}={value}")
            rate = accurate.sample_rate_hz
            keep = np.ones(model.n_modes, dtype=bool)
            if knob == "mode_budget":
                keep[int(value):] = False
            elif knob == "max_freq_hz":
                keep &= model.frequencies_hz <= value
            else:
                rate = int(value)
                keep &= model.frequencies_hz < min(rate / 2, accurate.max_freq_hz or rate / 2)
            sub = _subset(model, keep)
            samples, seconds = _timed(lambda sub=sub, rate=rate: clip(sub, rate), repeats=3)
            error = log_spectral_distance_db(samples, rate, reference, accurate.sample_rate_hz)
            rows.append(_row("modes", knob, value, seconds, error, presets, n_modes=int(keep.sum())))
    # scaling: synthesis time against modes, impacts, duration (one varied, the others fixed at 8 s, 50 impacts
    # and every mode of a large object, so that fixed costs do not hide the growth)
    from synth.sound.modal import modal_model
    from synth.geometry.shapes import get_shape
    from synth.geometry.tetmesh import tetrahedralize

    progress(f"scaling: modal model of a {plan.scaling_size_m} m {plan.scaling_shape}")
    shape = get_shape(plan.scaling_shape)
    big = modal_model(tetrahedralize(shape.mesh, resolution=0.06), "steel", size_m=plan.scaling_size_m,
                      mode_budget=max(plan.scaling_modes))
    base_impacts, base_duration = _impacts_on(big, 50, 8.0), 8.0
    scaling: dict[str, list[dict]] = {"modes": [], "impacts": [], "duration": []}
    for n in plan.scaling_modes:
        sub = _subset(big, np.arange(big.n_modes) < n)
        _, seconds = _timed(lambda sub=sub: synthesize_impacts(sub, base_impacts, duration_s=base_duration), repeats=2)
        scaling["modes"].append({"x": sub.n_modes, "time_s": seconds})
    for n in plan.scaling_impacts:
        many = _impacts_on(big, n, base_duration, seed=1)
        _, seconds = _timed(lambda many=many: synthesize_impacts(big, many, duration_s=base_duration), repeats=2)
        scaling["impacts"].append({"x": n, "time_s": seconds})
    for d in plan.scaling_durations_s:
        _, seconds = _timed(lambda d=d: synthesize_impacts(big, base_impacts, duration_s=d), repeats=2)
        scaling["duration"].append({"x": d, "time_s": seconds})
    return rows, scaling


def _subset(model, keep):
    keep = np.asarray(keep)
    if keep.dtype != bool:
        keep = np.isin(np.arange(model.n_modes), keep)
    return dataclasses.replace(model, frequencies_hz=model.frequencies_hz[keep], damping_ratios=model.damping_ratios[keep],
                               mode_shapes=model.mode_shapes[:, keep])


#: The physics stage's clips share these modal knobs (cheap ones: only the physics knob varies between clips).
PHYSICS_STAGE_MODAL_KNOBS = {"tet_order": 1, "tet_resolution": 0.1, "mode_budget": 100, "band_rule": "fixed"}


def bench_physics(plan: BenchPlan, presets, accurate, progress) -> list[dict]:
    from synth.dataset.clip import synthesize_clip
    from synth.physics.scenes import load_scene

    rows = []
    # hull_max_vertices = 0 keeps every vertex: its values sort with 0 (the reference) last
    knobs = (("time_step_s", sorted(set(plan.time_steps_s) | {accurate.time_step_s}, reverse=True)),
             ("hull_max_vertices", sorted(set(plan.hull_vertices) | {accurate.hull_max_vertices},
                                          key=lambda v: v or math.inf)))
    for knob, values in knobs:
        results: dict[Any, list[tuple[float, float, float, float]]] = {}
        for scene_name, seed in plan.physics_scenes:
            # the modal knobs coarse and equal for every value: the clips differ by their physics alone
            base = dataclasses.replace(accurate.apply(load_scene(scene_name)), duration_s=plan.clip_duration_s,
                                       transfer="none", **PHYSICS_STAGE_MODAL_KNOBS)
            clips = {}
            for value in values:
                progress(f"physics: {scene_name} {knob}={format_knob_value(knob, value)}")
                scene = dataclasses.replace(base, **{knob: value})
                synthesize_clip(scene, seed=seed)  # warm the per-shape caches
                clips[value] = min((synthesize_clip(scene, seed=seed) for _ in range(2)),
                                   key=lambda c: c.timings_s["physics"])
            reference = clips[getattr(accurate, knob)]
            for value, clip in clips.items():
                timing = impact_timing_error_ms(clip.events, reference.events)
                first = impact_timing_error_ms(clip.events, reference.events, n_impacts=1)
                lsd = log_spectral_distance_db(clip.audio, clip.sample_rate_hz, reference.audio, reference.sample_rate_hz)
                results.setdefault(value, []).append((clip.timings_s["physics"], timing, lsd, first))
        for value, measured in results.items():
            lsd, first = (float(np.mean([v[k] for v in measured])) for k in (2, 3))
            rows.append(_row("physics", knob, value, sum(v[0] for v in measured), float(np.mean([v[1] for v in measured])),
                             presets, log_spectral_distance_db=lsd, first_impact_error_ms=first,
                             scenes=[s for s, _ in plan.physics_scenes],
                             note=f"first impact {first:.1f} ms; clip LSD {lsd:.1f} dB"))
    return rows


def bench_transfer(plan: BenchPlan, presets, accurate, progress) -> list[dict]:
    from synth.sound.radiation import compute_transfer, fibonacci_directions

    model, _ = _reference_modal(plan.transfer_shape, accurate)
    model = _subset(model, np.arange(model.n_modes) < plan.transfer_modes)
    directions = fibonacci_directions(256)
    center = model.vertices.mean(axis=0)
    fields, times = {}, {}
    for tier in ("none", "compact", "bem"):
        progress(f"transfer: {tier} on {model.n_modes} modes of {plan.transfer_shape}")
        if tier == "bem":  # the first solve in a process compiles bempp's kernels: not the tier's cost
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                compute_transfer(_subset(model, [0]), tier="bem", center_m=center, cache=False)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            transfer, seconds = _timed(lambda tier=tier: compute_transfer(model, tier=tier, center_m=center, cache=False))
        fields[tier], times[tier] = transfer.far_field(directions), seconds
    return [_row("transfer", "transfer", tier, times[tier], transfer_magnitude_error_db(fields[tier], fields["bem"]),
                 presets, n_modes=model.n_modes, shape=plan.transfer_shape) for tier in fields]


def bench_render(plan: BenchPlan, presets, accurate, progress) -> list[dict]:
    from synth.dataset.clip import render_clip_frames, synthesize_clip
    from synth.presets import load_preset
    from synth.physics.scenes import load_scene

    # the trajectories at the accurate time step; the sound does not matter here (default modal knobs, no transfer)
    base = load_preset("default").apply(load_scene("flat_ground_drop_three"))
    scene = dataclasses.replace(base, duration_s=plan.render_duration_s, transfer="none", time_step_s=accurate.time_step_s,
                                sample=dataclasses.replace(base.sample, categories=SCALING_CATEGORIES))
    clip = synthesize_clip(scene, seed=0)
    progress("render: reference frames")

    def render(resolution, fps):
        return render_clip_frames(clip, fps=fps, resolution=tuple(resolution), appearance="textureless")

    render((64, 64), 5.0)  # the first render in a process creates the GL context
    reference = render(accurate.video_resolution, accurate.video_fps)
    ref_times = np.arange(len(reference)) / accurate.video_fps
    # the error is taken over the pixels that show an object in some reference frame (the floor would dilute it)
    silhouettes = render_clip_frames(clip, fps=accurate.video_fps, resolution=accurate.video_resolution,
                                     appearance="silhouette")
    object_pixels = silhouettes.max(axis=(0, 3)) > 0
    rows = []
    for knob, values in (("video_resolution", plan.render_resolutions), ("video_fps", plan.render_fps)):
        for value in _with_reference(values, getattr(accurate, knob)):
            progress(f"render: {knob}={value}")
            resolution = value if knob == "video_resolution" else accurate.video_resolution
            fps = value if knob == "video_fps" else accurate.video_fps
            frames, seconds = _timed(lambda resolution=resolution, fps=fps: render(resolution, fps))
            error = image_error(frames, np.arange(len(frames)) / fps, reference, ref_times, mask=object_pixels)
            rows.append(_row("render", knob, value, seconds / plan.render_duration_s, error, presets,
                             n_frames=len(frames)))
    return rows


def bench_objects(plan: BenchPlan, presets, progress) -> list[dict]:
    """Whole-clip time (``plan.scaling_preset``, audio only) against the number of sampled objects on flat ground."""
    from synth.dataset.clip import synthesize_clip
    from synth.physics.scenes import load_scene

    from synth.presets import load_preset

    base = load_preset(plan.scaling_preset).apply(load_scene("flat_ground_drop_three"))
    points = []
    for n in plan.scaling_objects:
        progress(f"scaling: {n} objects")
        sample = dataclasses.replace(base.sample, count=n, size_classes=("small",), categories=SCALING_CATEGORIES)
        scene = dataclasses.replace(base, duration_s=plan.clip_duration_s, sample=sample)
        synthesize_clip(scene, seed=0)
        clip, seconds = _timed(lambda scene=scene: synthesize_clip(scene, seed=0), repeats=2)
        points.append({"x": n, "time_s": seconds, "impacts": len(clip.events)})
    return points


# --------------------------------------------------------------------------------------------- report


#: The band rule and budget before the 'contacts' rule: the baseline of :func:`bench_band`.
BAND_BASELINE = ("before: the old default (linear tets at 0.06, fixed band, 100 modes)",
                 {"tet_order": 1, "tet_resolution": 0.06, "band_rule": "fixed", "mode_budget": 100})


def bench_band(plan: BenchPlan, presets, progress) -> list[dict]:
    """How often each preset's band rule leaves part of the needed band out, and what the modes cost.

    For each dataset of ``plan.band_datasets``, the first ``plan.band_clips`` clips (seed 21) are synthesized
    with each preset of ``plan.band_presets``, and with the default preset under :data:`BAND_BASELINE` (the
    old default's knobs; its eigensolves use today's factorization), each configuration with an empty cache of its own, so that its tet meshes
    and eigensolves are computed once per shape as in a generation run.  Per configuration: the sounding
    objects and clips whose needed band the mode budget cut, the lowest frequency the modes then reached,
    the modes per object, and the summed modal (tets and eigensolve) and synthesis times with their ratio
    to the baseline's on the same clips.
    """
    import os
    import tempfile

    from synth.dataset.clip import synthesize_clip
    from synth.dataset.generate import clip_spec, load_dataset_config

    default = next(p for p in presets if p.name == "default")
    configurations = [(BAND_BASELINE[0], default.name, BAND_BASELINE[1])] + [
        (p.name, p.name, {}) for p in presets if p.name in plan.band_presets]
    rows = []
    for dataset in plan.band_datasets:
        baseline = None
        for label, preset_name, overrides in configurations:
            progress(f"band: {dataset}, {label}, {plan.band_clips} clips")
            # the band does not depend on the transfer tier: 'none' for every configuration (accurate's 'bem' is slow)
            config = load_dataset_config(dataset, preset=preset_name, video=False, transfer="none", **overrides)
            objects, clips_cut, modal_s, synthesis_s = [], 0, 0.0, 0.0
            previous = os.environ.get("AUDIBLE_SHAPES_CACHE")
            with tempfile.TemporaryDirectory(prefix="bench-band-") as cache:
                os.environ["AUDIBLE_SHAPES_CACHE"] = cache
                try:
                    for index in range(plan.band_clips):
                        scene, scene_seed = clip_spec(config, 21, index)
                        with warnings.catch_warnings():
                            warnings.simplefilter("ignore")
                            clip = synthesize_clip(scene, seed=scene_seed)
                        sounding = [o for o in clip.objects if o.n_impacts]
                        objects += sounding
                        clips_cut += any(o.band_cut for o in sounding)
                        modal_s += clip.timings_s["modal"]
                        synthesis_s += clip.timings_s["synthesis"]
                finally:
                    if previous is None:
                        os.environ.pop("AUDIBLE_SHAPES_CACHE", None)
                    else:
                        os.environ["AUDIBLE_SHAPES_CACHE"] = previous
            cut = [o for o in objects if o.band_cut]
            row = {
                "dataset": dataset, "configuration": label, "band_rule": config.band_rule,
                "mode_budget": config.mode_budget, "tet_resolution": config.tet_resolution,
                "tet_order": config.tet_order, "clips": plan.band_clips, "clips_band_cut": int(clips_cut),
                "objects": len(objects), "objects_band_cut": len(cut),
                "lowest_reach_when_cut_hz": min((o.modes_reach_hz for o in cut), default=None),
                "needed_band_hz_median": float(np.median([o.needed_band_hz for o in objects])) if objects else None,
                "modes_median": float(np.median([o.n_modes for o in objects])) if objects else 0.0,
                "modes_max": int(max((o.n_modes for o in objects), default=0)),
                "modal_s": modal_s, "synthesis_s": synthesis_s,
            }
            if baseline is None:
                baseline = row
            row["modal_ratio"] = modal_s / baseline["modal_s"] if baseline["modal_s"] > 0 else None
            row["synthesis_ratio"] = synthesis_s / baseline["synthesis_s"] if baseline["synthesis_s"] > 0 else None
            rows.append(row)
    return rows
