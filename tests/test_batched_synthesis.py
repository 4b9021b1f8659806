"""Batched modal synthesis in torch (av_models/batched_synthesis.py) against the NumPy path, clip by clip.

50 clips of each recipe CI can afford with cold caches (tiny: up to three objects; ci_single; ci_single_struck:
strikes, double hits, onset transients, material variation).  benchmarks/bench_batched_synthesis.py checks
every bundled recipe the same way on a machine with warm caches, and times both paths."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch

from av_models.batched_synthesis import synthesize_plans_batch, synthesize_terms_batch
from synth.dataset.clip import finish_clip, plan_clip, synthesize_clip
from synth.dataset.generate import clip_spec, load_dataset_config
from synth.sound.audio import synthesize_terms

N_CLIPS = 50
DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


def _plans(recipe: str, n: int = N_CLIPS):
    config = load_dataset_config(recipe)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # mode-budget warnings of the small recipes
        return [plan_clip(scene, seed=seed) for scene, seed in (clip_spec(config, 0, i) for i in range(n))]


@pytest.fixture(scope="module", params=["tiny", "ci_single", "ci_single_struck"])
def plans(request):
    return request.param, _plans(request.param)


@pytest.mark.parametrize("device", DEVICES)
def test_the_batch_equals_the_numpy_path_to_1e_5_of_the_peak(plans, device):
    recipe, batch = plans
    reference = [[synthesize_terms(t) for t in plan.object_terms] for plan in batch]
    batched = synthesize_plans_batch(batch, device=device)
    assert sum(len(p.object_terms) for p in batch) > N_CLIPS // 2  # most clips sound
    for plan, ref, got in zip(batch, reference, batched):
        a, b = finish_clip(plan, ref).audio, finish_clip(plan, got).audio
        peak = float(np.max(np.abs(a)))
        assert np.all(np.isfinite(b))
        assert float(np.max(np.abs(a - b))) <= 1e-5 * max(peak, 1e-30), (recipe, plan.seed)


def test_plan_and_finish_are_synthesize_clip():
    config = load_dataset_config("ci_single_struck")
    scene, seed = clip_spec(config, 0, 3)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        clip = synthesize_clip(scene, seed=seed)
        plan = plan_clip(scene, seed=seed)
    again = finish_clip(plan, [synthesize_terms(t) for t in plan.object_terms])
    assert np.array_equal(clip.audio, again.audio) and clip.labels() == again.labels()
    with pytest.raises(Exception, match="object sounds"):
        finish_clip(plan, [])


def test_padding_lengths_and_errors():
    batch = _plans("tiny", 6)
    terms = [t for plan in batch for t in plan.object_terms]
    out = synthesize_terms_batch(terms)
    assert out.dtype == torch.float32 and out.shape == (len(terms), max(t.n_samples for t in terms))
    for row, t in zip(out, terms):
        assert np.array_equal(row[: t.n_samples].numpy(), synthesize_terms(t))
    with pytest.raises(ValueError, match="empty"):
        synthesize_terms_batch([])
    import dataclasses

    other = dataclasses.replace(terms[0], sample_rate_hz=terms[0].sample_rate_hz // 2)
    with pytest.raises(ValueError, match="one sample rate"):
        synthesize_terms_batch([terms[0], other])
    # float32 is the fast option on a GPU, not an exact one
    rough = synthesize_terms_batch(terms[:3], dtype=torch.float32)
    exact = synthesize_terms_batch(terms[:3])
    assert torch.allclose(rough, exact, rtol=0, atol=1e-2 * float(exact.abs().max()))


# --- the on-the-fly stream with synthesis on the training device -----------------------------


def test_a_plan_crosses_processes_and_finishes_to_the_same_clip():
    import pickle
    from types import MappingProxyType

    from synth.dataset.generate import finish_generated_clip, generate_clip, plan_generated_clip

    config = load_dataset_config("tiny")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        plan = plan_generated_clip(config, 0, 3)
        clip = generate_clip(config, 0, 3)
    copy = pickle.loads(pickle.dumps(plan))
    shape = copy.simulated.bodies[0].obj.shape
    assert isinstance(shape.parameters, MappingProxyType) and dict(shape.parameters) == dict(
        plan.simulated.bodies[0].obj.shape.parameters)
    assert isinstance(shape.attributes.measurements, MappingProxyType)
    again = finish_generated_clip(config, copy, [synthesize_terms(t) for t in copy.object_terms])
    assert np.array_equal(clip.audio, again.audio) and clip.labels() == again.labels()


def _close(a, b):
    peak = float(a["audio"].abs().max())
    assert a["index"] == b["index"] and a["clip_id"] == b["clip_id"]
    assert torch.equal(a["material"], b["material"]) and torch.equal(a["slot_mask"], b["slot_mask"])
    assert float((a["audio"] - b["audio"]).abs().max()) <= 1e-5 * max(peak, 1e-30)


def test_the_stream_synthesizes_on_the_device_what_the_workers_would():
    from av_models.data import OnTheFlyClips, PlannedClip

    config = load_dataset_config("tiny")
    kwargs = dict(seed=0, n_clips=12, n_slots=3, materials=config.materials, chain="realistic")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        reference = list(OnTheFlyClips(config, **kwargs))
        stream = OnTheFlyClips(config, synthesis="device", synthesis_batch=5, **kwargs)
        in_process = list(stream)  # no workers: the stream plans and synthesizes itself
        loader = torch.utils.data.DataLoader(stream, batch_size=None, num_workers=2)
        planned = list(loader)
        from_workers = list(stream.finish_stream(iter(planned)))
        one = stream.sample(7)
    assert all(isinstance(p, PlannedClip) for p in planned)  # the workers only simulated
    assert [p.index for p in planned] == list(range(12))
    for a, b, c in zip(reference, in_process, from_workers, strict=True):
        _close(a, b)
        _close(a, c)
    _close(reference[7], one)


def test_synthesis_on_the_device_refuses_what_it_cannot_do():
    from av_models.data import DataError, OnTheFlyClips
    from experiments.train import DataSpec
    from synth.errors import ConfigError

    config = load_dataset_config("tiny")
    with pytest.raises(DataError, match="audio-only"):
        OnTheFlyClips(config, seed=0, n_clips=4, modality="av", synthesis="device")
    with pytest.raises(ValueError, match="synthesis"):
        OnTheFlyClips(config, seed=0, n_clips=4, synthesis="gpu")
    with pytest.raises(ConfigError, match="synthesis"):
        DataSpec(synthesis="gpu")
    with pytest.raises(ConfigError, match="on_the_fly"):
        DataSpec(source="folder", folder="x", synthesis="device")


@pytest.mark.parametrize("keep_in_memory", [True, False])
def test_training_with_synthesis_on_the_device(tmp_path, keep_in_memory):
    import json

    import yaml

    from experiments.cli import main
    from experiments.train import TRAIN_CONFIG_DIR

    data = yaml.safe_load((TRAIN_CONFIG_DIR / "ci_material_audio.yaml").read_text())
    data["data"].update(n_clips=48, num_workers=2, keep_in_memory=keep_in_memory)
    data["optim"].update(epochs=1)
    metrics = {}
    for synthesis in ("workers", "device"):
        data["data"]["synthesis"] = synthesis
        config, out = tmp_path / f"{synthesis}.yaml", tmp_path / synthesis
        config.write_text(yaml.safe_dump(data))
        assert main(["train", str(config), "--out", str(out), "--quiet"]) == 0
        metrics[synthesis] = json.loads((out / "metrics.json").read_text())
    assert metrics["device"]["config"]["data"]["synthesis"] == "device"
    assert metrics["device"]["n_train"] == metrics["workers"]["n_train"] > 0
    # the same samples (to float rounding), so the same training
    assert metrics["device"]["accuracy"] == pytest.approx(metrics["workers"]["accuracy"], abs=1e-6)
