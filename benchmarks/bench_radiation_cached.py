"""The cached radiation tier against a fine BEM reference (prints Markdown; not a test).

    .venv/bin/python benchmarks/bench_radiation_cached.py [--quick] [--modes N] [-o out/bench_radiation_cached]

For each case (a shape at the ``default`` preset's tets, a material, its default size) it measures, in one run:

1. the reference: each of the first N modes solved by BEM at its own wavenumber on the boundary remeshed to
   ``--reference-epw`` elements per wavelength (default 10; the cached tier uses 6) and edges at most half the
   tier's longest, no grid, no Kirchhoff;
2. the ``cached`` tier for each ``max_vertices`` (the knob between BEM and the Kirchhoff approximation), from a
   cold cache: the one-time cost, then the error against the reference (``transfer magnitude error``: RMS over
   modes and directions, within 20 dB of each mode's maximum, of the dB difference minus its mean, as
   ``audible-shapes bench``), and the same error for tier ``none``;
3. the per-clip cost: ``cached_transfer`` from a warm cache against tier ``none``, and a whole clip of the
   ``single_object`` scene with each tier.

The first BEM solve in a process compiles bempp-cl's kernels (about 80 s); it is paid before the timings.
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

from synth.dataset.fidelity import transfer_magnitude_error_db
from synth.geometry.shapes import get_shape
from synth.geometry.tetmesh import tetrahedralize
from synth.presets import load_preset
from synth.sound import transfer_cache as tc
from synth.sound.modal import modal_model
from synth.sound.radiation import compute_transfer, fibonacci_directions

#: (shape, material): a plate, a hollow object, a compact solid.
CASES = (("plate_dinner", "polycarbonate"), ("bowl_round", "polycarbonate"), ("block_brick", "polystyrene"))
QUICK_CASES = (("bowl_round", "polycarbonate"),)


def default_model(shape_name: str, material: str):
    preset = load_preset("default")
    shape = get_shape(shape_name)
    tet = tetrahedralize(shape.mesh, backend=preset.tet_backend, resolution=preset.tet_resolution)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return modal_model(tet, material, size_m=shape.default_size_m, mode_budget=preset.mode_budget,
                           sample_rate_hz=preset.sample_rate_hz, order=preset.tet_order)


def reference_far_field(model, directions, epw: float) -> tuple[np.ndarray, int, float]:
    """Each mode by BEM at its own kappa on a surface of ``epw`` elements per wavelength and edges at most half the
    tier's longest (``MAX_EDGE / 2``): (F, the largest surface's vertices, seconds)."""
    _, size = tc._frame(model)
    kappa = model.angular_frequencies_rad_s * size / 343.0
    out = np.empty((len(directions), model.n_modes), dtype=np.complex128)
    largest, t0 = 0, time.perf_counter()
    for i in range(model.n_modes):
        entry = tc._solve_grid_point(model, np.array([i]), float(kappa[i]), min_elements_per_wavelength=epw,
                                     max_vertices=10**9, quadrature_order=4, max_edge=tc.MAX_EDGE / 2)[0]
        largest = max(largest, entry.n_vertices)
        from synth.sound.radiation import spherical_harmonics

        scale = 1.2 * model.angular_frequencies_rad_s[i] ** 2 * np.sqrt(size / model.material.density_kg_m3)
        out[:, i] = scale * (spherical_harmonics(entry.degree, directions) @ entry.coefficients)
    return out, largest, time.perf_counter() - t0


def timed(fn, repeats: int = 1):
    best, result = float("inf"), None
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = fn()
        best = min(best, time.perf_counter() - t0)
    return best, result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="one case, 5 modes")
    parser.add_argument("--modes", type=int, default=None, help="modes per case (default 20, quick 5)")
    parser.add_argument("--reference-epw", type=float, default=10.0)
    parser.add_argument("--max-vertices", type=int, nargs="+", default=[500, tc.DEFAULT_MAX_VERTICES])
    parser.add_argument("-o", "--output", default="out/bench_radiation_cached")
    args = parser.parse_args()
    n_modes = args.modes or (5 if args.quick else 20)
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    directions = fibonacci_directions(256)
    start = time.perf_counter()
    warm = default_model("ball_toy", "polystyrene").select_modes(slice(0, 1))
    t_compile, _ = timed(lambda: tc.cached_transfer(warm, cache=False))  # bempp-cl's numba compilation
    rows = []
    for shape_name, material in (QUICK_CASES if args.quick else CASES):
        model = default_model(shape_name, material).select_modes(slice(0, n_modes))
        _, size = tc._frame(model)
        kappa = model.angular_frequencies_rad_s * size / 343.0
        print(f"{shape_name} {material}: {model.n_modes} modes, kappa {kappa.min():.2f}-{kappa.max():.2f}", flush=True)
        reference, ref_vertices, ref_s = reference_far_field(model, directions, args.reference_epw)
        none = compute_transfer(model, tier="none").far_field(directions)
        row = dict(case=f"{shape_name} ({material})", n_modes=model.n_modes, kappa=[float(kappa.min()), float(kappa.max())],
                   reference_vertices=ref_vertices, reference_s=ref_s,
                   none_error_db=transfer_magnitude_error_db(none, reference), tiers=[])
        for max_vertices in args.max_vertices:
            with tempfile.TemporaryDirectory() as cache_dir:
                tc._ENTRIES.clear()
                build_s, cached = timed(lambda m=model, v=max_vertices, d=cache_dir: tc.cached_transfer(m, max_vertices=v, cache_dir=d))
                methods = tc.reference_far_fields(model, [(i, int(j)) for i, j in enumerate(tc.kappa_grid(kappa)[0])],
                                                  max_vertices=max_vertices, cache_dir=cache_dir)
                n_bem = sum(e.method == "bem" for e in methods.values())
                tc._ENTRIES.clear()
                disk_s, _ = timed(lambda m=model, v=max_vertices, d=cache_dir: tc.cached_transfer(m, max_vertices=v, cache_dir=d))
                memory_s, _ = timed(lambda m=model, v=max_vertices, d=cache_dir: tc.cached_transfer(m, max_vertices=v, cache_dir=d),
                                    5)
            none_s, _ = timed(lambda m=model: compute_transfer(m, tier="none"), 5)
            error = transfer_magnitude_error_db(cached.far_field(directions), reference)
            row["tiers"].append(dict(max_vertices=max_vertices, build_s=build_s, bem_modes=n_bem,
                                     error_db=error, disk_ms=1e3 * disk_s, memory_ms=1e3 * memory_s,
                                     none_ms=1e3 * none_s))
            print(f"  max_vertices {max_vertices}: build {build_s:.0f} s ({n_bem}/{model.n_modes} modes by BEM), "
                  f"error {error:.2f} dB (none {row['none_error_db']:.2f} dB); warm {1e3 * memory_s:.2f} ms "
                  f"(disk {1e3 * disk_s:.1f} ms) vs none {1e3 * none_s:.2f} ms", flush=True)
        rows.append(row)
    machine = f"{platform.processor() or platform.machine()}, Python {platform.python_version()}"
    lines = ["| case | modes | kappa | reference (vertices, s) | none: error (dB) | max_vertices | BEM modes "
             "| one-time cost (s) | cached: error (dB) | per model, warm in memory (ms) | from disk (ms) | none (ms) |",
             "|---|---:|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        for t in r["tiers"]:
            lines.append(f"| {r['case']} | {r['n_modes']} | {r['kappa'][0]:.2f}-{r['kappa'][1]:.2f} "
                         f"| {r['reference_vertices']}, {r['reference_s']:.0f} | {r['none_error_db']:.2f} "
                         f"| {t['max_vertices']} | {t['bem_modes']} | {t['build_s']:.0f} | {t['error_db']:.2f} "
                         f"| {t['memory_ms']:.2f} | {t['disk_ms']:.1f} | {t['none_ms']:.2f} |")
    total = time.perf_counter() - start
    lines.append(f"\nbempp-cl compilation (before the timings): {t_compile:.0f} s. Measured on {machine}; "
                 f"total {total:.0f} s. Command: `{' '.join(['benchmarks/bench_radiation_cached.py'] + ([] if not args.quick else ['--quick']))}`.")
    table = "\n".join(lines)
    (out / "radiation_cached.md").write_text(table + "\n")
    (out / "radiation_cached.json").write_text(json.dumps(dict(machine=machine, rows=rows, compile_s=t_compile,
                                                               total_s=total), indent=2))
    print("\n" + table)


if __name__ == "__main__":
    main()
