"""The prepared device check: what one GPU does with this toolkit, written to one JSON, in at most 10 minutes.

    bash scripts/gpu_check.sh [OUT]                      # on a machine with CUDA (the device tool's $OUT)
    .venv/bin/python benchmarks/gpu_check.py --quick -o out/gpu_check   # the same steps, tiny, on a CPU

1. **Step times** of the paper's network at batch 16 for each modality at the paper's sizes (3 s of audio at
   22,050 Hz; 224x224 frames, ResNet-18's input size), in float32 and under bfloat16 autocast (what the
   engine's ``amp: auto`` uses on CUDA); clips/s = 16 / step.
2. **On-the-fly feed rate**: ``OnTheFlyClips`` of the ``ci_single`` recipe (few shapes: a bare machine has no
   tet or eigensolve cache, and the full shape set would spend the budget filling it), audio-only and with
   one 224 px frame, through 8 and 16 DataLoader workers; to compare with the step rates of 1.
3. **A short run of the full A+V material config** (``configs/train/sound20k_material_av.yaml``: its network,
   optimizer, 224 px texture-less frames and 3 s clips) for one epoch on a few clips of ``ci_single``, for the
   same reason, through the training engine: its seconds and its metrics.

Each part is timed and guarded: a part that fails or runs out of its share of the budget is recorded with
its error, and the JSON is written after every part, so a cut-off run still returns what it measured.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
import traceback
import warnings
from pathlib import Path

import torch

from bench_train import step_time, stream_rate


def _save(out: Path, record: dict) -> None:
    out.mkdir(parents=True, exist_ok=True)
    tmp = out / "gpu_check.json.tmp"
    tmp.write_text(json.dumps(record, indent=1) + "\n")
    tmp.replace(out / "gpu_check.json")


def _part(record: dict, out: Path, name: str, fn) -> None:
    t0 = time.perf_counter()
    try:
        record[name] = {"result": fn(), "seconds": time.perf_counter() - t0}
    except Exception as exc:  # recorded, and the next part still runs
        record[name] = {"error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc(limit=5),
                        "seconds": time.perf_counter() - t0}
    print(f"[gpu_check] {name}: {record[name]['seconds']:.0f} s{' (failed)' if 'error' in record[name] else ''}",
          flush=True)
    _save(out, record)


def _steps(device: torch.device, quick: bool) -> list[dict]:
    rows = []
    seconds, px, steps = (0.5, 64, 2) if quick else (3.0, 224, 10)
    for modality in ("audio", "visual", "av"):
        for bf16 in (False, True):
            t = step_time(modality, seconds=seconds, image_px=px, batch=16, device=device, steps=steps, bf16=bf16)
            rows.append({"modality": modality, "bf16": bf16, "audio_s": seconds, "image_px": px, "step_s": t,
                         "clips_per_s": 16 / t})
            print(f"  {modality:6s} bf16={bf16!s:5s}: {t * 1e3:.1f} ms/step", flush=True)
    return rows


def _feed(quick: bool) -> list[dict]:
    rows = []
    for modality, resolution in (("audio", 64), ("av", 64 if quick else 224)):
        for workers in (0, 2) if quick else (8, 16):
            n_clips = 8 if quick else 8 * workers
            rate, first = stream_rate(modality, workers, n_clips, resolution)
            rows.append({"modality": modality, "resolution": resolution, "workers": workers, "clips": n_clips,
                         "clips_per_s": rate, "first_clip_s": first})
            print(f"  stream {modality} {workers} workers: {rate:.1f} clips/s", flush=True)
    return rows


def _full_config(out: Path, quick: bool) -> dict:
    """The full A+V material config with the overrides below, trained by the command line in a subprocess (a
    benchmark imports no experiments/ code)."""
    import subprocess
    import sys

    import yaml

    repo = Path(__file__).resolve().parents[1]
    config = yaml.safe_load((repo / "configs" / "train" / "sound20k_material_av.yaml").read_text())
    overrides = {"dataset": "ci_single", "n_clips": 16 if quick else 96, "n_slots": 1, "test_fraction": 0.25,
                 "num_workers": 2 if quick else 8}
    if quick:
        overrides.update({"video_resolution": [64, 64], "duration_s": 0.5})
        config["device"] = "cpu"
    config["data"].update(overrides)
    config["optim"]["epochs"] = 1
    out.mkdir(parents=True, exist_ok=True)
    path = out / "full_av_config.yaml"
    path.write_text(yaml.safe_dump(config))
    run = out / "full_av_run"
    subprocess.run([sys.executable, "-m", "experiments.cli", "train", str(path), "--out", str(run), "--quiet"],
                   check=True, cwd=repo)
    metrics = json.loads((run / "metrics.json").read_text())
    return {k: metrics[k] for k in ("accuracy", "n_train", "n_test", "seconds", "device", "modality", "task")} | {
        "overrides": {**overrides, "epochs": 1}}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="tiny sizes on whatever device there is (a smoke test)")
    parser.add_argument("-o", "--output", default="out/gpu_check")
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    out = Path(args.output)
    device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    record = {"device": str(device), "device_name": torch.cuda.get_device_name(0) if device.type == "cuda" else
              platform.processor() or platform.machine(), "torch": torch.__version__, "cpu_count": os.cpu_count(),
              "quick": bool(args.quick)}
    start = time.perf_counter()
    _part(record, out, "step_times", lambda: _steps(device, args.quick))
    _part(record, out, "feed_rate", lambda: _feed(args.quick))
    _part(record, out, "full_av_material", lambda: _full_config(out, args.quick))
    record["seconds"] = time.perf_counter() - start
    _save(out, record)
    print(f"[gpu_check] {out / 'gpu_check.json'} ({record['seconds']:.0f} s)")


if __name__ == "__main__":
    main()
