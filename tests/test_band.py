"""The band a clip needs: modes up to where its shortest contact excites 60 dB below the peak, capped."""

import math
import warnings

import numpy as np
import pytest
import trimesh

from synth.dataset.clip import synthesize_clip
from synth.errors import AudioError, ConfigError, ModeBudgetWarning
from synth.geometry.tetmesh import tetrahedralize
from synth.physics.scenes import scene_from_mapping
from synth.presets import BAND_DROP_DB, FidelityPreset, load_preset
from synth.sound import modal
from synth.sound.audio import contact_band_edge_hz, contact_spectrum, needed_band_hz
from synth.sound.modal import reference_modes

DROP = {
    "name": "drop",
    "framework": "flat_ground",
    "duration_s": 1.0,
    "transfer": "none",
    "objects": [{"shape": "ball_toy", "material": "steel", "size_m": 0.2, "support": "ground", "xy_m": [0.0, 0.0],
                 "drop_height_m": 1.0}],
}


@pytest.mark.parametrize("tau_s", [1e-5, 2.5e-4, 1e-3, 5e-3])
@pytest.mark.parametrize("drop_db", [40.0, 60.0])
def test_band_edge_bounds_the_half_sine_spectrum_tightly(tau_s, drop_db):
    edge = contact_band_edge_hz(tau_s, drop_db=drop_db)
    level = 10.0 ** (-drop_db / 20.0)
    above = np.linspace(edge, 20.0 * edge, 200_001)[1:]
    magnitude_above = np.abs(contact_spectrum(2j * np.pi * above, tau_s))
    assert magnitude_above.max() < level
    # tight: within one lobe (1 / tau wide) below the edge the spectrum reaches the level
    below = np.linspace(edge - 1.0 / tau_s, edge, 20_001)
    assert np.abs(contact_spectrum(2j * np.pi * below, tau_s)).max() >= 0.98 * level
    assert contact_band_edge_hz(tau_s, drop_db=drop_db) == pytest.approx(math.sqrt(1 + 10 ** (drop_db / 20)) / (2 * tau_s))


def test_needed_band_takes_the_shortest_contact_and_the_cap():
    assert needed_band_hz([2e-3, 1e-3, 4e-3], drop_db=60.0, band_cap_hz=20_000) == pytest.approx(
        contact_band_edge_hz(1e-3, drop_db=60.0))
    assert needed_band_hz([1e-4], drop_db=60.0, band_cap_hz=20_000) == 20_000  # 158 kHz, capped
    assert needed_band_hz([0.0], drop_db=60.0, band_cap_hz=16_000) == 16_000  # an ideal impulse excites everything
    assert needed_band_hz([5e-3], drop_db=None, band_cap_hz=20_000) == 20_000  # the fixed band
    assert needed_band_hz([], drop_db=60.0, band_cap_hz=20_000) == 20_000


def test_band_inputs_are_checked():
    with pytest.raises(AudioError, match="contact_duration_s"):
        contact_band_edge_hz(-1e-3)
    with pytest.raises(AudioError, match="drop_db"):
        contact_band_edge_hz(1e-3, drop_db=0.0)
    with pytest.raises(AudioError, match="band_cap_hz"):
        needed_band_hz([1e-3], drop_db=60.0, band_cap_hz=math.nan)
    with pytest.raises(ConfigError, match="band_rule.*contacts"):
        FidelityPreset("x", band_rule="modes")


def test_band_rule_is_a_preset_knob_recorded_in_the_labels():
    for name in ("fast", "default", "accurate"):
        assert load_preset(name).band_rule == "contacts"
    clip = synthesize_clip(scene_from_mapping({**DROP, "band_rule": "fixed"}, path="drop"), seed=0)
    assert clip.fidelity["band_rule"] == "fixed"
    ball = clip.objects[0]
    assert ball.needed_band_hz == 20_000  # the fixed band: the cap


def test_clip_keeps_every_mode_of_the_band_its_contacts_need():
    clip = synthesize_clip(scene_from_mapping({**DROP, "mode_budget": 4000}, path="drop"), seed=0)
    ball = clip.objects[0]
    shortest = min(e.contact_duration_s for e in clip.events if e.body == 0)
    assert ball.needed_band_hz == pytest.approx(min(20_000, contact_band_edge_hz(shortest, drop_db=BAND_DROP_DB)))
    assert not ball.band_cut and 0 < ball.modes_reach_hz <= ball.needed_band_hz
    assert ball.n_modes > 0


