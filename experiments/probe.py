"""``audible-shapes transfer``: linear-SVM material classification on network features (Sec. 7.1).

    audible-shapes transfer --clips MANIFEST [--checkpoint CKPT] [--layers conv5,conv6,conv7]
        [--baselines mfcc,random] [--protocol grouped|leave-one-source-out] [--balanced]
        [--folds K] [--repeats R] [--json] [-o REPORTDIR]

Without ``--checkpoint`` only the baselines run (the random-weights one on the default SoundNet-8).

Zhang et al. (2017, Figs. 8 and 9): "we extract features from middle layers of the
network, and apply a linear SVM on these features for material classification",
comparing conv5, conv6 and conv7 of the audio stream trained on Sound-20K with MFCC.

The protocol (features, classifier, folds, report, paired comparisons): :mod:`av_models.probing`.

Everything is deterministic given ``--seed`` (random network, folds, LinearSVC).
"""

from __future__ import annotations

import argparse
import collections
import io
import json
import math
import sys
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np


from av_models.features import PAPER_LAYERS, ClipFeatures, display_path, extract_clip_features, random_audio_network
from av_models.probing import (
    BASELINES,
    C_GRID,
    DEFAULT_FOLDS,
    DEFAULT_INNER_FOLDS,
    PROTOCOLS,
    FoldPlan,
    TransferError,
    _check_count,
    chance_levels,
    evaluate_features,
    given_split,
    paired_comparisons,
    plan_folds,
    plan_leave_one_source_out,
)

from .extract import add_common_arguments, load_network_arg, open_clips_arg, parse_layers
from .runs import write_run_folder

__all__ = ["run_transfer", "format_markdown", "plot_confusion", "write_report", "register"]

# --- the whole comparison -------------------------------------------------------------------


def _merge(train: ClipFeatures, test: ClipFeatures) -> tuple[ClipFeatures, FoldPlan]:
    """Train and test clips as one set (labels re-indexed over both), with the given split.

    The training clips keep their groups, so the inner CV choosing C stays grouped.
    """
    names = tuple(sorted(set(train.label_names) | set(test.label_names)))
    lookup = {name: i for i, name in enumerate(names)}
    relabel = lambda f: np.array([lookup[f.label_names[i]] for i in f.labels], dtype=np.int64)  # noqa: E731
    missing = sorted(set(test.label_names) - set(train.label_names))
    if missing:
        raise TransferError(f"argument --test-clips: class(es) {missing} have no training clips in --clips")
    groups = None
    if train.groups is not None:  # kept for the inner CV on the training clips; test groups are never split
        test_groups = test.groups if test.groups is not None else test.clip_ids
        groups = np.concatenate([train.groups, np.array([f"test: {g}" for g in test_groups], dtype=str)])
    merged = ClipFeatures(
        {name: np.concatenate([train.features[name], test.features[name]]) for name in train.features},
        train.descriptions,
        np.concatenate([relabel(train), relabel(test)]),
        names,
        groups,
        np.concatenate([train.clip_ids, test.clip_ids]),
        train.source,
    )
    return merged, given_split(len(train.labels), len(test.labels))


def _only_classes(data: ClipFeatures, classes: Sequence[str] | None) -> ClipFeatures:
    if not classes:
        return data
    missing = [c for c in classes if c not in data.label_names]
    if missing:
        raise TransferError(f"argument --classes: {missing} not in the clips' classes {list(data.label_names)}")
    keep = np.isin(np.array(data.label_names)[data.labels], list(classes))
    names = tuple(c for c in data.label_names if c in classes)
    relabel = np.array([names.index(data.label_names[i]) for i in data.labels[keep]], dtype=np.int64)
    pick = lambda a: None if a is None else a[keep]  # noqa: E731
    return ClipFeatures({k: v[keep] for k, v in data.features.items()}, data.descriptions, relabel, names,
                        pick(data.groups), data.clip_ids[keep], data.source, pick(data.sources))


