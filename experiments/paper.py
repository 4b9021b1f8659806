"""The paper's experiments, end to end: ``audible-shapes experiment NAME [--config small|full|PATH] [-o DIR]``.

``material_recognition``
    Material from auditory (A), visual (V, one texture-less frame) and audio-visual (A+V) input,
    scenes split by seed; a table in the layout of the paper's Figure 7a and a confusion matrix
    per modality.
``shape_attributes``
    The nine shape attributes from A, V and A+V; per-attribute accuracy and their mean in the
    layout of the paper's Table 1.
``transfer_real``
    conv5/6/7 of the synthetic-trained audio network against MFCC and random-weights features,
    with a linear SVM on the real FluidR3 benchmark (the paper's Figures 8-9).  ``repeats`` repeats the
    grouped folds; ``training_seeds`` trains the network once per seed (the first into
    ``runs/audio``, the others into ``runs/audio_seed<S>``) and adds a table of each layer's accuracy
    per seed, with the same folds and the same random-weights baseline.
``attribute_transfer``
    The paper's Table 2 (Sec. 7.2): the nine attributes from audio and from rendered silhouettes of
    single-object clips, evaluated with no fine-tuning on videos whose silhouettes come from OpenCV
    background subtraction (``audible-shapes evaluate``).  No real video with attributes is offline, so the
    videos are stand-ins (:mod:`recordings.standin`: the same physics, another look), built into
    ``<out>/standin/``; the table puts the paper's Physics 101 rows beside them.

Configs live in ``configs/experiments/<name>_{small,full}.yaml``: ``small`` runs on 2 CPU cores in
minutes (short on-the-fly training runs: the numbers are far below the paper's), ``full`` is sized
for a GPU machine (the paper's scale).  Each run writes ``results.md``, ``results.json``, the
plots and ``command.txt`` (the exact command) into ``experiments/results/<name>/`` (or ``-o``);
the training runs go to ``<out>/runs/<modality>/`` (not meant for version control).
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import sys
import time
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from synth.geometry.attributes import ATTRIBUTE_NAMES
from synth.config import CONFIG_DIR, bundled_config_path, from_mapping, load_yaml
from synth.errors import ConfigError

from .runs import ATTRIBUTE_HEADERS, MODALITY_LABELS, write_run_folder

__all__ = ["ExperimentConfig", "load_experiment_config", "run_experiment", "EXPERIMENTS", "PAPER", "RESULTS_DIR",
           "register"]

EXPERIMENTS = ("material_recognition", "shape_attributes", "transfer_real", "attribute_transfer")
EXPERIMENT_DIR = CONFIG_DIR / "experiments"
RESULTS_DIR = Path(__file__).resolve().parent / "results"
#: The paper's Sound-20K numbers (Figure 7a; Table 1), in %.
PAPER = {
    "material_recognition": {"chance": 14.3, "audio": 65.6, "visual": 46.2, "av": 68.5},
    "shape_attributes": {
        "audio": dict(zip(ATTRIBUTE_NAMES, (78.1, 77.9, 69.9, 72.2, 78.8, 86.9, 77.8, 69.7, 73.2)), mean=76.1),
        "visual": dict(zip(ATTRIBUTE_NAMES, (86.5, 86.3, 78.1, 71.4, 78.7, 87.1, 75.3, 72.2, 78.9)), mean=79.4),
        "av": dict(zip(ATTRIBUTE_NAMES, (86.9, 86.9, 81.1, 80.6, 84.0, 90.8, 84.7, 79.0, 81.4)), mean=83.9),
    },
}
#: The paper's Table 2 (Sec. 7.2): models trained on single-object Sound-20K clips (audio; silhouettes),
#: evaluated on Physics 101's falling videos with no fine-tuning, in %.
PAPER_TABLE2 = {
    "audio": dict(zip(ATTRIBUTE_NAMES, (48.1, 50.0, 53.9, 86.5, 78.9, 83.7, 31.7, 41.8, 79.8)), mean=61.6),
    "visual": dict(zip(ATTRIBUTE_NAMES, (70.2, 69.2, 58.7, 43.3, 38.5, 61.5, 42.3, 71.2, 63.5)), mean=57.6),
}


@dataclasses.dataclass(frozen=True)
class ExperimentConfig:
    """One experiment: which training config, which modalities, and (transfer_real) the real benchmark."""

    name: str
    experiment: str
    train_config: str
    modalities: tuple[str, ...] = ("audio", "visual", "av")
    overrides: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    folds: int = 5
    repeats: int = 10
    training_seeds: tuple[int, ...] = (0,)
    layers: tuple[str, ...] = ("conv5", "conv6", "conv7")
    baselines: tuple[str, ...] = ("mfcc", "random")
    description: str = ""
    # transfer_real beyond FluidR3 (experiments/transfer_study.py): which benchmarks, protocols and classes,
    # the probe's pooling, and the ablation's variants
    benchmarks: tuple[str, ...] = ("fluidr3",)
    realbench_protocols: tuple[str, ...] = ("grouped", "leave-one-source-out")
    realbench_classes: tuple[str, ...] | None = None
    realbench_dir: str | None = None
    s2r_classes: tuple[str, ...] = ("metal", "wood")
    s2r_clips: int = 600
    time_pooling: str | None = None
    ablation: tuple[Mapping[str, Any], ...] = ()
    # attribute_transfer: the stand-in videos (recordings/standin.py) the models are evaluated on
    standin_clips: int = 40
    standin_seed: int = 1001
    standin_dataset: str | None = None
    standin_look: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    # the clips generated once, audio only, into ``folder`` (default OUT/data; resumable, and shared by the
    # experiments that name the same folder), and trained on from there: {dataset, n_clips, seed, workers, folder}
    generate: Mapping[str, Any] | None = None

    def __post_init__(self) -> None:
        owner = f"ExperimentConfig '{self.name}'"
        if self.generate is not None:
            known = {"dataset", "n_clips", "seed", "workers", "folder"}
            if not isinstance(self.generate, Mapping) or "dataset" not in self.generate or set(self.generate) - known:
                raise ConfigError(f"'generate' of {owner} must be a mapping with 'dataset' and optional 'n_clips', "
                                  f"'seed', 'workers', 'folder'; got {self.generate!r}")
            for key in ("n_clips", "seed", "workers"):
                value = self.generate.get(key)
                if value is not None and (isinstance(value, bool) or not isinstance(value, int)
                                          or value < (0 if key == "seed" else 1)):
                    raise ConfigError(f"'generate.{key}' of {owner} must be an integer >= "
                                      f"{0 if key == 'seed' else 1}; got {value!r}")
            if self.experiment not in ("material_recognition", "shape_attributes") or set(self.modalities) != {"audio"}:
                raise ConfigError(f"'generate' of {owner}: generated folders are audio only, for material_recognition "
                                  f"and shape_attributes with modalities [audio]")
            object.__setattr__(self, "generate", dict(self.generate))
        if self.experiment not in EXPERIMENTS:
            raise ConfigError(f"'experiment' of {owner} must be one of {EXPERIMENTS}; got {self.experiment!r}")
        modalities = tuple(self.modalities)
        bad = [m for m in modalities if m not in MODALITY_LABELS]
        if not modalities or bad:
            raise ConfigError(f"'modalities' of {owner} must be a non-empty list of audio, visual, av; got {self.modalities!r}")
        if self.experiment == "transfer_real" and modalities != ("audio",):
            raise ConfigError(f"'modalities' of {owner}: transfer_real trains the audio stream only; use [audio]")
        object.__setattr__(self, "modalities", modalities)
        if not isinstance(self.overrides, Mapping):
            raise ConfigError(f"'overrides' of {owner} must be a mapping of training-config keys; got {self.overrides!r}")
        object.__setattr__(self, "overrides", dict(self.overrides))
        object.__setattr__(self, "layers", tuple(self.layers))
        object.__setattr__(self, "baselines", tuple(self.baselines))
        if not (isinstance(self.folds, int) and self.folds >= 2):
            raise ConfigError(f"'folds' of {owner} must be an integer >= 2; got {self.folds!r}")
        if not (isinstance(self.repeats, int) and self.repeats >= 1):
            raise ConfigError(f"'repeats' of {owner} must be an integer >= 1; got {self.repeats!r}")
        seeds = tuple(self.training_seeds) if isinstance(self.training_seeds, (list, tuple)) else ()
        if not seeds or not all(isinstance(x, int) and not isinstance(x, bool) for x in seeds) or len(set(seeds)) != len(seeds):
            raise ConfigError(f"'training_seeds' of {owner} must be a non-empty list of distinct integers; "
                              f"got {self.training_seeds!r}")
        if len(seeds) > 1 and self.experiment != "transfer_real":
            raise ConfigError(f"'training_seeds' of {owner}: several seeds are supported for transfer_real only")
        object.__setattr__(self, "training_seeds", seeds)
        if not (isinstance(self.standin_clips, int) and not isinstance(self.standin_clips, bool)
                and self.standin_clips >= 2):
            raise ConfigError(f"'standin_clips' of {owner} must be an integer >= 2; got {self.standin_clips!r}")
        if not isinstance(self.standin_look, Mapping):
            raise ConfigError(f"'standin_look' of {owner} must be a mapping of StandinLook fields; "
                              f"got {self.standin_look!r}")
        self.look()  # checks its fields
        self._check_study(owner)

    def look(self):
        """The stand-in videos' look (:class:`recordings.standin.StandinLook`)."""
        from recordings.standin import StandinLook

        fields = {f.name for f in dataclasses.fields(StandinLook)}
        unknown = sorted(set(self.standin_look) - fields)
        if unknown:
            raise ConfigError(f"'standin_look' of ExperimentConfig '{self.name}': unknown field(s) {unknown}; "
                              f"known: {sorted(fields)}")
        try:
            return StandinLook(**{k: tuple(v) if isinstance(v, list) else v for k, v in self.standin_look.items()})
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"'standin_look' of ExperimentConfig '{self.name}': {exc}") from None

    def _check_study(self, owner: str) -> None:
        from av_models.probing import PROTOCOLS

        from .transfer_study import BENCHMARKS

        benchmarks = tuple(self.benchmarks) if isinstance(self.benchmarks, (list, tuple)) else ()
        if not benchmarks or any(b not in BENCHMARKS for b in benchmarks) or len(set(benchmarks)) != len(benchmarks):
            raise ConfigError(f"'benchmarks' of {owner} must be a list of distinct {', '.join(BENCHMARKS)}; "
                              f"got {self.benchmarks!r}")
        if benchmarks != ("fluidr3",) and self.experiment != "transfer_real":
            raise ConfigError(f"'benchmarks' of {owner}: only transfer_real evaluates on real benchmarks")
        object.__setattr__(self, "benchmarks", benchmarks)
        protocols = tuple(self.realbench_protocols)
        bad = [p for p in protocols if p not in PROTOCOLS or p == "synthetic-to-real"]
        if not protocols or bad:
            raise ConfigError(f"'realbench_protocols' of {owner} must list grouped and/or leave-one-source-out "
                              f"(synthetic to real is the benchmark synthetic_to_real); got {self.realbench_protocols!r}")
        object.__setattr__(self, "realbench_protocols", protocols)
        for name in ("realbench_classes", "s2r_classes"):
            value = getattr(self, name)
            if value is not None:
                if isinstance(value, str) or len(value) < 2 or not all(isinstance(v, str) for v in value):
                    raise ConfigError(f"'{name}' of {owner} must be a list of at least two class names; got {value!r}")
                object.__setattr__(self, name, tuple(value))
        if not (isinstance(self.s2r_clips, int) and self.s2r_clips >= 20):
            raise ConfigError(f"'s2r_clips' of {owner} must be an integer >= 20; got {self.s2r_clips!r}")
        ablation = tuple(self.ablation or ())
        names = []
        for k, variant in enumerate(ablation):
            if not isinstance(variant, Mapping) or "name" not in variant or set(variant) - {"name", "overrides",
                                                                                           "time_pooling"}:
                raise ConfigError(f"'ablation[{k}]' of {owner} must be a mapping with 'name' and optional "
                                  f"'overrides' (training-config keys) and 'time_pooling'; got {variant!r}")
            names.append(str(variant["name"]))
        if len(set(names)) != len(names):
            raise ConfigError(f"'ablation' of {owner}: variant names must be distinct; got {names}")
        if ablation and benchmarks == ("fluidr3",):
            raise ConfigError(f"'ablation' of {owner}: needs 'benchmarks' beyond [fluidr3] (the study's tables)")
        object.__setattr__(self, "ablation", ablation)


