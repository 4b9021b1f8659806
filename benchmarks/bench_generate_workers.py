"""What a fresh process pays before it is at speed, and what a second worker buys, end to end (not a test).

    .venv/bin/python benchmarks/bench_generate_workers.py [RECIPE] [--clips 240 600] [--cold] [-o out/bench_generate_workers]

Runs ``audible-shapes generate RECIPE --n N --no-video --workers W`` in fresh processes (one BLAS thread each),
in one run: N1 clips with 1 worker, N2 clips with 1 worker, N1 clips with 2 workers.  From the two 1-worker runs,
the marginal cost of a clip is ``(t(N2) - t(N1)) / (N2 - N1)`` and the warm-up ``t(N1) - N1 x marginal``: what a
process spends before it is at speed (imports, shapes, collision parts, modal models read from disk).  The
speed-up of 2 workers is ``t(N1, 1) / t(N1, 2)``.  Warm (the default): a first generation of the N2 clips fills
the disk caches and is not timed.  ``--cold``: every run starts from an empty cache folder of its own.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _generate(recipe: str, n: int, workers: int, out: Path, cache: Path) -> float:
    env = {**os.environ, "AUDIBLE_SHAPES_CACHE": str(cache), "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
           "MKL_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore"}
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "experiments.cli", "generate", recipe, "--n", str(n), "--seed", "0",
                    "--no-video", "--workers", str(workers), "-o", str(out)], env=env, check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("recipe", nargs="?", default="single_object")
    parser.add_argument("--clips", type=int, nargs=2, default=(240, 600), metavar=("N1", "N2"))
    parser.add_argument("--cold", action="store_true", help="every run from an empty cache folder")
    parser.add_argument("--cache", default=None, help="the warm runs' cache folder (default: the user's cache)")
    parser.add_argument("-o", "--output", default="out/bench_generate_workers")
    args = parser.parse_args()
    n1, n2 = args.clips
    if not 0 < n1 < n2:
        parser.error("--clips needs 0 < N1 < N2")
    user_cache = Path(args.cache or os.environ.get("AUDIBLE_SHAPES_CACHE") or Path.home() / ".cache" / "audible-shapes")
    runs = {}
    with tempfile.TemporaryDirectory() as scratch:
        scratch = Path(scratch)

        def cache_for(name: str) -> Path:
            return scratch / f"cache_{name}" if args.cold else user_cache

        if not args.cold:
            _generate(args.recipe, n2, 2, scratch / "prime", user_cache)
        for name, n, workers in (("n1_w1", n1, 1), ("n2_w1", n2, 1), ("n1_w2", n1, 2)):
            runs[name] = _generate(args.recipe, n, workers, scratch / name, cache_for(name))
    marginal = (runs["n2_w1"] - runs["n1_w1"]) / (n2 - n1)
    warmup = runs["n1_w1"] - n1 * marginal
    speedup = runs["n1_w1"] / runs["n1_w2"]
    caches = "cold (empty cache folders)" if args.cold else "warm"
    table = "\n".join([
        f"| {args.recipe}, --no-video, caches {caches} | value |", "|---|---:|",
        f"| {n1} clips, 1 worker (s) | {runs['n1_w1']:.1f} |",
        f"| {n2} clips, 1 worker (s) | {runs['n2_w1']:.1f} |",
        f"| {n1} clips, 2 workers (s) | {runs['n1_w2']:.1f} |",
        f"| marginal cost of a clip (s) | {marginal:.3f} |",
        f"| warm-up of a fresh process (s) | {warmup:.1f} |",
        f"| speed-up of 2 workers on {n1} clips | {speedup:.2f}× |",
    ])
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    result = {"recipe": args.recipe, "clips": [n1, n2], "cold": args.cold, "seconds": runs,
              "marginal_s_per_clip": marginal, "warmup_s": warmup, "speedup_two_workers": speedup}
    (out / f"workers_{args.recipe}{'_cold' if args.cold else ''}.json").write_text(json.dumps(result, indent=1) + "\n")
    (out / f"workers_{args.recipe}{'_cold' if args.cold else ''}.md").write_text(table + "\n")
    print(table)


if __name__ == "__main__":
    main()
