"""``transfer_real`` on every real benchmark, over training seeds, with an ablation of the transfer levers.

An experiment config whose ``benchmarks`` go beyond ``[fluidr3]`` runs here (:func:`run_transfer_study`):

- ``fluidr3``: the 60 FluidR3 one-shots, grouped folds (accuracy against the majority class);
- ``realbench``: the multi-source benchmark (``audible-shapes realdata build``), under each of
  ``realbench_protocols`` (``grouped``, ``leave-one-source-out``), on ``realbench_classes``, with class-balanced
  SVM weights and balanced accuracy;
- ``synthetic_to_real``: the SVM trained on ``s2r_clips`` synthetic clips of the training recipe (generated once
  per variant, with the variant's levers and recording chain, from seed :data:`S2R_SEED`) and tested on the
  multi-source benchmark's real clips of ``s2r_classes``, with no real training data.

For each training seed and variant the network is trained once (``<out>/runs/<variant>/seed<S>/``) and every
evaluation probes every conv layer (``layers``) against MFCC statistics and the same architecture with random
weights, pooled by ``time_pooling``.  ``ablation`` lists variants, each ``{name, overrides, time_pooling}``: the
training-config keys (dotted) it changes and, optionally, its probe pooling; the first row of the ablation table
is the config as given (every lever on).  Everything is resumable: a training run whose ``metrics.json`` exists
and an evaluation whose JSON exists under ``<out>/evals/`` are not redone, and an interrupted training run
continues from its ``last.pt`` (its last finished epoch).

The tables: per evaluation and seed the best trained layer against the best random layer, MFCC and chance;
the acceptance lines of the transfer issue, measured; and the ablation (each variant's best trained layer,
mean over seeds, under each evaluation).
"""

from __future__ import annotations

import hashlib
import json
import shutil
import time
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from synth.cache import atomic_write_bytes

__all__ = ["BENCHMARKS", "S2R_SEED", "run_transfer_study", "evaluations"]

BENCHMARKS = ("fluidr3", "realbench", "synthetic_to_real")
#: The generation seed of the synthetic-to-real training folders (not a training seed: the clips differ from
#: the training clips, whose seed is the training config's ``data.seed``).
S2R_SEED = 1_000_003
ALL_ON = "all levers on"
#: what each training run's summary keeps (committed next to its evaluations)
TRAINING_FIELDS = ("accuracy", "best_accuracy", "best_epoch", "seconds", "n_train", "n_test", "epochs")


def evaluations(config) -> list[dict[str, Any]]:
    """The evaluations of ``config``: name, benchmark, protocol and classes, in table order."""
    rows = []
    for benchmark in config.benchmarks:
        if benchmark == "fluidr3":
            rows.append({"name": "fluidr3", "benchmark": "fluidr3", "protocol": "grouped", "classes": None,
                         "balanced": False, "label": "FluidR3, grouped folds"})
        elif benchmark == "realbench":
            for protocol in config.realbench_protocols:
                rows.append({"name": f"realbench_{protocol}", "benchmark": "realbench", "protocol": protocol,
                             "classes": config.realbench_classes, "balanced": True,
                             "label": f"multi-source, {protocol}"})
        else:
            rows.append({"name": "synthetic_to_real", "benchmark": "realbench", "protocol": "synthetic-to-real",
                         "classes": config.s2r_classes, "balanced": True,
                         "label": f"synthetic to real ({', '.join(config.s2r_classes)})"})
    return rows


def _variants(config) -> list[dict[str, Any]]:
    """The variants in order; ``run_slug`` names the training runs, shared by variants that train alike
    (a variant that changes only the probe's pooling probes the first variant's networks)."""
    rows = [{"name": ALL_ON, "slug": "all_on", "overrides": {}, "time_pooling": config.time_pooling}]
    for k, variant in enumerate(config.ablation):
        name = str(variant["name"])
        slug = "".join(c if c.isalnum() else "_" for c in name.lower()).strip("_") or f"variant{k}"
        rows.append({"name": name, "slug": slug, "overrides": dict(variant.get("overrides") or {}),
                     "time_pooling": variant.get("time_pooling", config.time_pooling)})
    first_slug: dict[str, str] = {}
    for row in rows:
        key = json.dumps(row["overrides"], sort_keys=True)
        row["run_slug"] = first_slug.setdefault(key, row["slug"])
    return rows


