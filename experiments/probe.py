"""``audible-shapes transfer``: linear-SVM material classification on network features (Sec. 7.1).

    audible-shapes transfer --clips MANIFEST --checkpoint CKPT [--layers conv5,conv6,conv7]
        [--baselines mfcc,random] [--folds K] [--repeats R] [--json] [-o REPORTDIR]

Zhang et al. (2017, Figs. 8 and 9): "we extract features from middle layers of the
network, and apply a linear SVM on these features for material classification",
comparing conv5, conv6 and conv7 of the audio stream trained on Sound-20K with MFCC.

Protocol
--------
* Features: :mod:`experiments.extract` (conv layers pooled over time, MFCC statistics,
  the same network with random weights).
* Classifier: ``Pipeline(StandardScaler(), LinearSVC())`` (scikit-learn, squared
  hinge, one-vs-rest), fit on the training folds only; ``C`` is chosen from
  :data:`C_GRID` by an inner cross-validation on the training folds
  (``GridSearchCV``, accuracy, the same kind of folds as the outer ones).
* Folds: ``StratifiedKFold(shuffle=True, random_state=seed)``, or when the clips
  have groups (the manifest's ``group`` column: an instrument, a video, a
  recording session) ``StratifiedGroupKFold`` with the same settings, so that no
  group is ever on both sides of a split. When a class has fewer clips (groups)
  than the folds asked for, the number of folds is reduced to that count and the
  report says so; with fewer than 2 it is an error. ``--test-clips`` gives a fixed
  split instead (train on ``--clips``, test on it). ``--repeats R`` repeats the K
  folds R times, reshuffled with seeds ``seed, seed + 1, ...`` (as scikit-learn's
  ``RepeatedStratifiedKFold``), which averages out the luck of one split on a small
  benchmark.
* Report: accuracy per fold, its mean and standard deviation over folds
  (population, ``ddof=0``), the confusion matrix summed over the test folds, and two
  chance levels: the majority class's fraction of the clips and ``1/k`` for ``k``
  classes. Accuracies are fractions in [0, 1] in JSON and percentages in Markdown.
* Paired comparisons: each network layer against the same layer with random weights
  and against MFCC, fold by fold on the same splits (mean difference, its standard
  deviation over folds, and the number of folds each side wins), since features
  scored on the same folds differ less than their spreads over folds suggest.

Everything is deterministic given ``--seed`` (random network, folds, LinearSVC).
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import io
import json
import math
import sys
import warnings
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from synth.cache import atomic_write_bytes

from .extract import (
    PAPER_LAYERS,
    ClipFeatures,
    FeatureError,
    add_common_arguments,
    extract_clip_features,
    display_path,
    load_network_arg,
    open_clips_arg,
    parse_layers,
    random_audio_network,
)

__all__ = [
    "C_GRID",
    "BASELINES",
    "DEFAULT_FOLDS",
    "DEFAULT_INNER_FOLDS",
    "TransferError",
    "FoldPlan",
    "plan_folds",
    "given_split",
    "make_pipeline",
    "chance_levels",
    "evaluate_features",
    "run_transfer",
    "format_markdown",
    "plot_confusion",
    "write_report",
    "register",
]

#: Values of LinearSVC's C tried by the inner cross-validation (log-spaced; features standardized).
C_GRID: tuple[float, ...] = (1e-4, 1e-3, 1e-2, 1e-1, 1.0, 10.0)
#: Baselines of the paper's comparison (mfcc) and of this toolkit (random weights).
BASELINES = ("mfcc", "random")
DEFAULT_FOLDS = 5
DEFAULT_INNER_FOLDS = 3
#: LinearSVC's iteration cap (its default of 1,000 often stops short on 1,024-d features).
MAX_ITER = 10_000


class TransferError(FeatureError):
    """The clips or options do not allow the evaluation asked for; the message says why."""


# --- folds ----------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class FoldPlan:
    """Train / test index splits and how they were made.

    Attributes
    ----------
    splits : list of (ndarray, ndarray)
        ``(train_indices, test_indices)`` per fold.
    n_splits : int
    requested : int
        Folds asked for (``n_splits`` is smaller when a class has too few clips or groups).
    grouped : bool
        Folds keep groups whole.
    kind : str
        ``'StratifiedKFold'``, ``'StratifiedGroupKFold'`` or ``'given split'``.
    note : str or None
        Why the folds were reduced, if they were.
    repeats : int
        How many times the ``n_splits`` folds were drawn (``splits`` holds ``repeats * n_splits``).
    """

    splits: list[tuple[np.ndarray, np.ndarray]]
    n_splits: int
    requested: int
    grouped: bool
    kind: str
    note: str | None = None
    repeats: int = 1

    @property
    def distinct_partitions(self) -> int:
        """How many different partitions the repetitions drew (few groups leave few ways to split)."""
        per_repeat = [frozenset(frozenset(test.tolist()) for _, test in self.splits[r * self.n_splits:(r + 1) * self.n_splits])
                      for r in range(self.repeats)]
        return len(set(per_repeat))

    def describe(self) -> str:
        if self.kind == "given split":
            return "a given split (train on --clips, test on --test-clips)"
        what = f"{self.n_splits} stratified {'group ' if self.grouped else ''}folds"
        if self.grouped:
            what += " (groups never straddle train and test)"
        if self.repeats > 1:
            what += f", repeated {self.repeats} times with reshuffled folds ({self.distinct_partitions} distinct partitions)"
        if self.note:
            what += f"; {self.note}"
        return what


def _check_count(name: str, value: Any, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise TransferError(f"'{name}' must be an integer >= {minimum}; got {value!r}")
    return int(value)


def plan_folds(
    labels: Sequence[int] | np.ndarray,
    groups: Sequence[str] | np.ndarray | None = None,
    *,
    n_splits: int = DEFAULT_FOLDS,
    seed: int = 0,
    label_names: Sequence[str] | None = None,
    repeats: int = 1,
) -> FoldPlan:
    """Stratified (group) K-fold splits, with ``n_splits`` reduced when a class is too small.

    Parameters
    ----------
    labels : array-like of shape (n,)
    groups : array-like of shape (n,), optional
        With groups, ``StratifiedGroupKFold``: every group lies in exactly one test fold
        and in no training fold of that split.
    n_splits : int >= 2, default=5
    seed : int, default=0
        ``random_state`` of the shuffling splitter.
    label_names : sequence of str, optional
        Class names for messages (default: the label values).
    repeats : int >= 1, default=1
        Draw the folds this many times, with ``random_state`` ``seed, seed + 1, ...``.

    Returns
    -------
    FoldPlan
        ``n_splits`` is ``min(n_splits, smallest class size)``, or without groups; with
        groups, ``min(n_splits, fewest distinct groups of a class)``.

    Raises
    ------
    TransferError
        Fewer than 2 classes, or a class with a single clip (single group), which no
        split can both train and test on.
    """
    from sklearn.model_selection import StratifiedGroupKFold, StratifiedKFold

    n_splits = _check_count("n_splits", n_splits, 2)
    repeats = _check_count("repeats", repeats, 1)
    y = np.asarray(labels)
    if y.ndim != 1 or len(y) == 0:
        raise TransferError(f"'labels' must be a non-empty 1-d array; got shape {y.shape}")
    names = (lambda c: repr(str(label_names[int(c)]))) if label_names is not None else (lambda c: repr(c.item() if hasattr(c, "item") else c))
    classes = np.unique(y)
    if len(classes) < 2:
        raise TransferError(f"classification needs at least 2 classes; all {len(y)} clips are class {names(classes[0])}")
    if groups is None:
        sizes = {c: int(np.sum(y == c)) for c in classes}
        unit = "clips"
    else:
        g = np.asarray(groups).astype(str)
        if g.shape != y.shape:
            raise TransferError(f"'groups' must have the shape of 'labels' {y.shape}; got {g.shape}")
        sizes = {c: len(set(g[y == c])) for c in classes}
        unit = "groups"
    smallest = min(sizes, key=lambda c: (sizes[c], c))
    k = min(n_splits, sizes[smallest])
    if k < 2:
        raise TransferError(
            f"class {names(smallest)} has {'clips from only 1 group' if groups is not None else 'only 1 clip'}; "
            f"cross-validation needs at least 2 {unit} per class to train and test on it"
            + (" (groups are kept whole: add clips of other groups, or drop the class)" if groups is not None else "")
        )
    note = None
    if k < n_splits:
        note = f"reduced from {n_splits} folds: class {names(smallest)} has only {sizes[smallest]} {unit}"
    splitter_class, split_kwargs = (StratifiedKFold, {}) if groups is None else (StratifiedGroupKFold, {"groups": g})
    kind = splitter_class.__name__
    splits = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # "least populated class" when sizes differ by fold
        for repeat in range(repeats):
            splitter = splitter_class(n_splits=k, shuffle=True, random_state=seed + repeat)
            splits += list(splitter.split(np.zeros(len(y)), y, **split_kwargs))
    for fold, (train, test) in enumerate(splits):
        if len(test) == 0:
            raise TransferError(f"fold {fold} has no test clips ({len(y)} clips, {k} folds)")
        if len(np.unique(y[train])) < 2:
            raise TransferError(f"fold {fold} trains on a single class; too few clips or groups for {k} folds")
    return FoldPlan(splits, k, n_splits, groups is not None, kind, note, repeats)


def given_split(n_train: int, n_test: int) -> FoldPlan:
    """One split: the first ``n_train`` samples train, the next ``n_test`` test."""
    return FoldPlan([(np.arange(n_train), np.arange(n_train, n_train + n_test))], 1, 1, False, "given split")


# --- the classifier -------------------------------------------------------------------------


def make_pipeline(*, C: float = 1.0, seed: int = 0):
    """``Pipeline([('standardscaler', StandardScaler()), ('linearsvc', LinearSVC(C=C))])``."""
    from sklearn.pipeline import Pipeline
    from sklearn.preprocessing import StandardScaler
    from sklearn.svm import LinearSVC

    return Pipeline([
        ("standardscaler", StandardScaler()),
        ("linearsvc", LinearSVC(C=C, dual="auto", max_iter=MAX_ITER, random_state=seed)),
    ])


def chance_levels(labels: Sequence[int] | np.ndarray, *, n_classes: int | None = None) -> dict[str, float]:
    """``{'majority': fraction of the largest class, 'uniform': 1 / n_classes}``."""
    y = np.asarray(labels)
    counts = collections.Counter(y.tolist())
    k = len(counts) if n_classes is None else n_classes
    return {"majority": max(counts.values()) / len(y), "uniform": 1.0 / k}


def effective_rank(features: np.ndarray) -> float:
    """Effective rank of the standardized features ``(n, d)``: ``exp`` of the entropy of the normalized squared
    singular values (Roy and Vetterli 2007), between 1 and ``min(n - 1, d)``; 0 when no feature varies.

    Constant features are dropped first, so that a few dead units do not count.  A feature set that training
    collapsed onto a few class directions has a low effective rank even when it has many dimensions.
    """
    X = np.asarray(features, dtype=np.float64)
    if X.ndim != 2:
        raise TransferError(f"'features' must be (n, d); got shape {X.shape}")
    spread = X.std(axis=0)
    varying = spread > 1e-12 * max(1.0, float(np.abs(X).max(initial=0.0)))
    if not varying.any() or X.shape[0] < 2:
        return 0.0
    Z = (X[:, varying] - X[:, varying].mean(axis=0)) / spread[varying]
    power = np.linalg.svd(Z, compute_uv=False) ** 2
    p = power[power > 0] / power.sum()
    return float(np.exp(-np.sum(p * np.log(p))))


def evaluate_features(
    features: np.ndarray,
    labels: Sequence[int] | np.ndarray,
    *,
    groups: Sequence[str] | np.ndarray | None = None,
    plan: FoldPlan | None = None,
    n_splits: int = DEFAULT_FOLDS,
    inner_folds: int = DEFAULT_INNER_FOLDS,
    c_grid: Sequence[float] = C_GRID,
    seed: int = 0,
    n_classes: int | None = None,
    label_names: Sequence[str] | None = None,
) -> dict[str, Any]:
    """Cross-validated accuracy of the standardized linear SVM on ``features``.

    Parameters
    ----------
    features : array-like of shape (n, d)
    labels : array-like of shape (n,) int
        Class indices in ``[0, n_classes)``.
    groups : array-like of shape (n,), optional
        Keep groups whole in the outer and inner folds.
    plan : FoldPlan, optional
        Outer splits (default: :func:`plan_folds` of ``labels``, ``groups``, ``n_splits``).
    inner_folds : int >= 2, default=3
        Folds of the inner ``GridSearchCV`` over ``c_grid`` (reduced like the outer ones;
        where a training set cannot be split, C = 1 is used and counted).
    c_grid : sequence of float > 0, default=C_GRID
    seed : int, default=0
    n_classes : int, optional
        Size of the confusion matrix (default: ``max(labels) + 1``).

    Returns
    -------
    dict
        ``accuracy`` (mean over folds), ``std`` (ddof=0), ``fold_accuracies``,
        ``repeat_accuracies`` (the mean of each repetition's folds), ``pooled_accuracy``
        (all test predictions together), ``confusion`` (k x k counts summed over every
        test fold, so each clip counts once per repetition; rows true, columns
        predicted), ``C`` (chosen per fold), ``dims``, ``effective_rank`` (of all the clips'
        features, :func:`effective_rank`), ``n_splits``, ``fixed_C_folds`` and ``convergence_warnings``.
    """
    from sklearn.exceptions import ConvergenceWarning
    from sklearn.metrics import confusion_matrix
    from sklearn.model_selection import GridSearchCV

    X = np.asarray(features, dtype=np.float64)
    y = np.asarray(labels)
    if X.ndim != 2 or X.shape[0] != y.shape[0]:
        raise TransferError(f"'features' must be (n, d) with n = len(labels) = {y.shape[0]}; got shape {X.shape}")
    if not np.all(np.isfinite(X)):
        raise TransferError("'features' contain NaN or infinite values")
    grid = [float(c) for c in c_grid]
    if not grid or any(not (math.isfinite(c) and c > 0) for c in grid):
        raise TransferError(f"'c_grid' must hold numbers > 0; got {list(c_grid)!r}")
    inner_folds = _check_count("inner_folds", inner_folds, 2)
    g = None if groups is None else np.asarray(groups).astype(str)
    if plan is None:
        plan = plan_folds(y, g, n_splits=n_splits, seed=seed, label_names=label_names)
    k = int(y.max()) + 1 if n_classes is None else n_classes

    fold_accuracies, chosen, fixed, n_warnings = [], [], 0, 0
    confusion = np.zeros((k, k), dtype=np.int64)
    for train, test in plan.splits:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", ConvergenceWarning)
            try:
                inner = plan_folds(y[train], None if g is None else g[train], n_splits=inner_folds, seed=seed)
            except TransferError:
                inner = None
            if inner is None or len(grid) == 1:
                model = make_pipeline(C=grid[0] if len(grid) == 1 else 1.0, seed=seed).fit(X[train], y[train])
                c = model.named_steps["linearsvc"].C
                fixed += inner is None and len(grid) > 1
            else:
                search = GridSearchCV(make_pipeline(seed=seed), {"linearsvc__C": grid}, cv=inner.splits,
                                      scoring="accuracy", refit=True, error_score="raise")
                search.fit(X[train], y[train])
                model, c = search.best_estimator_, search.best_params_["linearsvc__C"]
            n_warnings += sum(issubclass(w.category, ConvergenceWarning) for w in caught)
        predicted = model.predict(X[test])
        fold_accuracies.append(float(np.mean(predicted == y[test])))
        chosen.append(float(c))
        confusion += confusion_matrix(y[test], predicted, labels=np.arange(k))
    accuracies = np.array(fold_accuracies)
    return {
        "accuracy": float(accuracies.mean()),
        "std": float(accuracies.std(ddof=0)),
        "fold_accuracies": fold_accuracies,
        "repeat_accuracies": [float(a) for a in accuracies.reshape(plan.repeats, -1).mean(axis=1)],
        "pooled_accuracy": float(np.trace(confusion) / confusion.sum()),
        "confusion": confusion.tolist(),
        "C": chosen,
        "dims": int(X.shape[1]),
        "effective_rank": effective_rank(X),
        "n_splits": plan.n_splits,
        "fixed_C_folds": int(fixed),
        "convergence_warnings": int(n_warnings),
    }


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
) -> dict[str, Any]:
    """Extract the features and evaluate each; returns the report (what ``--json`` prints, plus details).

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
    if not layers and not baselines:
        raise TransferError("argument --layers: nothing to evaluate (no layers and no baselines)")
    network = None
    if layers or "random" in baselines:
        needed = "--layers" if layers else "--baselines random"
        network = load_network_arg(None if checkpoint is None else Path(checkpoint), device=device, needed_for=needed)
    random_network = random_audio_network(network, seed=seed) if "random" in baselines else None
    random_layers = tuple(layers) or PAPER_LAYERS
    extract_kwargs = dict(network=network if layers else None, random_network=random_network,
                          layers=tuple(layers) if layers else random_layers, mfcc="mfcc" in baselines,
                          time_pooling=time_pooling, batch_size=batch_size, progress=progress)
    train = extract_clip_features(open_clips_arg(Path(clips), duration_s=duration_s), **extract_kwargs)
    if test_clips is not None:
        test = extract_clip_features(open_clips_arg(Path(test_clips), "--test-clips", duration_s=duration_s),
                                     **extract_kwargs)
        data, plan = _merge(train, test)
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
                                   n_classes=len(data.label_names))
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
        "folds": {"n_splits": plan.n_splits, "requested": plan.requested, "grouped": plan.grouped,
                  "kind": plan.kind, "note": plan.note, "description": plan.describe(),
                  "inner_folds": inner_folds, "repeats": plan.repeats,
                  "distinct_partitions": plan.distinct_partitions},
        "settings": {"seed": seed, "c_grid": [float(c) for c in c_grid],
                     "time_pooling": time_pooling or (network.temporal_pooling if network else None),
                     "duration_s": duration_s, "checkpoint": None if checkpoint is None else str(checkpoint),
                     "classifier": "Pipeline(StandardScaler, LinearSVC(squared hinge, one-vs-rest)), C by inner CV"},
        "features": order,
        "source": str(data.source),
        "test_source": None if test_clips is None else str(test_clips),
    }


