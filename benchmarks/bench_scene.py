"""Clip synthesis benchmark: time per clip by stage against object count and clip length (not a test).

    .venv/bin/python benchmarks/bench_scene.py [--quick] [--transfer none|compact] [-o out/bench_scene]

Each configuration is a flat-ground scene with N sampled small objects dropped from 0.2-1 m,
run once to fill the caches (tet meshes, reference eigensolves, collision shapes), then timed
(best of 3) with one BLAS thread.  Audio only.
"""

from __future__ import annotations

import argparse
import json
import time
import warnings
from pathlib import Path

from threadpoolctl import threadpool_limits

from synth.dataset.clip import synthesize_clip
from synth.physics.scenes import scene_from_mapping

STAGES = ("objects", "physics", "events", "modal", "transfer", "synthesis")


def make_scene(n_objects: int, duration_s: float, transfer: str):
    return scene_from_mapping({
        "name": f"bench_{n_objects}x{duration_s:g}", "framework": "flat_ground", "duration_s": duration_s,
        "transfer": transfer, "mode_budget": 100,
        "sample": {"count": n_objects, "support": "ground", "drop_height_m": [0.2, 1.0], "speed_m_s": [0.0, 0.5],
                   "categories": ["ball", "block", "cylinder", "can", "bowl", "plate", "cup", "wrench", "hammer"]},
    }, path="bench")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--transfer", default="none", choices=("none", "compact"))
    parser.add_argument("-o", "--output", default="out/bench_scene")
    args = parser.parse_args()
    counts = (1, 3) if args.quick else (1, 3, 10)
    durations = (2.0, 5.0) if args.quick else (2.0, 5.0, 20.0)
    rows = []
    start = time.perf_counter()
    warnings.simplefilter("ignore")  # mode-budget warnings: the budget of 100 is this benchmark's choice
    with threadpool_limits(limits=1):
        for n in counts:
            for duration in durations:
                scene = make_scene(n, duration, args.transfer)
                synthesize_clip(scene, seed=1)  # warm the caches
                best = None
                for _ in range(3):
                    t0 = time.perf_counter()
                    clip = synthesize_clip(scene, seed=1)
                    total = time.perf_counter() - t0
                    if best is None or total < best[0]:
                        best = (total, clip)
                total, clip = best
                row = dict(n_objects=n, duration_s=duration, total_s=total, impacts=len(clip.events),
                           sounding=sum(o.n_impacts > 0 for o in clip.objects),
                           **{f"stage_{k}": v for k, v in clip.timings_s.items()})
                rows.append(row)
                print(f"  {n:>2} objects, {duration:>4g} s: {total:.3f} s ({len(clip.events)} impacts)", flush=True)
    header = "| objects | clip (s) | impacts | " + " | ".join(STAGES) + " | total (s) | real-time factor |"
    lines = [header, "|" + "---:|" * (len(STAGES) + 5)]
    for r in rows:
        stages = " | ".join(f"{r['stage_' + s]:.3f}" for s in STAGES)
        lines.append(f"| {r['n_objects']} | {r['duration_s']:g} | {r['impacts']} | {stages} | {r['total_s']:.3f} | "
                     f"{r['duration_s'] / r['total_s']:.0f}x |")
    lines.append(f"\nWarm caches, one BLAS thread, transfer '{args.transfer}', audio only; total run "
                 f"{time.perf_counter() - start:.0f} s.")
    table = "\n".join(lines)
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    (out / "scene.md").write_text(table + "\n")
    (out / "scene.json").write_text(json.dumps(rows, indent=2))
    print("\n" + table)


if __name__ == "__main__":
    main()