def _train_config(config, variant: Mapping[str, Any], seed: int):
    from .train import load_train_config

    overrides = {"modality": "audio", "task": "material", **config.overrides, **variant["overrides"], "seed": seed}
    return load_train_config(config.train_config, **overrides)


def _train(config, variant, seed: int, runs: Path, show_progress: bool) -> tuple[Path, dict]:
    from .train import train

    from av_models.checkpoint import CheckpointError
    from av_models.data import TrainingError

    run_dir = runs / variant["run_slug"] / f"seed{seed}"
    metrics_file, checkpoint = run_dir / "metrics.json", run_dir / "checkpoint.pt"
    if metrics_file.is_file() and checkpoint.is_file():
        return checkpoint, json.loads(metrics_file.read_text())
    train_config = _train_config(config, variant, seed)
    if (run_dir / "last.pt").is_file():  # an interrupted training continues from its last epoch (the same weights)
        try:
            return checkpoint, train(train_config, run_dir, resume=True, show_progress=show_progress)
        except (CheckpointError, TrainingError) as exc:  # another config or an unreadable state: from the start
            if not str(exc).startswith("cannot resume"):
                raise
            print(f"[transfer_study] {variant['name']}, seed {seed}: not resumed ({exc}); training from the start",
                  flush=True)
    if run_dir.exists():
        shutil.rmtree(run_dir)
    metrics = train(train_config, run_dir, show_progress=show_progress)
    return checkpoint, metrics


def _s2r_folder(config, variant, out: Path, show_progress: bool) -> Path:
    """The synthetic-to-real training folder of a variant: its recipe (levers off as it says), its chain."""
    import dataclasses

    from synth.dataset.generate import generate_dataset

    from .train import _dataset_config

    train_config = _train_config(config, variant, config.training_seeds[0])
    dataset = _dataset_config(train_config)
    chain = train_config.data.chain
    dataset = dataclasses.replace(dataset, chain=chain, n_clips=config.s2r_clips)
    key = json.dumps({"dataset": dataset.to_dict(), "n_clips": config.s2r_clips, "seed": S2R_SEED}, sort_keys=True)
    # keyed by content: variants that leave the data alone (front end, heads, schedule) share one folder
    folder = out / "s2r_clips" / hashlib.sha256(key.encode()).hexdigest()[:12]
    stamp = folder / "study_key.json"
    if stamp.is_file() and stamp.read_text() == key and (folder / "manifest.jsonl").is_file():
        return folder
    if folder.exists():
        shutil.rmtree(folder)
    generate_dataset(dataset, folder, n_clips=config.s2r_clips, seed=S2R_SEED, workers=2, video=False,
                     progress=show_progress)
    atomic_write_bytes(stamp, key.encode())
    return folder


def _benchmark_dirs(config, out: Path, show_progress: bool) -> dict[str, Path]:
    dirs = {}
    if "fluidr3" in config.benchmarks:
        from recordings.realdata import fluidr3_benchmark

        dirs["fluidr3"] = out / "fluidr3"
        if not (dirs["fluidr3"] / "manifest.csv").is_file():
            fluidr3_benchmark(dirs["fluidr3"])
    if {"realbench", "synthetic_to_real"} & set(config.benchmarks):
        from recordings.benchmark import build_benchmark

        dirs["realbench"] = Path(config.realbench_dir) if config.realbench_dir else out / "realbench"
        if not (dirs["realbench"] / "manifest.csv").is_file():
            build_benchmark(dirs["realbench"], progress=show_progress)
    return dirs


