"""Numerical stability at the extremes: materials, sizes, thin and sliver meshes, damping, impulses,
contact pulses, long clips, many objects and every fidelity preset.

What "stable" means here, and how each property is measured:

* **finite** -- no NaN or Inf in modal models or samples; float32 samples far inside float32's range
  (``< 1e30``, the bound documented in :mod:`synth.sound.audio`).
* **no energy growth** -- two checks of every free decay (after the last impact and its contact):

  - *per mode, pointwise*: each mode is synthesized alone (a one-mode model, same code path) with the
    transfers 1 and -i, whose squares sum to the mode's analytic envelope ``|c|^2 exp(-2 zeta w t)``;
    it may never rise above its running minimum by more than 1e-6 (float32 rounding is 2.4e-7).
    A mode with any negative damping fails within a few samples;
  - *the clip itself*: Hann-windowed energies over windows ``W >= 4 / (smallest mode spacing)`` (so
    that beating between neighbouring modes stays below ~3 %), hop ``W/2``; no window may exceed the
    lowest earlier one by more than 5 % (measured: 0).  Done wherever ``W`` fits the clip; spectra
    crowded into a few Hz beat for longer than any clip, and there only the per-mode check applies.
* **nothing aliased** -- every synthesized mode lies below Nyquist, and a clip synthesized below the
  model's band equals the clip of the model cut at Nyquist and has no spectral peak off the kept modes.
* **exact where it is delicate** -- near-critical modes, long soft contacts on heavily damped modes
  (against an ODE integration) and a 60 s decay in float32 (against float64) to the stated tolerances.
* **warnings, not silence** -- a setting that leaves no audible mode warns ``NoAudibleModesWarning``
  (and the clip is then exactly silent).

Cost: ~20 s of CPU with a cold cache (every tet mesh and eigensolve is small; one BLAS thread).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import warnings

import numpy as np
import pytest
import scipy.signal
import soundfile
import trimesh

from synth.sound.audio import Impact, contact_spectrum, normalize_peak, synthesize_impacts, write_wav
from synth.errors import AudioError, ModeBudgetWarning, NoAudibleModesWarning
from synth.materials import Material, get_material
from synth.sound.modal import assemble_mass, modal_model
from synth.presets import PRESET_NAMES, load_preset
from synth.geometry.tetmesh import (DEGENERATE_QUALITY, TetMesh, check_tetmesh, structured_box_tetmesh, tet_quality,
                           tetrahedralize)

FS = 44_100
FLOAT32_BOUND = 1e30  # documented in synth.sound.audio: far inside float32's 3.4e38
STEEL = get_material("steel")
DIRECTION = (0.31, -0.23, -0.92)  # oblique: excites bending both ways, torsion and stretching


# ----------------------------------------------------------------------------------------------- helpers


def quiet_modal_model(*args, **kwargs):
    """modal_model with its warnings recorded (returned) instead of shown."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        model = modal_model(*args, **kwargs)
    return model, [w.category for w in caught]


def corner_vertex(model_or_mesh) -> int:
    """A surface node near a corner (corners move in every mode), deterministic."""
    vertices = model_or_mesh.vertices
    surface = np.unique(model_or_mesh.boundary_faces)
    score = vertices[surface] @ np.array([1.0, 0.71, 0.37])
    return int(surface[np.argmax(score)])


def strike(model, *, time_s=0.0, impulse_ns=1.0, contact_duration_s=0.0) -> Impact:
    return Impact(time_s=time_s, impulse_ns=impulse_ns, vertex=corner_vertex(model), direction=DIRECTION,
                  contact_duration_s=contact_duration_s)


def one_mode(model, i: int):
    """Mode ``i`` of ``model`` alone (a ModalModel with one column)."""
    return dataclasses.replace(model, frequencies_hz=model.frequencies_hz[i : i + 1],
                               damping_ratios=model.damping_ratios[i : i + 1],
                               mode_shapes=model.mode_shapes[:, i : i + 1])


def assert_mode_envelopes_non_increasing(model, impacts, *, sample_rate_hz=FS, duration_s=0.25, tol=1e-6,
                                         constant=False):
    """Each synthesized mode's analytic envelope never rises (see the module docstring).

    Returns the per-mode envelopes ``(n_modes, n_samples)`` after the last contact.  With ``constant``
    (no damping) the envelope must also stay within ``tol`` of its first value: no numerical decay.
    """
    end = max(i.time_s + i.contact_duration_s for i in impacts)
    start = int(math.ceil(end * sample_rate_hz)) + 1
    envelopes = []
    for i in np.flatnonzero(model.damped_frequencies_hz < sample_rate_hz / 2):
        mode = one_mode(model, int(i))
        parts = [synthesize_impacts(mode, impacts, sample_rate_hz=sample_rate_hz, duration_s=duration_s,
                                    quantity="displacement", mode_transfer=np.array([t])).samples[start:]
                 for t in (1.0, -1.0j)]
        for part in parts:
            assert np.all(np.isfinite(part)), f"mode {i} ({model.frequencies_hz[i]:.4g} Hz) is not finite"
        env = parts[0].astype(np.float64) ** 2 + parts[1].astype(np.float64) ** 2
        assert env[0] > 0, f"mode {i} was not excited: the check would be empty"
        usable = (env > env[0] * 1e-24) & (np.maximum(np.abs(parts[0]), np.abs(parts[1])) > 1e-30)
        running_min = np.minimum.accumulate(env)
        rise = np.divide(env[1:], running_min[:-1], out=np.zeros(len(env) - 1), where=usable[1:]) - 1.0
        worst = float(np.max(rise[usable[1:]], initial=0.0))
        assert worst <= tol, (f"mode {i} at {model.frequencies_hz[i]:.6g} Hz (zeta {model.damping_ratios[i]:.3g}): "
                              f"envelope rose by {worst:.3g} (relative) during its free decay")
        if constant:
            drift = float(np.max(np.abs(env / env[0] - 1.0)))
            assert drift <= tol, f"undamped mode {i} drifted by {drift:.3g} (relative)"
        envelopes.append(env)
    return np.array(envelopes)