def run_transfer(
    clips: str | Path,
    *,
    checkpoint: str | Path | None,
    layers: Sequence[str] = PAPER_LAYERS,
    baselines: Sequence[str] = BASELINES,
    n_splits: int = DEFAULT_FOLDS,
    inner_folds: int = DEFAULT_INNER_FOLDS,
    c_grid: Sequence[float] = C_GRID,
    seed: int = 0,
    repeats: int = 1,
    time_pooling: str | None = None,
    duration_s: float | None = None,
    test_clips: str | Path | None = None,
    batch_size: int = 16,
    device: str | None = "cpu",
    progress: bool = True,
    protocol: str = "grouped",
    balanced: bool = False,
    classes: Sequence[str] | None = None,
) -> dict[str, Any]:
    """Extract the features and evaluate each; returns the report (what ``--json`` prints, plus details).

    ``protocol``: ``'grouped'`` (stratified group K-fold) or ``'leave-one-source-out'``; ``balanced``:
    class-balanced SVM weights (:mod:`av_models.probing`); ``classes``: evaluate only the clips of these classes.
    With ``checkpoint=None`` no network layers are evaluated, only the baselines.

    Errors name the command-line argument at fault (``--clips``, ``--checkpoint``, ...).

    Returns
    -------
    dict
        ``results`` (feature -> :func:`evaluate_features` dict plus ``description``),
        ``comparisons`` (see :func:`paired_comparisons`), ``n_clips``, ``classes``, ``class_counts``, ``chance``, ``folds``, ``settings``,
        ``features`` (the feature names in table order), ``source``.
    """
    unknown = [b for b in baselines if b not in BASELINES]
    if unknown:
        raise TransferError(f"argument --baselines: unknown baseline(s) {unknown}; choose from {', '.join(BASELINES)}")
    if protocol not in PROTOCOLS:
        raise TransferError(f"argument --protocol: {protocol!r}; choose from {', '.join(PROTOCOLS)}")
    if not layers and not baselines:
        raise TransferError("argument --layers: nothing to evaluate (no layers and no baselines)")
    network = None
    if layers:
        network = load_network_arg(None if checkpoint is None else Path(checkpoint), device=device, needed_for="--layers")
    elif checkpoint is not None and "random" in baselines:
        network = load_network_arg(Path(checkpoint), device=device, needed_for="--baselines random")
    random_network = random_audio_network(network, seed=seed) if "random" in baselines else None
    random_layers = tuple(layers) or PAPER_LAYERS
    extract_kwargs = dict(network=network if layers else None, random_network=random_network,
                          layers=tuple(layers) if layers else random_layers, mfcc="mfcc" in baselines,
                          time_pooling=time_pooling, batch_size=batch_size, progress=progress)
    train = _only_classes(extract_clip_features(open_clips_arg(Path(clips), duration_s=duration_s), **extract_kwargs),
                          classes)
    if test_clips is not None:
        test = extract_clip_features(open_clips_arg(Path(test_clips), "--test-clips", duration_s=duration_s),
                                     **extract_kwargs)
        if protocol != "grouped":
            raise TransferError("argument --protocol: leave-one-source-out makes its own splits; not with --test-clips")
        data, plan = _merge(train, test)
    elif protocol == "leave-one-source-out":
        data = train
        try:
            plan = plan_leave_one_source_out(data.labels, data.sources, label_names=data.label_names)
        except TransferError as exc:
            raise TransferError(f"argument --protocol: {exc}") from None
    else:
        data = train
        try:
            repeats = _check_count("repeats", repeats, 1)
        except TransferError as exc:
            raise TransferError(f"argument --repeats: {exc}") from None
        try:
            plan = plan_folds(data.labels, data.groups, n_splits=n_splits, seed=seed, label_names=data.label_names,
                              repeats=repeats)
        except TransferError as exc:
            raise TransferError(f"argument --folds: {exc}") from None

    order = (["mfcc"] if "mfcc" in baselines else []) + [f"random_{layer}" for layer in (random_layers if random_network else ())] + list(layers)
    results = {}
    for name in order:
        result = evaluate_features(data.features[name], data.labels, groups=data.groups, plan=plan,
                                   inner_folds=inner_folds, c_grid=c_grid, seed=seed,
                                   n_classes=len(data.label_names), balanced=balanced)
        result["description"] = data.descriptions[name]
        results[name] = result
    evaluated = np.unique(np.concatenate([test for _, test in plan.splits]))
    counts = collections.Counter(data.label_names[i] for i in data.labels[evaluated])
    chance = chance_levels(data.labels[evaluated], n_classes=len(data.label_names))
    return {
        "results": results,
        "comparisons": paired_comparisons(results, layers),
        "n_clips": int(len(data.labels)),
        "classes": list(data.label_names),
        "class_counts": {name: int(counts.get(name, 0)) for name in data.label_names},
        "chance": chance,
        "protocol": "given split" if test_clips is not None else protocol,
        "balanced": bool(balanced),
        "folds": {"n_splits": plan.n_splits, "requested": plan.requested, "grouped": plan.grouped,
                  "kind": plan.kind, "note": plan.note, "description": plan.describe(),
                  "inner_folds": inner_folds, "repeats": plan.repeats,
                  "distinct_partitions": plan.distinct_partitions,
                  "fold_names": list(plan.fold_names) if plan.fold_names else None,
                  "fold_sizes": [int(len(test)) for _, test in plan.splits]},
        "settings": {"seed": seed, "c_grid": [float(c) for c in c_grid], "classes": list(classes) if classes else None,
                     "time_pooling": time_pooling or ((network or random_network).temporal_pooling
                                                     if (network or random_network) else None),
                     "duration_s": duration_s, "checkpoint": None if checkpoint is None else str(checkpoint),
                     "classifier": "Pipeline(StandardScaler, LinearSVC(squared hinge, one-vs-rest"
                                   + (", class_weight='balanced'" if balanced else "") + ")), C by inner CV"
                                   + (" (balanced accuracy)" if balanced else "")},
        "features": order,
        "source": str(data.source),
        "test_source": None if test_clips is None else str(test_clips),
    }


