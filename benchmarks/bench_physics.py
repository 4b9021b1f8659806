"""Where the physics time of a dataset clip goes (not a test).

    .venv/bin/python benchmarks/bench_physics.py [--recipe sound20k] [--n 48] [-o out/bench_physics]

Records the rigid-body simulations of the first N clips of a dataset recipe (as ``generate`` runs them:
same placements, bodies and settings), then replays them in one process with one BLAS thread:

1. per scenery: steps per clip and milliseconds per clip, split into pybullet's ``stepSimulation``,
   ``getContactPoints`` and everything else (Python bookkeeping, body creation, contact tables);
2. the same simulations with 10, 20 and 50 constraint-solver iterations (50 is what ``simulate`` uses);
3. the hemispherical shell's collision tiles, 24 x 6 (the default) against 12 x 3.

Timings of 2 and 3 are the best of three interleaved rounds (this machine's run-to-run noise is about 10 %);
the split of 1 comes from a replay through a timing proxy, so "other" is the untimed replay's total minus
the two pybullet calls.  Speeds are ratios within this run; nothing here changes the library's settings.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import json
import time
import warnings
from pathlib import Path

from threadpoolctl import threadpool_limits

import synth.dataset.clip as clip_module
import synth.physics.simulation as physics
from synth.dataset.generate import generate_clip, load_dataset_config


def record_simulations(recipe: str, n_clips: int) -> list[tuple[str, list, dict]]:
    """The ``simulate`` calls (framework name, bodies, keyword arguments) of clips 0..n-1 of ``recipe``."""
    config = load_dataset_config(recipe)
    calls = []
    real = clip_module.simulate

    def recording(framework, bodies, **kwargs):
        result = real(framework, bodies, **kwargs)  # a placement that interpenetrates raises and is not recorded
        calls.append((framework.name, list(bodies), kwargs))
        return result

    clip_module.simulate = recording
    try:
        for index in range(n_clips):
            generate_clip(config, 0, index, video=False)
    finally:
        clip_module.simulate = real
    return calls


class _TimedPybullet:
    """pybullet with the time spent in each function summed (a proxy: about 0.3 us per call)."""

    def __init__(self, module):
        self._module = module
        self.seconds = collections.Counter()

    def __getattr__(self, name):
        value = getattr(self._module, name)
        if not callable(value):
            return value

        def timed(*args, **kwargs):
            start = time.perf_counter()
            try:
                return value(*args, **kwargs)
            finally:
                self.seconds[name] += time.perf_counter() - start

        return timed


def replay(calls, frameworks, *, solver_iterations: int | None = None, timed: _TimedPybullet | None = None):
    """Run the recorded simulations; returns (seconds per scenery, steps per scenery, clips per scenery)."""
    p = physics.import_pybullet()
    real_import, real_set = physics.import_pybullet, p.setPhysicsEngineParameter
    if solver_iterations is not None:
        def set_parameters(**kwargs):
            kwargs["numSolverIterations"] = solver_iterations
            return real_set(**kwargs)
        p.setPhysicsEngineParameter = set_parameters
    if timed is not None:
        physics.import_pybullet = lambda: timed
    seconds, steps, clips = collections.Counter(), collections.Counter(), collections.Counter()
    try:
        for name, bodies, kwargs in calls:
            start = time.perf_counter()
            result = physics.simulate(frameworks[name], bodies, **kwargs)
            seconds[name] += time.perf_counter() - start
            steps[name] += len(result.times_s)
            clips[name] += 1
    finally:
        physics.import_pybullet = real_import
        p.setPhysicsEngineParameter = real_set
    return seconds, steps, clips


def shell_with_tiles(n_azimuth: int, n_polar: int, radius_m: float = 0.6, thickness_m: float = 0.03):
    shell = physics.build_framework("hemispherical_shell")
    tiles = tuple(t + (0.0, 0.0, radius_m) for t in physics._bowl_tiles(radius_m, thickness_m, n_azimuth, n_polar))
    parts = tuple(dataclasses.replace(part, convex_parts=tiles) if part.kind == "convex" else part for part in shell.parts)
    return dataclasses.replace(shell, parts=parts)


def main() -> None:
    warnings.simplefilter("ignore")  # mode-budget warnings: the recipes choose their budgets
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--recipe", default="sound20k")
    parser.add_argument("--n", type=int, default=48, help="clips to record (default 48)")
    parser.add_argument("-o", "--output", default="out/bench_physics")
    args = parser.parse_args()
    start = time.perf_counter()
    with threadpool_limits(limits=1):
        calls = record_simulations(args.recipe, args.n)
        frameworks = {name: physics.build_framework(name) for name, _, _ in calls}
        replay(calls, frameworks)  # warm-up: collision shapes, compound OBJ files
        timed = _TimedPybullet(physics.import_pybullet())
        seconds, steps, clips = replay(calls, frameworks, timed=timed)
        # per scenery, the pybullet split needs one replay per scenery
        split = {}
        for name in sorted(clips, key=lambda n: -seconds[n]):
            proxy = _TimedPybullet(physics.import_pybullet())
            s, _, _ = replay([c for c in calls if c[0] == name], frameworks, timed=proxy)
            split[name] = (s[name], proxy.seconds["stepSimulation"], proxy.seconds["getContactPoints"])
        iterations = {k: float("inf") for k in (50, 20, 10)}
        shell_calls = [c for c in calls if c[0] == "hemispherical_shell"]
        layouts = {layout: {"hemispherical_shell": shell_with_tiles(*layout)} for layout in ((24, 6), (12, 3))}
        tiles = {layout: float("inf") for layout in layouts} if shell_calls else {}
        for _ in range(3):
            for k in iterations:
                iterations[k] = min(iterations[k], sum(replay(calls, frameworks, solver_iterations=k)[0].values()))
            for layout in tiles:
                tiles[layout] = min(tiles[layout], sum(replay(shell_calls, layouts[layout])[0].values()))
        untimed = {name: float("inf") for name in clips}
        for _ in range(3):
            for name in untimed:
                untimed[name] = min(untimed[name], replay([c for c in calls if c[0] == name], frameworks)[0][name])
    n = len(calls)
    total = sum(untimed.values())
    lines = [f"{n} simulations of the first {args.n} `{args.recipe}` clips (one process, one BLAS thread):", "",
             "| scenery | clips | steps per clip | ms per clip | stepSimulation | getContactPoints | other | share of all |",
             "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for name, (s, step_s, contact_s) in split.items():
        k = clips[name]
        s = untimed[name]
        lines.append(f"| {name} | {k} | {steps[name] / k:.0f} | {1e3 * s / k:.1f} | {1e3 * step_s / k:.1f} | "
                     f"{1e3 * contact_s / k:.1f} | {1e3 * (s - step_s - contact_s) / k:.1f} | {s / total:.2f} |")
    all_step, all_contacts = timed.seconds["stepSimulation"], timed.seconds["getContactPoints"]
    lines += ["", f"All scenes, ms per clip: {1e3 * total / n:.1f} in all, of which stepSimulation "
              f"{1e3 * all_step / n:.1f}, getContactPoints {1e3 * all_contacts / n:.1f}, other "
              f"{1e3 * (total - all_step - all_contacts) / n:.1f}.",
              "Solver iterations, ms per clip: " + ", ".join(f"{k}: {1e3 * v / n:.1f}" for k, v in iterations.items())
              + f" (50 is the library's setting; ratio 10/50: {iterations[10] / iterations[50]:.2f})."]
    if tiles:
        lines.append("Shell collision tiles, ms per shell clip: " + ", ".join(
            f"{a}x{p}: {1e3 * v / len(shell_calls):.1f}" for (a, p), v in tiles.items())
            + f" (24x6 is the library's; speed-up of 12x3: {tiles[(24, 6)] / tiles[(12, 3)]:.2f}x).")
    lines.append(f"\nMeasured in {time.perf_counter() - start:.0f} s.")
    table = "\n".join(lines)
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    (out / "physics.md").write_text(table + "\n")
    (out / "physics.json").write_text(json.dumps({
        "per_scenery": {k: {"clips": clips[k], "steps": steps[k], "seconds": untimed[k], "step_s": v[1], "contacts_s": v[2]}
                        for k, v in split.items()},
        "solver_iterations_s": iterations, "shell_tiles_s": {f"{a}x{p}": v for (a, p), v in tiles.items()}}, indent=2))
    print(table)


if __name__ == "__main__":
    main()