def load_experiment_config(experiment: str, config: str | Path = "small") -> ExperimentConfig:
    """``configs/experiments/<experiment>_<config>.yaml``, or a YAML path."""
    if experiment not in EXPERIMENTS:
        raise ConfigError(f"unknown experiment {experiment!r}; choose one of {', '.join(EXPERIMENTS)}")
    candidate = Path(config)
    path = candidate if candidate.is_file() else bundled_config_path(f"{experiment}_{config}", EXPERIMENT_DIR,
                                                                     "experiment config")
    data = load_yaml(path) or {}
    extra = {} if isinstance(data, dict) and "name" in data else {"name": path.stem}
    loaded = from_mapping(ExperimentConfig, data, path=path.stem, extra=extra)
    if loaded.experiment != experiment:
        raise ConfigError(f"{path}: it is a config of {loaded.experiment!r}, not {experiment!r}")
    return loaded


def _train(config: ExperimentConfig, modality: str, runs: Path, show_progress: bool, seed: int | None = None,
           data_folder: Path | None = None) -> dict:
    """One training run.  With ``data_folder`` (a generated folder) it trains from there and resumes: a finished
    run is read back, an interrupted one continues from its ``last.pt``; otherwise it starts afresh."""
    from .train import load_train_config, train

    task = "attributes" if config.experiment in ("shape_attributes", "attribute_transfer") else "material"
    overrides = {"modality": modality, "task": task, **config.overrides}
    if data_folder is not None:
        overrides.update({"data.source": "folder", "data.folder": str(data_folder)})
    first = config.training_seeds[0]
    seed = first if seed is None else seed
    if config.training_seeds != (0,):  # the default keeps the training config's own seed
        overrides["seed"] = seed
    train_config = load_train_config(config.train_config, **overrides)
    run_dir = runs / (modality if seed == first else f"{modality}_seed{seed}")
    if data_folder is not None:
        if (run_dir / "metrics.json").is_file() and (run_dir / "checkpoint.pt").is_file():
            return json.loads((run_dir / "metrics.json").read_text())
        if (run_dir / "last.pt").is_file():
            return train(train_config, run_dir, resume=True, show_progress=show_progress)
    if run_dir.exists():
        shutil.rmtree(run_dir)
    return train(train_config, run_dir, show_progress=show_progress)


