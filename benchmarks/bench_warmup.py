"""What a fresh process pays per shape before it is at speed, measured and then read from the disk cache, in
one run (not a test).

    .venv/bin/python benchmarks/bench_warmup.py [--shapes 12] [-o out/bench_warmup]

Each measurement runs in a new Python process (as every generation or DataLoader worker is) with its own
cache folder: first empty (everything is computed and stored), then again (read back).  Per shape it times
what the physics and the labels need before a first clip: the procedural shape, its nine attribute
measurements (ray casts and a symmetry search), and its collision parts (the hull test, VHACD's pieces,
their merge and vertex limit).  Reports seconds per shape for each, both ways, and their ratio.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

PARTS = ("shape", "attributes", "collision parts")

CHILD = """
import json, sys, time, warnings
warnings.simplefilter("ignore")
from synth.dataset.clip import _unit_com_mesh
from synth.geometry.shapes import default_shape_names, get_shape
from synth.physics.simulation import MAX_HULL_VERTICES, collision_parts
names = default_shape_names()[: int(sys.argv[1])]
seconds = {"shape": 0.0, "attributes": 0.0, "collision parts": 0.0}
for name in names:
    t0 = time.perf_counter()
    shape = get_shape(name)
    t1 = time.perf_counter()
    shape.attributes
    t2 = time.perf_counter()
    collision_parts(_unit_com_mesh(shape), method="auto", max_vertices=MAX_HULL_VERTICES)
    t3 = time.perf_counter()
    seconds["shape"] += t1 - t0
    seconds["attributes"] += t2 - t1
    seconds["collision parts"] += t3 - t2
print(json.dumps({"seconds": seconds, "shapes": len(names)}))
"""


def _fresh_process(n_shapes: int, cache: str) -> dict:
    env = {**os.environ, "AUDIBLE_SHAPES_CACHE": cache, "OMP_NUM_THREADS": "1"}
    out = subprocess.run([sys.executable, "-c", CHILD, str(n_shapes)], env=env, check=True, capture_output=True,
                         text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--shapes", type=int, default=12, help="the first N default shapes")
    parser.add_argument("-o", "--output", default="out/bench_warmup")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as cache:
        cold = _fresh_process(args.shapes, cache)
        warm = _fresh_process(args.shapes, cache)
    n = cold["shapes"]
    rows = ["| fresh process, per shape | computed (empty cache), s | read from the disk cache, s | ratio |",
            "|---|---:|---:|---:|"]
    for part in PARTS + ("all",):
        c = sum(cold["seconds"].values()) if part == "all" else cold["seconds"][part]
        w = sum(warm["seconds"].values()) if part == "all" else warm["seconds"][part]
        rows.append(f"| {part} | {c / n:.3f} | {w / n:.3f} | {c / max(w, 1e-9):.0f}× |")
    table = "\n".join(rows + [f"\n{n} shapes, one run, one thread."])
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    (out / "warmup.md").write_text(table + "\n")
    (out / "warmup.json").write_text(json.dumps({"cold": cold, "warm": warm}, indent=1) + "\n")
    print(table)


if __name__ == "__main__":
    main()