def paired_comparisons(results: Mapping[str, Mapping[str, Any]], layers: Sequence[str]) -> list[dict[str, Any]]:
    """Each layer against ``random_<layer>`` and ``mfcc`` (where evaluated), fold by fold.

    Returns
    -------
    list of dict
        ``feature``, ``against``, ``mean_difference`` and ``std_difference`` (accuracy of
        ``feature`` minus ``against`` over the same folds, ddof=0), ``folds_better``,
        ``folds_worse``, ``folds``.
    """
    rows = []
    for layer in layers:
        for other in (f"random_{layer}", "mfcc"):
            if layer not in results or other not in results:
                continue
            difference = np.array(results[layer]["fold_accuracies"]) - np.array(results[other]["fold_accuracies"])
            rows.append({"feature": layer, "against": other, "mean_difference": float(difference.mean()),
                         "std_difference": float(difference.std(ddof=0)), "folds_better": int(np.sum(difference > 0)),
                         "folds_worse": int(np.sum(difference < 0)), "folds": int(difference.size)})
    return rows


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
        f"{_percent(chance['uniform'])} % (1/{len(report['classes'])})",
        "",
        "| Feature | Dims | Accuracy (%, mean ± std over folds) | Chance (%, majority / 1/k) | Effective rank |",
        "|---|---:|---:|---:|---:|",
    ]
    for name in report["features"]:
        r = report["results"][name]
        rank = f"{r['effective_rank']:.1f}" if "effective_rank" in r else ""
        lines.append(f"| {_feature_label(name)} | {r['dims']} | {_percent(r['accuracy'])} ± {_percent(r['std'])} | {chance_cell} | {rank} |")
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
    written = [
        atomic_write_bytes(directory / "results.md", format_markdown(report).encode()),
        atomic_write_bytes(directory / "results.json", (json.dumps(report, indent=2) + "\n").encode()),
    ]
    for name in report["features"]:
        r = report["results"][name]
        title = f"{_feature_label(name)}: {_percent(r['accuracy'])} ± {_percent(r['std'])} %"
        png = plot_confusion(r["confusion"], report["classes"], title=title)
        written.append(atomic_write_bytes(directory / f"confusion_{name}.png", png))
    return written


# --- command line ---------------------------------------------------------------------------


def _parse_list(text: str, argument: str, allowed: Sequence[str]) -> tuple[str, ...]:
    names = tuple(name.strip() for name in text.split(",") if name.strip())
    unknown = [name for name in names if name not in allowed]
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
    parser.add_argument("--layers", default=",".join(PAPER_LAYERS),
                        help=f"comma-separated network layers (default: {','.join(PAPER_LAYERS)}); empty for none")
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
    parser.add_argument("--test-clips", type=Path, default=None, metavar="MANIFEST",
                        help="a fixed split: train on --clips, test on these clips (instead of K folds)")
    parser.add_argument("--json", action="store_true", help="print the results as JSON instead of the table")
    parser.add_argument("-o", "--output", type=Path, default=None, metavar="REPORTDIR",
                        help="write results.md, results.json and confusion_<feature>.png here")
    add_common_arguments(parser)
    parser.set_defaults(func=_cmd_transfer)