def _generated_folder(config: ExperimentConfig, out: Path, show_progress: bool) -> Path | None:
    """``config.generate``'s clips, audio only, in its ``folder`` (default ``out / 'data'``; generated once, a rerun
    finishes it)."""
    if config.generate is None:
        return None
    from synth.dataset.generate import generate_dataset, load_dataset_config

    spec = config.generate
    dataset = load_dataset_config(spec["dataset"])
    folder = Path(spec["folder"]) if spec.get("folder") else out / "data"
    generate_dataset(dataset, folder, n_clips=spec.get("n_clips") or dataset.n_clips, seed=spec.get("seed", 0),
                     workers=spec.get("workers", 2), video=False, resume=True, progress=show_progress)
    return folder


def _pct(value: float | None) -> str:
    return "–" if value is None or value != value else f"{100 * value:.1f}"


def _material_markdown(config, metrics: dict[str, dict]) -> str:
    paper = PAPER["material_recognition"]
    mods = config.modalities
    lines = ["| | Chance | " + " | ".join(MODALITY_LABELS[m] for m in mods) + " |",
             "|---|---:|" + "---:|" * len(mods),
             "| Paper (Sound-20K) | 14.3 | " + " | ".join(f"{paper[m]:.1f}" for m in mods) + " |",
             "| Measured | " + _pct(next(iter(metrics.values()))["chance"]) + " | "
             + " | ".join(_pct(metrics[m]["accuracy"]) for m in mods) + " |",
             "| Majority class (measured) | " + _pct(next(iter(metrics.values()))["majority"]) + " | "
             + " | ".join("" for _ in mods) + " |"]
    return "\n".join(lines)