def test_a_budget_that_cuts_the_band_warns_naming_the_object():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        clip = synthesize_clip(scene_from_mapping({**DROP, "mode_budget": 3}, path="drop"), seed=0)
    ball = clip.objects[0]
    assert ball.band_cut and ball.n_modes == 3 and ball.modes_reach_hz < ball.needed_band_hz
    messages = [str(w.message) for w in caught if issubclass(w.category, ModeBudgetWarning)]
    assert len(messages) == 1 and "ball_toy" in messages[0] and "mode budget 3" in messages[0]


@pytest.fixture
def solve_requests(monkeypatch):
    """The ``n_eigenpairs`` of every eigensolve from here on, in order."""
    requests = []
    solve = modal.solve_generalized_eigenproblem

    def recording(*args, n_eigenpairs, **kwargs):
        requests.append(n_eigenpairs)
        return solve(*args, n_eigenpairs=n_eigenpairs, **kwargs)

    monkeypatch.setattr(modal, "solve_generalized_eigenproblem", recording)
    return requests


def _box_mesh():
    return tetrahedralize(trimesh.creation.box(extents=(1.0, 0.6, 0.4)), resolution=0.12, cache=False)


def test_a_large_safety_budget_does_not_make_the_first_request_large(solve_requests):
    mesh = _box_mesh()
    assert 3 * mesh.n_vertices > 4 * (6 + modal._FIRST_REQUEST_MODES)
    probe, _ = reference_modes(mesh, poisson_ratio=0.3, max_modes=20, method="sparse", cache=False)
    requests = solve_requests
    requests.clear()
    kwargs = dict(poisson_ratio=0.3, max_modes=4000, method="sparse", cache=False)
    few, limited = reference_modes(mesh, max_eigenvalue=float(probe.eigenvalues[9]), **kwargs)
    assert requests == [6 + modal._FIRST_REQUEST_MODES] and not limited
    requests.clear()
    many, limited = reference_modes(mesh, max_eigenvalue=float(few.eigenvalues[-1]) * 3, **kwargs)
    # a band that needs more goes straight to the request that covers it (the modes counted first, by inertia)
    assert len(requests) == 1 and requests[0] > 6 + modal._FIRST_REQUEST_MODES and not limited
    assert many.complete_through >= float(few.eigenvalues[-1]) * 3
    np.testing.assert_allclose(many.eigenvalues[: len(few.eigenvalues)], few.eigenvalues, rtol=1e-8)


def test_skipping_requests_gives_the_walks_request_and_bytes(monkeypatch, tmp_path, solve_requests):
    """The requests skipped by the mode count are those the doubling walk could not stop at: the same final
    request, the same cache entry and the same bytes as walking up, for band edges between modes and on a
    mode, and for a budget that stops it."""
    mesh = _box_mesh()
    probe, _ = reference_modes(mesh, poisson_ratio=0.3, max_modes=500, method="sparse", cache=False)
    first = 6 + modal._FIRST_REQUEST_MODES
    edges = [float(probe.eigenvalues[3 * first]),  # on a mode
             0.5 * float(probe.eigenvalues[2 * first] + probe.eigenvalues[2 * first + 1])]
    solved = solve_requests
    walk = modal._first_request_that_may_stop
    for k, (edge, budget) in enumerate([(e, 4000) for e in edges] + [(float("inf"), 250)]):
        results = {}
        for skip in (False, True):
            monkeypatch.setattr(modal, "_first_request_that_may_stop",
                                walk if skip else (lambda *a, n_request, **kw: n_request))
            solved.clear()
            modal._MEMORY.clear()
            folder = tmp_path / f"{k}{skip}"
            ref, limited = reference_modes(mesh, poisson_ratio=0.3, max_eigenvalue=edge, max_modes=budget,
                                           method="sparse", cache_dir=folder)
            results[skip] = (ref, limited, list(solved), sorted(p.name for p in (folder / "modal").glob("*.npz")))
        (walked, walked_limited, walked_solves, walked_files), (skipped, limited, skips, files) = results[False], results[True]
        assert skipped.cache_key == walked.cache_key and limited == walked_limited and skips == walked_solves[-1:]
        assert skipped.eigenvalues.tobytes() == walked.eigenvalues.tobytes()
        assert skipped.mode_shapes.tobytes() == walked.mode_shapes.tobytes()
        assert files == [f"{walked.cache_key}.npz"] and set(files) <= set(walked_files)


