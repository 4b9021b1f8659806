"""Shift-invert factorization benchmark: MKL PARDISO's Cholesky (pypardiso) against SciPy's splu, one run.

    .venv/bin/python benchmarks/bench_factorization.py [--quick] [-o out/bench_factorization]

On the reference problem of an icosphere (E = 1, rho = 1, bbox diagonal 1, nu = 0.3, as
``reference_modes`` solves it) tetrahedralized at about 10k, 50k and 100k DOFs, single-threaded
(SuperLU is; PARDISO is held to one thread too), it measures for each factorization: the
factorization of ``K_scaled - sigma M_scaled``, one solve (best of 5), and the whole eigensolve of
50 elastic modes (``solve_generalized_eigenproblem`` with that factorization; factorization + Lanczos),
and checks that both give the same eigenvalues (relative) and mode shapes (M-overlap, signs included).
Prints a Markdown table; writes it and the numbers to the output folder.
"""

from __future__ import annotations

import argparse
import gc
import json
import platform
import time
from pathlib import Path

import numpy as np
import trimesh
from threadpoolctl import threadpool_limits

from synth.geometry.tetmesh import tetrahedralize
from synth.sound.modal import (
    _reference_geometry,
    _scaled,
    assemble_mass,
    assemble_stiffness,
    factorize_shifted,
    solve_generalized_eigenproblem,
)

#: Target edge length / bbox diagonal for about 10k, 50k and 100k DOFs (9,912, 48,978 and 100,116 here).
RESOLUTIONS = (0.044, 0.0252, 0.0198)
QUICK_RESOLUTIONS = (0.08, 0.05)


def problem(resolution: float):
    mesh = tetrahedralize(trimesh.creation.icosphere(subdivisions=2, radius=0.1), resolution=resolution, cache=False)
    vertices, _, _ = _reference_geometry(mesh)
    k = assemble_stiffness(vertices, mesh.tets, youngs_modulus_pa=1.0, poisson_ratio=0.3)
    m = assemble_mass(vertices, mesh.tets, density_kg_m3=1.0)
    return mesh, k, m