def _attribute_markdown(config, metrics: dict[str, dict]) -> str:
    lines = ["| Data | Input | " + " | ".join(ATTRIBUTE_HEADERS) + " | Avg |", "|---|---|" + "---:|" * 10]
    for m in config.modalities:
        paper = PAPER["shape_attributes"][m]
        lines.append(f"| Paper (Sound-20K) | {MODALITY_LABELS[m]} | "
                     + " | ".join(f"{paper[a]:.1f}" for a in ATTRIBUTE_NAMES) + f" | {paper['mean']:.1f} |")
    for m in config.modalities:
        report = metrics[m]["report"]
        per = report["accuracy_per_attribute"]
        lines.append(f"| Measured | {MODALITY_LABELS[m]} | " + " | ".join(_pct(per[a]) for a in ATTRIBUTE_NAMES)
                     + f" | {_pct(report['mean_per_attribute'])} |")
    first = metrics[config.modalities[0]]["report"]
    lines.append("| Majority (measured) | | " + " | ".join(_pct(first["majority_per_attribute"][a]) for a in ATTRIBUTE_NAMES)
                 + f" | {_pct(first['majority'])} |")
    return "\n".join(lines)


def _seed_sweep(config: ExperimentConfig, first_report: dict, fluidr3: Path, runs: Path, show_progress: bool) -> dict:
    """transfer_real for every training seed after the first: the same folds and random network, the network's
    layers only (the baselines do not depend on the training); a table of the layers' accuracy per seed."""
    from av_models.probing import paired_comparisons

    from .probe import run_transfer

    per_seed = {config.training_seeds[0]: first_report["results"]}
    for seed in config.training_seeds[1:]:
        _train(config, "audio", runs, show_progress, seed=seed)
        report = run_transfer(fluidr3 / "manifest.csv", checkpoint=runs / f"audio_seed{seed}" / "checkpoint.pt",
                              layers=config.layers, baselines=(), n_splits=config.folds, repeats=config.repeats,
                              progress=show_progress)
        per_seed[seed] = report["results"]
    baselines = {k: v for k, v in first_report["results"].items() if k not in config.layers}
    comparisons = {seed: {(c["feature"], c["against"]): c for c in paired_comparisons({**baselines, **results}, config.layers)}
                   for seed, results in per_seed.items()}
    seeds = list(per_seed)
    lines = ["", f"Across {len(seeds)} training seeds ({', '.join(map(str, seeds))}; same folds, same random network):", "",
             "| Feature | " + " | ".join(f"seed {s} (%)" for s in seeds) + " | Mean ± std over seeds (%) | "
             "Mean difference to random weights (points) |",
             "|---|" + "---:|" * (len(seeds) + 2)]
    summary = {}
    for layer in config.layers:
        accuracy = np.array([per_seed[s][layer]["accuracy"] for s in seeds])
        against = [comparisons[s].get((layer, f"random_{layer}")) for s in seeds]
        difference = [c["mean_difference"] for c in against if c is not None]
        summary[layer] = {"accuracy_per_seed": dict(zip(map(str, seeds), accuracy.tolist())),
                          "mean": float(accuracy.mean()), "std": float(accuracy.std(ddof=0)),
                          "difference_to_random_per_seed": difference}
        lines.append(f"| {layer} | " + " | ".join(f"{100 * a:.1f}" for a in accuracy)
                     + f" | {100 * accuracy.mean():.1f} ± {100 * accuracy.std(ddof=0):.1f} | "
                     + (" / ".join(f"{100 * d:+.1f}" for d in difference) if difference else "–") + " |")
    return {"markdown": "\n".join(lines) + "\n", "json": summary}


