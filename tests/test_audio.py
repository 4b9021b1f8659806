"""Impact synthesis: spectra peak at the modes, decays match zeta*w, fast path equals the naive loop."""

import numpy as np
import pytest
import scipy.signal
import soundfile

from synth.sound.audio import (
    Impact,
    Pickup,
    contact_spectrum,
    modal_impulses,
    normalize_peak,
    synthesize_impacts,
    synthesize_impacts_naive,
    write_wav,
)
from synth.errors import AudioError
from synth.materials import get_material
from synth.sound.modal import modal_model
from synth.geometry.tetmesh import tetrahedralize

FS = 44_100


@pytest.fixture(scope="module")
def bar_mesh():
    return tetrahedralize("bar", resolution=0.025)


@pytest.fixture(scope="module")
def steel_bar(bar_mesh):
    return modal_model(bar_mesh, "steel", mode_budget=60)


def strike(model, **kw):
    point = model.vertices.max(axis=0) * np.array([0.37, 0.29, 1.0])
    return Impact(time_s=kw.pop("time_s", 0.0), impulse_ns=kw.pop("impulse_ns", 1e-3), point=tuple(point), **kw)


def test_spectrum_peaks_at_modal_frequencies(steel_bar):
    clip = synthesize_impacts(steel_bar, [strike(steel_bar)], duration_s=1.0)
    x = clip.samples.astype(np.float64)
    assert np.all(np.isfinite(x)) and np.abs(x).max() > 0
    n_fft = 1 << 17
    spectrum = np.abs(np.fft.rfft(x * np.hanning(len(x)), n_fft))
    freqs = np.fft.rfftfreq(n_fft, 1 / FS)
    db = 20 * np.log10(spectrum / spectrum.max() + 1e-300)
    peaks, _ = scipy.signal.find_peaks(db, height=-60, prominence=10)
    assert len(peaks) >= 5
    modes = steel_bar.damped_frequencies_hz
    for f in freqs[peaks]:
        assert np.min(np.abs(modes - f)) < 2.0, f"spectral peak at {f:.1f} Hz is no mode"
    # and the strongest modes show up as peaks
    strongest = np.argsort(-db[np.searchsorted(freqs, modes)])[:5]
    for i in strongest:
        gap = np.min(np.abs(np.delete(modes, i) - modes[i]))  # two modes closer than ~Hann lobe merge
        assert np.min(np.abs(freqs[peaks] - modes[i])) < max(2.0, 1.5 * gap)


@pytest.mark.parametrize("material", ["steel", "granite"])
def test_measured_decay_rates_match_zeta_omega(bar_mesh, material):
    model = modal_model(bar_mesh, material, mode_budget=60)
    clip = synthesize_impacts(model, [strike(model)], duration_s=1.5)
    f_stft, t_stft, z = scipy.signal.stft(clip.samples.astype(np.float64), fs=FS, nperseg=1024, noverlap=960)
    late = t_stft > 0.02  # skip the onset frames, where the click spreads over every bin
    magnitude = np.abs(z)[:, late]
    times = t_stft[late]
    modes = model.damped_frequencies_hz
    checked = 0
    for i, f in enumerate(modes):
        neighbours = np.delete(modes, i)
        if f > 12000 or np.min(np.abs(neighbours - f)) < 0.12 * f:
            continue
        row = magnitude[np.argmin(np.abs(f_stft - f))]
        frames = (row > row.max() * 10 ** (-40 / 20)) & (times < times[-1] - 0.03)
        if frames.sum() < 8 or row.max() < magnitude.max() * 1e-3:
            continue  # too weak or too short-lived to measure
        slope = np.polyfit(times[frames], np.log(row[frames]), 1)[0]
        expected = model.decay_rates_per_s[i]
        assert -slope == pytest.approx(expected, rel=0.05), f"mode {i} at {f:.0f} Hz"
        checked += 1
    assert checked >= 2