def decay_window_s(model, sample_rate_hz=FS) -> float:
    """Window for the clip-level energy check: >= 4 / (closest mode spacing), >= 4 periods, >= 50 ms,
    over the modes that oscillate (zeta < 0.5: heavier ones lose 97 % of their amplitude per period)."""
    ringing = (model.damped_frequencies_hz < sample_rate_hz / 2) & (model.damping_ratios < 0.5)
    f = np.sort(model.damped_frequencies_hz[ringing])
    if len(f) == 0:
        return 0.05
    gap = float(np.min(np.diff(f))) if len(f) > 1 else math.inf
    return max(0.05, 4.0 / gap, 4.0 / float(f[0]))


def windowed_energies(x, sample_rate_hz, start, window_s):
    n = int(round(window_s * sample_rate_hz))
    hop = n // 2
    frames = np.lib.stride_tricks.sliding_window_view(x[start:].astype(np.float64), n)[::hop]
    return (frames**2) @ scipy.signal.get_window("hann", n, fftbins=True)


def assert_clip_energy_non_increasing(x, sample_rate_hz, start_s, window_s, *, tol=0.05, min_windows=8,
                                      constant=False):
    """No Hann-windowed energy of the free decay exceeds the lowest earlier one by more than ``tol``."""
    start = int(math.ceil(start_s * sample_rate_hz)) + 1
    energy = windowed_energies(x, sample_rate_hz, start, window_s)
    assert len(energy) >= min_windows, f"only {len(energy)} windows of {window_s:.3g} s: lengthen the clip"
    assert energy[0] > 0
    usable = energy > energy[0] * 1e-24
    running_min = np.minimum.accumulate(energy)
    rise = np.divide(energy[1:], running_min[:-1], out=np.zeros(len(energy) - 1), where=usable[1:]) - 1.0
    worst = float(np.max(rise[usable[1:]], initial=0.0))
    assert worst <= tol, f"windowed energy rose by {worst:.1%} during the free decay (window {window_s:.3g} s)"
    if constant:
        drift = float(np.max(np.abs(energy / energy[0] - 1.0)))
        assert drift <= tol, f"undamped clip energy drifted by {drift:.1%}"
    return energy


def assert_peaks_at_modes(x, sample_rate_hz, model, *, floor_db=-80.0):
    """Every spectral peak of ``x`` (a free decay) lies within a mode's half-power bandwidth
    (``f_i (1 +- zeta_i)``; neighbours and the window shift broad peaks) or 2 bins (2 Hz) of it."""
    n_fft = 1 << int(math.ceil(math.log2(max(len(x), 1 << 15))))
    spectrum = np.abs(np.fft.rfft(x.astype(np.float64) * np.hanning(len(x)), n_fft))
    assert spectrum.max() > 0
    freqs = np.fft.rfftfreq(n_fft, 1.0 / sample_rate_hz)
    db = 20 * np.log10(spectrum / spectrum.max() + 1e-300)
    peaks, _ = scipy.signal.find_peaks(db, height=floor_db, prominence=10)
    below = model.damped_frequencies_hz < sample_rate_hz / 2
    kept = model.damped_frequencies_hz[below]
    tolerance = np.maximum(max(2.0, 2.0 * sample_rate_hz / n_fft), model.damping_ratios[below] * kept)
    for f in freqs[peaks]:
        assert np.any(np.abs(kept - f) <= tolerance), f"spectral peak at {f:.1f} Hz is no mode below Nyquist"
    return freqs[peaks]


