"""Acoustic transfer benchmark (prints Markdown tables; not a test).

    .venv/bin/python benchmarks/bench_transfer.py [--quick] [-o out/bench_transfer]

Needs the ``bem`` extra (bempp-cl).  Measures on this machine:
1. time per mode of each tier (none, compact, bem with a cold cache) for a few meshes, the
   bem time split into the one-off numba compilation (first solve in the process) and the
   per-mode solve;
2. the far-field magnitude error of ``compact`` against ``bem`` per mode ("transfer magnitude
   error"): the radiated-power error ``10 log10(sum |F_c|^2 / sum |F_b|^2)`` over a
   256-direction Fibonacci grid, and the median over directions of
   ``|20 log10 |F_c| / |F_b||`` restricted to directions where ``|F_b|`` is within 20 dB of
   its maximum (nulls would dominate otherwise); and the total power error over all modes
   at unit modal amplitude, ``10 log10(sum_i sum |F_c,i|^2 / sum_i sum |F_b,i|^2)``, which the
   strongest radiators dominate.

Modes that move no air (bem radiation efficiency below -120 dB: torsional modes) are listed
but left out of the per-mode statistics; the power error is floored at -120 dB (``compact``
predicts silence when ``Q = D = 0``, e.g. for quadrupole modes).  The radiation efficiency
column is max ``|F_bem|`` against the far field of all normal motion in phase,
``rho0 w^2 int |phi . n| dA / (4 pi)``.  For symmetric objects one mode per cluster of
equal frequencies is kept.  Only modes the boundary mesh resolves (>= 6 elements per wavelength) are kept, so ``bem``
is the reference.  Each case lists ``kR`` (R: bounding radius): ``compact`` assumes kR << 1.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import trimesh

from synth.materials import Material
from synth.sound.modal import modal_model
from synth.geometry.tetmesh import tetrahedralize
from synth.sound.radiation import (
    MIN_ELEMENTS_PER_WAVELENGTH,
    SPEED_OF_SOUND_M_S,
    compute_transfer,
    fibonacci_directions,
    surface_of_model,
)

#: Modes whose bem radiation efficiency is below this (torsional modes of a sphere, which
#: move no air: -140 dB and less here, against -90 dB for a sphere's n = 3 mode at ka = 0.1)
#: are left out of the per-mode error statistics.
NON_RADIATING_DB = -120.0
#: Power errors are floored here: compact radiates nothing at all for modes with Q = D = 0.
ERROR_FLOOR_DB = -120.0
SOFT = Material(name="soft-foam", youngs_modulus_pa=1e5, poisson_ratio=0.3, density_kg_m3=1000.0,
                damping_stiffness_s=1e-5)


@dataclasses.dataclass(frozen=True)
class Case:
    name: str
    source: object
    resolution: float
    material: object
    max_modes: int


def cases(quick: bool) -> list[Case]:
    small_sphere = trimesh.creation.icosphere(subdivisions=2, radius=0.05)
    out = [
        Case("soft sphere r=5 cm (ka ~ 0.1)", small_sphere, 0.3, SOFT, 10),
        Case("steel bar 30 cm, coarse", "bar", 0.05, "steel", 4),
    ]
    if not quick:
        out += [
            Case("steel bar 30 cm, fine", "bar", 0.025, "steel", 3),
            Case("wood plate 20 cm x 5 mm", "plate", 0.05, "wood", 4),
        ]
    return out


def resolved_model(case: Case):
    """The case's modal model, keeping only the modes its boundary mesh resolves for bem."""
    mesh = tetrahedralize(case.source, resolution=case.resolution)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = modal_model(mesh, case.material, mode_budget=40)
    vertices, faces, _ = surface_of_model(model)
    h = float(np.max(np.linalg.norm(vertices[faces[:, [1, 2, 0]]] - vertices[faces], axis=2)))
    f_max = SPEED_OF_SOUND_M_S / (MIN_ELEMENTS_PER_WAVELENGTH * h)
    freqs = model.frequencies_hz
    distinct = np.concatenate([[True], np.diff(freqs) > 1e-3 * freqs[1:]])
    keep = np.flatnonzero((freqs <= f_max) & distinct)[: case.max_modes]
    model = dataclasses.replace(model, frequencies_hz=model.frequencies_hz[keep],
                                damping_ratios=model.damping_ratios[keep], mode_shapes=model.mode_shapes[:, keep])
    return model, len(vertices), len(faces), f_max


def radiation_efficiency_db(model, bem, directions):
    """max |F_bem| against the far field of all normal motion in phase, per mode (dB)."""
    vertices, faces, displacements = surface_of_model(model)
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    un = np.abs(np.einsum("fcdi,fd->fci", displacements[faces], mesh.face_normals)).mean(axis=1)
    normal_area = np.einsum("f,fi->i", mesh.area_faces, un)
    in_phase = bem.air_density_kg_m3 * model.angular_frequencies_rad_s**2 / (4 * np.pi) * normal_area
    with np.errstate(divide="ignore"):
        efficiency = 20 * np.log10(np.abs(bem.far_field(directions)).max(axis=0) / in_phase)
    return efficiency


def magnitude_errors(compact, bem, directions):
    fc, fb = compact.far_field(directions), bem.far_field(directions)
    with np.errstate(divide="ignore"):
        power_db = 10 * np.log10(np.sum(np.abs(fc) ** 2, axis=0) / np.sum(np.abs(fb) ** 2, axis=0))
    power_db = np.maximum(power_db, ERROR_FLOOR_DB)
    median_db = np.empty(fb.shape[1])
    for i in range(fb.shape[1]):
        strong = np.abs(fb[:, i]) >= 0.1 * np.abs(fb[:, i]).max()
        ratio = np.abs(fc[strong, i]) / np.abs(fb[strong, i])
        median_db[i] = np.median(np.minimum(np.abs(20 * np.log10(np.maximum(ratio, 1e-30))), -ERROR_FLOOR_DB))
    total_db = 10 * np.log10(max(np.sum(np.abs(fc) ** 2), 1e-300) / np.sum(np.abs(fb) ** 2))
    return power_db, median_db, max(total_db, ERROR_FLOOR_DB)