def run_experiment(config: ExperimentConfig, out_dir: str | Path | None = None, *, command: str | None = None,
                   show_progress: bool = True) -> dict[str, Any]:
    """Run ``config`` and write its results (see the module docstring); returns what ``results.json`` holds."""
    from synth.cache import atomic_write_bytes

    out = Path(out_dir) if out_dir is not None else RESULTS_DIR / config.experiment
    out.mkdir(parents=True, exist_ok=True)
    runs = out / "runs"
    t0 = time.perf_counter()
    if config.benchmarks != ("fluidr3",):
        return _run_study(config, out, command=command, show_progress=show_progress, t0=t0)
    if config.experiment == "attribute_transfer":
        return _run_attribute_transfer(config, out, command=command, show_progress=show_progress, t0=t0)
    folder = _generated_folder(config, out, show_progress)
    metrics = {m: _train(config, m, runs, show_progress, data_folder=folder) for m in config.modalities}
    plots = []
    for m in config.modalities:
        for name in ("confusion.png", "attributes.png", "curves.png"):
            source = runs / m / name
            if source.is_file():
                target = out / f"{m}_{name}"
                atomic_write_bytes(target, source.read_bytes())
                plots.append(target.name)
    result: dict[str, Any] = {
        "experiment": config.experiment, "config": config.name, "description": config.description,
        "modalities": list(config.modalities),
        "measured": {m: {k: metrics[m][k] for k in ("accuracy", "chance", "majority", "n_train", "n_test", "seconds",
                                                     "materials", "epochs")} for m in config.modalities},
        "paper": PAPER.get(config.experiment),
        "plots": plots,
    }
    if config.experiment == "material_recognition":
        table = _material_markdown(config, metrics)
    elif config.experiment == "shape_attributes":
        table = _attribute_markdown(config, metrics)
        for m in config.modalities:
            result["measured"][m]["accuracy_per_attribute"] = metrics[m]["report"]["accuracy_per_attribute"]
            result["measured"][m]["majority_per_attribute"] = metrics[m]["report"]["majority_per_attribute"]
    else:
        from recordings.realdata import fluidr3_benchmark

        from .probe import format_markdown, run_transfer, write_report

        fluidr3 = out / "fluidr3"
        if not (fluidr3 / "manifest.csv").is_file():
            fluidr3_benchmark(fluidr3)
        report = run_transfer(fluidr3 / "manifest.csv", checkpoint=runs / "audio" / "checkpoint.pt",
                              layers=config.layers, baselines=config.baselines, n_splits=config.folds,
                              repeats=config.repeats, progress=show_progress)
        transfer_dir = out / "transfer"
        write_report(report, transfer_dir)
        table = format_markdown(report)
        result["transfer"] = {"n_clips": report["n_clips"], "classes": report["classes"], "chance": report["chance"],
                              "results": {k: {"accuracy": v["accuracy"], "std": v["std"]}
                                          for k, v in report["results"].items()},
                              "comparisons": report["comparisons"], "folds": report["folds"]["description"]}
        for png in sorted(transfer_dir.glob("confusion_*.png")):
            atomic_write_bytes(out / png.name, png.read_bytes())
            plots.append(png.name)
        if len(config.training_seeds) > 1:
            seeds_table = _seed_sweep(config, report, fluidr3, runs, show_progress)
            result["transfer"]["training_seeds"] = seeds_table["json"]
            table += "\n" + seeds_table["markdown"]
    trained = "; ".join(f"{MODALITY_LABELS[m]}: {metrics[m]['n_train']} training / {metrics[m]['n_test']} held-out "
                        f"clips, {metrics[m]['epochs']} epochs" for m in config.modalities)
    return _finish_run(config, out, result, table=table, training=f"Training: `{config.train_config}` ({trained}).",
                       command=command, t0=t0)


