"""Batched modal synthesis in torch against the per-object NumPy path, per recipe (not a test).

    .venv/bin/python benchmarks/bench_batched_synthesis.py [RECIPE ...] [--n 50] [--repeats 3] [--device cpu]
        [-o docs/bench/batched_synthesis]

For each recipe, the first ``n`` clips (dataset seed 0) are planned once (physics, modal models from the cache,
transfer: ``synth.dataset.clip.plan_clip``); then both paths synthesize every sounding object of them, timed
in the same run, ``repeats`` times each (the best time is kept):

* per clip, NumPy: ``synth.sound.audio.synthesize_terms`` object by object (what ``generate`` does);
* batched, torch: ``av_models.batched_synthesis.synthesize_plans_batch`` on all ``n`` clips in one call,
  float64, on ``--device``.

It reports both rates in clips/s, their ratio, the planning time per clip (what workers still do when
synthesis moves to the training device), and the largest difference between the two clips' audio relative to
the clip's peak (the test asks at most 1e-5).  Clips whose modal models are not cached yet are built first
(minutes for a cold recipe); the timings exclude that.
"""

from __future__ import annotations

import argparse
import json
import os
import time
import warnings
from pathlib import Path

import numpy as np
import torch

from av_models.batched_synthesis import synthesize_plans_batch
from synth.dataset.clip import finish_clip, plan_clip
from synth.dataset.generate import clip_spec, load_dataset_config
from synth.sound.audio import synthesize_terms


def measure(recipe: str, n: int, repeats: int, device: str) -> dict:
    config = load_dataset_config(recipe)
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        plans = [plan_clip(scene, seed=seed) for scene, seed in (clip_spec(config, 0, i) for i in range(n))]
    plan_s = time.perf_counter() - t0
    times_numpy, times_torch = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        reference = [[synthesize_terms(t) for t in plan.object_terms] for plan in plans]
        times_numpy.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        batched = synthesize_plans_batch(plans, device=device)
        if device != "cpu":
            torch.cuda.synchronize()
        times_torch.append(time.perf_counter() - t0)
    worst = 0.0
    for plan, ref, got in zip(plans, reference, batched):
        a, b = finish_clip(plan, ref).audio, finish_clip(plan, got).audio
        peak = float(np.max(np.abs(a)))
        if peak > 0:
            worst = max(worst, float(np.max(np.abs(a - b))) / peak)
    numpy_s, torch_s = min(times_numpy), min(times_torch)
    return {"recipe": recipe, "clips": n, "objects": sum(len(p.object_terms) for p in plans),
            "modes": int(sum(t.n_modes for p in plans for t in p.object_terms)),
            "sample_rate_hz": int(config.sample_rate_hz), "duration_s": float(config.duration_s),
            "plan_s_per_clip": plan_s / n, "numpy_clips_per_s": n / numpy_s, "torch_clips_per_s": n / torch_s,
            "speedup": numpy_s / torch_s, "max_error_of_peak": worst, "device": device}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("recipes", nargs="*", default=["tiny", "ci_single", "ci_single_struck", "single_object",
                                                       "transfer_struck"])
    parser.add_argument("--n", type=int, default=50)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("-o", "--output", default="docs/bench/batched_synthesis")
    args = parser.parse_args()
    results = [measure(r, args.n, args.repeats, args.device) for r in args.recipes]
    threads = torch.get_num_threads()
    lines = [f"Batched synthesis in torch ({args.device}, float64, {threads} threads) against the per-object NumPy "
             f"path, {args.n} clips per recipe, best of {args.repeats}; "
             f"`python benchmarks/bench_batched_synthesis.py {' '.join(args.recipes)} --n {args.n}` "
             f"({os.cpu_count()} cores).", "",
             "| recipe | objects | modes | rate, length | planning (s/clip) | NumPy (clips/s) | torch batch (clips/s) "
             "| speed-up | max error / peak |", "|---|---:|---:|---|---:|---:|---:|---:|---:|"]
    for r in results:
        lines.append(f"| {r['recipe']} | {r['objects']} | {r['modes']} | {r['sample_rate_hz']} Hz, {r['duration_s']:g} s "
                     f"| {r['plan_s_per_clip']:.3f} | {r['numpy_clips_per_s']:.1f} | {r['torch_clips_per_s']:.1f} "
                     f"| {r['speedup']:.2f}× | {r['max_error_of_peak']:.1e} |")
    text = "\n".join(lines) + "\n"
    print(text)
    out = Path(args.output)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".md").write_text(text)
    out.with_suffix(".json").write_text(json.dumps(results, indent=1) + "\n")


if __name__ == "__main__":
    main()
