"""``audible-shapes bench``: its error metrics on cases with known answers, and a small end-to-end run."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from experiments.bench import run_bench
from synth.dataset.fidelity import (
    QUICK,
    growth_exponent,
    image_error,
    impact_timing_error_ms,
    log_spectral_distance_db,
    matched_frequency_error,
    pareto_front,
    transfer_magnitude_error_db,
)
from synth.physics.events import ImpactEvent


def _tone(freqs, rate, seconds=1.0):
    t = np.arange(int(rate * seconds)) / rate
    return sum(np.sin(2 * np.pi * f * t) * np.exp(-3 * t) for f in freqs)


def test_log_spectral_distance():
    ref = _tone([440, 3000, 15000], 48000)
    assert log_spectral_distance_db(ref, 48000, ref, 48000) == pytest.approx(0.0, abs=1e-9)
    noise = np.random.default_rng(0).normal(size=48000)  # every bin far above the floor
    assert log_spectral_distance_db(2 * noise, 48000, noise, 48000) == pytest.approx(20 * math.log10(2), rel=1e-6)
    assert log_spectral_distance_db(2 * ref, 48000, ref, 48000) > 0.5
    # the same band-limited signal at 22.05 kHz, resampled: close; without the 15 kHz partial: clearly worse
    low_same = _tone([440, 3000], 22050)
    ref_low = _tone([440, 3000], 48000)
    assert log_spectral_distance_db(low_same, 22050, ref_low, 48000) < 2.0
    assert log_spectral_distance_db(low_same, 22050, ref, 48000) > log_spectral_distance_db(low_same, 22050, ref_low, 48000) + 1


def test_matched_frequency_error():
    ref = np.array([100.0, 200.0, 300.0])
    assert matched_frequency_error(ref, ref) == 0.0
    assert matched_frequency_error(ref * 1.1, ref) == pytest.approx(10.0)
    # order does not matter; an extra spurious mode is left unmatched rather than shifting the pairing
    assert matched_frequency_error([300.0, 150.0, 100.0, 200.0], ref) == pytest.approx(0.0)
    # a missing mode counts as 100 % off
    assert matched_frequency_error([100.0, 200.0], ref) == pytest.approx(100 / 3)


def _event(body, t):
    return ImpactEvent(time_s=t, body=body, other=-1, other_name="ground", point_world_m=(0, 0, 0),
                       direction_world=(0, 0, 1), impulse_ns=1.0, contact_duration_s=1e-4)


def test_impact_timing_error():
    ref = [_event(0, 0.1), _event(0, 0.5), _event(1, 0.2)]
    assert impact_timing_error_ms(ref, ref) == 0.0
    shifted = [_event(0, 0.102), _event(0, 0.504), _event(1, 0.2)]
    assert impact_timing_error_ms(shifted, ref) == pytest.approx((2 + 4 + 0) / 3)
    assert impact_timing_error_ms(shifted, ref, n_impacts=1) == pytest.approx(1.0)
    # an impact on the wrong body does not count as a match
    assert impact_timing_error_ms([_event(0, 0.1), _event(0, 0.5), _event(0, 0.2)], ref) > 100


def test_transfer_magnitude_error_ignores_a_global_gain():
    rng = np.random.default_rng(0)
    ref = rng.normal(size=(64, 5)) + 1j * rng.normal(size=(64, 5))
    assert transfer_magnitude_error_db(1e-3 * ref, ref) == pytest.approx(0.0, abs=1e-9)
    unit = np.exp(1j * rng.uniform(0, 2 * np.pi, size=(64, 5)))  # |F| = 1: every direction within the window
    assert transfer_magnitude_error_db(3 * unit, unit) == pytest.approx(0.0, abs=1e-9)
    tilted, ref = unit * np.array([1, 2, 4, 8, 16]), unit  # per-mode gains of 0, 6, 12, 18, 24 dB
    assert transfer_magnitude_error_db(tilted, ref) == pytest.approx(np.std(20 * np.log10([1, 2, 4, 8, 16])), rel=1e-6)


def test_image_error_upsamples_and_holds_frames():
    ref = np.zeros((4, 8, 8, 3), np.uint8)
    ref[2:] = 255  # white from the third frame on
    times_ref = np.arange(4) / 4.0
    assert image_error(ref, times_ref, ref, times_ref) == 0.0
    half_rate = ref[::2]  # frames at t = 0, 0.5: held, they reproduce the reference exactly
    assert image_error(half_rate, times_ref[::2], ref, times_ref) == pytest.approx(0.0)
    small = np.full((4, 4, 4, 3), 51, np.uint8)
    assert image_error(small, times_ref, np.full_like(ref, 51), times_ref) == pytest.approx(0.0, abs=1e-4)
    mask = np.zeros((8, 8), bool)
    mask[:2] = True
    other = ref.copy()
    other[:, 4:] = 128  # differs only outside the mask
    assert image_error(other, times_ref, ref, times_ref, mask=mask) == 0.0
    assert image_error(other, times_ref, ref, times_ref) > 0


def test_growth_exponent_and_pareto_front():
    x = np.array([1, 2, 4, 8, 16])
    assert growth_exponent(x, 3 * x**1.5) == pytest.approx(1.5)
    assert pareto_front([1, 2, 3, 4], [5, 6, 1, 0.5]) == [0, 2, 3]


@pytest.mark.slow
def test_bench_end_to_end_on_a_small_plan(tmp_path):
    plan = dataclasses.replace(
        QUICK, tet_shapes=("wrench_open",), tet_resolutions=(0.12,), mode_budgets=(3, 400), max_freqs_hz=(4000.0,),
        sample_rates_hz=(16000,), render_resolutions=((64, 64),), render_fps=(15.0,), render_duration_s=0.3,
        scaling_impacts=(1, 10), scaling_durations_s=(1.0, 2.0), scaling_modes=(5, 10), clip_duration_s=1.0,
    )
    messages = []
    result = run_bench(tmp_path, plan=plan, stages=("tets", "modes", "render"), progress=messages.append,
                       sphere_resolutions={1: (0.1, 0.07), 2: (0.3, 0.14)})
    assert messages
    for name in ("bench.md", "bench.json", "tets.png", "modes.png", "render.png", "scaling.png"):
        assert (tmp_path / name).stat().st_size > 0, name
    saved = json.loads((tmp_path / "bench.json").read_text())
    assert saved["rows"] == result["rows"]
    rows = {(r["stage"], r["knob"], json.dumps(r["value"])): r for r in result["rows"]}
    # the accurate values are the references: zero error, marked; coarser values cost accuracy
    assert rows[("tets", "tet_resolution", "0.035")]["error"] == 0.0
    assert rows[("tets", "tet_order", "1")]["error"] > 1.0  # linear tets at the same mesh: sharp
    sphere = {r["tet_order"]: r for r in result["sphere_one_percent"]}
    assert sphere[1]["resolution"] is None and [t["resolution"] for t in sphere[1]["tried"]] == [0.1, 0.07]
    assert sphere[2]["resolution"] == 0.14 and sphere[2]["tried"][0]["worst_pct"] > 1.0  # 0.3: +2.8 %
    assert sphere[2]["worst_pct"] <= 1.0 and sphere[2]["time_s"] > 0
    assert "time to bring Lamb's sphere within 1 %" in (tmp_path / "bench.md").read_text()
    assert "accurate" in rows[("tets", "tet_resolution", "0.035")]["presets"]
    assert rows[("modes", "mode_budget", "400")]["error"] == 0.0
    assert rows[("modes", "mode_budget", "3")]["error"] > 0.5
    assert rows[("modes", "sample_rate_hz", "16000")]["error"] > 0.0
    assert rows[("render", "video_resolution", "[448, 448]")]["error"] == 0.0
    assert rows[("render", "video_resolution", "[64, 64]")]["error"] > 0.0
    assert all(r["time_s"] > 0 for r in result["rows"])
    for s in result["scaling"].values():
        assert math.isfinite(s["exponent"])
    markdown = (tmp_path / "bench.md").read_text()
    assert "| tet_resolution | 0.035 |" in markdown and "growth exponent" in markdown


@pytest.mark.slow
def test_bench_physics_varies_time_step_and_hull_vertices(tmp_path):
    plan = dataclasses.replace(QUICK, time_steps_s=(1 / 150,), hull_vertices=(16,), clip_duration_s=1.0, scaling_objects=(1, 2),
                               scaling_preset="fast",
                               scaling_impacts=(1, 10), scaling_durations_s=(1.0, 2.0), scaling_modes=(5, 10))
    result = run_bench(tmp_path, plan=plan, stages=("physics",), progress=lambda message: None)
    rows = {(r["knob"], json.dumps(r["value"])): r for r in result["rows"] if r["stage"] == "physics"}
    assert set(rows) == {("time_step_s", json.dumps(1 / 150)), ("time_step_s", json.dumps(1 / 600)),
                         ("hull_max_vertices", "16"), ("hull_max_vertices", "0")}
    assert rows[("hull_max_vertices", "0")]["error"] == 0.0 and "accurate" in rows[("hull_max_vertices", "0")]["presets"]
    assert rows[("time_step_s", json.dumps(1 / 600))]["error"] == 0.0
    # a 16-vertex ball bounces differently from the full hull, a coarser step differently from 1/600 s
    assert rows[("hull_max_vertices", "16")]["error"] > 0.0
    assert rows[("time_step_s", json.dumps(1 / 150))]["error"] > 0.0
    assert "| hull_max_vertices | all |" in (tmp_path / "bench.md").read_text()


def test_bench_cli_rejects_an_unknown_stage(tmp_path, capsys):
    from experiments.cli import main

    assert main(["bench", "--quick", "--stages", "tets,acoustics", "-o", str(tmp_path)]) == 2
    assert "acoustics" in capsys.readouterr().err
