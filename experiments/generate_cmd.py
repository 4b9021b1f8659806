"""``audible-shapes generate``: materialize a Sound-20K-style dataset, locally or on Ray."""

from __future__ import annotations

import sys
from pathlib import Path

from synth.dataset.generate import generate_dataset, load_dataset_config

__all__ = ["register"]


def _cmd_band_audit(args) -> int:
    import json

    from tqdm import tqdm

    from synth.cache import atomic_write_bytes
    from synth.dataset.band_audit import audit_band, summarize_band_audit
    from synth.errors import ConfigError

    config = load_dataset_config(args.config, preset=args.preset, mode_budget=args.mode_budget)
    n = config.n_clips if args.n is None else args.n
    if not (isinstance(n, int) and n >= 1):
        raise ConfigError(f"argument --n: need at least one clip; got {n!r}")
    bar = tqdm(total=n, unit="clip", desc=f"band-audit {config.name} (physics)", disable=not args.progress,
               file=sys.stderr)
    physics_log = args.resume_from
    records, timings = audit_band(config, seed=args.seed, indices=range(n), on_clip=lambda i: bar.update(1),
                                  progress=(lambda message: bar.write(f"  counted {message}")) if args.progress else None,
                                  physics_log=physics_log)
    bar.close()
    summary = summarize_band_audit(records, n_clips=n)
    summary.update(config=config.name, seed=args.seed, preset=config.preset, tet_order=config.tet_order,
                   tet_resolution=config.tet_resolution, mode_budget=config.mode_budget, band_rule=config.band_rule,
                   timings_s={k: round(v, 1) for k, v in timings.items()})
    if args.output:
        body = {"summary": summary, "objects": [r.to_json() for r in records]}
        atomic_write_bytes(args.output, (json.dumps(body, indent=1) + "\n").encode())
    if args.json:
        print(json.dumps(summary, indent=1))
        return 0
    print(f"{config.name}, seed {args.seed}, {n} clips (tet order {config.tet_order} at {config.tet_resolution}, "
          f"mode budget {config.mode_budget}, band rule {config.band_rule}): the budget would cut the band of "
          f"{summary['objects_cut']} of {summary['n_objects_hit']} hit objects, in {summary['clips_cut']} clips "
          f"({100 * summary['clips_cut_fraction']:.1f} %)")
    print(f"  needed band: median {summary['needed_band_hz_median']:.0f} Hz, lowest {summary['needed_band_hz_min']:.0f} Hz; "
          f"the most modes below one object's band edge: {summary['max_modes_in_band']}")
    for what, k in summary["cut_by_shape_material"].items():
        print(f"  cut: {what} x{k}")
    return 0


def _cmd_generate(args) -> int:
    config = load_dataset_config(args.config, preset=args.preset, chain=args.chain)
    records = generate_dataset(config, args.output, n_clips=args.n, seed=args.seed, workers=args.workers,
                               engine=args.engine, video=args.video, resume=args.resume, address=args.address)
    from synth.dataset.generate import summarize

    stats = summarize(records)
    print(f"{stats['n_clips']} clips, {stats['n_objects']} objects in {args.output}", file=sys.stderr)
    for key in ("materials", "super_categories", "objects_per_clip"):
        print(f"  {key}: " + ", ".join(f"{k} {v}" for k, v in stats[key].items()), file=sys.stderr)
    band = stats.get("band")
    if band:
        lowest = band["lowest_reach_when_cut_hz"]
        print(f"  band: the mode budget cut the band its contacts need for {band['objects_band_cut']} of "
              f"{band['objects_hit']} sounding objects ({band['clips_band_cut']} clips"
              + (f", lowest reach {lowest:.0f} Hz" if lowest is not None else "") + f"); modes per object: median "
              f"{band['modes_median']:.0f}, max {band['modes_max']}", file=sys.stderr)
    print(f"  class statistics: {args.output}/summary.json, {args.output}/summary.png", file=sys.stderr)
    return 0


def _cmd_export(args) -> int:
    from synth.dataset.shards import export_webdataset

    if not Path(args.folder).is_dir():
        raise SystemExit(f"audible-shapes export: argument DIR: not a folder: {args.folder}")
    index = export_webdataset(args.folder, args.output, shard_size=args.shard_size, include_video=not args.no_video,
                              progress=not args.quiet)
    print(f"wrote {len(index['shards'])} shard(s) of up to {index['shard_size']} clips ({index['n_clips']} in all) "
          f"and shards.json to {args.output}")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("generate", help="generate a dataset of clips (audio.wav, labels.json, video.mp4)")
    p.add_argument("config", help="a dataset YAML or a bundled name: sound20k, small, tiny")
    p.add_argument("--n", type=int, default=None, help="number of clips (default: the config's n_clips)")
    p.add_argument("-o", "--output", required=True, help="output folder")
    p.add_argument("--preset", default=None, help="fidelity preset (fast, default, accurate or a YAML) "
                   "replacing every knob of the config")
    p.add_argument("--chain", default=None, help="a recording chain (configs/chains: off, realistic, or a YAML) "
                   "applied to each clip after synthesis; its draws go into labels.json (default: the config's, dry)")
    p.add_argument("--seed", type=int, default=0, help="dataset seed (clip i depends only on config, seed, i)")
    p.add_argument("--workers", type=int, default=1, help="parallel worker processes (or Ray CPUs)")
    p.add_argument("--engine", choices=("local", "ray"), default="local")
    p.add_argument("--address", default=None, help="Ray cluster address (default: start a local Ray)")
    video = p.add_mutually_exclusive_group()
    video.add_argument("--video", dest="video", action="store_true", default=None, help="render video.mp4 per clip")
    video.add_argument("--no-video", dest="video", action="store_false", help="audio only")
    p.add_argument("--resume", action="store_true", help="finish an interrupted run in the same folder")
    p.set_defaults(func=_cmd_generate)

    e = subparsers.add_parser("export", help="pack a generated folder into WebDataset tar shards (for clusters; "
                                             "train --data shards:DIR)")
    e.add_argument("folder", metavar="DIR", help="a folder written by 'audible-shapes generate'")
    e.add_argument("--format", choices=("webdataset",), default="webdataset", help="the shard format")
    e.add_argument("-o", "--output", required=True, help="output folder (shards.json and shard-NNNNNN.tar)")
    e.add_argument("--shard-size", type=int, default=1000, help="clips per shard")
    e.add_argument("--no-video", action="store_true", help="leave frames.npz and video.mp4 out")
    e.add_argument("--quiet", action="store_true", help="no progress bar")
    e.set_defaults(func=_cmd_export)

    a = subparsers.add_parser(
        "band-audit", help="which clips of a dataset the mode budget would cut, found without synthesizing them "
        "(physics, then mode counts by Sylvester's law of inertia; no eigensolve)")
    a.add_argument("config", help="a dataset YAML or a bundled name")
    a.add_argument("--n", type=int, default=None, help="number of clips (default: the config's n_clips)")
    a.add_argument("--seed", type=int, default=0, help="dataset seed, as for generate")
    a.add_argument("--preset", default=None, help="fidelity preset replacing every knob of the config")
    a.add_argument("--mode-budget", type=int, default=None, help="the budget to audit (default: the config's)")
    a.add_argument("-o", "--output", default=None, help="write the summary and every hit object to this JSON file")
    a.add_argument("--json", action="store_true", help="print the summary as JSON")
    a.add_argument("--resume-from", default=None, metavar="PHYSICS_JSONL",
                   help="keep each clip's physics in this file and reuse what it holds (same config and seed)")
    a.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bar")
    a.set_defaults(func=_cmd_band_audit)
