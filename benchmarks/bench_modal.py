"""Modal engine benchmark (prints a Markdown table; not a test).

    .venv/bin/python benchmarks/bench_modal.py [--quick] [-o out/bench_modal]

Measures on this machine, single-threaded BLAS:
1. assembly and eigensolve time against tet count (1k-50k tets), with the fitted growth exponent;
2. one reference eigensolve per (shape, nu) rescaled to every material and size, against a
   fresh SI solve for each (material, size) pair;
3. synthesis of a 2 s clip (100 modes, 20 impacts) as a real-time factor, against a naive
   per-impact, per-mode NumPy loop measured in the same run.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
import warnings
from pathlib import Path

import numpy as np
import trimesh
from threadpoolctl import threadpool_limits

from synth.sound.audio import Impact, synthesize_impacts, synthesize_impacts_naive
from synth.materials import SOUND20K_MATERIALS, get_material
from synth.sound.modal import assemble_mass, assemble_stiffness, modal_model, solve_generalized_eigenproblem
from synth.geometry.tetmesh import tetrahedralize


def best_of(fn, repeats=3):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t0)
    return min(times), result


def growth_exponent(x, y):
    return float(np.polyfit(np.log(x), np.log(y), 1)[0])


def bench_scaling(resolutions, n_modes=50):
    surface = trimesh.creation.icosphere(subdivisions=2, radius=0.1)
    rows = []
    for r in resolutions:
        mesh = tetrahedralize(surface, resolution=r, cache=False)
        v, t = mesh.vertices, mesh.tets
        t_asm, (k, m) = best_of(lambda v=v, t=t: (assemble_stiffness(v, t, youngs_modulus_pa=2e11, poisson_ratio=0.29),
                                         assemble_mass(v, t, density_kg_m3=7850.0)), repeats=2)
        t_eig, _ = best_of(lambda k=k, m=m: solve_generalized_eigenproblem(k, m, n_eigenpairs=n_modes + 6, method="sparse"),
                           repeats=1)
        rows.append(dict(resolution=r, n_tets=mesh.n_tets, n_dofs=3 * mesh.n_vertices, assembly_s=t_asm, eigensolve_s=t_eig))
        print(f"  {mesh.n_tets:>7} tets: assembly {t_asm:.3f} s, eigensolve ({n_modes} modes) {t_eig:.2f} s", flush=True)
    return rows


def bench_reuse(sizes_m):
    mesh = tetrahedralize(trimesh.creation.box(extents=(0.3, 0.2, 0.1)), resolution=0.06, cache=False)
    materials = [get_material(n) for n in SOUND20K_MATERIALS]
    pairs = [(m, s) for m in materials for s in sizes_m]
    budget = 40

    def fresh():
        for material, size in pairs:
            v = mesh.vertices * (size / mesh.bbox_diagonal)
            k = assemble_stiffness(v, mesh.tets, youngs_modulus_pa=material.youngs_modulus_pa,
                                   poisson_ratio=material.poisson_ratio)
            mm = assemble_mass(v, mesh.tets, density_kg_m3=material.density_kg_m3)
            solve_generalized_eigenproblem(k, mm, n_eigenpairs=budget + 6, method="sparse")

    def reuse():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            for material, size in pairs:
                # max_freq at Nyquist of 1 MHz so that every size keeps `budget` modes, as the fresh solve does
                modal_model(mesh, material, size_m=size, mode_budget=budget, min_freq_hz=0.0,
                            max_freq_hz=5e5, sample_rate_hz=1e6, cache=True, cache_dir=cache_dir)

    import tempfile

    with tempfile.TemporaryDirectory() as cache_dir:
        t_fresh, _ = best_of(fresh, repeats=1)
        t_reuse, _ = best_of(reuse, repeats=1)  # first pass: one solve per distinct nu, cached
        t_warm, _ = best_of(reuse, repeats=1)
    n_nu = len({m.poisson_ratio for m in materials})
    return dict(n_tets=mesh.n_tets, n_models=len(pairs), n_distinct_poisson=n_nu, fresh_s=t_fresh,
                reuse_s=t_reuse, reuse_warm_s=t_warm, speedup=t_fresh / t_reuse, speedup_warm=t_fresh / t_warm)


def bench_synthesis(n_modes=100, n_impacts=20, duration_s=2.0):
    mesh = tetrahedralize("sphere", resolution=0.06)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = modal_model(mesh, "steel", size_m=2.0, mode_budget=n_modes)
    rng = np.random.default_rng(0)
    surface = np.flatnonzero(np.linalg.norm(model.vertex_normals, axis=1))
    impacts = [Impact(time_s=float(t), impulse_ns=1e-3, vertex=int(v), contact_duration_s=1e-4)
               for t, v in zip(np.sort(rng.uniform(0, duration_s * 0.9, n_impacts)), rng.choice(surface, n_impacts))]
    t_fast, fast = best_of(lambda: synthesize_impacts(model, impacts, duration_s=duration_s), repeats=5)
    t_naive, slow = best_of(lambda: synthesize_impacts_naive(model, impacts, duration_s=duration_s), repeats=1)
    error = float(np.abs(fast.samples - slow.samples).max() / np.abs(slow.samples).max())
    return dict(n_modes=model.n_modes, n_impacts=n_impacts, duration_s=duration_s, vectorized_s=t_fast,
                naive_s=t_naive, realtime_factor=duration_s / t_fast, speedup_vs_naive=t_naive / t_fast,
                max_relative_difference=error)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="fewer and smaller meshes")
    parser.add_argument("-o", "--output", default="out/bench_modal")
    args = parser.parse_args()
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    resolutions = [0.12, 0.06] if args.quick else [0.14, 0.09, 0.055, 0.04, 0.031]
    with threadpool_limits(limits=1):
        print("1. assembly and eigensolve against tet count", flush=True)
        scaling = bench_scaling(resolutions)
        print("2. one solve per (shape, nu) for all materials and sizes", flush=True)
        reuse_one = bench_reuse([0.3])
        reuse = bench_reuse([0.1, 0.3, 1.0] if args.quick else [0.05, 0.1, 0.3, 1.0, 3.0])
        print("3. synthesis", flush=True)
        synthesis = bench_synthesis()
    n_tets = [r["n_tets"] for r in scaling]
    results = dict(
        machine=f"{platform.processor() or platform.machine()}, {platform.python_version()}, 1 BLAS thread",
        scaling=scaling,
        assembly_exponent=growth_exponent(n_tets, [r["assembly_s"] for r in scaling]),
        eigensolve_exponent=growth_exponent(n_tets, [r["eigensolve_s"] for r in scaling]),
        reuse=reuse, reuse_one_size=reuse_one, synthesis=synthesis, total_s=time.perf_counter() - start,
    )
    lines = ["| tets | DOFs | assembly (s) | eigensolve, 50 modes (s) |", "|---:|---:|---:|---:|"]
    lines += [f"| {r['n_tets']} | {r['n_dofs']} | {r['assembly_s']:.3f} | {r['eigensolve_s']:.2f} |" for r in scaling]
    lines.append(f"\nGrowth exponents (time ~ tets^k): assembly k = {results['assembly_exponent']:.2f}, "
                 f"eigensolve k = {results['eigensolve_exponent']:.2f}.\n")
    lines += [
        "| reuse of the reference solve | value |", "|---|---:|",
        f"| models (7 Sound-20K materials x {reuse['n_models'] // 7} sizes, {reuse['n_tets']} tets) | {reuse['n_models']} |",
        f"| distinct Poisson ratios (= eigensolves needed) | {reuse['n_distinct_poisson']} |",
        f"| fresh SI solve per model (s) | {reuse['fresh_s']:.2f} |",
        f"| reference solve + rescaling, cold cache (s) | {reuse['reuse_s']:.2f} |",
        f"| speed-up, cold / warm cache | {reuse['speedup']:.1f}x / {reuse['speedup_warm']:.0f}x |",
        f"| 7 materials at one size: fresh (s) / reuse, cold (s) / speed-up | {reuse_one['fresh_s']:.2f} / "
        f"{reuse_one['reuse_s']:.2f} / {reuse_one['speedup']:.2f}x |",
        "",
        "| synthesis, 2 s clip at 44.1 kHz | value |", "|---|---:|",
        f"| modes x impacts | {synthesis['n_modes']} x {synthesis['n_impacts']} |",
        f"| vectorized (s) | {synthesis['vectorized_s']:.4f} |",
        f"| real-time factor | {synthesis['realtime_factor']:.0f}x |",
        f"| naive per-impact, per-mode loop (s) | {synthesis['naive_s']:.2f} |",
        f"| speed-up over the naive loop | {synthesis['speedup_vs_naive']:.0f}x |",
        f"| max difference / peak | {synthesis['max_relative_difference']:.1e} |",
        f"\nMeasured on {results['machine']}; total {results['total_s']:.0f} s.",
    ]
    table = "\n".join(lines)
    (out / "modal.md").write_text(table + "\n")
    (out / "modal.json").write_text(json.dumps(results, indent=2))
    print("\n" + table)


if __name__ == "__main__":
    main()
