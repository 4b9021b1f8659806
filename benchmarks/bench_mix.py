"""The sampling mix of a dataset recipe, from its scene specs alone (no physics, seconds): each material's share
of the objects against the uniform share, objects per clip, and size classes per support (not a test).

    .venv/bin/python benchmarks/bench_mix.py [RECIPE ...] [--n 500] [--seed 0] [--balance shapes] [-o out/bench_mix]

Clip i's objects are those of ``resolve_objects(clip_spec(config, seed, i))``, exactly what ``generate`` would
simulate (the summary ``generate`` writes counts the same objects after the physics).
"""

from __future__ import annotations

import argparse
import collections
import json
from pathlib import Path

from synth.dataset.generate import clip_spec, load_dataset_config
from synth.physics.scenes import resolve_objects


def mix(recipe: str, n: int, seed: int, balance: str | None = None) -> dict:
    import dataclasses

    config = load_dataset_config(recipe)
    if balance is not None:
        config = dataclasses.replace(config, balance=balance)
    materials, counts, supports = collections.Counter(), collections.Counter(), collections.Counter()
    for index in range(n):
        scene, scene_seed = clip_spec(config, seed, index)
        objects = resolve_objects(scene, seed=scene_seed)
        counts[len(objects)] += 1
        materials.update(o.material.name for o in objects)
        supports.update(f"{o.support}: {o.shape.size_class}" for o in objects)
    uniform = sum(materials.values()) / len(config.materials)
    return {"recipe": recipe, "clips": n, "seed": seed, "balance": config.balance,
            "share_of_uniform": {m: materials[m] / uniform for m in config.materials},
            "objects_per_clip": {str(k): counts[k] for k in sorted(counts)},
            "size_classes_by_support": dict(sorted(supports.items()))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("recipes", nargs="*", default=["sound20k", "small"])
    parser.add_argument("--n", type=int, default=500)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--balance", choices=("shapes", "materials"), default=None,
                        help="replace the recipe's balance (shapes: how the recipes drew objects before)")
    parser.add_argument("-o", "--output", default="out/bench_mix")
    args = parser.parse_args()
    results = [mix(r, args.n, args.seed, args.balance) for r in args.recipes]
    lines = []
    for r in results:
        shares = r["share_of_uniform"]
        lines += [f"**{r['recipe']}** ({r['clips']} scene specs, seed {r['seed']}, balance `{r['balance']}`)", "",
                  "| material | " + " | ".join(shares) + " |", "|---|" + "---:|" * len(shares),
                  "| share of the uniform share | " + " | ".join(f"{v:.2f}" for v in shares.values()) + " |", "",
                  "objects per clip: " + ", ".join(f"{k}: {v}" for k, v in r["objects_per_clip"].items()), "",
                  "objects by support and size class: " + ", ".join(f"{k} {v}" for k, v in
                                                                    r["size_classes_by_support"].items()), ""]
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    (out / "mix.md").write_text("\n".join(lines))
    (out / "mix.json").write_text(json.dumps(results, indent=1) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