def _finish_run(config: ExperimentConfig, out: Path, result: dict[str, Any], *, table: str, training: str,
                command: str | None, t0: float) -> dict[str, Any]:
    """Write a run's folder: ``results.md`` (title, description, ``table``, ``training`` and the time, the
    command, ``result["plots"]``), ``results.json`` and ``command.txt``; returns ``result`` with its time and
    table."""
    result["duration_s"] = time.perf_counter() - t0
    result["table"] = table
    command = command or f"audible-shapes experiment {config.experiment} --config {config.name}"
    markdown = (f"# {config.experiment} ({config.name})\n\n{config.description}\n\n{table}\n\n"
                f"{training} Measured in {result['duration_s'] / 60:.1f} min.\n\n"
                f"Command: `{command}`\n\n" + "".join(f"![{p}]({p})\n" for p in result["plots"]))
    write_run_folder(out, markdown=markdown, result=result, command=command)
    return result


def _run_study(config: ExperimentConfig, out: Path, *, command: str | None, show_progress: bool, t0: float) -> dict:
    """transfer_real on several benchmarks, seeds and ablation variants (:mod:`experiments.transfer_study`)."""
    from .transfer_study import run_transfer_study

    study = run_transfer_study(config, out, show_progress=show_progress)
    command = command or f"audible-shapes experiment {config.experiment} --config {config.name}"
    result: dict[str, Any] = {"experiment": config.experiment, "config": config.name,
                              "description": config.description, "modalities": ["audio"], "plots": [],
                              "transfer": study["json"], "table": study["markdown"],
                              "duration_s": time.perf_counter() - t0}
    seeds = ", ".join(map(str, config.training_seeds))
    markdown = (f"# {config.experiment} ({config.name})\n\n{config.description}\n\n"
                f"Training: `{config.train_config}` with seeds {seeds}"
                + (f" and the overrides {dict(config.overrides)}" if config.overrides else "")
                + f". Measured in {result['duration_s'] / 60:.1f} min (resumed runs count only what they redid).\n\n"
                f"{study['markdown']}\nCommand: `{command}`\n")
    write_run_folder(out, markdown=markdown, result=result, command=command)
    return result


