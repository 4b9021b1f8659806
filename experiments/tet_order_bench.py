"""Linear against quadratic tets: accuracy and solve time on the analytic cases and a bundled shape (not a test).

    .venv/bin/python -m experiments.tet_order_bench [--cases bar,plate,sphere,block_brick] [--orders 1,2]
        [--resolutions-1 ...] [--resolutions-2 ...] [-o out.json]

For each case (the geometry of ``configs/experiments/validation_small.yaml``: a 400 x 20 x 20 mm steel bar
against Timoshenko, Lamb's steel sphere of radius 100 mm, a 300 x 300 x 30 mm steel plate against the
Mindlin-plate Ritz reference; see :mod:`experiments.validation`), tet order and tetgen resolution it
prints the tet and DOF counts, the relative errors of the compared modes and the time of the reference
solve (assembly, sparse factorization and shift-invert Lanczos; one BLAS thread, no cache).
``block_brick`` (steel, its default size) compares its first ten modes with a fine quadratic reference
(the mean matched relative error of :func:`synth.dataset.fidelity.matched_frequency_error`).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings

import numpy as np
from threadpoolctl import threadpool_limits

import experiments.validation as validation
from synth.materials import get_material

DEFAULT_RESOLUTIONS = {
    "bar": {1: (0.06, 0.035, 0.025, 0.0175, 0.0125, 0.01), 2: (0.06, 0.05, 0.035, 0.025)},
    "sphere": {1: (0.14, 0.1, 0.07, 0.06, 0.05), 2: (0.14, 0.1, 0.07, 0.06)},
    "plate": {1: (0.06, 0.05, 0.035, 0.025), 2: (0.06, 0.05, 0.035)},
    "block_brick": {1: (0.12, 0.08, 0.06, 0.045, 0.035), 2: (0.12, 0.08)},
}
BRICK_REFERENCE = (2, 0.06)


def _timed_solve():
    times: list[float] = []
    original = validation._solve

    def solve(*args, **kwargs):
        t0 = time.perf_counter()
        out = original(*args, **kwargs)
        times.append(time.perf_counter() - t0)
        return out

    return solve, times, original


def analytic_case(case: str, order: int, resolution: float, material) -> dict:
    solve, times, original = _timed_solve()
    validation._solve = solve
    try:
        quiet = lambda message: None  # noqa: E731
        if case == "bar":
            out = validation._bar_case(validation.BarCase(resolutions=(resolution,)), material, "tetgen", quiet, order)
        elif case == "sphere":
            out = validation._sphere_case(validation.SphereCase(resolutions=(resolution,), n_multiplets=3), material,
                                          "tetgen", quiet, order)
        else:
            out = validation._plate_case(validation.PlateCase(side_m=0.3, thickness_m=0.03, resolutions=(resolution,),
                                                              n_modes=5), material, "tetgen", quiet, order)
    finally:
        validation._solve = original
    run = out["runs"][0]
    return {"case": case, "order": order, "resolution": resolution, "n_tets": run["n_tets"], "n_dofs": run["n_dofs"],
            "solve_s": times[-1], "n_modes_solved": run["n_modes_solved"],
            "errors_pct": [m["error_pct"] for m in run["modes"]], "labels": [m["label"] for m in run["modes"]]}


def brick_case(order: int, resolution: float, reference_hz: np.ndarray | None) -> tuple[dict, np.ndarray]:
    from synth.dataset.fidelity import matched_frequency_error
    from synth.geometry.shapes import get_shape
    from synth.geometry.tetmesh import tetrahedralize
    from synth.sound.modal import modal_model

    shape = get_shape("block_brick")
    mesh = tetrahedralize(shape.mesh, resolution=resolution, cache=False)
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = modal_model(mesh, "steel", size_m=shape.default_size_m, mode_budget=10, min_freq_hz=0.0,
                            max_freq_hz=20_000.0, cache=False, order=order)
    seconds = time.perf_counter() - t0
    hz = model.frequencies_hz[:10]
    error = matched_frequency_error(hz, reference_hz) if reference_hz is not None else 0.0
    return {"case": "block_brick", "order": order, "resolution": resolution, "n_tets": mesh.n_tets,
            "n_dofs": int(model.mode_shapes.shape[0]), "solve_s": seconds, "first_hz": hz.tolist(),
            "errors_pct": [error], "labels": ["mean of first 10"]}, hz


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cases", default="bar,plate,sphere,block_brick")
    parser.add_argument("--orders", default="1,2")
    parser.add_argument("--resolutions-1", default=None, help="comma-separated resolutions for order 1 (all cases)")
    parser.add_argument("--resolutions-2", default=None, help="comma-separated resolutions for order 2 (all cases)")
    parser.add_argument("--brick-reference", default=f"{BRICK_REFERENCE[0]},{BRICK_REFERENCE[1]}",
                        help="ORDER,RESOLUTION of block_brick's reference solve (default %(default)s)")
    parser.add_argument("-o", "--output", default=None, help="also write the rows as JSON")
    args = parser.parse_args(argv)
    steel = get_material("steel")
    rows = []
    orders = [int(o) for o in args.orders.split(",")]
    given = {1: args.resolutions_1, 2: args.resolutions_2}
    with threadpool_limits(1):
        for case in args.cases.split(","):
            reference = None
            if case == "block_brick":
                ref_order, ref_resolution = args.brick_reference.split(",")
                row, reference = brick_case(int(ref_order), float(ref_resolution), None)
                print(f"block_brick reference: order {ref_order} at {ref_resolution}, {row['n_dofs']} DOFs, "
                      f"{row['solve_s']:.1f} s: {np.round(reference, 1).tolist()}", flush=True)
            for order in orders:
                resolutions = ([float(r) for r in given[order].split(",")] if given[order]
                               else DEFAULT_RESOLUTIONS[case][order])
                for resolution in resolutions:
                    if case == "block_brick":
                        row, _ = brick_case(order, resolution, reference)
                    else:
                        row = analytic_case(case, order, resolution, steel)
                    rows.append(row)
                    errors = ", ".join(f"{e:+.2f}%" for e in row["errors_pct"])
                    print(f"| {case} | {order} | {resolution:g} | {row['n_tets']} | {row['n_dofs']} | "
                          f"{row['solve_s']:.2f} | {errors} |", flush=True)
    if args.output:
        with open(args.output, "w") as handle:
            json.dump(rows, handle, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