# --- the report -----------------------------------------------------------------------------


def _percent(value: float) -> str:
    return f"{100 * value:.1f}"


def _feature_label(name: str) -> str:
    if name == "mfcc":
        return "MFCC (mean, std)"
    if name.startswith("random_"):
        return f"{name[len('random_'):]}, random weights"
    return name


def format_markdown(report: Mapping[str, Any]) -> str:
    """The results as a Markdown table (feature, dims, accuracy mean ± std, chance), as Figs. 8-9."""
    chance = report["chance"]
    majority = max(report["class_counts"], key=lambda c: (report["class_counts"][c], c))
    chance_cell = f"{_percent(chance['majority'])} / {_percent(chance['uniform'])}"
    counts = ", ".join(f"{name} {n}" for name, n in report["class_counts"].items())
    lines = [
        "# Material classification with a linear SVM",
        "",
        f"- Clips: {report['n_clips']} from `{display_path(report['source'])}`"
        + (f" (test: `{display_path(report['test_source'])}`)" if report.get("test_source") else "")
        + f"; {len(report['classes'])} classes: {counts}",
        f"- Evaluation: {report['folds']['description']}; standardization + LinearSVC, C from "
        f"{{{', '.join(f'{c:g}' for c in report['settings']['c_grid'])}}} by {report['folds']['inner_folds']}-fold inner CV",
        f"- Chance: {_percent(chance['majority'])} % (majority class '{majority}'), "
        f"{_percent(chance['uniform'])} % (1/{len(report['classes'])}), also the balanced accuracy of any constant guess"
        + ("; class-balanced SVM weights (--balanced)" if report.get("balanced") else ""),
        "",
        "| Feature | Dims | Accuracy (%, mean ± std over folds) | Balanced accuracy (%) | Pooled (%, accuracy / balanced) "
        "| Chance (%, majority / 1/k) | Effective rank |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for name in report["features"]:
        r = report["results"][name]
        rank = f"{r['effective_rank']:.1f}" if "effective_rank" in r else ""
        lines.append(f"| {_feature_label(name)} | {r['dims']} | {_percent(r['accuracy'])} ± {_percent(r['std'])} | "
                     f"{_percent(r['balanced_accuracy'])} ± {_percent(r['balanced_std'])} | "
                     f"{_percent(r['pooled_accuracy'])} / {_percent(r['pooled_balanced_accuracy'])} | {chance_cell} | {rank} |")
    fold_names = report["folds"].get("fold_names")
    if fold_names:
        lines += ["", "Each held-out source (accuracy / balanced accuracy, %):", "",
                  "| Held-out source | Clips | " + " | ".join(_feature_label(n) for n in report["features"]) + " |",
                  "|---|---:|" + "---:|" * len(report["features"])]
        for k, source in enumerate(fold_names):
            cells = [f"{_percent(report['results'][n]['fold_accuracies'][k])} / "
                     f"{_percent(report['results'][n]['fold_balanced_accuracies'][k])}" for n in report["features"]]
            lines.append(f"| {source} | {report['folds']['fold_sizes'][k]} | " + " | ".join(cells) + " |")
    if report.get("comparisons"):
        lines += ["", "Paired over the same folds (accuracy points, feature minus baseline):", "",
                  "| Feature | Against | Mean difference ± std | Folds better / worse / all |", "|---|---|---:|---:|"]
        for c in report["comparisons"]:
            lines.append(f"| {_feature_label(c['feature'])} | {_feature_label(c['against'])} | "
                         f"{100 * c['mean_difference']:+.1f} ± {100 * c['std_difference']:.1f} | "
                         f"{c['folds_better']} / {c['folds_worse']} / {c['folds']} |")
    lines += ["", "Features:", ""]
    for name in report["features"]:
        r = report["results"][name]
        extra = []
        if r["fixed_C_folds"]:
            extra.append(f"C fixed to 1 in {r['fixed_C_folds']} fold(s) too small for an inner CV")
        if r["convergence_warnings"]:
            extra.append(f"{r['convergence_warnings']} LinearSVC convergence warning(s)")
        lines.append(f"- `{name}`: {r['description']}" + (f" ({'; '.join(extra)})" if extra else ""))
    return "\n".join(lines) + "\n"


def plot_confusion(confusion: Sequence[Sequence[int]], classes: Sequence[str], *, title: str) -> bytes:
    """PNG bytes of a confusion matrix: rows true, columns predicted, shaded by row fraction, counts written."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    counts = np.asarray(confusion, dtype=float)
    rows = counts.sum(axis=1, keepdims=True)
    fractions = np.divide(counts, rows, out=np.zeros_like(counts), where=rows > 0)
    k = len(classes)
    figure = Figure(figsize=(1.2 + 0.9 * k, 1.0 + 0.8 * k), dpi=120)
    axes = figure.add_subplot()
    image = axes.imshow(fractions, vmin=0.0, vmax=1.0, cmap="Blues")
    for i in range(k):
        for j in range(k):
            axes.text(j, i, f"{fractions[i, j]:.2f}\n({int(counts[i, j])})", ha="center", va="center", fontsize=8,
                      color="white" if fractions[i, j] > 0.5 else "black")
    axes.set_xticks(range(k), labels=classes, rotation=45, ha="right")
    axes.set_yticks(range(k), labels=classes)
    axes.set_xlabel("predicted")
    axes.set_ylabel("true")
    axes.set_title(title, fontsize=9)
    figure.colorbar(image, ax=axes, fraction=0.046, pad=0.04, label="fraction of the true class")
    figure.tight_layout()
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png")
    return buffer.getvalue()


def write_report(report: Mapping[str, Any], directory: str | Path) -> list[Path]:
    """Write ``results.md``, ``results.json`` and ``confusion_<feature>.png`` to ``directory`` (each atomically)."""
    directory = Path(directory)
    if directory.exists() and not directory.is_dir():
        raise TransferError(f"argument -o/--output: {directory} exists and is not a folder")
    plots = {}
    for name in report["features"]:
        r = report["results"][name]
        title = f"{_feature_label(name)}: {_percent(r['accuracy'])} ± {_percent(r['std'])} %"
        plots[f"confusion_{name}.png"] = plot_confusion(r["confusion"], report["classes"], title=title)
    return write_run_folder(directory, markdown=format_markdown(report), result=report, files=plots, json_indent=2)


# --- command line ---------------------------------------------------------------------------


def _parse_list(text: str, argument: str, allowed: Sequence[str] | None) -> tuple[str, ...]:
    names = tuple(name.strip() for name in text.split(",") if name.strip())
    unknown = [name for name in names if allowed is not None and name not in allowed]
    if unknown:
        raise TransferError(f"argument {argument}: unknown name(s) {', '.join(map(repr, unknown))}; choose from {', '.join(allowed)}")
    return names


def _parse_grid(text: str) -> tuple[float, ...]:
    try:
        grid = tuple(float(value) for value in text.split(",") if value.strip())
    except ValueError:
        raise TransferError(f"argument --c-grid: not a comma-separated list of numbers: {text!r}") from None
    if not grid or any(not (math.isfinite(c) and c > 0) for c in grid):
        raise TransferError(f"argument --c-grid: values must be numbers > 0; got {text!r}")
    return grid


def _cmd_transfer(args: argparse.Namespace) -> int:
    if args.layers is None:
        layers = PAPER_LAYERS if args.checkpoint is not None else ()
    else:
        layers = parse_layers(args.layers, "--layers")
    baselines = _parse_list(args.baselines, "--baselines", BASELINES)
    if args.folds < 2:
        raise TransferError(f"argument --folds: must be an integer >= 2; got {args.folds}")
    if args.repeats < 1:
        raise TransferError(f"argument --repeats: must be an integer >= 1; got {args.repeats}")
    if args.inner_folds < 2:
        raise TransferError(f"argument --inner-folds: must be an integer >= 2; got {args.inner_folds}")
    report = run_transfer(
        args.clips, checkpoint=args.checkpoint, layers=layers, baselines=baselines, n_splits=args.folds,
        inner_folds=args.inner_folds, c_grid=_parse_grid(args.c_grid), seed=args.seed, repeats=args.repeats,
        time_pooling=args.time_pooling, duration_s=args.duration_s, test_clips=args.test_clips,
        batch_size=args.batch_size, device=args.device, progress=not args.no_progress,
        protocol=args.protocol, balanced=args.balanced,
        classes=_parse_list(args.classes, "--classes", None) if args.classes else None,
    )
    if args.output is not None:
        written = write_report(report, args.output)
        print(f"wrote {', '.join(p.name for p in written)} to {args.output}", file=sys.stderr)
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(format_markdown(report), end="")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``transfer`` parser to the main CLI."""
    parser = subparsers.add_parser(
        "transfer",
        help="linear-SVM material classification on network features vs MFCC and random weights (Figs. 8-9)",
        description=(
            "Extract features of a checkpoint's layers and of the baselines, then evaluate a standardized "
            "LinearSVC (C by inner cross-validation) with stratified K-fold cross-validation, grouped by the "
            "manifest's group column when it has one. Prints a Markdown table (or JSON with --json)."
        ),
    )
    parser.add_argument("--clips", required=True, type=Path, metavar="MANIFEST",
                        help="a real-clip CSV manifest (or a folder with manifest.csv, or a generated folder)")
    parser.add_argument("--layers", default=None,
                        help=f"comma-separated network layers (default: {','.join(PAPER_LAYERS)} with --checkpoint, "
                             "none without: then only the baselines run); empty for none")
    parser.add_argument("--baselines", default=",".join(BASELINES),
                        help="comma-separated baselines: mfcc (13 MFCCs, mean and std), random (the same network "
                             "with random weights, seeded by --seed); default: mfcc,random; empty for none")
    parser.add_argument("--folds", type=int, default=DEFAULT_FOLDS, metavar="K",
                        help=f"outer folds (default: {DEFAULT_FOLDS}; reduced, and reported, when a class has fewer "
                             "clips or groups)")
    parser.add_argument("--repeats", type=int, default=1, metavar="R",
                        help="repeat the K folds R times, reshuffled (default: 1); the accuracies average over all R x K")
    parser.add_argument("--inner-folds", type=int, default=DEFAULT_INNER_FOLDS,
                        help=f"folds of the inner cross-validation choosing C (default: {DEFAULT_INNER_FOLDS})")
    parser.add_argument("--c-grid", default=",".join(f"{c:g}" for c in C_GRID),
                        help=f"values of C to try (default: {','.join(f'{c:g}' for c in C_GRID)})")
    parser.add_argument("--protocol", choices=PROTOCOLS, default="grouped",
                        help="grouped: stratified K-fold keeping the manifest's groups whole (default); "
                             "leave-one-source-out: train on every other source (the manifest's source column), "
                             "test on one, for each source")
    parser.add_argument("--balanced", action="store_true",
                        help="class-balanced SVM weights (class_weight='balanced') and balanced accuracy in the inner CV")
    parser.add_argument("--classes", default=None, metavar="A,B,...",
                        help="evaluate only the clips of these classes (default: all)")
    parser.add_argument("--test-clips", type=Path, default=None, metavar="MANIFEST",
                        help="a fixed split: train on --clips, test on these clips (instead of K folds)")
    parser.add_argument("--json", action="store_true", help="print the results as JSON instead of the table")
    parser.add_argument("-o", "--output", type=Path, default=None, metavar="REPORTDIR",
                        help="write results.md, results.json and confusion_<feature>.png here")
    add_common_arguments(parser)
    parser.set_defaults(func=_cmd_transfer)
