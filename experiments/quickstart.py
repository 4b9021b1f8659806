"""``audible-shapes quickstart``: the whole pipeline on built-in defaults, in minutes on 2 CPU cores.

1. synthesize a small set of single-object clips on the fly (the ``ci_single_struck`` recipe: balls, blocks,
   cylinders and rocks of steel, wood, polycarbonate and ceramic, struck by a drop, a stick or a mallet, with
   material variation), pass them through the recording chain fitted to real recordings, and train the
   transfer recipe's audio material model on them at this scale (``configs/train/ci_transfer_audio.yaml``:
   the log-mel CNN with auxiliary heads);
2. evaluate it on held-out synthetic scenes (split by scene seed);
3. build the real benchmark from Debian's FluidR3 SoundFont (wood / metal / membrane recordings);
4. run the linear-SVM transfer of every conv layer (pooled by mean, standard deviation and max over time)
   against MFCC and the same network with random weights on it;
5. print a short results table with the paths of the plots, and write it to ``OUT/summary.md``
   and ``OUT/summary.json``.

``OUT`` (default ``out/quickstart``) holds ``run/`` (the training run folder), ``fluidr3/`` (the real
clips, reused by later runs) and ``transfer/`` (the transfer report).  A second run replaces
``run/`` and ``transfer/``.
"""

from __future__ import annotations

import shutil
import sys
import time
from pathlib import Path
from typing import Any

__all__ = ["quickstart", "register"]

TRAIN_CONFIG = "ci_transfer_audio"
#: How the quickstart probes: every conv layer, pooled by mean, std and max over time (docs/transfer.md).
TIME_POOLING = "mean_std_max"


def _table(summary: dict[str, Any]) -> str:
    train, transfer = summary["training"], summary["transfer"]
    lines = [
        "| result | value |", "|---|---|",
        f"| held-out synthetic material accuracy ({len(train['classes'])} materials) | {100 * train['accuracy']:.1f} % "
        f"(chance {100 * train['chance']:.1f} %, majority {100 * train['majority']:.1f} %) |",
    ]
    chance = transfer["chance"]
    for name, result in transfer["results"].items():
        lines.append(f"| FluidR3 transfer, {name} ({transfer['n_clips']} real clips, linear SVM) | "
                     f"{100 * result['accuracy']:.1f} ± {100 * result['std']:.1f} % "
                     f"(chance {100 * chance['majority']:.1f} % majority / {100 * chance['uniform']:.1f} % 1/k) |")
    return "\n".join(lines)


def quickstart(out_dir: str | Path = "out/quickstart", *, train_config: str | Path = TRAIN_CONFIG,
               epochs: int | None = None, n_clips: int | None = None, folds: int = 5,
               repeats: int = 10, soundfont_path: str | Path | None = None, show_progress: bool = True) -> dict[str, Any]:
    """Run the quickstart (see the module docstring); returns the summary written to ``OUT/summary.json``."""
    from .runs import write_run_folder
    from recordings.realdata import FLUIDR3_DEFAULT_PATH, fluidr3_benchmark

    from .train import load_train_config, train
    from .probe import run_transfer, write_report

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()

    def say(message: str) -> None:
        if show_progress:
            print(f"[quickstart] {message}", file=sys.stderr, flush=True)

    config = load_train_config(train_config, **{"optim.epochs": epochs, "data.n_clips": n_clips})
    run_dir = out / "run"
    if run_dir.exists():  # our own earlier output: start over
        shutil.rmtree(run_dir)
    say(f"1-2/4 training {config.name} ({config.data.n_clips} on-the-fly clips, {config.optim.epochs} epochs) "
        f"into {run_dir}")
    metrics = train(config, run_dir, show_progress=show_progress)

    fluidr3 = out / "fluidr3"
    if not (fluidr3 / "manifest.csv").is_file():
        say(f"3/4 extracting the FluidR3 struck-instrument recordings into {fluidr3}")
        fluidr3_benchmark(fluidr3, soundfont_path=soundfont_path or FLUIDR3_DEFAULT_PATH)
    say("4/4 linear-SVM transfer of every conv layer, MFCC and random features to the real clips")
    report = run_transfer(fluidr3 / "manifest.csv", checkpoint=run_dir / "checkpoint.pt", n_splits=folds,
                          repeats=repeats, progress=show_progress, layers="all", random_layers="all",
                          time_pooling=TIME_POOLING)
    transfer_dir = out / "transfer"
    if transfer_dir.exists():
        shutil.rmtree(transfer_dir)
    write_report(report, transfer_dir)

    plots = sorted(str(p) for p in [run_dir / "curves.png", run_dir / "confusion.png"] if p.is_file())
    plots += sorted(str(p) for p in transfer_dir.glob("confusion_*.png"))
    summary = {
        "training": {"config": config.name, "accuracy": metrics["accuracy"], "chance": metrics["chance"],
                     "majority": metrics["majority"], "classes": metrics.get("materials", []),
                     "n_train": metrics["n_train"], "n_test": metrics["n_test"], "run": str(run_dir)},
        "transfer": {"n_clips": report["n_clips"], "classes": report["classes"], "chance": report["chance"],
                     "folds": report["folds"]["description"],
                     "results": {name: {"accuracy": r["accuracy"], "std": r["std"]}
                                 for name, r in report["results"].items()},
                     "report": str(transfer_dir / "results.md")},
        "plots": plots,
        "duration_s": time.perf_counter() - t0,
    }
    table = _table(summary)
    write_run_folder(out, stem="summary", result=summary,
                     markdown=f"# audible-shapes quickstart\n\n{table}\n\nPlots:\n" + "".join(f"- {p}\n" for p in plots))
    summary["table"] = table
    return summary


def _cmd_quickstart(args) -> int:
    summary = quickstart(args.output, epochs=args.epochs, n_clips=args.n_clips, folds=args.folds,
                         repeats=args.repeats)
    print(summary["table"])
    print("\nplots:\n" + "\n".join(f"  {p}" for p in summary["plots"]))
    print(f"\nwrote {args.output}/summary.md in {summary['duration_s'] / 60:.1f} min", file=sys.stderr)
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("quickstart", help="synthesize, train the audio material model, evaluate, transfer to "
                                                 "real recordings and print the results (minutes on 2 cores)")
    p.add_argument("-o", "--output", default="out/quickstart", help="output folder (default out/quickstart)")
    p.add_argument("--epochs", type=int, default=None, help=f"training epochs (default: {TRAIN_CONFIG}'s)")
    p.add_argument("--n-clips", type=int, default=None, help=f"synthetic clips (default: {TRAIN_CONFIG}'s)")
    p.add_argument("--folds", type=int, default=5, help="transfer cross-validation folds (default 5)")
    p.add_argument("--repeats", type=int, default=10, help="repetitions of the reshuffled folds (default 10)")
    p.set_defaults(func=_cmd_quickstart)
