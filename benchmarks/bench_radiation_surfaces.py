"""Why the cached radiation tier misses on thin walls: BEM far fields of two modes on different surfaces.

    .venv/bin/python benchmarks/bench_radiation_surfaces.py

``bowl_round`` in polycarbonate at the ``default`` preset's tets, modes 1 and 5: BEM on the model's own boundary
(quadrature order 4 and 8) and on the cached tier's remeshed surfaces (edges at most 0.1 and 0.05 of the
diagonal), each at the mode's own kappa; prints the ``transfer magnitude error`` (dB) between every pair
(docs/radiation.md). Slow: the own-boundary solves take about 10 and 35 minutes on 2 cores.
"""

from __future__ import annotations

import time
import warnings

import numpy as np

from bench_radiation_cached import default_model
from synth.dataset.fidelity import transfer_magnitude_error_db
from synth.sound import transfer_cache as tc
from synth.sound.radiation import compute_transfer, fibonacci_directions, spherical_harmonics

MODES = [0, 4]


def main() -> None:
    warnings.simplefilter("ignore")
    model = default_model("bowl_round", "polycarbonate").select_modes(MODES)
    directions = fibonacci_directions(256)
    center, size = tc._frame(model)
    kappa = model.angular_frequencies_rad_s * size / 343.0
    fields = {}
    for order in (4, 8):
        t0 = time.perf_counter()
        fields[f"own boundary, order {order}"] = compute_transfer(model, tier="bem", center_m=center, cache=False,
                                                                  quadrature_order=order).far_field(directions)
        print(f"own boundary, order {order}: {time.perf_counter() - t0:.0f} s", flush=True)
    for max_edge, order in ((0.1, 4), (0.1, 8), (0.05, 4)):
        out = np.empty((len(directions), model.n_modes), dtype=np.complex128)
        t0 = time.perf_counter()
        for i in range(model.n_modes):
            entry = tc._solve_grid_point(model, np.array([i]), float(kappa[i]), min_elements_per_wavelength=6,
                                         max_vertices=10**9, quadrature_order=order, max_edge=max_edge)[0]
            scale = 1.2 * model.angular_frequencies_rad_s[i] ** 2 * np.sqrt(size / model.material.density_kg_m3)
            out[:, i] = scale * (spherical_harmonics(entry.degree, directions) @ entry.coefficients)
        name = f"remeshed, edges <= {max_edge}, order {order} ({entry.n_vertices} vertices)"
        fields[name] = out
        print(f"{name}: {time.perf_counter() - t0:.0f} s", flush=True)
    reference = "own boundary, order 8"
    print(f"\n| surface | against the {reference} (dB) |\n|---|---:|")
    for name, field in fields.items():
        print(f"| {name} | {transfer_magnitude_error_db(field, fields[reference]):.2f} |")


if __name__ == "__main__":
    main()