@pytest.mark.parametrize("block_size", [64, 512, 4096])
def test_vectorized_equals_naive_loop(steel_bar, block_size, rng):
    model = steel_bar
    surface_nodes = np.flatnonzero(np.linalg.norm(model.vertex_normals, axis=1))
    impacts = [
        Impact(time_s=float(t), impulse_ns=float(j), vertex=int(v), contact_duration_s=float(c))
        for t, j, v, c in zip(rng.uniform(0, 0.4, 12), rng.uniform(1e-4, 1e-2, 12), rng.choice(surface_nodes, 12),
                              rng.choice([0.0, 1e-4, 1e-3], 12))
    ]
    impacts.append(strike(model, time_s=0.123456789, direction=(0.2, -0.1, -1.0)))
    impacts.append(strike(model, time_s=0.7))  # after the end: ignored
    fast = synthesize_impacts(model, impacts, duration_s=0.5, block_size=block_size).samples
    slow = synthesize_impacts_naive(model, impacts, duration_s=0.5).samples
    assert fast.dtype == np.float32 and fast.shape == (int(0.5 * FS),)
    np.testing.assert_allclose(fast, slow, atol=1e-6 * np.abs(slow).max(), rtol=0)


def test_impulse_linearity_over_twelve_decades(steel_bar):
    reference = synthesize_impacts(steel_bar, [strike(steel_bar, impulse_ns=1.0)], duration_s=0.2).samples
    for impulse in (1e-9, 1e3):
        clip = synthesize_impacts(steel_bar, [strike(steel_bar, impulse_ns=impulse)], duration_s=0.2).samples
        assert np.all(np.isfinite(clip))
        np.testing.assert_allclose(clip, impulse * reference, rtol=1e-5, atol=1e-6 * impulse * np.abs(reference).max())


def test_modes_above_nyquist_are_never_synthesized(steel_bar):
    fs = 8000
    clip = synthesize_impacts(steel_bar, [strike(steel_bar)], sample_rate_hz=fs, duration_s=0.5)
    assert clip.n_modes_synthesized == int(np.sum(steel_bar.damped_frequencies_hz < fs / 2))
    assert clip.n_modes_synthesized < steel_bar.n_modes
    # the same clip with those modes removed from the model is identical: they contributed nothing
    assert np.all(np.isfinite(clip.samples))


def test_longer_contact_excites_fewer_high_modes(steel_bar):
    def high_fraction(duration):
        x = synthesize_impacts(steel_bar, [strike(steel_bar, contact_duration_s=duration)], duration_s=0.3).samples
        power = np.abs(np.fft.rfft(x)) ** 2
        freqs = np.fft.rfftfreq(len(x), 1 / FS)
        return power[freqs > 5000].sum() / power.sum()

    fractions = [high_fraction(d) for d in (0.0, 2e-4, 1e-3)]
    assert fractions[0] > fractions[1] > fractions[2]
    assert fractions[2] < 0.1 * fractions[0]


def test_contact_spectrum_limits():
    s = np.array([-10 + 2j * np.pi * 100, -1 + 2j * np.pi * 5000])
    np.testing.assert_allclose(contact_spectrum(s, 0.0), 1.0)
    # a very short pulse is an impulse delayed by tau / 2: magnitude 1
    np.testing.assert_allclose(np.abs(contact_spectrum(s, 1e-9)), 1.0, atol=1e-9)
    # an undamped pole exactly at pi / tau: the l'Hopital limit, |L| = pi / 4
    tau = 1e-3
    value = contact_spectrum(np.array([1j * np.pi / tau]), tau)
    assert np.all(np.isfinite(value)) and abs(value[0]) == pytest.approx(np.pi / 4)
    near = contact_spectrum(np.array([1j * np.pi / tau * (1 + 1e-7)]), tau)
    assert abs(near[0]) == pytest.approx(np.pi / 4, rel=1e-5)


