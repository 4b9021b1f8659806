"""Training throughput: SGD step time per modality, against what the data loaders deliver (not a test).

    .venv/bin/python benchmarks/bench_train.py [--quick] [--device cpu|cuda] [-o out/bench_train]

For each modality (audio, visual, av) and task 'material' (7 classes, 1 slot): the time of one
SGD step (forward, masked loss, backward, update) of the paper's network at batch 16, on
random inputs of the paper's sizes (audio 22,050 Hz; 224x224 images, ResNet-18's input size: the paper
states no video resolution), median of several steps
after warm-up; clips/s = 16 / step.  Then the throughput of the on-the-fly data stream
(``OnTheFlyClips``, synthesis + tensors) with 0 and 2 DataLoader workers, audio-only and with
one rendered frame, so that one can read off whether generation keeps up with training.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
import warnings
from pathlib import Path

import torch

from av_models.two_stream import TwoStreamNet


def step_time(modality: str, *, seconds: float, image_px: int, batch: int, device: torch.device, steps: int,
              bf16: bool = False) -> float:
    """Median seconds of one SGD step (``bf16``: under bfloat16 autocast, as the engine's ``amp`` on CUDA)."""
    torch.manual_seed(0)
    model = TwoStreamNet(modality=modality, task="material", n_slots=1, n_classes=7).to(device)
    optimizer = torch.optim.SGD(model.parameters(), lr=1e-3, momentum=0.9)
    audio = (torch.rand(batch, int(22050 * seconds), device=device) * 2 - 1)
    image = torch.rand(batch, 3, image_px, image_px, device=device)
    targets = torch.randint(0, 7, (batch, 1), device=device)
    mask = torch.ones(batch, 1, dtype=torch.bool, device=device)
    times = []
    for i in range(steps + 2):
        if device.type == "cuda":
            torch.cuda.synchronize()
        t0 = time.perf_counter()
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=bf16):
            logits = model(audio=audio, image=image)
        loss = model.loss(logits.float(), targets, mask)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        if device.type == "cuda":
            torch.cuda.synchronize()
        if i >= 2:
            times.append(time.perf_counter() - t0)
    return statistics.median(times)


def stream_rate(modality: str, workers: int, n_clips: int, resolution: int,
                dataset: str = "ci_single") -> tuple[float, float]:
    """(clips/s after the first clip arrived, seconds until it did: worker start-up included)."""
    from av_models.data import OnTheFlyClips
    from synth.dataset.generate import load_dataset_config

    config = load_dataset_config(dataset, video_resolution=[resolution, resolution])
    stream = OnTheFlyClips(config, seed=0, n_clips=n_clips, modality=modality, materials=config.materials)
    for _ in torch.utils.data.DataLoader(stream, batch_size=None, num_workers=0):
        pass  # warm the caches (tet meshes, eigensolves) in this process
    loader = torch.utils.data.DataLoader(stream, batch_size=None, num_workers=workers,
                                         multiprocessing_context="spawn" if workers else None)
    t0 = time.perf_counter()
    first = None
    n = 0
    for _ in loader:
        n += 1
        if first is None:
            first = time.perf_counter()
    end = time.perf_counter()
    return (n - 1) / (end - first), first - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="fewer steps and clips")
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("-o", "--output", default="out/bench_train")
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    device = torch.device(args.device)
    start = time.perf_counter()
    steps = 3 if args.quick else 6
    rows = []
    for modality in ("audio", "visual", "av"):
        for seconds, px in ((1.0, 224), (3.0, 224)) if modality != "visual" else ((1.0, 224),):
            t = step_time(modality, seconds=seconds, image_px=px, batch=16, device=device, steps=steps)
            rows.append(dict(modality=modality, audio_s=seconds if modality != "visual" else None, image_px=px
                             if modality != "audio" else None, step_s=t, clips_per_s=16 / t))
            print(f"  {modality:6s} {seconds:g} s audio, {px}px: {t:.3f} s/step", flush=True)
    n_clips = 16 if args.quick else 96
    streams = []
    for modality, resolution in (("audio", 64), ("av", 224)):
        for workers in (0, 2):
            rate, startup = stream_rate(modality, workers, n_clips, resolution)
            streams.append(dict(modality=modality, resolution=resolution, workers=workers, clips_per_s=rate,
                                first_clip_s=startup))
            print(f"  stream {modality} {workers} workers: {rate:.1f} clips/s", flush=True)
    lines = ["| modality | audio (s) | image (px) | step (s), batch 16 | clips/s trained |", "|---|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['modality']} | {r['audio_s'] or '–'} | {r['image_px'] or '–'} | {r['step_s']:.3f} | "
                     f"{r['clips_per_s']:.1f} |")
    lines += ["", "| on-the-fly stream (ci_single, 1 s clips) | DataLoader workers | clips/s delivered | first clip after (s) |",
              "|---|---:|---:|---:|"]
    for s in streams:
        what = "audio" if s["modality"] == "audio" else f"audio + one {s['resolution']}px frame"
        lines.append(f"| {what} | {s['workers']} | {s['clips_per_s']:.1f} | {s['first_clip_s']:.1f} |")
    lines.append(f"\nDevice {device} ({torch.get_num_threads()} threads, {os.cpu_count()} cores); "
                 f"measured in {time.perf_counter() - start:.0f} s.")
    table = "\n".join(lines)
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    (out / "train.md").write_text(table + "\n")
    (out / "train.json").write_text(json.dumps({"steps": rows, "streams": streams, "device": str(device)}, indent=2))
    print("\n" + table)


if __name__ == "__main__":
    main()