def _evaluate(config, evaluation, variant, checkpoint: Path, dirs, s2r: Path | None, show_progress: bool,
              baselines_dir: Path) -> dict:
    """One evaluation of one network.  The baselines (MFCC, random weights) do not depend on the training:
    they are computed once per (evaluation, pooling, synthetic folder, architecture) and reused."""
    from .probe import run_transfer

    train_config = _train_config(config, variant, config.training_seeds[0])
    key = json.dumps({"evaluation": evaluation, "pooling": variant["time_pooling"], "s2r": str(s2r),
                      "architecture": train_config.audio_model, "layers": list(config.layers),
                      "baselines": list(config.baselines), "folds": config.folds, "repeats": config.repeats},
                     sort_keys=True)
    cached = baselines_dir / f"{hashlib.sha256(key.encode()).hexdigest()[:16]}.json"
    baselines = () if cached.is_file() else config.baselines
    kwargs: dict[str, Any] = dict(checkpoint=checkpoint, layers=config.layers, baselines=baselines,
                                  n_splits=config.folds, progress=show_progress, protocol=evaluation["protocol"],
                                  balanced=evaluation["balanced"], time_pooling=variant["time_pooling"])
    if "random" in baselines:
        kwargs["random_layers"] = config.layers
    if evaluation["classes"]:
        kwargs["classes"] = list(evaluation["classes"])
    if evaluation["protocol"] == "synthetic-to-real":
        kwargs["synthetic_clips"] = s2r
    elif evaluation["protocol"] == "grouped":
        kwargs["repeats"] = config.repeats
    report = run_transfer(dirs[evaluation["benchmark"]] / "manifest.csv", **kwargs)
    summary = _summary(report, evaluation)
    if cached.is_file():
        base = json.loads(cached.read_text())
        for field in ("scores", "effective_rank"):
            summary[field] = {**base[field], **summary[field]}
        summary["best_random"] = base["best_random"]
    else:
        cached.parent.mkdir(parents=True, exist_ok=True)
        base = {field: {k: v for k, v in summary[field].items() if k == "mfcc" or k.startswith("random_")}
                for field in ("scores", "effective_rank")}
        atomic_write_bytes(cached, json.dumps({**base, "best_random": summary["best_random"]}, indent=1,
                                              sort_keys=True).encode())
    return summary


def _summary(report: Mapping[str, Any], evaluation: Mapping[str, Any]) -> dict:
    """What the tables need of a transfer report: each feature's score (balanced accuracy where the
    evaluation is balanced, else accuracy), the best trained and random layers, chance."""
    metric = "balanced_accuracy" if evaluation["balanced"] else "accuracy"
    scores = {name: float(r[metric]) for name, r in report["results"].items()}
    ranks = {name: float(r.get("effective_rank") or float("nan")) for name, r in report["results"].items()}
    trained = {k: v for k, v in scores.items() if k != "mfcc" and not k.startswith("random_")}
    random = {k: v for k, v in scores.items() if k.startswith("random_")}
    best = max(trained, key=trained.get) if trained else None
    best_random = max(random, key=random.get) if random else None
    return {"metric": metric, "scores": scores, "effective_rank": ranks, "best": best,
            "best_random": best_random, "chance": dict(report["chance"]), "n_clips": int(report["n_clips"]),
            "class_counts": dict(report["class_counts"])}


def _pct(x: float | None) -> str:
    return "–" if x is None or not np.isfinite(x) else f"{100 * x:.1f}"


