"""``audible-shapes bench``: what each fidelity knob costs in time and buys in accuracy.

For each knob in turn, with every other knob at the ``accurate`` preset, it times the stage the knob affects and
measures the error against the ``accurate`` reference on a fixed set of shapes and scenes; the stages, knobs and
error measures are those of :mod:`synth.dataset.fidelity`, which makes the measurements.

Outputs in ``-o DIR`` (default ``out/bench``): ``bench.md`` (Markdown tables), ``bench.json``,
one ``<stage>.png`` per stage (time against error, the Pareto front drawn, the presets
marked) and ``scaling.png``.  ``--quick`` (under 5 minutes on 2 cores) uses fewer shapes and
knob values; the full run prints its duration.  Timings are single-threaded (one BLAS thread)
and exclude the on-disk caches (each timed computation runs with ``cache=False``).
"""

from __future__ import annotations

import dataclasses
import os
import sys
import time
import warnings
from pathlib import Path
from typing import Callable

import numpy as np

from synth.dataset.fidelity import (
    ERROR_NAMES,
    ERROR_UNITS,
    FULL,
    QUICK,
    STAGES,
    BenchPlan,
    bench_band,
    bench_modes,
    bench_objects,
    bench_physics,
    bench_render,
    bench_tets,
    bench_transfer,
    format_knob_value,
    growth_exponent,
    pareto_front,
)

__all__ = ["run_bench", "register", "BENCH_STAGES"]

#: The knob stages, then 'band': how often each preset's band rule cuts the needed band (its own table).
BENCH_STAGES = STAGES + ("band",)