def _transfer_markdown(config, synthetic: dict[str, dict], evaluated: dict[str, dict]) -> str:
    lines = ["| Data | Input | " + " | ".join(ATTRIBUTE_HEADERS) + " | Avg |", "|---|---|" + "---:|" * 10]
    for m in config.modalities:
        paper = PAPER_TABLE2.get(m)
        if paper is not None:
            lines.append(f"| Paper (Physics 101, falling) | {MODALITY_LABELS[m]} | "
                         + " | ".join(f"{paper[a]:.1f}" for a in ATTRIBUTE_NAMES) + f" | {paper['mean']:.1f} |")
    for m in config.modalities:
        report = evaluated[m]["report"]
        per = report["accuracy_per_attribute"]
        lines.append(f"| Measured (stand-in videos) | {MODALITY_LABELS[m]} | "
                     + " | ".join(_pct(per[a]) for a in ATTRIBUTE_NAMES) + f" | {_pct(report['mean_per_attribute'])} |")
    first = evaluated[config.modalities[0]]["report"]
    lines.append("| Majority (stand-in videos) | | "
                 + " | ".join(_pct(first["majority_per_attribute"][a]) for a in ATTRIBUTE_NAMES)
                 + f" | {_pct(first['majority'])} |")
    for m in config.modalities:
        report = synthetic[m]["report"]
        per = report["accuracy_per_attribute"]
        lines.append(f"| Measured (held-out synthetic) | {MODALITY_LABELS[m]} | "
                     + " | ".join(_pct(per[a]) for a in ATTRIBUTE_NAMES) + f" | {_pct(report['mean_per_attribute'])} |")
    return "\n".join(lines)