def run_transfer_study(config, out: Path, *, show_progress: bool = True, log=None) -> dict[str, Any]:
    """Train and evaluate every (variant, seed); write the tables; returns ``{"markdown", "json"}``."""
    import sys

    log = log or (lambda line: print(line, file=sys.stderr, flush=True))
    runs, evals_dir = out / "runs", out / "evals"
    dirs = _benchmark_dirs(config, out, show_progress)
    rows = evaluations(config)
    results: dict[str, dict[str, dict[str, dict]]] = {}
    training: dict[str, dict[str, dict]] = {}
    variants = _variants(config)
    for variant in variants:
        results[variant["name"]], training[variant["name"]] = {}, {}
    # every variant's first seed before any variant's second: a study cut short has the whole table for one seed
    for seed in config.training_seeds:
        for variant in variants:
            s2r = (_s2r_folder(config, variant, out, show_progress) if "synthetic_to_real" in config.benchmarks
                   else None)
            t0 = time.perf_counter()
            seed_dir = evals_dir / variant["slug"] / f"seed{seed}"
            # the evaluations and the training summary are committed, the checkpoints are not: a (variant, seed)
            # whose evaluations all exist is not trained again, on this machine or a fresh one
            pending = [e for e in rows if not (seed_dir / f"{e['name']}.json").is_file()]
            training_file = seed_dir / "training.json"
            if pending:
                checkpoint, metrics = _train(config, variant, seed, runs, show_progress)
                summary_of_training = {k: metrics.get(k) for k in TRAINING_FIELDS}
                seed_dir.mkdir(parents=True, exist_ok=True)
                atomic_write_bytes(training_file, json.dumps(summary_of_training, indent=1, sort_keys=True).encode())
            else:
                checkpoint = None
                summary_of_training = json.loads(training_file.read_text()) if training_file.is_file() else {}
            training[variant["name"]][str(seed)] = summary_of_training
            per_eval = results[variant["name"]].setdefault(str(seed), {})
            for evaluation in rows:
                file = seed_dir / f"{evaluation['name']}.json"
                if file.is_file():
                    per_eval[evaluation["name"]] = json.loads(file.read_text())
                    continue
                summary = _evaluate(config, evaluation, variant, checkpoint, dirs, s2r, show_progress,
                                    evals_dir / "baselines")
                file.parent.mkdir(parents=True, exist_ok=True)
                atomic_write_bytes(file, json.dumps(summary, indent=1, sort_keys=True).encode())
                per_eval[evaluation["name"]] = summary
            log(f"[transfer_study] {variant['name']}, seed {seed}: {time.perf_counter() - t0:.0f} s")
    markdown = _markdown(config, rows, results, training)
    return {"markdown": markdown, "json": {"evaluations": rows, "results": results, "training": training,
                                           "acceptance": _acceptance(config, rows, results[ALL_ON])}}


def _mean(values: Sequence[float]) -> float:
    return float(np.mean(values)) if len(values) else float("nan")


def _per_seed_best(per_seed: Mapping[str, Mapping[str, dict]], name: str) -> dict[str, list[float]]:
    """Over seeds, for one evaluation: the best trained layer's score, the best random layer's, MFCC's
    (the same in every seed: same folds, same random network)."""
    best, random, mfcc = [], [], []
    for by_eval in per_seed.values():
        s = by_eval[name]
        if s["best"]:
            best.append(s["scores"][s["best"]])
        if s["best_random"]:
            random.append(s["scores"][s["best_random"]])
        if "mfcc" in s["scores"]:
            mfcc.append(s["scores"]["mfcc"])
    return {"best": best, "random": random, "mfcc": mfcc}


def _acceptance(config, rows, per_seed) -> list[dict[str, Any]]:
    """The transfer issue's acceptance lines, measured on the all-levers-on runs."""
    lines = []
    for evaluation in rows:
        name = evaluation["name"]
        got = _per_seed_best(per_seed, name)
        first = next(iter(per_seed.values()))[name]
        best, random, mfcc = _mean(got["best"]), _mean(got["random"]), _mean(got["mfcc"])
        uniform, majority = first["chance"]["uniform"], first["chance"]["majority"]
        if evaluation["protocol"] in ("grouped", "leave-one-source-out") and evaluation["benchmark"] == "realbench":
            lines.append({"evaluation": name, "line": "best trained layer >= best random layer + 10 points",
                          "measured": best - random, "target": 0.10, "met": bool(best - random >= 0.10)})
            lines.append({"evaluation": name, "line": "best trained layer >= 1/k + 20 points",
                          "measured": best - uniform, "target": 0.20, "met": bool(best - uniform >= 0.20)})
            lines.append({"evaluation": name, "line": "best trained layer vs MFCC (goal: match or beat)",
                          "measured": best - mfcc, "target": 0.0, "met": bool(best - mfcc >= 0.0)})
        elif evaluation["benchmark"] == "fluidr3":
            lines.append({"evaluation": name, "line": "best trained layer above the majority class",
                          "measured": best - majority, "target": 0.0, "met": bool(best - majority > 0.0)})
        else:
            lines.append({"evaluation": name, "line": "best trained layer beats MFCC on the same synthetic clips",
                          "measured": best - mfcc, "target": 0.0, "met": bool(best - mfcc > 0.0)})
    return lines


