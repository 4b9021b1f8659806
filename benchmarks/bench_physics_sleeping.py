"""Does Bullet's sleeping (activation states) make a clip's physics cheaper? (not a test)

    .venv/bin/python benchmarks/bench_physics_sleeping.py [RECIPE ...] [--n 20] [--sleep-threshold 0.05]

Simulates the first N clips of each recipe (``simulate_scene``: the placements, bodies and settings of
``generate``) twice in one process: as today, and with every dynamic body allowed to sleep
(``changeDynamics(activationState=ACTIVATION_STATE_ENABLE_SLEEPING, sleepThreshold=...)``), in the order today,
sleeping, today (the faster of the two "today" rounds is kept).  It reports seconds per clip both ways and how
many clips keep exactly the same impact list, and the first five impacts of every body within one physics
step.  Nothing here changes the library's settings.
"""

from __future__ import annotations

import argparse
import json
import time
import warnings
from pathlib import Path

import synth.physics.simulation as simulation
from synth.dataset.clip import simulate_scene
from synth.dataset.generate import clip_spec, load_dataset_config


def _first_impacts(events, n=5):
    per_body = {}
    for body, t in events:
        per_body.setdefault(body, []).append(t)
    return {b: v[:n] for b, v in per_body.items()}


def _close(a, b, tolerance_s):
    fa, fb = _first_impacts(a), _first_impacts(b)
    return set(fa) == set(fb) and all(len(fa[k]) == len(fb[k]) and all(abs(x - y) <= tolerance_s
                                                                       for x, y in zip(fa[k], fb[k])) for k in fa)


def measure(recipe: str, n: int, threshold: float) -> dict:
    config = load_dataset_config(recipe)
    specs = [clip_spec(config, 0, i) for i in range(n)]
    today = simulation._add_dynamic

    def sleeping(p, client, spec):
        body = today(p, client, spec)
        p.changeDynamics(body, -1, activationState=p.ACTIVATION_STATE_ENABLE_SLEEPING, sleepThreshold=threshold,
                         physicsClientId=client)
        return body

    rounds = []
    try:
        for mode in ("today", "sleeping", "today"):
            simulation._add_dynamic = sleeping if mode == "sleeping" else today
            t0 = time.perf_counter()
            events, step = [], None
            for scene, seed in specs:
                sim = simulate_scene(scene, seed=seed)
                step = sim.sim.time_step_s
                events.append([(e.body, e.time_s) for e in sim.events])
            rounds.append((mode, time.perf_counter() - t0, events, step))
    finally:
        simulation._add_dynamic = today
    base = min((r for r in rounds if r[0] == "today"), key=lambda r: r[1])
    slept = next(r for r in rounds if r[0] == "sleeping")
    return {"recipe": recipe, "clips": n, "sleep_threshold": threshold,
            "today_s_per_clip": base[1] / n, "sleeping_s_per_clip": slept[1] / n,
            "identical_impact_lists": sum(a == b for a, b in zip(base[2], slept[2])),
            "first_five_within_a_step": sum(_close(a, b, base[3]) for a, b in zip(base[2], slept[2]))}


def main() -> None:
    warnings.simplefilter("ignore")
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("recipes", nargs="*", default=["tiny", "small"])
    parser.add_argument("--n", type=int, default=20)
    parser.add_argument("--sleep-threshold", type=float, default=0.05)
    parser.add_argument("-o", "--output", default="out/bench_physics_sleeping")
    args = parser.parse_args()
    results = [measure(r, args.n, args.sleep_threshold) for r in args.recipes]
    lines = ["| recipe | clips | physics today (s/clip) | with sleeping (s/clip) | identical impact lists | "
             "first 5 impacts per body within a step |", "|---|---:|---:|---:|---:|---:|"]
    lines += [f"| {r['recipe']} | {r['clips']} | {r['today_s_per_clip']:.3f} | {r['sleeping_s_per_clip']:.3f} | "
              f"{r['identical_impact_lists']} | {r['first_five_within_a_step']} |" for r in results]
    text = "\n".join(lines) + "\n"
    print(text)
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    (out / "sleeping.md").write_text(text)
    (out / "sleeping.json").write_text(json.dumps(results, indent=1) + "\n")


if __name__ == "__main__":
    main()
