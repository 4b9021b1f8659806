"""Does sleeping make a clip's physics cheaper? (not a test)

    .venv/bin/python benchmarks/bench_physics_sleeping.py [RECIPE ...] [--n 20] [--sleep-threshold 0.05]

Simulates the first N clips of each recipe (``simulate_scene``: the placements, bodies and settings of
``generate``) three ways in one process: without sleeping (as before ``simulate`` slept resting bodies); with every dynamic body allowed to sleep by Bullet's own
rule (``changeDynamics(activationState=ACTIVATION_STATE_ENABLE_SLEEPING, sleepThreshold=...)``: below the
threshold for Bullet's deactivation time, 2 s); and with our rest test per body (``simulate(sleep_resting=True)``:
a body below the rest speeds for ``REST_HOLD_S`` is put to sleep at once; the default now).  The order is none, Bullet's,
ours, none, Bullet's, ours (each way keeps its faster round; the first round also fills the collision caches).
It reports seconds per clip, how many clips keep exactly the same impact list (body, time, impulse, contact
point), and how many keep the first five impacts of every body within one physics step.  Nothing here
changes the library's settings.
"""

from __future__ import annotations

import argparse
import functools
import json
import time
import warnings
from pathlib import Path

import synth.dataset.clip as clip_module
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
    plain = clip_module.simulate
    try:
        for mode in ("today", "bullet", "ours") * 2:
            simulation._add_dynamic = sleeping if mode == "bullet" else today
            clip_module.simulate = functools.partial(plain, sleep_resting=mode == "ours")
            t0 = time.perf_counter()
            events, full, step = [], [], None
            for scene, seed in specs:
                sim = simulate_scene(scene, seed=seed)
                step = sim.sim.time_step_s
                events.append([(e.body, e.time_s) for e in sim.events])
                full.append([(e.body, e.time_s, e.impulse_ns, tuple(e.point_world_m), e.other) for e in sim.events])
            rounds.append((mode, time.perf_counter() - t0, events, step, full))
    finally:
        simulation._add_dynamic = today
        clip_module.simulate = plain
    best = {m: min((r for r in rounds if r[0] == m), key=lambda r: r[1]) for m in ("today", "bullet", "ours")}
    base = best["today"]
    out = {"recipe": recipe, "clips": n, "sleep_threshold": threshold, "today_s_per_clip": base[1] / n}
    for mode in ("bullet", "ours"):
        r = best[mode]
        out[f"{mode}_s_per_clip"] = r[1] / n
        out[f"{mode}_identical_impact_lists"] = sum(a == b for a, b in zip(base[4], r[4]))
        out[f"{mode}_first_five_within_a_step"] = sum(_close(a, b, base[3]) for a, b in zip(base[2], r[2]))
    return out


def main() -> None:
    warnings.simplefilter("ignore")
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("recipes", nargs="*", default=["tiny", "small"])
    parser.add_argument("--n", type=int, default=20)
    parser.add_argument("--sleep-threshold", type=float, default=0.05)
    parser.add_argument("-o", "--output", default="out/bench_physics_sleeping")
    args = parser.parse_args()
    results = [measure(r, args.n, args.sleep_threshold) for r in args.recipes]
    lines = ["| recipe | clips | no sleeping (s/clip) | Bullet's sleeping (s/clip) | same impacts | "
             "our rest test (s/clip) | same impacts | first 5 per body within a step (ours) |",
             "|---|---:|---:|---:|---:|---:|---:|---:|"]
    lines += [f"| {r['recipe']} | {r['clips']} | {r['today_s_per_clip']:.3f} | {r['bullet_s_per_clip']:.3f} | "
              f"{r['bullet_identical_impact_lists']} | {r['ours_s_per_clip']:.3f} | {r['ours_identical_impact_lists']} | "
              f"{r['ours_first_five_within_a_step']} |" for r in results]
    text = "\n".join(lines) + "\n"
    print(text)
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    (out / "sleeping.md").write_text(text)
    (out / "sleeping.json").write_text(json.dumps(results, indent=1) + "\n")


if __name__ == "__main__":
    main()