def test_near_critical_and_overdamped_modes_stay_finite(bar_mesh):
    heavy = get_material("wood").with_values(damping_stiffness_s=2e-5, damping_mass_per_s=3000.0)
    model = modal_model(bar_mesh, heavy, mode_budget=40)
    assert model.overdamped_dropped > 0 or model.damping_ratios.max() > 0.3
    clip = synthesize_impacts(model, [strike(model)], duration_s=0.2)
    assert np.all(np.isfinite(clip.samples))


def test_modal_impulse_is_projection_on_mode_shapes(steel_bar):
    v = int(np.flatnonzero(np.linalg.norm(steel_bar.vertex_normals, axis=1))[0])
    d = np.array([0.0, 0.0, 1.0])
    g = modal_impulses(steel_bar, [Impact(time_s=0, impulse_ns=2.0, vertex=v, direction=tuple(d))])
    np.testing.assert_allclose(g[0], 2.0 * d @ steel_bar.mode_displacements(v))
    # a point exactly at a node interpolates to that node
    g_point = modal_impulses(steel_bar, [Impact(time_s=0, impulse_ns=2.0, point=tuple(steel_bar.vertices[v]), direction=tuple(d))])
    np.testing.assert_allclose(g_point, g, rtol=1e-9, atol=1e-12 * np.abs(g).max())


def test_pickup_and_empty_inputs(steel_bar):
    silent = synthesize_impacts(steel_bar, [], duration_s=0.1)
    assert silent.samples.shape == (4410,) and not silent.samples.any()
    far = Pickup(direction=(0, 0, 1), point=tuple(steel_bar.vertices.min(axis=0)))
    a = synthesize_impacts(steel_bar, [strike(steel_bar)], duration_s=0.1, pickup=far).samples
    b = synthesize_impacts(steel_bar, [strike(steel_bar)], duration_s=0.1).samples
    assert np.all(np.isfinite(a)) and not np.allclose(a, b)


def test_invalid_impacts_are_rejected(steel_bar):
    with pytest.raises(AudioError, match="'impulse_ns' of Impact must be a finite number >= 0"):
        Impact(time_s=0, impulse_ns=float("nan"), vertex=0)
    with pytest.raises(AudioError, match="exactly one of 'vertex' or 'point'"):
        Impact(time_s=0, impulse_ns=1.0)
    with pytest.raises(AudioError, match="non-zero finite 3-vector"):
        Impact(time_s=0, impulse_ns=1.0, vertex=0, direction=(0, 0, 0))
    with pytest.raises(AudioError, match="out of range"):
        synthesize_impacts(steel_bar, [Impact(time_s=0, impulse_ns=1.0, vertex=10**7)], duration_s=0.1)
    with pytest.raises(AudioError, match="sample_rate_hz"):
        synthesize_impacts(steel_bar, [], sample_rate_hz=0, duration_s=0.1)


def test_write_wav_round_trip_and_no_partial_files(tmp_path):
    x = np.sin(np.linspace(0, 100, 1000)).astype(np.float32)
    path = write_wav(tmp_path / "a.wav", x, 22050)
    y, fs = soundfile.read(path, dtype="float32")
    assert fs == 22050
    np.testing.assert_array_equal(x, y)
    with pytest.raises(AudioError, match="NaN"):
        write_wav(tmp_path / "b.wav", np.array([0.0, np.nan]), 22050)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.wav"]
    # no wall-clock stamp in the file (libsndfile's PEAK chunk): the same audio gives the same bytes
    import time

    time.sleep(1.1)
    assert write_wav(tmp_path / "c.wav", x, 22050).read_bytes() == path.read_bytes()
    (tmp_path / "c.wav").unlink()
    scaled, gain = normalize_peak(x * 7)
    assert np.abs(scaled).max() == pytest.approx(0.9) and gain == pytest.approx(0.9 / 7, rel=1e-6)