def timed(fn):
    t0 = time.perf_counter()
    result = fn()
    return time.perf_counter() - t0, result


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="two small meshes only")
    parser.add_argument("-o", "--output", default="out/bench_transfer")
    args = parser.parse_args()
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    directions = fibonacci_directions(256)
    start = time.perf_counter()
    rows, per_mode = [], []
    compile_s = None
    with tempfile.TemporaryDirectory() as cache_dir:
        for case in cases(args.quick):
            model, n_vertices, n_faces, f_max = resolved_model(case)
            n = model.n_modes
            print(f"{case.name}: {n_faces} faces, {n} modes <= {f_max:.0f} Hz", flush=True)
            if n == 0:
                continue
            t_none, _ = timed(lambda model=model: compute_transfer(model, tier="none"))
            t_compact, compact = timed(lambda model=model: compute_transfer(model, tier="compact"))
            if compile_s is None:  # one throw-away solve compiles bempp's numba kernels
                one = dataclasses.replace(model, frequencies_hz=model.frequencies_hz[:1],
                                          damping_ratios=model.damping_ratios[:1], mode_shapes=model.mode_shapes[:, :1])
                t_first, _ = timed(lambda one=one: compute_transfer(one, tier="bem", cache=False))
            t_bem, bem = timed(lambda model=model: compute_transfer(model, tier="bem", cache_dir=cache_dir))
            if compile_s is None:
                compile_s = t_first - t_bem / n
            t_warm, _ = timed(lambda model=model: compute_transfer(model, tier="bem", cache_dir=cache_dir))
            power_db, median_db, total_db = magnitude_errors(compact, bem, directions)
            efficiency_db = radiation_efficiency_db(model, bem, directions)
            radiating = efficiency_db > NON_RADIATING_DB
            kr = bem.helmholtz_numbers
            rows.append(dict(case=case.name, n_faces=n_faces, n_modes=n, kr_min=float(kr.min()), kr_max=float(kr.max()),
                             none_ms=1e3 * t_none / n, compact_ms=1e3 * t_compact / n, bem_s=t_bem / n,
                             bem_cached_ms=1e3 * t_warm / n,
                             n_radiating=int(radiating.sum()), total_power_db=float(total_db),
                             power_db_median=float(np.median(np.abs(power_db[radiating]))) if radiating.any() else None,
                             power_db_max=float(np.max(np.abs(power_db[radiating]))) if radiating.any() else None,
                             directional_db_median=float(np.median(median_db[radiating])) if radiating.any() else None))
            for i in range(n):
                per_mode.append(dict(case=case.name, mode=i, frequency_hz=float(model.frequencies_hz[i]),
                                     kr=float(kr[i]), power_db=float(power_db[i]),
                                     efficiency_db=float(efficiency_db[i]), radiating=bool(radiating[i]),
                                     directional_db=float(median_db[i]),
                                     bem_fit_residual=float(bem.fit_residuals[i])))
            print(f"  bem {t_bem / n:.1f} s/mode; compact power error {np.round(power_db, 1)} dB", flush=True)
    machine = f"{platform.processor() or platform.machine()}, Python {platform.python_version()}"
    lines = [
        "| object | faces | modes (radiating) | kR | none (ms/mode) | compact (ms/mode) | bem (s/mode) "
        "| bem cached (ms/mode) | compact vs bem: power error per mode, median / max (dB) "
        "| directional error, median (dB) | total power error, all modes (dB) |",
        "|---|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    fmt = lambda x: "n/a" if x is None else f"{x:.1f}"  # noqa: E731
    lines += [
        f"| {r['case']} | {r['n_faces']} | {r['n_modes']} ({r['n_radiating']}) | {r['kr_min']:.2f}-{r['kr_max']:.2f} "
        f"| {r['none_ms']:.2f} | {r['compact_ms']:.2f} | {r['bem_s']:.1f} | {r['bem_cached_ms']:.0f} "
        f"| {fmt(r['power_db_median'])} / {fmt(r['power_db_max'])} | {fmt(r['directional_db_median'])} "
        f"| {r['total_power_db']:+.1f} |"
        for r in rows
    ]
    lines += ["", "| object | mode | f (Hz) | kR | bem radiation efficiency (dB) | compact power error (dB) "
              "| directional error, median (dB) |", "|---|---:|---:|---:|---:|---:|---:|"]
    lines += [f"| {m['case']} | {m['mode']} | {m['frequency_hz']:.0f} | {m['kr']:.2f} | {m['efficiency_db']:.0f} "
              + (f"| {m['power_db']:+.1f} | {m['directional_db']:.1f} |" if m["radiating"] else "| (non-radiating) | |")
              for m in per_mode]
    total = time.perf_counter() - start
    lines.append(f"\nbempp-cl numba compilation (first solve in the process, excluded above): {compile_s or 0:.0f} s. "
                 f"Measured on {machine}; total {total:.0f} s.")
    table = "\n".join(lines)
    (out / "transfer.md").write_text(table + "\n")
    (out / "transfer.json").write_text(json.dumps(dict(machine=machine, cases=rows, modes=per_mode,
                                                       compile_s=compile_s, total_s=total), indent=2))
    print("\n" + table)


if __name__ == "__main__":
    main()
