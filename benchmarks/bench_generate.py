"""Dataset generation throughput (not a test).

    .venv/bin/python benchmarks/bench_generate.py [--quick] [-o out/bench_generate]

Measures on this machine, one process, one BLAS thread, llvmpipe rasterizing in that thread
(``LP_NUM_THREADS=0``), after a warm-up that fills the caches:
clips/s audio-only and with video (224x224 textureless, 30 fps), time per stage, the throughput of
the on-the-fly stream (av_models.data.OnTheFlyClips) against one SGD training step of the audio
model (SoundNet-8, batch 16), how many generation workers one trainer needs with the synthesis in the
workers and with it batched on the trainer's device (``--device``; av_models.batched_synthesis), and an
estimate of the full Sound-20K generation time.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time

from pathlib import Path

from threadpoolctl import threadpool_limits

from synth.dataset.generate import generate_clip, load_dataset_config

# per core: Mesa's llvmpipe rasterizes with one thread per CPU unless told otherwise (set before GL starts)
os.environ.setdefault("LP_NUM_THREADS", "0")

STAGES = ("objects", "physics", "events", "modal", "transfer", "synthesis")


def time_clips(config, indices, *, video):
    totals, stages = [], {s: 0.0 for s in STAGES + ("render",)}
    for i in indices:
        t0 = time.perf_counter()
        clip = generate_clip(config, 0, i, video=False)
        t1 = time.perf_counter()
        if video:
            clip = clip.with_frames(fps=config.video_fps, resolution=config.video_resolution,
                                    appearance=config.appearance)
        totals.append(time.perf_counter() - t0)
        for s in STAGES:
            stages[s] += clip.timings_s[s]
        stages["render"] += time.perf_counter() - t1 if video else 0.0
    n = len(indices)
    return {"clips_per_s": n / sum(totals), **{f"{s}_s": v / n for s, v in stages.items()}}


def time_stream(config, n_clips):
    """Clips/s of the on-the-fly stream (synthesis + tensors for SoundNet), in this process."""
    from av_models.data import OnTheFlyClips

    stream = OnTheFlyClips(config, seed=0, n_clips=n_clips, n_slots=3, materials=config.materials, overflow="truncate")
    sum(1 for _ in stream)  # warm-up pass (resampling kernels, first-touch costs)
    t0 = time.perf_counter()
    n = sum(1 for _ in stream)
    return n / (time.perf_counter() - t0)


def time_plans(config, n_clips, device):
    """Clips/s when the workers only plan (physics, modal models, transfer: ``plan_clip``) and the trainer's
    device synthesizes them all in one batch (``av_models.batched_synthesis``), each measured alone."""
    from av_models.batched_synthesis import synthesize_plans_batch
    from synth.dataset.clip import plan_clip
    from synth.dataset.generate import clip_spec

    specs = [clip_spec(config, 0, i) for i in range(n_clips)]
    t0 = time.perf_counter()
    plans = [plan_clip(scene, seed=seed) for scene, seed in specs]
    plan_rate = n_clips / (time.perf_counter() - t0)
    synthesize_plans_batch(plans[:2], device=device)  # first-call costs
    t0 = time.perf_counter()
    synthesize_plans_batch(plans, device=device)
    if device != "cpu":
        import torch

        torch.cuda.synchronize()
    return plan_rate, n_clips / (time.perf_counter() - t0)


def bench_training_step(duration_s):
    import torch

    from av_models.two_stream import TwoStreamNet

    torch.manual_seed(0)
    model = TwoStreamNet(modality="audio", task="material", n_slots=3, n_classes=7)
    optimizer = torch.optim.SGD(model.parameters(), lr=1e-3, momentum=0.9)
    audio = torch.randn(16, int(22050 * duration_s)) * 0.1
    targets = torch.randint(0, 7, (16, 3))
    mask = torch.ones(16, 3, dtype=torch.bool)
    times = []
    for _ in range(4):
        t0 = time.perf_counter()
        logits = model(audio=audio)
        loss = model.loss(logits, targets, mask)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        times.append(time.perf_counter() - t0)
    return min(times[1:])


def main():
    import warnings

    warnings.simplefilter("ignore")  # mode-budget warnings: the configs choose their budgets
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="tiny config and fewer clips")
    parser.add_argument("-o", "--output", default="out/bench_generate")
    parser.add_argument("--device", default="cpu", help="where batched synthesis runs (cpu, cuda)")
    args = parser.parse_args()
    start = time.perf_counter()
    # name@preset: the recipe with every fidelity knob from that preset (here video stays 224x224, 30 fps)
    names = ["tiny"] if args.quick else ["tiny", "small", "sound20k@fast", "sound20k"]
    n_clips = 4 if args.quick else 48  # 10 clips missed the slow sceneries (shell, uneven floor) often enough to read 20 % fast
    rows, cold_s, stream_rate, plan_rate, batch_rate = {}, {}, {}, {}, {}
    with threadpool_limits(limits=1):
        for name in names:
            recipe, _, preset = name.partition("@")
            config = load_dataset_config(recipe, preset=preset or None)
            video_config = dataclasses.replace(config, video_resolution=(224, 224), video_fps=30.0)
            indices = list(range(n_clips))
            t0 = time.perf_counter()
            for i in indices:  # warm-up: tet meshes, eigensolves, collision shapes
                generate_clip(config, 0, i, video=False)
            cold_s[name] = (time.perf_counter() - t0) / n_clips
            rows[f"{name}, audio only"] = time_clips(config, indices, video=False)
            rows[f"{name}, video 224x224"] = time_clips(video_config, indices, video=True)  # the same clips
            stream_rate[name] = time_stream(config, n_clips)
            plan_rate[name], batch_rate[name] = time_plans(config, n_clips, args.device)
            print(f"  {name}: {rows[f'{name}, audio only']['clips_per_s']:.2f} clips/s audio, "
                  f"{rows[f'{name}, video 224x224']['clips_per_s']:.2f} clips/s video", flush=True)
        step_s = bench_training_step(load_dataset_config(names[-1].partition("@")[0]).duration_s)
    full = load_dataset_config("sound20k")
    video_rate = rows[f"{names[-1]}, video 224x224"]["clips_per_s"]
    lines = ["| config | clips/s per core | " + " | ".join(STAGES + ("render",)) + " (s per clip) |",
             "|---|---:|" + "---:|" * (len(STAGES) + 1)]
    for key, r in rows.items():
        lines.append(f"| {key} | {r['clips_per_s']:.2f} | " + " | ".join(f"{r[f'{s}_s']:.3f}" for s in STAGES + ("render",)) + " |")
    audio_rate = stream_rate[names[-1]]
    lines += [
        "",
        "Cold (first clips, filling the caches) s per clip: " + ", ".join(f"{k} {v:.2f}" for k, v in cold_s.items()) + ".",
        "On-the-fly stream (OnTheFlyClips, 3 slots, one process) clips/s: "
        + ", ".join(f"{k} {v:.2f}" for k, v in stream_rate.items()) + ".",
        f"Training step of the audio model (SoundNet-8, batch 16, CPU, one thread): {step_s:.2f} s, i.e. "
        f"{16 / step_s:.1f} clips/s consumed against {audio_rate:.2f} clips/s streamed per core ({names[-1]}): "
        + ("generation keeps up on one core." if audio_rate >= 16 / step_s else
           f"generation needs about {16 / step_s / audio_rate:.1f} DataLoader workers to keep up."),
        "Workers one trainer needs (audio model, this step time): per-clip NumPy synthesis in the workers, "
        "against workers that only plan (physics, modal models, transfer) while the trainer's device "
        f"({args.device}) synthesizes each batch: "
        + ", ".join(f"{k} {16 / step_s / stream_rate[k]:.1f} against {16 / step_s / plan_rate[k]:.1f} "
                    f"(batched synthesis {batch_rate[k]:.0f} clips/s, "
                    f"{100 * (16 / step_s) / batch_rate[k]:.0f} % of the device's time at the trainer's rate)"
                    for k in plan_rate) + ".",
        f"Full Sound-20K ({full.n_clips} clips with video at {video_rate:.2f} clips/s per core): about "
        f"{full.n_clips / video_rate / 3600:.1f} core-hours (after the per-shape caches are filled).",
        f"\nMeasured in {time.perf_counter() - start:.0f} s.",
    ]
    table = "\n".join(lines)
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    (out / "generate.md").write_text(table + "\n")
    (out / "generate.json").write_text(json.dumps({"rows": rows, "cold_s_per_clip": cold_s, "stream_clips_per_s": stream_rate,
                                                   "train_step_s": step_s, "plan_only_clips_per_s": plan_rate,
                                                   "batched_synthesis_clips_per_s": batch_rate,
                                                   "device": args.device}, indent=2))
    print("\n" + table)


if __name__ == "__main__":
    main()