def _run_attribute_transfer(config: ExperimentConfig, out: Path, *, command: str | None, show_progress: bool,
                            t0: float) -> dict:
    """Table 2: train on synthetic single-object clips (audio; silhouettes), evaluate on stand-in videos
    (silhouettes by background subtraction) with no fine-tuning."""
    from recordings.standin import build_standin_videos

    from .evaluate_cmd import evaluate_checkpoint
    from .train import load_train_config

    runs = out / "runs"
    synthetic = {m: _train(config, m, runs, show_progress) for m in config.modalities}
    recipe = config.standin_dataset or load_train_config(config.train_config, **config.overrides).data.dataset
    manifest = build_standin_videos(out / "standin", dataset=recipe, n_clips=config.standin_clips,
                                    seed=config.standin_seed, look=config.look(), progress=show_progress)
    evaluated = {m: evaluate_checkpoint(runs / m / "checkpoint.pt", manifest) for m in config.modalities}
    table = _transfer_markdown(config, synthetic, evaluated)
    look = dataclasses.asdict(config.look())
    result: dict[str, Any] = {
        "experiment": config.experiment, "config": config.name, "description": config.description,
        "modalities": list(config.modalities), "plots": [], "table": table,
        "standin": {"dataset": recipe, "n_clips": config.standin_clips, "seed": config.standin_seed, "look": look},
        "measured": {m: {"standin": {k: evaluated[m]["report"][k] for k in
                                     ("accuracy_per_attribute", "mean_per_attribute", "majority_per_attribute",
                                      "majority", "n_test_objects")},
                         "silhouettes": evaluated[m]["silhouettes"],
                         "synthetic_held_out": {k: synthetic[m]["report"][k] for k in
                                                ("accuracy_per_attribute", "mean_per_attribute")},
                         "n_train": synthetic[m]["n_train"], "epochs": synthetic[m]["epochs"],
                         "seconds": synthetic[m]["seconds"]} for m in config.modalities},
        "paper": {m: PAPER_TABLE2[m] for m in config.modalities if m in PAPER_TABLE2},
    }
    from av_models.training import plot_attributes

    for m in config.modalities:
        name = f"{m}_standin_attributes.png"
        plot_attributes(evaluated[m]["report"], out / name,
                        title=f"{MODALITY_LABELS[m]}: stand-in videos, no fine-tuning")
        result["plots"].append(name)
    trained = "; ".join(f"{MODALITY_LABELS[m]}: {synthetic[m]['n_train']} training clips, {synthetic[m]['epochs']} "
                        f"epochs" for m in config.modalities)
    training = (f"Training: `{config.train_config}` ({trained}). Evaluated with no fine-tuning on "
                f"{config.standin_clips} stand-in videos of the `{recipe}` recipe (dataset seed {config.standin_seed}; "
                f"recordings/standin.py: textured objects, a noise backdrop, camera shake, another light, sensor "
                f"noise, H.264, the audio through the `{look['chain']}` recording chain), silhouettes by OpenCV "
                f"background subtraction primed on each clip's clean plate. They are synthetic: not real video.")
    return _finish_run(config, out, result, table=table, training=training, command=command, t0=t0)


def _cmd_experiment(args) -> int:
    config = load_experiment_config(args.name, args.config)
    command = f"audible-shapes experiment {args.name} --config {args.config}" + (f" -o {args.output}" if args.output else "")
    result = run_experiment(config, args.output, command=command, show_progress=not args.quiet)
    print(result["table"])
    out = args.output or RESULTS_DIR / args.name
    print(f"\nwrote {out}/results.md, results.json, command.txt and {len(result['plots'])} plots "
          f"in {result['duration_s'] / 60:.1f} min", file=sys.stderr)
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("experiment", help="run one of the paper's experiments (material_recognition, "
                                                 "shape_attributes, transfer_real, attribute_transfer)")
    p.add_argument("name", choices=EXPERIMENTS)
    p.add_argument("--config", default="small", help="small (2 CPU cores, minutes), full (GPU, the paper's scale) "
                                                     "or a YAML path")
    p.add_argument("-o", "--output", default=None, help="results folder (default experiments/results/NAME)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=_cmd_experiment)
