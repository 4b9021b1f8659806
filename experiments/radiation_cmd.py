"""``audible-shapes radiation build``: fill the cached radiation tier's cache before generation."""

from __future__ import annotations

import json
import sys

__all__ = ["register"]


def _cmd_build(args) -> int:
    from synth.dataset.radiation_build import build_radiation_cache, cache_directory, dataset_tasks, shape_tasks
    from synth.errors import ConfigError
    from synth.geometry.shapes import default_shape_names

    shapes = [t for t in args.targets if t in default_shape_names()]
    datasets = [t for t in args.targets if t not in shapes]
    if shapes and datasets:
        raise ConfigError(f"give either one dataset or shape names, not both; got {args.targets}")
    if len(datasets) > 1:
        raise ConfigError(f"give one dataset at a time; got {datasets}")
    if datasets:
        if args.material:
            raise ConfigError("--material applies to shape targets; a dataset's recipe decides its materials")
        tasks = dataset_tasks(datasets[0], n_clips=args.n, seed=args.seed, preset=args.preset)
    else:
        tasks = shape_tasks(shapes, args.material, preset=args.preset or "default")
    options = {"max_vertices": args.max_vertices} if args.max_vertices else {}
    totals = build_radiation_cache(tasks, workers=args.workers, engine=args.engine, progress=args.progress,
                                   address=args.address, **options)
    totals["cache"] = str(cache_directory())
    if args.json:
        print(json.dumps(totals, indent=1))
    else:
        print(f"{totals['tasks']} tasks, {totals['n_modes']} modes: {totals['grid_points_solved']} grid points solved "
              f"in {totals['seconds']:.0f} s (the rest were cached) -> {totals['cache']}", file=sys.stderr)
    return 0


def register(subparsers) -> None:
    from synth.dataset.radiation_build import ENGINES

    radiation = subparsers.add_parser("radiation", help="the cached radiation tier (docs/radiation.md)")
    commands = radiation.add_subparsers(dest="radiation_command", required=True)
    p = commands.add_parser("build", help="solve and cache the far fields a dataset or shapes need")
    p.add_argument("targets", nargs="+", metavar="DATASET_OR_SHAPES",
                   help="a dataset recipe (name or YAML path) or bundled shape names")
    p.add_argument("--material", nargs="+", default=None, help="shape targets: these materials (default: each "
                   "shape's own)")
    p.add_argument("--n", type=int, default=None, help="dataset target: its first N clips (default: the recipe's "
                   "n_clips)")
    p.add_argument("--seed", type=int, default=0, help="dataset target: the generation seed (default 0)")
    p.add_argument("--preset", default=None, help="fidelity preset (default: the recipe's, or 'default')")
    p.add_argument("--max-vertices", type=int, default=None, help="BEM surfaces above this use the Kirchhoff "
                   "approximation (default: the tier's)")
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--engine", choices=ENGINES, default="local")
    p.add_argument("--address", default=None, help="Ray cluster address (engine ray)")
    p.add_argument("--json", action="store_true", help="print the totals as JSON")
    p.add_argument("--no-progress", dest="progress", action="store_false")
    p.set_defaults(func=_cmd_build)
