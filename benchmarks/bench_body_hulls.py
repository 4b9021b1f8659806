"""What does a body's collision hull cost per clip, per size or once per shape? (not a test)

    .venv/bin/python benchmarks/bench_body_hulls.py [RECIPE ...] [--n 40] [--seed 1234]

A body's convex parts are its shape's parts scaled to the size drawn for the clip. Before, each clip computed
the hull of every scaled part again (trimesh's ``convex_hull``) and cached the compound OBJ under its content
hash, so a new seed (new sizes) paid the hulls and left an OBJ per body in the cache. Now the hull's vertices
and triangles come from the unscaled parts once per shape (``hull_topologies``, memoized and stored in the
disk cache), and the OBJ goes to a temporary file.

For the first N clips of ``--seed`` (a seed whose sizes the cache has not seen), ``simulate_scene`` runs in one
process two ways, in the order per size, once per shape, per size, once per shape (each way keeps its faster
round): per size, the OBJ cache of each round is an empty temporary folder, as for clips never generated. It
reports seconds per clip each way, their ratio, and how many clips keep exactly the same contacts (every step,
body, point and impulse).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

import synth.physics.simulation as simulation
from synth.dataset.clip import simulate_scene
from synth.dataset.generate import clip_spec, load_dataset_config


def _contacts_key(result) -> tuple:
    c = result.contacts
    return tuple(np.asarray(a).tobytes() for a in (c.step, c.body_a, c.body_b, c.point_on_a_m, c.impulse_ns))


def measure(recipe: str, n: int, seed: int) -> dict:
    config = load_dataset_config(recipe)
    specs = [clip_spec(config, seed, i) for i in range(n)]
    once_per_shape = simulation._compound_shape
    real_cache_root = simulation.cache_root
    seconds: dict[str, float] = {}
    contacts: dict[str, list] = {}
    try:
        for way in ("per size", "once per shape") * 2:
            with tempfile.TemporaryDirectory(prefix="bench-hulls-") as scratch:
                def per_size(p, client, parts, hulls=None):
                    # the former path: the hulls of the scaled parts, an OBJ cached by content (cold: a new seed)
                    simulation.cache_root = lambda: Path(scratch)
                    try:
                        return once_per_shape(p, client, parts, None)
                    finally:
                        simulation.cache_root = real_cache_root

                simulation._compound_shape = per_size if way == "per size" else once_per_shape
                t0 = time.perf_counter()
                runs = [simulate_scene(scene, seed=clip_seed).sim for scene, clip_seed in specs]
                elapsed = (time.perf_counter() - t0) / n
            seconds[way] = min(seconds.get(way, float("inf")), elapsed)
            contacts[way] = [_contacts_key(r) for r in runs]
    finally:
        simulation._compound_shape = once_per_shape
        simulation.cache_root = real_cache_root
    same = sum(a == b for a, b in zip(contacts["per size"], contacts["once per shape"]))
    return {"recipe": recipe, "clips": n, "seed": seed, "per_size_s": seconds["per size"],
            "once_per_shape_s": seconds["once per shape"],
            "speedup": seconds["per size"] / seconds["once per shape"], "same_contacts": same}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("recipes", nargs="*", default=["transfer_struck"])
    parser.add_argument("--n", type=int, default=40)
    parser.add_argument("--seed", type=int, default=1234, help="a seed the cache has not seen")
    parser.add_argument("-o", "--output", default="out/bench_body_hulls")
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    rows = [measure(recipe, args.n, args.seed) for recipe in args.recipes]
    lines = ["| recipe | clips | physics per clip, hulls per size (s) | hulls once per shape (s) | speed-up | "
             "same contacts |", "|---|---:|---:|---:|---:|---:|"]
    lines += [f"| {r['recipe']} | {r['clips']} | {r['per_size_s']:.3f} | {r['once_per_shape_s']:.3f} | "
              f"{r['speedup']:.2f}× | {r['same_contacts']}/{r['clips']} |" for r in rows]
    print("\n".join(lines))
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