@pytest.mark.parametrize("order", [1, 2])
@pytest.mark.parametrize("factorization", ["pardiso", "splu"])
def test_inertia_counts_the_modes_below_an_eigenvalue_exactly(order, factorization):
    if factorization == "pardiso" and modal._resolved_factorization("auto") != "pardiso":
        pytest.skip("PARDISO does not load here")
    mesh = tetrahedralize(trimesh.creation.box(extents=(1.0, 0.6, 0.4)), resolution=0.25, cache=False)
    ref, _ = reference_modes(mesh, poisson_ratio=0.3, max_modes=60, method="dense", cache=False, order=order)
    ev = ref.eigenvalues
    below = [1, 7, 30, 59]
    between = [0.5 * (ev[k - 1] + ev[k]) for k in below]  # k modes lie below the midpoint of modes k-1 and k
    counts = modal.count_reference_modes(mesh, poisson_ratio=0.3, eigenvalues=between, order=order,
                                         factorization_method=factorization)
    assert counts.tolist() == below
    assert modal.count_reference_modes(mesh, poisson_ratio=0.3, eigenvalues=[0.5 * ev[0]], order=order,
                                       factorization_method=factorization).tolist() == [0]


def test_mode_count_is_what_the_modal_model_keeps_and_two_parts_have_twelve_rigid_modes():
    box = trimesh.creation.box(extents=(1.0, 0.6, 0.4))
    mesh = tetrahedralize(box, resolution=0.2, cache=False)
    model = modal.modal_model(mesh, "steel", size_m=0.3, max_freq_hz=40_000, sample_rate_hz=96_000,
                              mode_budget=500, cache=False)
    assert not model.budget_limited and model.n_modes > 10
    assert modal.count_modes(mesh, "steel", size_m=0.3, max_freq_hz=40_000) == model.n_modes
    two = trimesh.util.concatenate([box, box.copy().apply_translation((3.0, 0.0, 0.0))])
    assert modal._rigid_mode_count(tetrahedralize(two, resolution=0.3, cache=False)) == 12
    with pytest.raises(ValueError, match="positive"):
        modal.count_reference_modes(mesh, poisson_ratio=0.3, eigenvalues=[0.0])


def test_band_audit_predicts_the_mode_count_and_the_cut_of_synthesis(tmp_path, capsys):
    import json

    from experiments.cli import main
    from synth.dataset.generate import generate_clip, load_dataset_config

    out = tmp_path / "audit.json"
    assert main(["band-audit", "ci_single", "--n", "1", "-o", str(out), "--json", "--no-progress"]) == 0
    summary = json.loads(capsys.readouterr().out)
    (record,) = json.loads(out.read_text())["objects"]
    assert summary["n_clips"] == 1 and summary["mode_budget"] == 40 and record["counted"]
    cut = generate_clip(load_dataset_config("ci_single"), 0, 0, video=False).objects[0]  # ci_single's budget: 40
    assert record["band_cut"] == cut.band_cut == (record["modes_in_band"] > 40) == (summary["clips_cut"] == 1)
    whole = generate_clip(load_dataset_config("ci_single", mode_budget=4000), 0, 0, video=False).objects[0]
    assert not whole.band_cut and record["modes_in_band"] == whole.n_modes
    assert record["needed_band_hz"] == cut.needed_band_hz == whole.needed_band_hz
    assert main(["band-audit", "ci_single", "--n", "0"]) == 2
    assert "argument --n: need at least one clip" in capsys.readouterr().err


def test_band_audit_resumes_from_its_physics_log(tmp_path, monkeypatch):
    from synth.dataset import band_audit
    from synth.dataset.generate import load_dataset_config

    config = load_dataset_config("ci_single")
    log = tmp_path / "physics.jsonl"
    first, _ = band_audit.audit_band(config, seed=0, indices=[0], physics_log=log)
    monkeypatch.setattr(band_audit, "simulate_scene", lambda *a, **k: pytest.fail("physics ran again"))
    again, _ = band_audit.audit_band(config, seed=0, indices=[0], physics_log=log)
    assert again == first
    with pytest.raises(ConfigError, match="another dataset config or seed"):
        band_audit.audit_band(config, seed=1, indices=[0], physics_log=log)