def measure(k, m, method: str, n_modes: int):
    k_scaled, m_scaled, _, _ = _scaled(k, m)
    gc.collect()
    t0 = time.perf_counter()
    factorization = factorize_shifted(k_scaled, m_scaled, method=method)
    factor_s = time.perf_counter() - t0
    b = np.random.default_rng(1).standard_normal(k.shape[0])
    solve_times = []
    for _ in range(5):
        t0 = time.perf_counter()
        x = factorization.solve(b)
        solve_times.append(time.perf_counter() - t0)
    a = k_scaled + 1e-7 * m_scaled
    residual = float(np.linalg.norm(a @ x - b) / np.linalg.norm(b))
    t0 = time.perf_counter()
    values, vectors = solve_generalized_eigenproblem(k, m, n_eigenpairs=n_modes + 6, method="sparse",
                                                     factorization=factorization)
    lanczos_s = time.perf_counter() - t0
    row = dict(method=factorization.method, fallback_reason=factorization.fallback_reason, factor_s=factor_s,
               solve_ms=1e3 * min(solve_times), residual=residual, lanczos_s=lanczos_s, eigensolve_s=factor_s + lanczos_s)
    del factorization
    gc.collect()
    return row, values, vectors


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="two small meshes (about 1.5k and 6k DOFs)")
    parser.add_argument("--modes", type=int, default=50, help="elastic modes to solve for (default 50)")
    parser.add_argument("-o", "--output", default="out/bench_factorization")
    args = parser.parse_args()
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    rows = []
    with threadpool_limits(limits=1):
        _, k, m = problem(0.2)  # load MKL and warm both paths up before anything is timed
        for method in ("splu", "auto"):
            factorize_shifted(*_scaled(k, m)[:2], method=method).solve(np.ones(k.shape[0]))
        for resolution in QUICK_RESOLUTIONS if args.quick else RESOLUTIONS:
            mesh, k, m = problem(resolution)
            n = k.shape[0]
            print(f"{n} DOFs ({mesh.n_tets} tets, resolution {resolution}):", flush=True)
            lu, lu_values, lu_vectors = measure(k, m, "splu", args.modes)
            print(f"  splu:    factor {lu['factor_s']:.2f} s, solve {lu['solve_ms']:.1f} ms, "
                  f"eigensolve {lu['eigensolve_s']:.2f} s", flush=True)
            fast, values, vectors = measure(k, m, "auto", args.modes)
            print(f"  {fast['method']}: factor {fast['factor_s']:.2f} s, solve {fast['solve_ms']:.1f} ms, "
                  f"eigensolve {fast['eigensolve_s']:.2f} s", flush=True)
            elastic = slice(6, None)
            eig_diff = float(np.max(np.abs(values[elastic] - lu_values[elastic]) / lu_values[elastic]))
            overlap = np.einsum("ij,ij->j", vectors[:, elastic], m @ lu_vectors[:, elastic])
            rows.append(dict(
                resolution=resolution, n_tets=mesh.n_tets, n_dofs=n, splu=lu, fast=fast,
                factor_speedup=lu["factor_s"] / fast["factor_s"], solve_speedup=lu["solve_ms"] / fast["solve_ms"],
                eigensolve_speedup=lu["eigensolve_s"] / fast["eigensolve_s"],
                max_relative_eigenvalue_difference=eig_diff, min_mode_overlap=float(overlap.min()),
                modes_with_flipped_sign=int(np.sum(overlap < 0)),
            ))
            del lu_vectors, vectors
    results = dict(
        machine=f"{platform.processor() or platform.machine()}, {platform.python_version()}, 1 thread",
        n_modes=args.modes, rows=rows, total_s=time.perf_counter() - start,
    )
    fast_name = rows[-1]["fast"]["method"]
    lines = [
        f"| DOFs | tets | splu factor (s) | {fast_name} factor (s) | speed-up | splu solve (ms) | {fast_name} solve (ms) "
        f"| splu eigensolve (s) | {fast_name} eigensolve (s) | speed-up | max eig. diff | min overlap |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    lines += [
        f"| {r['n_dofs']} | {r['n_tets']} | {r['splu']['factor_s']:.2f} | {r['fast']['factor_s']:.2f} "
        f"| {r['factor_speedup']:.1f}x | {r['splu']['solve_ms']:.1f} | {r['fast']['solve_ms']:.1f} "
        f"| {r['splu']['eigensolve_s']:.2f} | {r['fast']['eigensolve_s']:.2f} | {r['eigensolve_speedup']:.1f}x "
        f"| {r['max_relative_eigenvalue_difference']:.1e} | {r['min_mode_overlap']:.10f} |"
        for r in rows
    ]
    lines.append(
        f"\nEigensolve = factorization + shift-invert Lanczos for {args.modes} elastic modes (+6 rigid), "
        "reference problem (E = 1, rho = 1, bbox diagonal 1, nu = 0.3) of an icosphere. Max eig. diff: largest "
        "relative difference of the elastic eigenvalues; min overlap: smallest phi_fast . M phi_splu over the "
        f"elastic modes (1 = same shape and sign; flipped signs: {sum(r['modes_with_flipped_sign'] for r in rows)}). "
        f"'auto' ran {fast_name}"
        + (f" (fell back: {rows[-1]['fast']['fallback_reason']})" if rows[-1]["fast"]["fallback_reason"] else "")
        + f".\n\nMeasured on {results['machine']}; total {results['total_s']:.0f} s."
    )
    table = "\n".join(lines)
    (out / "factorization.md").write_text(table + "\n")
    (out / "factorization.json").write_text(json.dumps(results, indent=2) + "\n")
    print("\n" + table)


if __name__ == "__main__":
    main()