# ---------------------------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module", autouse=True)
def _one_blas_thread():
    """One BLAS thread, as the benchmarks use: on the 2-core CI machine OpenBLAS's threads contend with
    the other xdist worker (a 330-DOF dense generalized eigh takes ~1 s on two threads, 0.013 s on one)."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        yield


@pytest.fixture(scope="module")
def bar_mesh():
    """The bundled bar (0.3 m x 32 mm x 8 mm) at a coarse resolution: 110 nodes, dense eigensolves."""
    return tetrahedralize("bar", resolution=0.2)


# ---------------------------------------------------------------------------------- materials and sizes

GRID = list(itertools.product((1e5, 1e12), (10.0, 20_000.0), (0.0, 0.49), (1e-3, 10.0)))


@pytest.mark.parametrize("youngs_modulus_pa, density_kg_m3, poisson_ratio, size_m", GRID,
                         ids=[f"E{e:.0e}-rho{r:g}-nu{n:g}-L{s:g}" for e, r, n, s in GRID])
def test_extreme_materials_and_sizes(bar_mesh, youngs_modulus_pa, density_kg_m3, poisson_ratio, size_m):
    """Every corner of E 1e5..1e12 Pa x rho 10..20,000 kg/m^3 x nu 0..0.49 x size 1 mm..10 m (steel's damping).

    Checks: finite modes with 0 < zeta < 1 and decay rates > 0, all below Nyquist; no audible mode ->
    NoAudibleModesWarning and an exactly silent clip; otherwise impulses of 1e-9 and 1e3 N s give finite
    float32 clips below 1e30 that agree after scaling to 1e-6 of the peak (linear over twelve decades),
    normalize to peak 0.9 within [-1, 1], and whose modes never grow (per-mode envelopes, 1e-6) and whose
    clip energy never grows (windows of 4 / mode spacing, 5 %, where that fits a 12 s clip).
    """
    material = Material(name="extreme", youngs_modulus_pa=youngs_modulus_pa, poisson_ratio=poisson_ratio,
                        density_kg_m3=density_kg_m3, damping_stiffness_s=STEEL.damping_stiffness_s,
                        damping_mass_per_s=STEEL.damping_mass_per_s)
    model, caught = quiet_modal_model(bar_mesh, material, size_m=size_m, mode_budget=200, sample_rate_hz=FS)
    for array in (model.frequencies_hz, model.damping_ratios, model.mode_shapes, model.decay_rates_per_s):
        assert np.all(np.isfinite(array))
    assert np.all((model.damping_ratios > 0) & (model.damping_ratios < 1))
    assert np.all(model.decay_rates_per_s > 0)
    assert np.all(model.damped_frequencies_hz < FS / 2)
    if model.n_modes == 0:
        assert NoAudibleModesWarning in caught
        clip = synthesize_impacts(model, [strike(model, impulse_ns=1e3)], duration_s=0.5)
        assert clip.samples.shape == (FS // 2,) and clip.samples.dtype == np.float32 and not clip.samples.any()
        return
    assert NoAudibleModesWarning not in caught

    window = decay_window_s(model)
    duration = 12.0 if window <= 1.5 else 0.5
    clips = {j: synthesize_impacts(model, [strike(model, impulse_ns=j)], duration_s=duration).samples
             for j in (1e-9, 1e3)}
    for j, x in clips.items():
        assert x.dtype == np.float32 and np.all(np.isfinite(x)), f"impulse {j:g} N s"
        assert 0 < np.abs(x).max() < FLOAT32_BOUND, f"impulse {j:g} N s: peak {np.abs(x).max():.3g}"
    big, small = clips[1e3].astype(np.float64) / 1e3, clips[1e-9].astype(np.float64) / 1e-9
    np.testing.assert_allclose(small, big, rtol=0, atol=1e-6 * np.abs(big).max())
    scaled, gain = normalize_peak(clips[1e3])
    assert np.all(np.isfinite(scaled)) and np.abs(scaled).max() == pytest.approx(0.9, rel=1e-6)
    assert np.abs(scaled).max() <= 1.0 and math.isfinite(gain) and gain > 0

    assert_mode_envelopes_non_increasing(model, [strike(model, impulse_ns=1e3)])
    if window <= 1.5:
        assert_clip_energy_non_increasing(clips[1e3], FS, 0.0, window)


def test_no_energy_growth_check_catches_negative_damping(bar_mesh):
    """The two growth checks fail on a mode with (slightly) negative damping: they are not vacuous.

    The model's first mode gets zeta = -1e-4 (a growth rate of 0.8 /s at 1.2 kHz).
    """
    model = modal_model(bar_mesh, STEEL, mode_budget=50)
    ratios = model.damping_ratios.copy()
    ratios[0] = -1e-4
    growing = dataclasses.replace(model, damping_ratios=ratios)
    with pytest.raises(AssertionError, match="envelope rose"):
        assert_mode_envelopes_non_increasing(growing, [strike(growing)])
    x = synthesize_impacts(growing, [strike(growing)], duration_s=12.0).samples
    with pytest.raises(AssertionError, match="windowed energy rose"):
        assert_clip_energy_non_increasing(x, FS, 0.0, decay_window_s(growing))


# ------------------------------------------------------------------------------------------------ presets


#: A 300 x 16 x 6 mm rod: at the accurate preset's resolution (0.035) it has 196 nodes, under
#: synth.sound.modal.DENSE_MAX_DOFS, so the accurate budget of 400 modes is a dense solve (~0.5 s); the bundled
#: bar (369 nodes) goes to ARPACK for 406 of 1107 eigenpairs, ~13 s per Poisson ratio.
ROD_EXTENTS = (0.3, 0.016, 0.006)


def preset_rod_mesh(preset):
    return tetrahedralize(trimesh.creation.box(extents=ROD_EXTENTS), backend=preset.tet_backend,
                          resolution=preset.tet_resolution)


@pytest.fixture(scope="module", params=PRESET_NAMES)
def preset_rod(request):
    """(preset, the rod meshed with the preset's backend and resolution)."""
    preset = load_preset(request.param)
    return preset, preset_rod_mesh(preset)


@pytest.mark.parametrize("material", ["steel", "wood"])
def test_presets_keep_modes_below_nyquist_and_decays_stable(preset_rod, material):
    """Each preset's tet resolution, mode budget, band and sample rate on a steel and a wood rod.

    Checks: the band's top is at most Nyquist and every kept mode (undamped and damped) is inside it;
    a 1.5 s clip of two struck impacts (0.2 ms contacts) is finite float32 below 1e30; its free decay
    has spectral peaks only at modes below Nyquist (within a mode's bandwidth or 2 bins), no growing
    mode (1e-6) and no growing windowed energy (5 %).
    """
    preset, mesh = preset_rod
    fs = preset.sample_rate_hz
    model, caught = quiet_modal_model(mesh, material, mode_budget=preset.mode_budget,
                                      max_freq_hz=preset.max_freq_hz, sample_rate_hz=fs)
    assert NoAudibleModesWarning not in caught and model.n_modes >= 3
    assert model.band_hz[1] <= fs / 2
    assert np.all(model.frequencies_hz <= model.band_hz[1]) and np.all(model.damped_frequencies_hz < fs / 2)
    assert model.n_modes <= preset.mode_budget
    impacts = [strike(model, contact_duration_s=2e-4), strike(model, time_s=0.3, impulse_ns=0.5, contact_duration_s=2e-4)]
    clip = synthesize_impacts(model, impacts, sample_rate_hz=fs, duration_s=1.5)
    x = clip.samples
    assert clip.n_modes_synthesized == model.n_modes
    assert x.dtype == np.float32 and np.all(np.isfinite(x)) and 0 < np.abs(x).max() < FLOAT32_BOUND
    free = x[int(0.3 * fs) + 20 :]
    assert_peaks_at_modes(free, fs, model)
    assert_mode_envelopes_non_increasing(model, impacts, sample_rate_hz=fs, duration_s=0.45)
    assert_clip_energy_non_increasing(x, fs, 0.3 + 2e-4, decay_window_s(model, fs))


@pytest.mark.parametrize("synthesis_rate_hz", [8000, 16000, 22050])
def test_modes_above_nyquist_never_alias(synthesis_rate_hz):
    """A steel rod with the accurate preset's knobs (20 kHz band at 48 kHz) synthesized at a lower rate.

    Checks: exactly the modes below the new Nyquist are synthesized; the clip equals (to 1e-7 of the
    peak) the clip of the model cut at Nyquist, so the cut modes add nothing; no spectral peak
    (above -80 dB) lies off a kept mode, in particular none at a cut mode's folded frequency.
    """
    preset = load_preset("accurate")
    mesh = preset_rod_mesh(preset)
    model, _ = quiet_modal_model(mesh, STEEL, mode_budget=preset.mode_budget, max_freq_hz=preset.max_freq_hz,
                                 sample_rate_hz=preset.sample_rate_hz)
    nyquist = synthesis_rate_hz / 2
    kept = np.flatnonzero(model.damped_frequencies_hz < nyquist)
    cut = np.flatnonzero(model.damped_frequencies_hz >= nyquist)
    assert len(kept) >= 2 and len(cut) >= 2, "the case needs modes on both sides of Nyquist"
    impact = [strike(model)]
    full = synthesize_impacts(model, impact, sample_rate_hz=synthesis_rate_hz, duration_s=1.0)
    assert full.n_modes_synthesized == len(kept)
    below = dataclasses.replace(model, frequencies_hz=model.frequencies_hz[kept],
                                damping_ratios=model.damping_ratios[kept], mode_shapes=model.mode_shapes[:, kept])
    reference = synthesize_impacts(below, impact, sample_rate_hz=synthesis_rate_hz, duration_s=1.0).samples
    np.testing.assert_allclose(full.samples, reference, rtol=0, atol=1e-7 * np.abs(reference).max())
    peaks = assert_peaks_at_modes(full.samples[10:], synthesis_rate_hz, model)
    folded = np.abs((model.damped_frequencies_hz[cut] + nyquist) % synthesis_rate_hz - nyquist)
    clear = [f for f in folded if np.min(np.abs(model.damped_frequencies_hz[kept] - f)) > 10.0]
    assert clear, "no folded frequency is clear of the kept modes: the case checks nothing"
    for f in clear:
        assert len(peaks) == 0 or np.min(np.abs(peaks - f)) > 2.0, f"a peak at the folded frequency {f:.1f} Hz"


# ------------------------------------------------------------------------------------------------ meshes


def test_thin_plate_one_tet_layer():
    """A steel plate 200 x 40 x 1 mm (thickness 1/200 of the length), meshed by tetgen from a box.

    tetgen's quality bound (radius-edge 1.5) makes tets about as long as the plate is thick whatever the
    resolution knob (0.2 ... 0.02 give the same mesh), so the mesh is one tet layer: 5,664 nodes, all but
    2 Steiner points on the two faces; the 1/200 *square* plate would need ~28k nodes (83k DOFs), too
    slow here.
    Checks: one layer (99 % of the tets span the thickness, < 1 % of the nodes off the faces), checked
    tets, 6 rigid modes; the first mode is at least the Euler-Bernoulli value (conforming FEM bounds it
    from above; single-layer linear tets lock, measured 2.5x) and below 4x it; a 3 s clip is finite,
    no mode grows (1e-6), the clip energy does not grow (5 %).
    """
    length, width, thickness = 0.2, 0.04, 0.001
    mesh = tetrahedralize(trimesh.creation.box(extents=(length, width, thickness)), resolution=0.1)
    z = mesh.vertices[:, 2]
    off_faces = np.abs(np.abs(z) - thickness / 2) > 1e-6 * thickness
    span = np.ptp(z[mesh.tets], axis=1)
    assert np.mean(off_faces) < 0.01 and np.mean(span > (1 - 1e-6) * thickness) > 0.99, "not one tet layer"
    check_tetmesh(mesh, expected_volume=length * width * thickness)
    model, caught = quiet_modal_model(mesh, STEEL, mode_budget=20)
    assert model.rigid_modes_dropped == 6 and model.n_modes == 20
    assert np.all(np.isfinite(model.mode_shapes)) and np.all(model.decay_rates_per_s > 0)
    euler_bernoulli = 22.3733 / (2 * np.pi * length**2) * math.sqrt(
        STEEL.youngs_modulus_pa * thickness**2 / (12 * STEEL.density_kg_m3))
    assert euler_bernoulli <= model.frequencies_hz[0] <= 4 * euler_bernoulli, (model.frequencies_hz[0], euler_bernoulli)
    x = synthesize_impacts(model, [strike(model)], duration_s=3.0).samples
    assert np.all(np.isfinite(x)) and 0 < np.abs(x).max() < FLOAT32_BOUND
    assert_mode_envelopes_non_increasing(model, [strike(model)])
    assert_clip_energy_non_increasing(x, FS, 0.0, decay_window_s(model))


def _squeezed_bar(fraction: float) -> tuple[TetMesh, TetMesh]:
    """The bar as a structured 30 x 4 x 1 box mesh, and a copy whose 15th node plane is moved to
    ``fraction`` of its cell from the 14th: that column's tets become slivers."""
    regular = structured_box_tetmesh((0.3, 0.032, 0.008), (30, 4, 1))
    vertices = regular.vertices.copy()
    planes = np.unique(vertices[:, 0])
    vertices[np.isclose(vertices[:, 0], planes[15]), 0] = planes[14] + fraction * (planes[15] - planes[14])
    return regular, TetMesh(vertices, regular.tets, backend="structured")


def test_near_degenerate_tets():
    """Slivers of quality 1.4e-3 (just above the 1e-4 rejection threshold) in a steel bar.

    Checks: the mesh passes check_tetmesh; 6 rigid modes; Phi^T M Phi = I to 1e-8 despite the stiff
    slivers; the first five frequencies within 5 % of the unsqueezed mesh's; a 2 s clip is finite, no
    mode grows (1e-6) and the clip energy does not grow (5 %).
    """
    regular, squeezed = _squeezed_bar(1e-3)
    quality = tet_quality(squeezed.vertices, squeezed.tets)
    assert DEGENERATE_QUALITY < quality.min() < 1e-2
    check_tetmesh(squeezed, expected_volume=0.3 * 0.032 * 0.008)
    model, _ = quiet_modal_model(squeezed, STEEL, mode_budget=30)
    reference, _ = quiet_modal_model(regular, STEEL, mode_budget=30)
    assert model.rigid_modes_dropped == 6 and model.n_modes >= 5
    mass = assemble_mass(model.vertices, model.tets, density_kg_m3=STEEL.density_kg_m3)
    gram = model.mode_shapes.T @ (mass @ model.mode_shapes)
    np.testing.assert_allclose(gram, np.eye(model.n_modes), atol=1e-8, rtol=0)
    np.testing.assert_allclose(model.frequencies_hz[:5], reference.frequencies_hz[:5], rtol=0.05)
    x = synthesize_impacts(model, [strike(model)], duration_s=2.0).samples
    assert np.all(np.isfinite(x)) and 0 < np.abs(x).max() < FLOAT32_BOUND
    assert_mode_envelopes_non_increasing(model, [strike(model)])
    assert_clip_energy_non_increasing(x, FS, 0.0, decay_window_s(model))


# ----------------------------------------------------------------------------------------------- damping

DAMPING_CASES = ["none", "steel", "wood", "near_critical", "partly_overdamped", "all_overdamped"]


def _damped(bar_mesh, case: str) -> Material:
    first = modal_model(bar_mesh, STEEL, mode_budget=50)
    omega = first.angular_frequencies_rad_s
    if case == "none":
        return STEEL.with_values(damping_stiffness_s=0.0, damping_mass_per_s=0.0)
    if case == "steel":
        return STEEL
    if case == "wood":  # wood's damping on steel's stiffness
        wood = get_material("wood")
        return STEEL.with_values(damping_stiffness_s=wood.damping_stiffness_s, damping_mass_per_s=wood.damping_mass_per_s)
    if case == "near_critical":  # the first mode at zeta = 1 - 1e-9, the others lighter
        return STEEL.with_values(damping_stiffness_s=0.0, damping_mass_per_s=2.0 * (1.0 - 1e-9) * float(omega[0]))
    if case == "partly_overdamped":  # modes above the middle one have zeta >= 1
        return STEEL.with_values(damping_stiffness_s=2.0 / float(omega[len(omega) // 2]), damping_mass_per_s=0.0)
    if case == "all_overdamped":
        return STEEL.with_values(damping_stiffness_s=0.0, damping_mass_per_s=1e8)
    raise ValueError(case)


@pytest.mark.parametrize("case", DAMPING_CASES)
def test_damping_from_none_to_overdamped(bar_mesh, case):
    """Rayleigh damping from none to overdamped on the steel bar.

    Checks: decay rates finite and >= 0 (> 0 when damped), 0 <= zeta < 1, overdamped modes dropped and
    counted; all overdamped -> NoAudibleModesWarning and silence; the default clip length works (it
    divided by the slowest decay rate, 0 without damping); no mode grows (1e-6; undamped: constant to
    1e-6 over 10 s) and the clip energy does not grow (5 %; undamped: constant to 5 %).
    """
    material = _damped(bar_mesh, case)
    model, caught = quiet_modal_model(bar_mesh, material, mode_budget=50)
    assert np.all(np.isfinite(model.decay_rates_per_s)) and np.all(model.decay_rates_per_s >= 0)
    assert np.all((model.damping_ratios >= 0) & (model.damping_ratios < 1))
    if case == "all_overdamped":
        assert NoAudibleModesWarning in caught and model.n_modes == 0 and model.overdamped_dropped > 0
        clip = synthesize_impacts(model, [strike(model)])
        assert clip.samples.size > 0 and not clip.samples.any()
        return
    assert NoAudibleModesWarning not in caught and model.n_modes >= 3
    if case == "none":
        assert np.all(model.damping_ratios == 0)
    else:
        assert np.all(model.decay_rates_per_s > 0)
    if case == "partly_overdamped":
        assert model.overdamped_dropped > 0
    if case == "near_critical":
        assert model.damping_ratios[0] == pytest.approx(1.0 - 1e-9, abs=1e-12)

    default = synthesize_impacts(model, [strike(model)])  # default length: last impact + 60 dB (at most 10 s)
    assert np.all(np.isfinite(default.samples)) and np.abs(default.samples).max() > 0
    undamped = case == "none"
    assert_mode_envelopes_non_increasing(model, [strike(model)], duration_s=10.0 if undamped else 0.5,
                                         constant=undamped)
    window = decay_window_s(model)
    x = synthesize_impacts(model, [strike(model)], duration_s=max(6 * window, 1.0)).samples
    assert np.all(np.isfinite(x)) and np.abs(x).max() < FLOAT32_BOUND
    assert_clip_energy_non_increasing(x, FS, 0.0, window, constant=undamped)


@pytest.mark.parametrize("gap", [1e-6, 1e-12])
@pytest.mark.parametrize("quantity", ["displacement", "velocity", "acceleration"])
def test_near_critical_mode_is_exact(bar_mesh, gap, quantity):
    """One mode at zeta = 1 - gap: w_d = w sqrt(2 gap) is 1.4e-3 ... 1.4e-6 of w, so the state's amplitude
    ``g / w_d`` is huge while the response is ~``g t e^{-w t}``.  It equals the closed form
    ``g T e^{-zeta w t} sin(w_d t) / w_d`` (and its derivatives) to 1e-6 of the peak."""
    base = modal_model(bar_mesh, STEEL, mode_budget=50)
    omega = float(base.angular_frequencies_rad_s[0])
    material = STEEL.with_values(damping_stiffness_s=0.0, damping_mass_per_s=2.0 * (1.0 - gap) * omega)
    model = one_mode(modal_model(bar_mesh, material, mode_budget=50), 0)
    impact = strike(model, time_s=1.3e-4)
    x = synthesize_impacts(model, [impact], duration_s=0.01, quantity=quantity).samples.astype(np.float64)
    zeta = float(model.damping_ratios[0])
    omega_d = omega * math.sqrt((1.0 - zeta) * (1.0 + zeta))
    v = corner_vertex(model)
    d = np.asarray(DIRECTION) / np.linalg.norm(DIRECTION)
    phi = float(d @ model.mode_displacements(v)[:, 0])
    t = np.arange(len(x)) / FS - impact.time_s
    after = t >= 0
    s = -zeta * omega + 1j * omega_d
    power = {"displacement": 0, "velocity": 1, "acceleration": 2}[quantity]
    expected = np.zeros_like(x)
    expected[after] = (impact.impulse_ns * phi * phi * s**power * np.exp(s * t[after]) / omega_d).imag
    assert np.all(np.isfinite(x)) and np.abs(expected).max() > 0
    np.testing.assert_allclose(x, expected, rtol=0, atol=1e-6 * np.abs(expected).max())


# ------------------------------------------------------------------------------------------------ contacts


@pytest.mark.parametrize("material", ["wood", "mdf"])
@pytest.mark.parametrize("contact_duration_s", [1e-3, 5e-3, 2e-2])
def test_soft_contacts_on_damped_modes_match_the_ode(bar_mesh, material, contact_duration_s):
    """Half-sine contacts up to 5 ms (the longest synth.physics.events gives) and 20 ms (longer than a block)
    on the lowest and the three most damped modes of a wood and an MDF bar (zeta up to 0.28; zeta w tau
    up to 650), until 1.5 ms after the pulse.

    The pulse's Laplace transform at such a pole grows like exp(zeta w tau) (> 100 in every case here,
    1e73 for MDF at 5 ms): referred to the pulse start, as synthesis did before, it overflowed to Inf or
    gave spikes of 1e29 during the contact.
    Checks: displacement, velocity and acceleration equal an independent ODE integration (DOP853,
    rtol 1e-11) of each mode driven by the half-sine, during and after the pulse, to 1e-6 of the peak.
    """
    from scipy.integrate import solve_ivp

    full = modal_model(bar_mesh, material, mode_budget=100)
    picked = [0, *range(full.n_modes - 3, full.n_modes)]  # the lowest and the three most damped modes
    model = dataclasses.replace(full, frequencies_hz=full.frequencies_hz[picked], damping_ratios=full.damping_ratios[picked],
                                mode_shapes=full.mode_shapes[:, picked])
    tau, t0, impulse = contact_duration_s, 1.2345e-3, 1e-2
    impact = strike(model, time_s=t0, impulse_ns=impulse, contact_duration_s=tau)
    duration = t0 + tau + 1.5e-3
    t = np.arange(int(round(duration * FS))) / FS
    d = np.asarray(DIRECTION) / np.linalg.norm(DIRECTION)
    phi = d @ model.mode_displacements(corner_vertex(model))
    a = np.pi / tau

    def force(time):
        return 0.5 * a * np.sin(a * (time - t0)) if t0 <= time < t0 + tau else 0.0

    reference = {q: np.zeros_like(t) for q in ("displacement", "velocity", "acceleration")}
    after = t >= t0
    for i in range(model.n_modes):
        omega, zeta, g = float(model.angular_frequencies_rad_s[i]), float(model.damping_ratios[i]), impulse * phi[i]
        sol = solve_ivp(lambda time, y, g=g, zeta=zeta, omega=omega: [y[1], g * force(time) - 2 * zeta * omega * y[1] - omega**2 * y[0]],
                        (t0, t[-1]), [0.0, 0.0], t_eval=t[after], method="DOP853", rtol=1e-11, atol=1e-22,
                        max_step=tau / 40)
        forcing = g * np.array([force(time) for time in sol.t])
        reference["displacement"][after] += phi[i] * sol.y[0]
        reference["velocity"][after] += phi[i] * sol.y[1]
        reference["acceleration"][after] += phi[i] * (forcing - 2 * zeta * omega * sol.y[1] - omega**2 * sol.y[0])
    omega = model.angular_frequencies_rad_s
    poles = -model.damping_ratios * omega + 1j * omega * np.sqrt(1 - model.damping_ratios**2)
    with np.errstate(over="ignore", invalid="ignore"):
        start_weight = np.abs(contact_spectrum(poles, tau))
    assert not np.all(start_weight < 100), "not the regime where the weight at the pulse start blows up"
    for quantity, expected in reference.items():
        x = synthesize_impacts(model, [impact], duration_s=duration, quantity=quantity).samples.astype(np.float64)
        assert np.all(np.isfinite(x))
        np.testing.assert_allclose(x, expected, rtol=0, atol=1e-6 * np.abs(expected).max(), err_msg=quantity)


# -------------------------------------------------------------------------------------- long clips, range


def test_float32_synthesis_of_a_60_s_decay_matches_float64(bar_mesh):
    """A lightly damped steel bar (T60 ~ 50 s for its lowest mode) struck at 0 s and 23.4567 s, 60 s at
    44.1 kHz (2.6M samples, 5,168 blocks of state recursion), against the float64 sum of damped
    sinusoids computed directly from the modes.

    Tolerance: |float32 - float64| <= 1e-7 of the local peak in every 1 s window (the last one is 83 dB
    down), i.e. float32's rounding (2^-24 = 6e-8 of each sample; measured 5.8e-8) and no drift of the
    5,168-step state recursion.  The free decay after the second impact neither grows per mode (1e-6)
    nor as clip energy (5 %).
    """
    material = STEEL.with_values(damping_stiffness_s=1e-9, damping_mass_per_s=0.2)
    model = modal_model(bar_mesh, material, mode_budget=50)
    impacts = [strike(model), strike(model, time_s=23.4567, impulse_ns=0.3)]
    duration = 60.0
    x = synthesize_impacts(model, impacts, duration_s=duration, quantity="acceleration").samples
    assert x.dtype == np.float32 and x.shape == (int(duration * FS),) and np.all(np.isfinite(x))

    t = np.arange(len(x)) / FS
    d = np.asarray(DIRECTION) / np.linalg.norm(DIRECTION)
    phi = d @ model.mode_displacements(corner_vertex(model))
    omega, zeta = model.angular_frequencies_rad_s, model.damping_ratios
    s = -zeta * omega + 1j * omega * np.sqrt(1 - zeta**2)
    reference = np.zeros(len(x))
    for impact in impacts:
        first = int(math.ceil(impact.time_s * FS - 1e-9))
        dt = t[first:] - impact.time_s
        for i in range(model.n_modes):
            reference[first:] += (impact.impulse_ns * phi[i] ** 2 * s[i] ** 2 / s[i].imag * np.exp(s[i] * dt)).imag
    error = np.abs(x.astype(np.float64) - reference)
    assert error.max() <= 1e-7 * np.abs(reference).max(), error.max() / np.abs(reference).max()
    per_second = error.reshape(60, FS).max(axis=1) / np.abs(reference).reshape(60, FS).max(axis=1)
    assert per_second.max() <= 1e-7, per_second.max()
    last_second = np.abs(reference[-FS:]).max() / np.abs(reference).max()
    assert 1e-5 < last_second < 1e-2, "the decay should still be audible but far down at 60 s"

    assert_mode_envelopes_non_increasing(model, impacts, duration_s=24.0)
    assert_clip_energy_non_increasing(x, FS, impacts[1].time_s, decay_window_s(model))


def test_output_range_and_normalization_policy(bar_mesh, tmp_path):
    """The documented policy (synth.sound.audio's docstring): samples are physical and never normalized or
    clipped by synthesis; a value beyond float32 raises AudioError rather than becoming Inf;
    normalize_peak scales to 0.9 (silence stays silent, gain 1); FLOAT WAVs keep values beyond 1
    exactly; PCM_16 WAVs clip to [-1, 1].
    A 1e3 N s strike on the stiffest, lightest audible object of the grid (E 1e12, rho 10, 10 m) stays
    below 1e30."""
    light = Material(name="light", youngs_modulus_pa=1e12, poisson_ratio=0.0, density_kg_m3=10.0,
                     damping_stiffness_s=STEEL.damping_stiffness_s, damping_mass_per_s=STEEL.damping_mass_per_s)
    model, _ = quiet_modal_model(bar_mesh, light, size_m=10.0)
    assert model.n_modes > 0
    loud = synthesize_impacts(model, [strike(model, impulse_ns=1e3)], duration_s=0.2).samples
    assert np.all(np.isfinite(loud)) and 1.0 < np.abs(loud).max() < FLOAT32_BOUND
    with pytest.raises(AudioError, match="do not fit float32"):
        synthesize_impacts(model, [strike(model, impulse_ns=1e3)], duration_s=0.05,
                           mode_transfer=np.full(model.n_modes, 1e36))
    scaled, gain = normalize_peak(loud)
    assert scaled.dtype == np.float32 and np.abs(scaled).max() == pytest.approx(0.9, rel=1e-6)
    np.testing.assert_allclose(scaled, loud.astype(np.float64) * gain, rtol=1e-6, atol=1e-7)
    silence, unit = normalize_peak(np.zeros(100, dtype=np.float32))
    assert unit == 1.0 and not silence.any()
    raw = np.array([0.5, 3.0, -1e20, 1e-30], dtype=np.float32)
    y, _ = soundfile.read(write_wav(tmp_path / "float.wav", raw, 8000), dtype="float32")
    np.testing.assert_array_equal(y, raw)
    y, _ = soundfile.read(write_wav(tmp_path / "pcm.wav", raw, 8000, subtype="PCM_16"), dtype="float64")
    assert np.all(np.abs(y) <= 1.0) and y[1] == pytest.approx(1.0, abs=1e-4) and y[2] == -1.0


# ---------------------------------------------------------------------------------------------- warnings


@pytest.mark.parametrize("case", ["steel_1mm", "soft_heavy_10m", "fast_band_2cm_steel"])
def test_no_audible_mode_warns_and_is_silent(bar_mesh, case):
    """Settings that leave no mode in the band warn NoAudibleModesWarning (naming the lowest mode) and
    give an exactly silent clip of the requested length: a 1 mm steel bar (rings in the MHz), a 10 m
    bar of E 1e5 Pa and rho 20,000 kg/m^3 (every mode below 20 Hz), a 2 cm steel bar at the fast preset's
    10 kHz band edge (first mode ~19 kHz)."""
    sample_rate, max_freq = FS, None
    if case == "steel_1mm":
        material, size = STEEL, 1e-3
    elif case == "soft_heavy_10m":
        material, size = Material(name="soft", youngs_modulus_pa=1e5, poisson_ratio=0.3, density_kg_m3=20_000.0), 10.0
    else:
        fast = load_preset("fast")
        material, size, sample_rate, max_freq = STEEL, 0.02, fast.sample_rate_hz, fast.max_freq_hz
    with pytest.warns(NoAudibleModesWarning, match="lowest elastic mode"):
        model = modal_model(bar_mesh, material, size_m=size, sample_rate_hz=sample_rate, max_freq_hz=max_freq)
    assert model.n_modes == 0
    clip = synthesize_impacts(model, [strike(model, impulse_ns=1e3)], sample_rate_hz=sample_rate, duration_s=0.5)
    assert clip.samples.shape == (sample_rate // 2,) and not clip.samples.any()
    assert clip.n_modes_synthesized == 0


def test_scene_object_without_audible_modes_warns_naming_it():
    """In a scene, an object whose modes all lie above the band (a 1 cm steel ball rings near 0.5 MHz) is
    silent, and synthesize_clip warns NoAudibleModesWarning naming the object, its shape, material and size."""
    from synth.dataset.clip import synthesize_clip
    from synth.physics.scenes import load_scene

    scene = load_scene("steel_ball_drop", preset="fast")
    scene = dataclasses.replace(scene, duration_s=1.0,
                                objects=(dataclasses.replace(scene.objects[0], size_m=0.01, drop_height_m=0.1),))
    with pytest.warns(NoAudibleModesWarning, match=r"object '.*' \(ball_toy, steel, 0.01 m\) has no mode"):
        clip = synthesize_clip(scene, seed=0)
    assert clip.objects[0].n_impacts > 0 and clip.objects[0].n_modes == 0
    assert not clip.audio.any()


# ------------------------------------------------------------------------------------------ many objects


def test_twenty_object_clip_is_finite():
    """A flat-ground clip with 20 sampled objects (the SampleConfig maximum), 1.5 s, with the fast
    preset's knobs (cheap shapes: blocks and boxes, one VHACD part each; wood and polycarbonate).

    Checks: 20 labelled objects, most of them hit and with modes; float32 audio of the clip's length,
    finite and non-silent, below 1e30, normalizable to peak 0.9.
    """
    from synth.dataset.clip import synthesize_clip
    from synth.physics.scenes import load_scene

    scene = load_preset("fast").apply(load_scene("flat_ground_drop_three"))
    scene = dataclasses.replace(scene, duration_s=1.5, sample=dataclasses.replace(
        scene.sample, count=20, categories=("block", "box_with_lid"), materials=("wood", "polycarbonate")))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ModeBudgetWarning)
        clip = synthesize_clip(scene, seed=1)
    assert len(clip.objects) == 20
    assert sum(o.n_impacts > 0 and o.n_modes > 0 for o in clip.objects) >= 15
    audio = clip.audio
    assert audio.dtype == np.float32 and audio.shape == (int(round(1.5 * scene.sample_rate_hz)),)
    assert np.all(np.isfinite(audio)) and 0 < np.abs(audio).max() < FLOAT32_BOUND
    scaled, _ = normalize_peak(audio)
    assert np.abs(scaled).max() == pytest.approx(0.9, rel=1e-6)
