"""Shape-library benchmark: per default shape, build + attributes + tetrahedralization + modal model.

    .venv/bin/python benchmarks/bench_shapes.py [--backend tetgen|pytetwild|both] [--resolution 0.1]
                                                [--modes 20] [--names NAME ...] [-o out/bench_shapes]

Prints a Markdown table (one row per shape: faces, tets, seconds for each stage, number of
audible modes and the highest of them in steel and wood at the shape's default size) and
the totals; with ``-o`` it also writes ``bench_shapes.json``.  Single-threaded BLAS, no
caches (every stage is computed), so the numbers are what a cold dataset build pays.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
import warnings
from pathlib import Path

from threadpoolctl import threadpool_limits

from synth.geometry.attributes import compute_attributes
from synth.errors import ModeBudgetWarning
from synth.sound.modal import modal_model
from synth.geometry.shapes import _build, default_shape_names, get_shape
from synth.geometry.tetmesh import tetrahedralize

MATERIALS = ("steel", "wood")


def bench_shape(name: str, *, backend: str, resolution: float, modes: int) -> dict:
    _build.cache_clear()
    t0 = time.perf_counter()
    shape = get_shape(name)
    t_build = time.perf_counter() - t0
    t0 = time.perf_counter()
    compute_attributes(shape.mesh)
    t_attributes = time.perf_counter() - t0
    t0 = time.perf_counter()
    tets = tetrahedralize(shape.mesh, backend=backend, resolution=resolution, cache=False)
    t_tets = time.perf_counter() - t0
    row = dict(name=name, size_m=shape.default_size_m, backend=backend, faces=shape.n_faces, tets=tets.n_tets,
               build_s=t_build, attributes_s=t_attributes, tetrahedralize_s=t_tets)
    for material in MATERIALS:
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ModeBudgetWarning)
            model = modal_model(tets, material, size_m=shape.default_size_m, mode_budget=modes, cache=False)
        row[f"modal_{material}_s"] = time.perf_counter() - t0
        row[f"modes_{material}"] = model.n_modes
        row[f"top_hz_{material}"] = float(model.frequencies_hz[-1]) if model.n_modes else float("nan")
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--backend", choices=("tetgen", "pytetwild", "both"), default="tetgen")
    parser.add_argument("--resolution", type=float, default=0.1, help="tet edge / bbox diagonal (default 0.1)")
    parser.add_argument("--modes", type=int, default=20, help="mode budget per model (default 20)")
    parser.add_argument("--names", nargs="*", default=None, help="default-set names (default: all)")
    parser.add_argument("-o", "--output", type=Path, default=None, help="folder for bench_shapes.json")
    args = parser.parse_args()

    names = args.names or default_shape_names()
    backends = ("tetgen", "pytetwild") if args.backend == "both" else (args.backend,)
    print(f"# shape library benchmark ({platform.processor() or platform.machine()}, 1 BLAS thread)\n")
    print(f"resolution {args.resolution}, mode budget {args.modes}, sizes: each shape's default size\n")
    header = ("| shape | backend | size (m) | faces | tets | build s | attributes s | tets s | "
              "modal steel s | modal wood s | modes steel | modes wood | top steel Hz | top wood Hz |")
    print(header)
    print("|" + "---|" * (header.count("|") - 1))
    rows = []
    with threadpool_limits(1):
        for backend in backends:
            for name in names:
                row = bench_shape(name, backend=backend, resolution=args.resolution, modes=args.modes)
                rows.append(row)
                print(f"| {name} | {backend} | {row['size_m']:.3g} | {row['faces']} | {row['tets']} | "
                      f"{row['build_s']:.3f} | {row['attributes_s']:.2f} | {row['tetrahedralize_s']:.2f} | "
                      f"{row['modal_steel_s']:.2f} | {row['modal_wood_s']:.2f} | {row['modes_steel']} | "
                      f"{row['modes_wood']} | {row['top_hz_steel']:.0f} | {row['top_hz_wood']:.0f} |", flush=True)
    for backend in backends:
        part = [r for r in rows if r["backend"] == backend]
        total = {k: sum(r[k] for r in part) for k in ("build_s", "attributes_s", "tetrahedralize_s",
                                                       "modal_steel_s", "modal_wood_s")}
        per_shape = sum(total.values()) / len(part)
        short = [r["name"] for r in part if min(r["modes_steel"], r["modes_wood"]) < args.modes]
        print(f"\n{backend}: {len(part)} shapes, totals " + ", ".join(f"{k} {v:.1f}" for k, v in total.items())
              + f"; {per_shape:.2f} s per shape; fewer than {args.modes} audible modes: {short or 'none'}")
    if args.output:
        args.output.mkdir(parents=True, exist_ok=True)
        (args.output / "bench_shapes.json").write_text(json.dumps(rows, indent=2))
        print(f"\nwrote {args.output / 'bench_shapes.json'}")


if __name__ == "__main__":
    main()
