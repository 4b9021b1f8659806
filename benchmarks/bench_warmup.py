"""What a fresh process pays per shape before it is at speed: the shapes' attribute measurements, measured and
then read from the disk cache, in one run (not a test).

    .venv/bin/python benchmarks/bench_warmup.py [--shapes 12] [-o out/bench_warmup]

Each measurement runs in a new Python process (as every generation or DataLoader worker is) with its own
empty cache folder: first with nothing cached (the attributes are measured and stored), then again (read
back). Reports seconds per shape both ways and their ratio.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

CHILD = """
import json, sys, time
from synth.geometry.shapes import default_shape_names, get_shape
names = default_shape_names()[: int(sys.argv[1])]
t0 = time.perf_counter()
for name in names:
    get_shape(name).attributes
print(json.dumps({"seconds": time.perf_counter() - t0, "shapes": len(names)}))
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
    table = "\n".join([
        "| fresh process, shape attributes | s per shape |", "|---|---:|",
        f"| measured (empty cache) | {cold['seconds'] / n:.3f} |",
        f"| read from the disk cache | {warm['seconds'] / n:.3f} |",
        f"\n{n} shapes; the cached path is {cold['seconds'] / warm['seconds']:.0f}x faster (one run, one thread).",
    ])
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    (out / "warmup.md").write_text(table + "\n")
    (out / "warmup.json").write_text(json.dumps({"cold": cold, "warm": warm}, indent=1) + "\n")
    print(table)


if __name__ == "__main__":
    main()
