"""``audible-shapes evaluate``: a trained checkpoint on clips of a manifest, with no fine-tuning.

The paper's Table 2 setting (Sec. 7.2): a model trained on synthetic single-object clips (audio, or rendered
silhouettes) is evaluated directly on real videos, whose silhouettes come from background subtraction.  The
checkpoint's training config says what the model needs (task, modality, materials, clip length, frame size and
appearance); the clips' audio and video become samples as in training (:class:`av_models.data.ManifestClips`),
and a model trained on silhouettes sees OpenCV background-subtraction masks of the videos
(:mod:`recordings.silhouettes`).  The report: per-attribute accuracy (attributes task) or accuracy and the
confusion (material task), against the majority baseline of the evaluated clips' own labels.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import Any

from synth.errors import ConfigError

__all__ = ["evaluate_checkpoint", "format_markdown", "register"]

SILHOUETTE_CHOICES = ("auto", "mog2", "knn", "off")


def _training_setup(train_config) -> dict[str, Any]:
    """Frame size, appearance and clip length the model was trained with (from its data spec or recipe)."""
    from .train import _dataset_config

    data = train_config.data
    recipe = _dataset_config(train_config) if data.source == "on_the_fly" else _folder_recipe(data)
    resolution = data.video_resolution or (recipe.video_resolution if recipe is not None else (224, 224))
    appearance = data.appearance or (recipe.appearance if recipe is not None else None)
    duration = data.duration_s or (recipe.duration_s if recipe is not None else None)
    return {"video_resolution": tuple(int(v) for v in resolution), "appearance": appearance, "duration_s": duration}


def _folder_recipe(data):
    """The dataset config a generated folder was made with (its ``config.yaml``), if the folder is here."""
    if data.source != "folder" or data.folder is None:
        return None
    from synth.dataset.generate import DatasetConfig

    path = Path(data.folder) / "config.yaml"
    if not path.is_file():
        return None
    import yaml

    stored = (yaml.safe_load(path.read_text()) or {}).get("config")
    try:
        return DatasetConfig(**stored) if isinstance(stored, dict) else None
    except (TypeError, ConfigError):
        return None


def evaluate_checkpoint(checkpoint: str | Path, clips: str | Path, *, silhouettes: str = "auto",
                        device: str = "cpu") -> dict[str, Any]:
    """Evaluate ``checkpoint`` (a training run's ``checkpoint.pt``) on the manifest ``clips``; the report.

    ``silhouettes``: ``auto`` (background subtraction with MOG2 when the model was trained on silhouettes),
    ``mog2`` or ``knn`` (always), ``off`` (never: the frames as they are).  The frame size is the training
    config's ``data.video_resolution``, else its recipe's (on the fly, or the ``config.yaml`` of the generated folder
    it trained from, when that folder is here), else 224x224; the clip length is the training config's
    ``data.duration_s`` or its recipe's, else each clip's own (then clips go one at a time).

    Raises
    ------
    ConfigError
        A checkpoint without a training config, a manifest label or attribute the model cannot score, or
        silhouettes for a model without a visual stream.
    """
    from av_models.checkpoint import read_checkpoint
    from av_models.data import ManifestClips
    from av_models.training import evaluate_model
    from av_models.two_stream import two_stream_net

    from synth.config import from_mapping

    from .train import TrainConfig

    if silhouettes not in SILHOUETTE_CHOICES:
        raise ConfigError(f"silhouettes must be one of {SILHOUETTE_CHOICES}; got {silhouettes!r}")
    stored = read_checkpoint(checkpoint)
    record = stored.config.get("train_config")
    if not isinstance(record, dict):
        raise ConfigError(f"{checkpoint}: no training config in the checkpoint (only checkpoints written by "
                          f"'audible-shapes train' can be evaluated)")
    train_config = from_mapping(TrainConfig, record, path=str(checkpoint))
    setup = _training_setup(train_config)
    visual = train_config.modality in ("visual", "av")
    method = None
    if silhouettes == "auto":
        method = "mog2" if visual and setup["appearance"] == "silhouette" else None
    elif silhouettes != "off":
        if not visual:
            raise ConfigError(f"{checkpoint}: an audio model has no visual input; --silhouettes {silhouettes} "
                              f"does not apply")
        method = silhouettes
    materials = tuple(stored.config.get("materials") or ())
    if not materials:
        raise ConfigError(f"{checkpoint}: the checkpoint lists no materials")
    dataset = ManifestClips(clips, modality=train_config.modality, materials=materials,
                            duration_s=setup["duration_s"], frames_per_clip=train_config.data.frames_per_clip,
                            video_resolution=setup["video_resolution"],
                            attributes_required=train_config.task == "attributes", silhouettes=method)
    if visual and dataset.image_channels != (1 if setup["appearance"] == "silhouette" else 3):
        raise ConfigError(f"{checkpoint}: the model was trained on {setup['appearance'] or 'RGB'} frames; "
                          f"--silhouettes {silhouettes} gives it {dataset.image_channels}-channel input")
    if setup["duration_s"] is None:  # clips of their own lengths (a folder- or manifest-trained model): one at a time
        train_config = dataclasses.replace(train_config, optim=dataclasses.replace(train_config.optim, batch_size=1))
    model = two_stream_net(weights=checkpoint)
    start = time.perf_counter()
    report = evaluate_model(model, dataset, config=train_config, device=device, n_classes=len(materials))
    return {
        "checkpoint": str(checkpoint), "clips": str(clips), "n_clips": len(dataset),
        "task": train_config.task, "modality": train_config.modality, "materials": list(materials),
        "silhouettes": method or "off", "video_resolution": list(setup["video_resolution"]),
        "duration_s": setup["duration_s"], "train_config": train_config.name, "seconds": time.perf_counter() - start,
        "report": report,
    }


def _pct(value) -> str:
    return "–" if value is None or value != value else f"{100 * value:.1f}"


def format_markdown(result: dict[str, Any]) -> str:
    """A table of the evaluation: per attribute (or the accuracy), against the evaluated clips' majority."""
    from av_models.data import ATTRIBUTE_NAMES

    from .runs import ATTRIBUTE_HEADERS, MODALITY_LABELS

    report = result["report"]
    head = (f"`{result['train_config']}` ({MODALITY_LABELS[result['modality']]}, {result['task']}) on "
            f"{result['n_clips']} clips of `{result['clips']}`; silhouettes: {result['silhouettes']}.\n\n")
    if result["task"] == "attributes":
        per, major = report["accuracy_per_attribute"], report["majority_per_attribute"]
        lines = ["| | " + " | ".join(ATTRIBUTE_HEADERS) + " | Avg |", "|---|" + "---:|" * 10,
                 "| Model | " + " | ".join(_pct(per[a]) for a in ATTRIBUTE_NAMES)
                 + f" | {_pct(report['mean_per_attribute'])} |",
                 "| Majority of these clips | " + " | ".join(_pct(major[a]) for a in ATTRIBUTE_NAMES)
                 + f" | {_pct(report['majority'])} |"]
    else:
        lines = ["| | Accuracy | Majority of these clips | Chance (1/k) |", "|---|---:|---:|---:|",
                 f"| Model | {_pct(report['accuracy'])} | {_pct(report['majority'])} | {_pct(report['chance'])} |"]
    return head + "\n".join(lines) + "\n"


def _write(result: dict[str, Any], out: Path) -> None:
    from av_models.training import plot_attributes, plot_confusion
    from synth.cache import atomic_write_bytes

    out.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(out / "results.json", (json.dumps(result, indent=1) + "\n").encode())
    atomic_write_bytes(out / "results.md", ("# evaluate\n\n" + format_markdown(result)).encode())
    title = f"{result['train_config']} on {Path(result['clips']).name}"
    if result["task"] == "attributes":
        plot_attributes(result["report"], out / "attributes.png", title=title)
    else:
        plot_confusion(result["report"]["confusion"], result["materials"], out / "confusion.png", title=title)


def _cmd_evaluate(args) -> int:
    for name, path in (("--checkpoint", args.checkpoint), ("--clips", args.clips)):
        if not Path(path).is_file():
            raise SystemExit(f"audible-shapes evaluate: argument {name}: file not found: {path}")
    result = evaluate_checkpoint(args.checkpoint, args.clips, silhouettes=args.silhouettes, device=args.device)
    if args.output:
        _write(result, Path(args.output))
    if args.json:
        print(json.dumps(result, indent=1))
    else:
        print(format_markdown(result))
    if args.output:
        print(f"wrote {args.output}/results.md, results.json and a plot", file=sys.stderr)
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("evaluate", help="evaluate a trained checkpoint on the clips of a manifest (real "
                                               "or stand-in videos), no fine-tuning",
                              formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--checkpoint", required=True, help="a training run's checkpoint.pt")
    p.add_argument("--clips", required=True, help="a clip manifest (CSV, docs/realdata.md); visual models need "
                                                  "its 'video' column, the attributes task its nine attribute columns")
    p.add_argument("--silhouettes", choices=SILHOUETTE_CHOICES, default="auto",
                   help="OpenCV background subtraction of the videos: auto = when the model was trained on "
                        "silhouettes")
    p.add_argument("--device", default="cpu", help="torch device")
    p.add_argument("-o", "--output", default=None, help="folder for results.md, results.json and a plot")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=_cmd_evaluate)