def _markdown(result: dict) -> str:
    lines = [f"# audible-shapes bench ({'quick' if result['quick'] else 'full'})", "",
             f"Measured in {result['duration_s']:.0f} s on {result['machine']}; one BLAS thread; "
             "other knobs at `accurate`; errors against `accurate`.", ""]
    for stage in STAGES:
        rows = [r for r in result["rows"] if r["stage"] == stage]
        if not rows:
            continue
        lines += [f"## {stage}: {ERROR_NAMES[stage]} ({ERROR_UNITS[stage]})", "",
                  "| knob | value | time (s) | error | presets | also |", "|---|---|---:|---:|---|---|"]
        for r in rows:
            lines.append(f"| {r['knob']} | {format_knob_value(r['knob'], r['value'])} | {r['time_s']:.3g} | "
                         f"{r['error']:.3g} | {', '.join(r['presets'])} | {r.get('note', '')} |")
        lines.append("")
    if result.get("sphere_one_percent"):
        lines += ["## tets: time to bring Lamb's sphere within 1 % (T2, S2, S1; steel, R = 100 mm)", "",
                  "| tet order | coarsest resolution within 1 % | worst error % | DOFs | solve time (s) |",
                  "|---:|---:|---:|---:|---:|"]
        for r in result["sphere_one_percent"]:
            if r["resolution"] is None:
                tried = ", ".join(f"{t['resolution']:g}: {t['worst_pct']:.2f} %" for t in r["tried"])
                lines.append(f"| {r['tet_order']} | not reached ({tried}) | | | |")
            else:
                lines.append(f"| {r['tet_order']} | {r['resolution']:g} | {r['worst_pct']:.2f} | {r['n_dofs']} | "
                             f"{r['time_s']:.2f} |")
        lines.append("")
    if result.get("band"):
        lines += ["## band: does each preset's band rule keep the modes its contacts excite?", "",
                  "The first clips (seed 21) of each dataset, each configuration with an empty cache (tets and "
                  "eigensolves once per shape); 'cut': the mode budget stopped the modes below the band the "
                  "object's shortest contact excites within 60 dB of its peak. Ratios against the first row of the "
                  "same dataset, measured in this run.", "",
                  "| dataset | configuration | band rule | budget | clips cut | objects cut | lowest reach when cut (Hz) "
                  "| modes per object (median / max) | modal time (s) | × | synthesis time (s) | × |",
                  "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
        for r in result["band"]:
            lowest = "–" if r["lowest_reach_when_cut_hz"] is None else f"{r['lowest_reach_when_cut_hz']:.0f}"
            ratio = lambda v: "–" if v is None else f"{v:.2f}"  # noqa: E731
            lines.append(f"| {r['dataset']} | {r['configuration']} | {r['band_rule']} | {r['mode_budget']} | "
                         f"{r['clips_band_cut']} / {r['clips']} | {r['objects_band_cut']} / {r['objects']} | {lowest} | "
                         f"{r['modes_median']:.0f} / {r['modes_max']} | {r['modal_s']:.1f} | {ratio(r['modal_ratio'])} | "
                         f"{r['synthesis_s']:.2f} | {ratio(r['synthesis_ratio'])} |")
        lines.append("")
    lines += ["## scaling", "", "| time against | points | growth exponent k (time ~ x^k) |", "|---|---:|---:|"]
    for name, s in result["scaling"].items():
        lines.append(f"| {name} | {len(s['points'])} | {s['exponent']:.2f} |")
    return "\n".join(lines) + "\n"


def _plot(result: dict, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    markers = "osD^v"
    for stage in STAGES:
        rows = [r for r in result["rows"] if r["stage"] == stage]
        if not rows:
            continue
        fig, ax = plt.subplots(figsize=(6, 4.2))
        knobs = list(dict.fromkeys(r["knob"] for r in rows))
        for k, knob in enumerate(knobs):
            sub = [r for r in rows if r["knob"] == knob]
            ax.scatter([r["time_s"] for r in sub], [r["error"] for r in sub], marker=markers[k % 5], label=knob, zorder=3)
            for r in sub:
                label = format_knob_value(knob, r["value"]) + (f" [{', '.join(r['presets'])}]" if r["presets"] else "")
                ax.annotate(label, (r["time_s"], r["error"]), fontsize=7, xytext=(3, 3), textcoords="offset points",
                            fontweight="bold" if r["presets"] else "normal")
        front = pareto_front([r["time_s"] for r in rows], [r["error"] for r in rows])
        ax.plot([rows[i]["time_s"] for i in front], [rows[i]["error"] for i in front], "k--", lw=0.8,
                label="Pareto front", zorder=2)
        ax.set_xscale("log")
        ax.set_xlabel("time of the stage (s" + (" per clip second" if stage == "render" else "") + ")")
        ax.set_ylabel(f"{ERROR_NAMES[stage]} ({ERROR_UNITS[stage]})")
        ax.set_title(f"{stage}: time against error (others at accurate)")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
        fig.tight_layout()
        path = out / f"{stage}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    fig, axes = plt.subplots(1, len(result["scaling"]), figsize=(3.2 * len(result["scaling"]), 3.2))
    for ax, (name, s) in zip(np.atleast_1d(axes), result["scaling"].items()):
        x = [p["x"] for p in s["points"]]
        t = [p["time_s"] for p in s["points"]]
        ax.loglog(x, t, "o-")
        ax.set_title(f"{name}: k = {s['exponent']:.2f}", fontsize=9)
        ax.set_xlabel(s["x_label"], fontsize=8)
        ax.set_ylabel("time (s)", fontsize=8)
        ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    path = out / "scaling.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return paths + [path]


#: Resolutions tried, coarse to fine, for the time each tet order takes to bring Lamb's sphere within 1 %.
SPHERE_RESOLUTIONS = {1: (0.1, 0.07, 0.05, 0.04, 0.035, 0.03), 2: (0.3, 0.2, 0.14, 0.1, 0.07)}


def sphere_time_to_one_percent(progress, resolutions=SPHERE_RESOLUTIONS, limit_pct: float = 1.0) -> list[dict]:
    """Per tet order, the coarsest resolution (of ``resolutions``) at which the FEM puts Lamb's T2, S2 and S1 of a
    100 mm steel sphere within ``limit_pct``, and the time of that solve (validation's sphere case, no cache)."""
    from experiments.validation import SphereCase, _sphere_case
    from synth.materials import get_material

    steel = get_material("steel")
    rows = []
    for order, values in resolutions.items():
        row = {"tet_order": order, "limit_pct": limit_pct, "resolution": None, "time_s": None, "n_dofs": None,
               "worst_pct": None, "tried": []}
        for resolution in values:
            progress(f"tets: Lamb's sphere, tet order {order}, resolution {resolution:g}")
            run = _sphere_case(SphereCase(resolutions=(resolution,), n_multiplets=3), steel, "tetgen",
                               lambda message: None, order)["runs"][0]
            worst = max(abs(m["error_pct"]) for m in run["modes"])
            row["tried"].append({"resolution": resolution, "worst_pct": worst, "time_s": run["seconds"],
                                 "n_dofs": run["n_dofs"]})
            if worst <= limit_pct:
                row.update(resolution=resolution, time_s=run["seconds"], n_dofs=run["n_dofs"], worst_pct=worst)
                break
        rows.append(row)
    return rows


def run_bench(out_dir: str | Path = "out/bench", *, quick: bool = False, stages=BENCH_STAGES, plan: BenchPlan | None = None,
              progress: Callable[[str], None] | None = None, sphere_resolutions=SPHERE_RESOLUTIONS) -> dict:
    """Run the benchmark, write ``bench.md``, ``bench.json`` and the plots into ``out_dir``; return the result."""
    from threadpoolctl import threadpool_limits

    from .runs import write_run_folder
    from synth.errors import ConfigError
    from synth.presets import PRESET_NAMES, load_preset

    unknown = sorted(set(stages) - set(BENCH_STAGES))
    if unknown:
        raise ConfigError(f"stages: unknown {unknown}; known: {', '.join(BENCH_STAGES)}")
    plan = plan or (QUICK if quick else FULL)
    presets = [load_preset(n) for n in PRESET_NAMES]
    accurate = presets[-1]
    progress = progress or (lambda message: print(f"[bench] {message}", file=sys.stderr, flush=True))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    rows: list[dict] = []
    scaling: dict[str, dict] = {}
    with threadpool_limits(1), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sphere = []
        if "tets" in stages:
            stage_rows, points = bench_tets(plan, presets, accurate, progress)
            rows += stage_rows
            sphere = sphere_time_to_one_percent(progress, sphere_resolutions)
            scaling["tet count (eigensolve)"] = {"points": points, "x_label": "tets"}
        if "modes" in stages:
            stage_rows, synth_scaling = bench_modes(plan, presets, accurate, progress)
            rows += stage_rows
            scaling["modes (synthesis)"] = {"points": synth_scaling["modes"], "x_label": "modes"}
            scaling["impacts (synthesis)"] = {"points": synth_scaling["impacts"], "x_label": "impacts"}
            scaling["clip duration (synthesis)"] = {"points": synth_scaling["duration"], "x_label": "clip length (s)"}
        if "physics" in stages:
            rows += bench_physics(plan, presets, accurate, progress)
            scaling["objects (whole clip)"] = {"points": bench_objects(plan, presets, progress), "x_label": "objects"}
        if "transfer" in stages:
            rows += bench_transfer(plan, presets, accurate, progress)
        if "render" in stages:
            rows += bench_render(plan, presets, accurate, progress)
        band = bench_band(plan, presets, progress) if "band" in stages else []
    for s in scaling.values():
        s["exponent"] = growth_exponent([p["x"] for p in s["points"]], [p["time_s"] for p in s["points"]])
    import platform

    result = {"quick": bool(quick), "duration_s": time.perf_counter() - t0, "rows": rows, "scaling": scaling, "band": band, "sphere_one_percent": sphere,
              "presets": {p.name: p.knobs() for p in presets}, "plan": dataclasses.asdict(plan),
              "machine": f"{platform.machine()}, {os.cpu_count()} CPUs"}
    write_run_folder(out, stem="bench", markdown=_markdown(result), result=result)
    result["plots"] = [str(p) for p in _plot(result, out)]
    return result


def _cmd_bench(args) -> int:
    stages = tuple(s.strip() for s in args.stages.split(",")) if args.stages else BENCH_STAGES
    result = run_bench(args.output, quick=args.quick, stages=stages)
    print(_markdown(result))
    print(f"wrote {args.output}/bench.md, bench.json and {len(result['plots'])} plots "
          f"in {result['duration_s']:.0f} s", file=sys.stderr)
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("bench", help="time and error of every fidelity knob against the accurate preset")
    p.add_argument("--quick", action="store_true", help="fewer shapes and knob values (under 5 minutes on 2 cores)")
    p.add_argument("-o", "--output", default="out/bench", help="output folder (default out/bench)")
    p.add_argument("--stages", default=None, help=f"comma-separated subset of {','.join(BENCH_STAGES)}")
    p.set_defaults(func=_cmd_bench)
