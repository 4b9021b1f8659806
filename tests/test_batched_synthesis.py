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