def _markdown(config, rows, results, training) -> str:
    seeds = [str(s) for s in config.training_seeds]
    all_on = results[ALL_ON]
    out = ["## Every evaluation, per training seed (all levers on)", "",
           "Balanced accuracy on the multi-source benchmark and synthetic to real, accuracy on FluidR3 (%); the "
           "best trained layer (which), the best layer of the same network with random weights, MFCC statistics.",
           "", "| Evaluation | Clips | Chance (majority / 1/k) | MFCC | Best random layer | "
           + " | ".join(f"seed {s}: best layer" for s in seeds) + " | Mean best trained |",
           "|---|---:|---:|---:|---:|" + "---:|" * (len(seeds) + 1)]
    for evaluation in rows:
        name = evaluation["name"]
        first = all_on[seeds[0]][name]
        got = _per_seed_best(all_on, name)
        cells = [f"{_pct(all_on[s][name]['scores'][all_on[s][name]['best']])} ({all_on[s][name]['best']})"
                 for s in seeds]
        random_name = first["best_random"]
        out.append(f"| {evaluation['label']} | {first['n_clips']} | {_pct(first['chance']['majority'])} / "
                   f"{_pct(first['chance']['uniform'])} | {_pct(_mean(got['mfcc']))} | "
                   f"{_pct(_mean(got['random']))} ({random_name}) | " + " | ".join(cells)
                   + f" | {_pct(_mean(got['best']))} |")
    out += ["", "## Acceptance lines (mean over seeds, all levers on)", "", "| Evaluation | Line | Measured (points) | Met |",
            "|---|---|---:|---|"]
    for line in _acceptance(config, rows, all_on):
        out.append(f"| {line['evaluation']} | {line['line']} | {100 * line['measured']:+.1f} | "
                   f"{'yes' if line['met'] else 'no'} |")
    out += ["", "## Held-out synthetic accuracy of each training run", "",
            "| Variant | " + " | ".join(f"seed {s}: last / best epoch (%)" for s in seeds) + " | Minutes (mean) |",
            "|---|" + "---:|" * (len(seeds) + 1)]
    for variant, per_seed in training.items():
        cells = [f"{_pct(per_seed[s].get('accuracy'))} / {_pct(per_seed[s].get('best_accuracy'))}" for s in seeds]
        minutes = _mean([per_seed[s]["seconds"] / 60 for s in seeds if per_seed[s].get("seconds")])
        out.append(f"| {variant} | " + " | ".join(cells) + f" | {'–' if np.isnan(minutes) else f'{minutes:.1f}'} |")
    if len(results) > 1:
        out += ["", "## Ablation: each lever off alone (best trained layer, mean over seeds, %)", "",
                "| Variant | " + " | ".join(e["label"] for e in rows) + " |", "|---|" + "---:|" * len(rows)]
        for variant, per_seed in results.items():
            cells = []
            for evaluation in rows:
                got = _per_seed_best(per_seed, evaluation["name"])["best"]
                spread = f" ± {100 * np.std(got):.1f}" if len(got) > 1 else ""
                cells.append(f"{_pct(_mean(got))}{spread}")
            out.append(f"| {variant} | " + " | ".join(cells) + " |")
        out += ["", "Each row after the first changes one thing (the config's `ablation` says what: a lever switched "
                "off, or another setting tried); ± is the spread over training seeds (population std)."]
    return "\n".join(out) + "\n"
