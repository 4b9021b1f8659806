"""``audible-shapes radiation build`` (synth.dataset.radiation_build): what it builds, and its errors.

The solves themselves are tests/test_transfer_cache.py's; here the far-field step is replaced by a recorder, so
that these tests check which models a build asks for (the same ones generation asks for) without BEM.
"""

from __future__ import annotations

import numpy as np
import pytest

from experiments.cli import main
from synth.dataset import radiation_build as rb
from synth.dataset.generate import clip_spec, generate_clip, load_dataset_config
from synth.errors import ConfigError
from synth.sound import transfer_cache


@pytest.fixture
def recorded(monkeypatch):
    calls = []

    def record(model, **options):
        calls.append((model.reference_identity(), model.size_m, model.material.name, options))

    monkeypatch.setattr(transfer_cache, "cached_transfer", record)
    return calls


def test_a_dataset_build_asks_for_the_models_generation_uses(recorded, monkeypatch):
    tasks = rb.dataset_tasks("ci_single", n_clips=2, seed=3)
    assert [t["index"] for t in tasks] == [0, 1]
    totals = rb.build_radiation_cache(tasks, progress=False, max_vertices=100)
    assert totals["tasks"] == 2 and totals["n_modes"] > 0
    assert all(options == {"max_vertices": 100, "progress": options["progress"]} for *_, options in recorded)
    # generation with the cached tier meets the same models (same reference solves, sizes, materials)
    seen = []
    from synth.sound import radiation

    real_compute_transfer = radiation.compute_transfer

    def fake_transfer(model, *, tier, **kwargs):
        seen.append((model.reference_identity(), model.size_m, model.material.name))
        return real_compute_transfer(model, tier="none")

    monkeypatch.setattr(radiation, "compute_transfer", fake_transfer)
    config = load_dataset_config("ci_single", transfer="cached")
    for index in (0, 1):
        scene, _ = clip_spec(config, 3, index)
        assert scene.transfer == "cached"
        generate_clip(config, 3, index)
    assert len(seen) == len(recorded)
    for (identity, size, material), (built_identity, built_size, built_material, _) in zip(seen, recorded):
        assert identity[0] == built_identity[0] and np.array_equal(identity[1], built_identity[1])
        assert (size, material) == (built_size, built_material)


def test_shape_targets_and_their_errors(recorded):
    tasks = rb.shape_tasks(["ball_toy"], ["steel"], preset="fast")
    assert tasks == [{"kind": "shape", "shape": "ball_toy", "material": "steel", "preset": "fast"}]
    rb.build_radiation_cache(tasks, progress=False)
    assert len(recorded) == 1 and recorded[0][2] == "steel"
    with pytest.raises(ConfigError, match="not made of"):
        rb.shape_tasks(["ball_toy"], ["unobtainium"])
    with pytest.raises(ConfigError, match="engine"):
        rb.build_radiation_cache(tasks, engine="slurm", progress=False)
    with pytest.raises(ConfigError, match="workers"):
        rb.build_radiation_cache(tasks, workers=0, progress=False)


def test_the_command_line_names_bad_targets(capsys):
    assert main(["radiation", "build", "ci_single", "ball_toy"]) == 2
    assert "either one dataset or shape names" in capsys.readouterr().err
    assert main(["radiation", "build", "ci_single", "--material", "steel"]) == 2
    assert "--material applies to shape targets" in capsys.readouterr().err
    assert main(["radiation", "build", "no_such_recipe"]) == 2
    assert "no_such_recipe" in capsys.readouterr().err
