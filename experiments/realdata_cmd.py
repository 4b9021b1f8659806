"""``audible-shapes realdata``: build and check manifests of real recordings.

Subcommands::

    audible-shapes realdata build [SOURCE ...] -o DIR [--leave-out-looped] [--debian-root DIR] [--wheel-dir DIR]
    audible-shapes realdata fluidr3 -o DIR [--soundfont PATH] [--include-looped]
    audible-shapes realdata check MANIFEST [--no-audio-check]
    audible-shapes realdata greatest-hits ROOT -o CSV [--window-s 0.5] [--lead-s 0.05] [--actions hit]
    audible-shapes realdata physics101 ROOT -o CSV [--scenario fall ...]

User errors (a missing file, a bad manifest row) raise ``ConfigError`` or
``FileNotFoundError``; the main CLI prints them as ``error: ...`` and exits 2.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from recordings.benchmark import SOURCES, build_benchmark
from recordings.realdata import (
    FLUIDR3_DEFAULT_PATH,
    ManifestReport,
    fluidr3_benchmark,
    greatest_hits_manifest,
    load_manifest,
    physics101_manifest,
)

__all__ = ["register"]


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``realdata`` parser and its subcommands to the main CLI."""
    parser = subparsers.add_parser(
        "realdata",
        help="manifests of real recordings (FluidR3 benchmark, The Greatest Hits, Physics 101)",
        description="Build and check CSV manifests of real recordings (see docs/realdata.md).",
    )
    commands = parser.add_subparsers(dest="realdata_command", metavar="SUBCOMMAND")
    commands.required = True

    build = commands.add_parser(
        "build",
        help="the multi-source benchmark: recorded struck and impact sounds from up to ten recording chains",
        description=(
            "Read the recordings that recordings/labels/<source>.csv labels in each installed source, drop "
            "duplicates, and write DIR/clips/, DIR/manifest.csv (path,label,group,source,...), DIR/summary.md "
            f"and DIR/summary.png. Sources: {', '.join(SOURCES)} (default: every installed one)."
        ),
    )
    build.add_argument("sources", nargs="*", metavar="SOURCE", help="sources to read (default: all installed)")
    build.add_argument("-o", "--output", required=True, type=Path, metavar="DIR",
                       help="output folder (new, empty, or a previous benchmark, which is replaced)")
    build.add_argument("--leave-out-looped", action="store_true",
                       help="leave out looped samples (default: keep their recorded part before the loop start, "
                            "looped=1 in the manifest, when it is at least 0.1 s long)")
    build.add_argument("--debian-root", type=Path, default=None, metavar="DIR",
                       help="where the Debian packages are (default: $AUDIBLE_SHAPES_DEBIAN_ROOT or /)")
    build.add_argument("--wheel-dir", type=Path, default=None, metavar="DIR",
                       help="where the pyo wheel is (default: $AUDIBLE_SHAPES_WHEEL_DIR or ~/.cache/audible-shapes/wheels)")
    build.add_argument("--no-progress", action="store_true", help="no progress bars on stderr")
    build.set_defaults(func=_run_build)

    fluidr3 = commands.add_parser(
        "fluidr3",
        help="extract struck-instrument recordings from FluidR3_GM.sf2 (wood / metal / membrane)",
        description=(
            "Extract the one-shot recordings of struck instruments from Debian's fluid-soundfont-gm "
            "SoundFont into DIR/clips/*.wav and DIR/manifest.csv, labelled wood / metal / membrane "
            "with group = instrument."
        ),
    )
    fluidr3.add_argument("-o", "--output", required=True, type=Path, metavar="DIR", help="output folder")
    fluidr3.add_argument(
        "--soundfont",
        type=Path,
        default=FLUIDR3_DEFAULT_PATH,
        metavar="PATH",
        help=f"the SoundFont (default: {FLUIDR3_DEFAULT_PATH}, from apt package fluid-soundfont-gm)",
    )
    fluidr3.add_argument(
        "--include-looped",
        action="store_true",
        help="keep recordings the SoundFont loops (their decay is cut short); they get looped=1",
    )
    fluidr3.set_defaults(func=_run_fluidr3)

    check = commands.add_parser("check", help="validate a manifest and print a summary")
    check.add_argument("manifest", type=Path, metavar="MANIFEST", help="the CSV manifest")
    check.add_argument(
        "--no-audio-check",
        dest="check_audio",
        action="store_false",
        help="do not open the audio files (only the CSV and that the files exist)",
    )
    check.set_defaults(func=_run_check)

    hits = commands.add_parser(
        "greatest-hits",
        help="manifest of clips around each hit of The Greatest Hits",
        description="Write a manifest of clips cropped around each annotated hit (ROOT: the vis-data folder).",
    )
    hits.add_argument("root", type=Path, metavar="ROOT", help="folder with *_times.txt and *_denoised/_mic audio")
    hits.add_argument("-o", "--output", required=True, type=Path, metavar="CSV", help="manifest to write")
    hits.add_argument("--window-s", type=float, default=0.5, help="clip length in seconds (default: 0.5)")
    hits.add_argument("--lead-s", type=float, default=0.05, help="seconds kept before each hit (default: 0.05)")
    hits.add_argument("--actions", nargs="+", default=["hit"], help="actions to keep (default: hit)")
    hits.set_defaults(func=_run_greatest_hits)

    phys = commands.add_parser(
        "physics101",
        help="manifest of Physics 101 trials labelled by material",
        description="Write a manifest of Physics 101 trials (ROOT: the folder holding scenarios/ or phys101/scenarios/).",
    )
    phys.add_argument("root", type=Path, metavar="ROOT")
    phys.add_argument("-o", "--output", required=True, type=Path, metavar="CSV", help="manifest to write")
    phys.add_argument("--scenario", action="append", dest="scenarios", metavar="NAME", help="keep only this scenario (repeatable)")
    phys.set_defaults(func=_run_physics101)


def _print_report(report: ManifestReport) -> None:
    for line in report.summary_lines():
        print(line)


def _run_build(args: argparse.Namespace) -> int:
    report = build_benchmark(args.output, args.sources, debian_root=args.debian_root, wheel_dir=args.wheel_dir,
                             include_looped=not args.leave_out_looped, progress=not args.no_progress)
    counts = ", ".join(f"{label} {n}" for label, n in report.class_counts().items())
    print(f"wrote {report.manifest_path}: {len(report.clips)} clips from {len(report.sources_used)} sources ({counts})")
    for name, why in report.sources_missing.items():
        print(f"  skipped {name}: {why}")
    print(f"  summary: {report.manifest_path.parent / 'summary.md'} and summary.png")
    return 0


def _run_fluidr3(args: argparse.Namespace) -> int:
    report = fluidr3_benchmark(args.output, soundfont_path=args.soundfont, include_looped=args.include_looped)
    _print_report(report)
    return 0


def _run_check(args: argparse.Namespace) -> int:
    clips = load_manifest(args.manifest, check_audio=args.check_audio)
    _print_report(ManifestReport(args.manifest, tuple(clips)))
    print(f"  ok: {len(clips)} rows valid" + ("" if args.check_audio else " (audio not opened)"))
    return 0


def _run_greatest_hits(args: argparse.Namespace) -> int:
    report = greatest_hits_manifest(args.root, args.output, window_s=args.window_s, lead_s=args.lead_s, actions=args.actions)
    _print_report(report)
    return 0


def _run_physics101(args: argparse.Namespace) -> int:
    report = physics101_manifest(args.root, args.output, scenarios=args.scenarios)
    _print_report(report)
    return 0
