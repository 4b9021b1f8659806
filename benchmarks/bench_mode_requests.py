"""What does counting the modes first save a cold eigensolve? (not a test)

    .venv/bin/python benchmarks/bench_mode_requests.py [RECIPE] [--clips 4] [--seed 0] [--max-solves 3]

``reference_modes`` asks for ``K = 106`` eigenpairs, then ``2K, 4K, ...`` while the band needs more, each request
its own cache entry. A large object at the default preset (quadratic tets, a band to 20 kHz) walked up through
every smaller request before the one that covers its band. It now counts the modes below the band edge first
(one symmetric-indefinite factorization, Sylvester's inertia) and skips the requests that could not stop the
walk: the same final request, cache entry and bytes.

The solves are those of the first ``--clips`` clips of ``RECIPE`` (default ``small``) with ``--seed``: each
clip is planned once with the disk cache as it is (which fills it, as ``generate`` would), recording every
``reference_modes`` call, and the distinct calls (the largest meshes first, at most ``--max-solves``) are solved
again in empty cache folders, walking up (the skip switched off) and with the skip, in that order, each once.
A solve whose first request covers its band pays the count for nothing; those rows say what that costs. It
prints, per solve, the DOFs, the requests each way, the seconds each way and their ratio, and whether the final
modes are byte-identical; then the totals.
"""

from __future__ import annotations

import argparse
import tempfile
import time
import warnings

import synth.sound.modal as modal
from synth.dataset.generate import load_dataset_config, plan_generated_clip


def _recorded_calls(recipe: str, seed: int, n_clips: int) -> list[tuple]:
    calls, seen = [], set()
    original = modal.reference_modes

    def recording(mesh, **kwargs):
        key = (mesh.content_hash, kwargs.get("poisson_ratio"), kwargs.get("max_eigenvalue"), kwargs.get("max_modes"))
        if key not in seen:
            seen.add(key)
            calls.append((mesh, dict(kwargs)))
        return original(mesh, **kwargs)

    modal.reference_modes = recording
    try:
        config = load_dataset_config(recipe)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            for index in range(n_clips):
                plan_generated_clip(config, seed, index)
    finally:
        modal.reference_modes = original
    return calls


def _solve(mesh, kwargs: dict, *, skip: bool) -> tuple[float, list[int], object]:
    requests = []
    solve, first_useful = modal.solve_generalized_eigenproblem, modal._first_request_that_may_stop

    def recording(*args, n_eigenpairs, **kw):
        requests.append(n_eigenpairs)
        return solve(*args, n_eigenpairs=n_eigenpairs, **kw)

    modal.solve_generalized_eigenproblem = recording
    if not skip:
        modal._first_request_that_may_stop = lambda *a, n_request, **kw: n_request
    modal._MEMORY.clear()
    try:
        with tempfile.TemporaryDirectory() as folder, warnings.catch_warnings():
            warnings.simplefilter("ignore")
            start = time.perf_counter()
            ref, _ = modal.reference_modes(mesh, **{**kwargs, "cache": True, "cache_dir": folder})
            seconds = time.perf_counter() - start
    finally:
        modal.solve_generalized_eigenproblem, modal._first_request_that_may_stop = solve, first_useful
    return seconds, requests, ref


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("recipe", nargs="?", default="small")
    parser.add_argument("--clips", type=int, default=4)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-solves", type=int, default=3, help="at most this many solves, the largest first")
    args = parser.parse_args()
    calls = _recorded_calls(args.recipe, args.seed, args.clips)
    rows = []
    print(f"{len(calls)} distinct reference solves in the first {args.clips} clips of {args.recipe} (seed {args.seed})",
          flush=True)
    candidates = sorted(calls, key=lambda c: -c[0].n_vertices)
    for mesh, kwargs in candidates:
        if len(rows) >= args.max_solves:
            break
        walked_s, walked, walked_ref = _solve(mesh, kwargs, skip=False)
        skipped_s, skipped, skipped_ref = _solve(mesh, kwargs, skip=True)
        same = (walked_ref.cache_key == skipped_ref.cache_key
                and walked_ref.eigenvalues.tobytes() == skipped_ref.eigenvalues.tobytes()
                and walked_ref.mode_shapes.tobytes() == skipped_ref.mode_shapes.tobytes())
        rows.append((3 * mesh.n_vertices, walked, skipped, walked_s, skipped_s, same))
        print(f"  {3 * mesh.n_vertices} DOFs: walk {walked} {walked_s:.1f} s, skip {skipped} {skipped_s:.1f} s", flush=True)
    print("\n| DOFs | requests walking up | requests with the count | walking up (s) | with the count (s) | ratio | "
          "same bytes |\n|---:|---|---|---:|---:|---:|---|")
    for dofs, walked, skipped, walked_s, skipped_s, same in rows:
        print(f"| {dofs} | {', '.join(map(str, walked))} | {', '.join(map(str, skipped))} | {walked_s:.1f} | "
              f"{skipped_s:.1f} | {walked_s / skipped_s:.2f}x | {'yes' if same else 'NO'} |")
    if rows:
        total_walk, total_skip = sum(r[3] for r in rows), sum(r[4] for r in rows)
        print(f"\nTotal: {total_walk:.1f} s walking up, {total_skip:.1f} s with the count ({total_walk / total_skip:.2f}x)")


if __name__ == "__main__":
    main()
