"""Training of the two-stream networks for material and shape-attribute recognition.

The paper's recipe (Zhang et al. 2017, Sec. 6.1 and 7.1): ResNet-18 on an image and/or
SoundNet-8 on raw audio, fused by concatenation, one k-way (material) or 9-bit
(attributes) output per object slot; SGD with learning rate 0.001, momentum 0.9,
batch 16, from scratch; 95 % of the scenes for training and 5 % for testing.

A run is described by a training config (``configs/train/*.yaml``, see
:class:`TrainConfig`) and writes into its run folder:

* ``checkpoint.pt`` -- final weights and the config (:func:`av_models.checkpoint.save_checkpoint`,
  readable with ``weights_only=True``);
* ``metrics.json`` -- held-out results: ``task``, ``modality``, ``accuracy`` (mean over
  slots and, for attributes, over attributes), ``chance``, ``majority`` (the majority-class
  baseline on the same test clips), ``n_train``, ``n_test``, per-slot and per-attribute
  accuracies, the history per epoch and the run's timing;
* ``log.csv`` and ``tensorboard/`` -- metrics per epoch;
* ``confusion.png`` (material) or ``attributes.png`` (attributes), ``curves.png``;
* ``last.pt`` -- the training state after the latest epoch, for ``--resume``.

Multi-process data parallel training runs under ``torchrun`` (gloo on CPU, NCCL on GPU):
every process takes its share of the training clips, DistributedDataParallel averages the
gradients, and rank 0 writes the outputs.
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import io
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch
from torch import nn

from av_models.checkpoint import CheckpointError, save_checkpoint
from av_models.data import ClipFolder, OnTheFlyClips
from av_models.losses import masked_attribute_accuracy
from av_models.two_stream import MODALITIES, TASKS, TwoStreamNet
from synth.cache import atomic_write_bytes
from synth.dataset.clip import ATTRIBUTE_NAMES
from synth.config import CONFIG_DIR, bundled_config_path, check_range, from_mapping, load_yaml
from synth.errors import ConfigError

__all__ = ["TRAIN_CONFIG_DIR", "DataSpec", "OptimSpec", "TrainConfig", "load_train_config", "train", "TrainingError"]

TRAIN_CONFIG_DIR = CONFIG_DIR / "train"
SOURCES = ("on_the_fly", "folder")
DEVICES = ("auto", "cpu", "cuda")
SWITCHES = ("auto", "on", "off")
STATE_FORMAT = "audible-shapes-train-state"
#: Training clips per epoch whose batch statistics replace the BatchNorm running averages before evaluation.
PRECISE_BN_CLIPS = 1024


class TrainingError(ConfigError):
    """A training run cannot start or continue (bad config, device, resume mismatch)."""


@dataclasses.dataclass(frozen=True)
class DataSpec:
    """Where the clips come from and how they become samples.

    ``source``: ``on_the_fly`` (clips synthesized from the dataset config ``dataset``, clip
    ``i`` a pure function of (dataset, ``seed``, ``i``) for ``i < n_clips``) or ``folder``
    (a folder written by ``audible-shapes generate``, path ``folder``).  Either way the
    split is by scene seed (``test_fraction`` of the scenes held out).  With
    ``keep_in_memory`` (on-the-fly only) each clip is synthesized once per run and its
    tensors are reused by later epochs.
    """

    source: str = "on_the_fly"
    dataset: str = "small"
    folder: str | None = None
    n_clips: int | None = None
    seed: int = 0
    test_fraction: float = 0.05
    n_slots: int = 1
    materials: Sequence[str] | None = None
    duration_s: float | None = None
    frames_per_clip: int | None = None
    overflow: str = "truncate"
    keep_in_memory: bool = True
    num_workers: int = 0
    video_resolution: Sequence[int] | None = None
    appearance: str | None = None

    def __post_init__(self):
        owner = "TrainConfig.data"
        if self.source not in SOURCES:
            raise ConfigError(f"'source' of {owner} must be one of {SOURCES}; got {self.source!r}")
        if self.source == "folder" and not self.folder:
            raise ConfigError(f"{owner}: source 'folder' needs 'folder' (a generated dataset folder)")
        if self.n_clips is not None:
            check_range(owner, "n_clips", self.n_clips, low=1)
        check_range(owner, "test_fraction", self.test_fraction, low=0.0, high=1.0, low_inclusive=False,
                    high_inclusive=False)
        check_range(owner, "n_slots", self.n_slots, low=1, high=64)
        check_range(owner, "num_workers", self.num_workers, low=0, high=256)
        if self.duration_s is not None:
            check_range(owner, "duration_s", self.duration_s, low=0.0, low_inclusive=False)
        if self.materials is not None:
            object.__setattr__(self, "materials", tuple(self.materials))


@dataclasses.dataclass(frozen=True)
class OptimSpec:
    """SGD settings (defaults: the paper's)."""

    lr: float = 0.001
    momentum: float = 0.9
    weight_decay: float = 0.0
    batch_size: int = 16
    epochs: int = 10

    def __post_init__(self):
        owner = "TrainConfig.optim"
        check_range(owner, "lr", self.lr, low=0.0, low_inclusive=False)
        check_range(owner, "momentum", self.momentum, low=0.0, high=1.0, high_inclusive=False)
        check_range(owner, "weight_decay", self.weight_decay, low=0.0)
        check_range(owner, "batch_size", self.batch_size, low=1)
        check_range(owner, "epochs", self.epochs, low=1)


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """A training run.

    ``device``: ``auto`` (CUDA when present, else CPU), ``cpu`` or ``cuda``.  ``amp``:
    ``auto`` uses bfloat16 autocast on CUDA and none on CPU (where it does not speed up
    these convolutions); ``compile``: ``auto`` leaves ``torch.compile`` off (its compile
    time outweighs the gain on the short runs this toolkit's configs make; turn it ``on``
    for long GPU runs).  ``threads``: intra-op threads per process (default: the cores
    divided among the local processes).
    """

    name: str
    task: str = "material"
    modality: str = "av"
    description: str = ""
    seed: int = 0
    device: str = "auto"
    amp: str = "auto"
    compile: str = "auto"
    threads: int | None = None
    data: DataSpec = dataclasses.field(default_factory=DataSpec)
    optim: OptimSpec = dataclasses.field(default_factory=OptimSpec)

    def __post_init__(self):
        owner = "TrainConfig"
        if self.task not in TASKS:
            raise ConfigError(f"'task' of {owner} must be one of {TASKS}; got {self.task!r}")
        if self.modality not in MODALITIES:
            raise ConfigError(f"'modality' of {owner} must be one of {MODALITIES}; got {self.modality!r}")
        if self.device not in DEVICES:
            raise ConfigError(f"'device' of {owner} must be one of {DEVICES}; got {self.device!r}")
        for name in ("amp", "compile"):
            if getattr(self, name) not in SWITCHES:
                raise ConfigError(f"'{name}' of {owner} must be one of {SWITCHES}; got {getattr(self, name)!r}")
        if self.threads is not None:
            check_range(owner, "threads", self.threads, low=1)
        if isinstance(self.data, dict):
            object.__setattr__(self, "data", from_mapping(DataSpec, self.data, path="data"))
        if isinstance(self.optim, dict):
            object.__setattr__(self, "optim", from_mapping(OptimSpec, self.optim, path="optim"))

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        for key in ("materials", "video_resolution"):
            if d["data"][key] is not None:
                d["data"][key] = list(d["data"][key])
        return d


def load_train_config(name_or_path: str | Path, **overrides: Any) -> TrainConfig:
    """A training config by path or bundled name (``configs/train/NAME.yaml``).

    ``overrides`` replace top-level keys (``task``, ``modality``, ``device``, ``seed``) or,
    with a dotted name in a mapping (``{"optim.epochs": 3}``) passed as ``**``, nested ones.
    None values are ignored.
    """
    path = bundled_config_path(name_or_path, TRAIN_CONFIG_DIR, "training config")
    data = load_yaml(path) or {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: a training config must be a mapping")
    data = json.loads(json.dumps(data))  # a deep copy
    for key, value in overrides.items():
        if value is None:
            continue
        *parents, leaf = key.split(".")
        node = data
        for parent in parents:
            node = node.setdefault(parent, {})
            if not isinstance(node, dict):
                raise ConfigError(f"{path}: '{parent}' must be a mapping to override '{key}'")
        node[leaf] = value
    data.setdefault("name", path.stem)
    return from_mapping(TrainConfig, data, path=path.stem)


# --- distributed helpers ----------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class _Dist:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    local_world_size: int = 1

    @property
    def enabled(self) -> bool:
        return self.world_size > 1

    @property
    def main(self) -> bool:
        return self.rank == 0


def _init_distributed(device_kind: str) -> _Dist:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return _Dist()
    import torch.distributed as dist

    if not dist.is_initialized():
        dist.init_process_group(backend="nccl" if device_kind == "cuda" else "gloo")
    return _Dist(rank=dist.get_rank(), world_size=dist.get_world_size(),
                 local_rank=int(os.environ.get("LOCAL_RANK", "0")),
                 local_world_size=int(os.environ.get("LOCAL_WORLD_SIZE", str(world))))


def _all_sum(tensor: torch.Tensor, dist_info: _Dist) -> torch.Tensor:
    if dist_info.enabled:
        import torch.distributed as dist

        dist.all_reduce(tensor, op=dist.ReduceOp.SUM)
    return tensor


@torch.no_grad()
def _recalibrate_batchnorm(model: nn.Module, dataset, order: list[int], *, config: TrainConfig, device, autocast) -> None:
    """Replace the BatchNorm running statistics by exact averages over this epoch's training clips.

    With few steps per epoch and a high learning rate, the exponential running averages lag
    far behind the weights and evaluation in ``eval()`` mode becomes erratic; one forward
    pass in training mode with cumulative averaging (momentum None) fixes the statistics
    to those of the final weights ("precise BN").  The weights do not change.  At most
    :data:`PRECISE_BN_CLIPS` clips are used (the first of this epoch's order).
    """
    norms = [m for m in model.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)]
    if not norms:
        return
    momenta = [m.momentum for m in norms]
    for m in norms:
        m.reset_running_stats()
        m.momentum = None
    model.train()
    loader = torch.utils.data.DataLoader(torch.utils.data.Subset(dataset, order[:PRECISE_BN_CLIPS]),
                                         batch_size=config.optim.batch_size, shuffle=False, num_workers=0)
    for batch in loader:
        with autocast():
            model(**_model_inputs(batch, device, config.modality))
    for m, momentum in zip(norms, momenta):
        m.momentum = momentum


def _sync_buffers(model: nn.Module, dist_info: _Dist) -> None:
    """Copy rank 0's buffers (BatchNorm running statistics) to every rank, as DDP does before each
    forward; after it the replicas are identical (the parameters already are: averaged gradients)."""
    if not dist_info.enabled:
        return
    import torch.distributed as dist

    for buffer in model.buffers():
        dist.broadcast(buffer.data, src=0)


def _resolve_device(config: TrainConfig, dist_info_local_rank: int = 0) -> torch.device:
    if config.device == "cuda" or (config.device == "auto" and torch.cuda.is_available()):
        if not torch.cuda.is_available():
            raise TrainingError("device 'cuda' was asked for, but torch finds no CUDA device here; use --device cpu")
        return torch.device("cuda", dist_info_local_rank % torch.cuda.device_count())
    return torch.device("cpu")


# --- data ----------------------------------------------------------------------------------


def _dataset_config(config: TrainConfig):
    from synth.dataset.generate import load_dataset_config

    data = config.data
    overrides = {}
    if data.video_resolution is not None:
        overrides["video_resolution"] = list(data.video_resolution)
    if data.appearance is not None:
        overrides["appearance"] = data.appearance
    return load_dataset_config(data.dataset, **overrides)


def _materials(config: TrainConfig, dataset_config) -> tuple[str, ...]:
    from synth.materials import SOUND20K_MATERIALS

    if config.data.materials is not None:
        return tuple(config.data.materials)
    if dataset_config is not None:
        return tuple(dataset_config.materials)
    return tuple(SOUND20K_MATERIALS)


def _sources(config: TrainConfig):
    """(train dataset, test dataset, materials)."""
    data = config.data
    common = dict(modality=config.modality, n_slots=data.n_slots, duration_s=data.duration_s,
                  frames_per_clip=data.frames_per_clip, overflow=data.overflow)
    if data.source == "folder":
        materials = _materials(config, None)
        if not Path(data.folder).is_dir():
            raise TrainingError(f"data folder {data.folder!r} does not exist (make one with 'audible-shapes generate')")
        train_set = ClipFolder(data.folder, split="train", test_fraction=data.test_fraction, materials=materials, **common)
        test_set = ClipFolder(data.folder, split="test", test_fraction=data.test_fraction, materials=materials, **common)
        return train_set, test_set, materials
    dataset_config = _dataset_config(config)
    materials = _materials(config, dataset_config)
    n_clips = data.n_clips or dataset_config.n_clips
    kwargs = dict(seed=data.seed, n_clips=n_clips, materials=materials, test_fraction=data.test_fraction, **common)
    return (OnTheFlyClips(dataset_config, split="train", **kwargs),
            OnTheFlyClips(dataset_config, split="test", **kwargs), materials)


class _Materialized(torch.utils.data.Dataset):
    """Samples held in memory (a list)."""

    def __init__(self, samples: list[dict]):
        self.samples = samples

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, k: int) -> dict:
        return self.samples[k]


#: Samples synthesized in this process, reused by later trainings on the same clips (the paper experiments
#: train audio, visual and audio-visual models on one clip set): samples with images (modality 'visual' or
#: 'av', identical) serve all three modalities, audio-only ones serve 'audio'.  The last few sets are kept.
_SAMPLE_MEMO: dict[tuple, _Materialized] = {}
_SAMPLE_MEMO_SIZE = 4


def _sample_key(stream: OnTheFlyClips, indices: Sequence[int], with_images: bool) -> tuple:
    b = stream._builder
    return (repr(stream.config), stream.seed, stream.n_clips, b.materials, b.n_slots, b.normalize, b.duration_s,
            b.frames_per_clip, b.overflow, tuple(int(i) for i in indices), with_images)


def _synthesize(stream: OnTheFlyClips, indices: Sequence[int], *, workers: int, desc: str, show: bool) -> _Materialized:
    """Synthesize the clips ``indices`` of ``stream`` once (in ``workers`` processes), sorted by index;
    clips this process already synthesized with the same settings are reused (:data:`_SAMPLE_MEMO`)."""
    from tqdm import tqdm

    with_images = stream.modality != "audio"
    for key in (_sample_key(stream, indices, with_images), _sample_key(stream, indices, True)):
        if key in _SAMPLE_MEMO:
            return _SAMPLE_MEMO[key]
    subset = _IndexStream(stream, list(indices))
    context = "spawn" if workers > 0 and stream.modality != "audio" else None
    loader = torch.utils.data.DataLoader(subset, batch_size=None, num_workers=workers,
                                         multiprocessing_context=context)
    samples = []
    for sample in tqdm(loader, total=len(indices), desc=desc, unit="clip", disable=not _bar_wanted(show), file=sys.stderr,
                       mininterval=1.0):
        samples.append(sample)
    samples.sort(key=lambda s: s["index"])
    materialized = _Materialized(samples)
    if len(_SAMPLE_MEMO) >= _SAMPLE_MEMO_SIZE:
        del _SAMPLE_MEMO[next(iter(_SAMPLE_MEMO))]
    _SAMPLE_MEMO[_sample_key(stream, indices, with_images)] = materialized
    return materialized


class _IndexStream(torch.utils.data.IterableDataset):
    """The clips ``indices`` of an :class:`OnTheFlyClips`, dealt round-robin to the DataLoader workers."""

    def __init__(self, stream: OnTheFlyClips, indices: list[int]):
        self.stream = stream
        self.indices = indices

    def __len__(self) -> int:
        return len(self.indices)

    def __iter__(self):
        info = torch.utils.data.get_worker_info()
        worker, n_workers = (0, 1) if info is None else (info.id, info.num_workers)
        if info is not None:
            self.stream._check_fork_safe_rendering()
        for index in self.indices[worker::n_workers]:
            yield self.stream.sample(index)


def _bar_wanted(show: bool) -> bool:
    """Progress bars on a terminal only (in logs the per-epoch lines say the same)."""
    return show and sys.stderr.isatty()


def _epoch_order(n: int, seed: int, epoch: int, dist_info: _Dist) -> list[int]:
    """This process's items of an epoch: a permutation from (seed, epoch), dealt to the ranks, equal lengths."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 7919, int(epoch)]))
    order = [int(i) for i in rng.permutation(n)]
    per_rank = n // dist_info.world_size
    return order[dist_info.rank::dist_info.world_size][:per_rank]


# --- evaluation -----------------------------------------------------------------------------


def _model_inputs(batch: dict, device: torch.device, modality: str) -> dict[str, torch.Tensor]:
    inputs = {}
    if modality in ("audio", "av"):
        inputs["audio"] = batch["audio"].to(device, non_blocking=True)
    if modality in ("visual", "av"):
        inputs["image"] = batch["image"].to(device, non_blocking=True)
    return inputs


def _targets(batch: dict, task: str, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    key = "material" if task == "material" else "attributes"
    return batch[key].to(device), batch["slot_mask"].to(device)


@torch.no_grad()
def _predict(model: nn.Module, dataset, *, config: TrainConfig, device: torch.device, autocast) -> dict[str, torch.Tensor]:
    model.eval()
    loader = torch.utils.data.DataLoader(dataset, batch_size=config.optim.batch_size, shuffle=False, num_workers=0)
    logits, targets, masks = [], [], []
    for batch in loader:
        with autocast():
            out = model(**_model_inputs(batch, device, config.modality))
        target, mask = _targets(batch, config.task, device)
        logits.append(out.float().cpu())
        targets.append(target.cpu())
        masks.append(mask.cpu())
    if not logits:
        raise TrainingError("the test split holds no clips: raise data.n_clips or data.test_fraction")
    return {"logits": torch.cat(logits), "targets": torch.cat(targets), "mask": torch.cat(masks)}


def _mean(values: Sequence[float]) -> float:
    finite = [v for v in values if not math.isnan(v)]
    return float(np.mean(finite)) if finite else float("nan")


def _material_report(pred: dict, counts: np.ndarray, n_classes: int) -> dict[str, Any]:
    logits, targets, mask = pred["logits"], pred["targets"], pred["mask"]
    guess = logits.argmax(dim=-1)
    per_slot = []
    for slot in range(mask.shape[1]):
        present = mask[:, slot]
        per_slot.append(float((guess[present, slot] == targets[present, slot]).float().mean())
                        if present.any() else float("nan"))
    present = mask
    truth, predicted = targets[present].numpy(), guess[present].numpy()
    confusion = np.zeros((n_classes, n_classes), dtype=np.int64)
    np.add.at(confusion, (truth, predicted), 1)
    majority_class = int(np.argmax(counts.sum(axis=0))) if counts.sum() else 0
    majority = float(np.mean(truth == majority_class)) if len(truth) else float("nan")
    return {"accuracy": _mean(per_slot), "accuracy_per_slot": per_slot,
            "accuracy_pooled": float(np.mean(truth == predicted)) if len(truth) else float("nan"),
            "chance": 1.0 / n_classes, "majority": majority, "confusion": confusion.tolist(),
            "n_test_objects": int(len(truth))}


def _attribute_report(pred: dict, counts: np.ndarray) -> dict[str, Any]:
    logits, targets, mask = pred["logits"], pred["targets"], pred["mask"]
    per_slot = []
    for slot in range(mask.shape[1]):
        present = mask[:, slot]
        per_slot.append(float(masked_attribute_accuracy(logits[:, slot:slot + 1], targets[:, slot:slot + 1],
                                                        present[:, None]).nanmean()) if present.any() else float("nan"))
    per_attribute = masked_attribute_accuracy(logits, targets, mask).tolist()
    # counts: (n_attributes, 2) training objects with the attribute absent / present
    majority_value = counts[:, 1] > counts[:, 0]
    truth = (targets[mask] >= 0.5).numpy()
    majority_per_attribute = (truth == majority_value[None, :]).mean(axis=0) if len(truth) else np.full(len(counts), np.nan)
    return {"accuracy": _mean(per_slot), "accuracy_per_slot": per_slot,
            "accuracy_per_attribute": dict(zip(ATTRIBUTE_NAMES, per_attribute)),
            "mean_per_attribute": _mean(per_attribute), "chance": 0.5,
            "majority": float(np.mean(majority_per_attribute)),
            "majority_per_attribute": dict(zip(ATTRIBUTE_NAMES, [float(v) for v in majority_per_attribute])),
            "n_test_objects": int(len(truth))}


def _label_counts(batch: dict, task: str, n_classes: int) -> np.ndarray:
    mask = batch["slot_mask"]
    if task == "material":
        counts = np.zeros((mask.shape[1], n_classes), dtype=np.int64)
        targets = batch["material"]
        for slot in range(mask.shape[1]):
            values = targets[mask[:, slot], slot].numpy()
            np.add.at(counts[slot], values, 1)
        return counts
    present = (batch["attributes"][mask] >= 0.5).numpy()
    return np.stack([(~present).sum(axis=0), present.sum(axis=0)], axis=1).astype(np.int64)


# --- outputs -------------------------------------------------------------------------------


def _atomic_text(path: Path, text: str) -> None:
    atomic_write_bytes(path, text.encode())


def _save_figure(fig, path: Path) -> None:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110, bbox_inches="tight")
    atomic_write_bytes(path, buffer.getvalue())


def plot_confusion(confusion: Sequence[Sequence[int]], classes: Sequence[str], path: Path, *, title: str) -> Path:
    """A row-normalized confusion matrix (rows: true class) as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    matrix = np.asarray(confusion, dtype=np.float64)
    rows = matrix.sum(axis=1, keepdims=True)
    normalized = np.divide(matrix, rows, out=np.zeros_like(matrix), where=rows > 0)
    fig, ax = plt.subplots(figsize=(1.0 + 0.7 * len(classes), 0.8 + 0.6 * len(classes)))
    image = ax.imshow(normalized, vmin=0, vmax=1, cmap="Blues")
    ax.set_xticks(range(len(classes)), classes, rotation=45, ha="right")
    ax.set_yticks(range(len(classes)), classes)
    ax.set_xlabel("predicted")
    ax.set_ylabel("true")
    for i in range(len(classes)):
        for j in range(len(classes)):
            ax.text(j, i, f"{int(matrix[i, j])}", ha="center", va="center",
                    color="white" if normalized[i, j] > 0.5 else "black", fontsize=8)
    ax.set_title(title)
    fig.colorbar(image, ax=ax, fraction=0.046)
    _save_figure(fig, path)
    plt.close(fig)
    return path


def plot_attributes(report: dict, path: Path, *, title: str) -> Path:
    """Per-attribute held-out accuracy against the majority baseline, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(report["accuracy_per_attribute"])
    model = [report["accuracy_per_attribute"][n] for n in names]
    majority = [report["majority_per_attribute"][n] for n in names]
    x = np.arange(len(names))
    fig, ax = plt.subplots(figsize=(8, 3.2))
    ax.bar(x - 0.2, model, 0.4, label="model")
    ax.bar(x + 0.2, majority, 0.4, label="majority class")
    ax.set_xticks(x, names, rotation=40, ha="right")
    ax.set_ylim(0, 1)
    ax.set_ylabel("held-out accuracy")
    ax.set_title(title)
    ax.legend(loc="lower right")
    _save_figure(fig, path)
    plt.close(fig)
    return path


def plot_curves(history: list[dict], path: Path, *, title: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    epochs = [h["epoch"] for h in history]
    fig, (left, right) = plt.subplots(1, 2, figsize=(8, 3))
    left.plot(epochs, [h["train_loss"] for h in history], marker="o")
    left.set_xlabel("epoch")
    left.set_ylabel("training loss")
    right.plot(epochs, [h["train_accuracy"] for h in history], marker="o", label="train")
    right.plot(epochs, [h["test_accuracy"] for h in history], marker="o", label="held out")
    right.axhline(history[-1]["chance"], color="grey", linestyle=":", label="chance")
    right.axhline(history[-1]["majority"], color="grey", linestyle="--", label="majority class")
    right.set_xlabel("epoch")
    right.set_ylabel("accuracy")
    right.set_ylim(0, 1)
    right.legend(fontsize=7)
    fig.suptitle(title)
    _save_figure(fig, path)
    plt.close(fig)
    return path


CSV_FIELDS = ("epoch", "train_loss", "train_accuracy", "test_accuracy", "chance", "majority", "lr", "epoch_s", "elapsed_s")


def _write_csv(path: Path, history: list[dict]) -> None:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=CSV_FIELDS, extrasaction="ignore")
    writer.writeheader()
    for row in history:
        writer.writerow({k: (f"{row[k]:.6g}" if isinstance(row[k], float) else row[k]) for k in CSV_FIELDS})
    _atomic_text(path, buffer.getvalue())


def weights_digest(model: nn.Module) -> str:
    """sha256 over the model's parameters and buffers (names and bytes), for replica checks."""
    digest = hashlib.sha256()
    for name, tensor in sorted(model.state_dict().items()):
        digest.update(name.encode())
        digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    return digest.hexdigest()


# --- the run -------------------------------------------------------------------------------


def _build_model(config: TrainConfig, n_classes: int) -> TwoStreamNet:
    torch.manual_seed(config.seed)
    kwargs = dict(modality=config.modality, task=config.task, n_slots=config.data.n_slots)
    if config.task == "material":
        kwargs["n_classes"] = n_classes
    return TwoStreamNet(**kwargs)


def _state_payload(model, optimizer, epoch, history, counts, config) -> bytes:
    buffer = io.BytesIO()
    torch.save({"format": STATE_FORMAT, "epoch": int(epoch), "model": model.state_dict(),
                "optimizer": optimizer.state_dict(), "history": history, "label_counts": torch.from_numpy(counts),
                "config": config.to_dict()}, buffer)
    return buffer.getvalue()


def _comparable(config_dict: dict) -> dict:
    d = json.loads(json.dumps(config_dict))
    d["optim"].pop("epochs", None)  # a resumed run may train longer
    d.pop("device", None)
    d["data"].pop("num_workers", None)
    return d


def _read_state(path: Path, config: TrainConfig) -> dict:
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise CheckpointError(f"cannot resume: {path} is not a readable training state ({exc})") from None
    if not isinstance(state, dict) or state.get("format") != STATE_FORMAT:
        raise CheckpointError(f"cannot resume: {path} is not a training state written by 'audible-shapes train'")
    saved, now = _comparable(state["config"]), _comparable(config.to_dict())
    if saved != now:
        changed = sorted(_diff_keys(saved, now))
        raise TrainingError(f"cannot resume from {path}: the config differs in {', '.join(changed)}; "
                            "use another --out folder or the same config")
    return state


def _diff_keys(a: dict, b: dict, prefix: str = "") -> list[str]:
    keys = []
    for key in sorted(set(a) | set(b)):
        if isinstance(a.get(key), dict) and isinstance(b.get(key), dict):
            keys += _diff_keys(a[key], b[key], f"{prefix}{key}.")
        elif a.get(key) != b.get(key):
            keys.append(prefix + key)
    return keys


def train(config: TrainConfig, out_dir: str | Path, *, resume: bool = False, show_progress: bool = True) -> dict[str, Any]:
    """Train ``config``, write the run folder ``out_dir`` (see the module docstring), return the metrics."""
    import contextlib

    out = Path(out_dir)
    start_time = time.perf_counter()
    device_kind = "cuda" if (config.device == "cuda" or (config.device == "auto" and torch.cuda.is_available())) else "cpu"
    dist_info = _init_distributed(device_kind)
    device = _resolve_device(config, dist_info.local_rank)
    show = show_progress and dist_info.main
    threads = config.threads or max(1, (os.cpu_count() or 1) // dist_info.local_world_size)
    torch.set_num_threads(threads)
    use_amp = config.amp == "on" or (config.amp == "auto" and device.type == "cuda")
    if use_amp and device.type != "cuda":
        raise TrainingError("amp 'on' needs a CUDA device (bfloat16 autocast on CPU does not help these models)")

    def autocast():
        return torch.autocast("cuda", dtype=torch.bfloat16) if use_amp else contextlib.nullcontext()

    train_source, test_source, materials = _sources(config)
    n_classes = len(materials)
    if config.task == "material" and n_classes < 2:
        raise TrainingError(f"material recognition needs at least two materials; got {list(materials)}")
    if isinstance(train_source, OnTheFlyClips) and config.data.keep_in_memory:
        per_rank = len(train_source) // dist_info.world_size
        mine = train_source.indices()[dist_info.rank::dist_info.world_size][:per_rank]
        train_set = _synthesize(train_source, mine, workers=config.data.num_workers, desc="synthesizing training clips",
                                show=show)
        test_set = _synthesize(test_source, test_source.indices(), workers=config.data.num_workers,
                               desc="synthesizing test clips", show=show)
        sharded = True
    else:
        train_set, test_set, sharded = train_source, test_source, False
    n_train = len(train_source)
    n_test = len(test_set)
    if n_train == 0 or n_test == 0:
        raise TrainingError(f"split gives {n_train} training and {n_test} test clips: raise data.n_clips "
                            f"or change data.test_fraction ({config.data.test_fraction})")

    model = _build_model(config, n_classes).to(device)
    optimizer = torch.optim.SGD(model.parameters(), lr=config.optim.lr, momentum=config.optim.momentum,
                                weight_decay=config.optim.weight_decay)
    history: list[dict] = []
    counts = None
    first_epoch = 0
    state_path = out / "last.pt"
    if resume:
        if not state_path.is_file():
            raise TrainingError(f"cannot resume: {state_path} does not exist (no earlier run in {out})")
        state = _read_state(state_path, config)
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        history = list(state["history"])
        counts = state["label_counts"].numpy()
        first_epoch = int(state["epoch"])
    elif dist_info.main and state_path.exists():
        raise TrainingError(f"{out} already holds a run (last.pt): pass --resume to continue it, or use another --out")

    net: nn.Module = model
    if dist_info.enabled:
        net = nn.parallel.DistributedDataParallel(model, device_ids=[device.index] if device.type == "cuda" else None)
    if config.compile == "on":
        net = torch.compile(net)

    writer = None
    if dist_info.main:
        out.mkdir(parents=True, exist_ok=True)
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(log_dir=str(out / "tensorboard"), purge_step=first_epoch + 1 if resume else None)

    from tqdm import tqdm

    report: dict[str, Any] = history[-1]["report"] if history else {}
    for epoch in range(first_epoch, config.optim.epochs):
        epoch_start = time.perf_counter()
        net.train()
        if sharded:
            order = _epoch_order(len(train_set), config.seed, epoch, _Dist())  # each rank holds its own shard
        else:
            order = _epoch_order(len(train_set), config.seed, epoch, dist_info)
        loader = torch.utils.data.DataLoader(torch.utils.data.Subset(train_set, order),
                                             batch_size=config.optim.batch_size, shuffle=False,
                                             num_workers=0 if sharded else config.data.num_workers,
                                             multiprocessing_context=("spawn" if config.modality != "audio"
                                                                      and not sharded and config.data.num_workers else None))
        epoch_counts = None
        loss_sum = torch.zeros(3, dtype=torch.float64)  # loss * objects, correct objects (material), objects
        bar = tqdm(loader, desc=f"epoch {epoch + 1}/{config.optim.epochs}", unit="batch", disable=not _bar_wanted(show),
                   file=sys.stderr, mininterval=1.0)
        for batch in bar:
            target, mask = _targets(batch, config.task, device)
            with autocast():
                logits = net(**_model_inputs(batch, device, config.modality))
                loss = model.loss(logits.float(), target, mask)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            n_objects = int(mask.sum())
            with torch.no_grad():
                if config.task == "material":
                    correct = float((logits.argmax(-1)[mask] == target[mask]).sum())
                    denominator = n_objects
                else:
                    correct = float(((logits[mask] >= 0) == (target[mask] >= 0.5)).float().sum())
                    denominator = n_objects * logits.shape[-1]
            loss_sum += torch.tensor([float(loss) * n_objects, correct, denominator], dtype=torch.float64)
            if counts is None:
                batch_counts = _label_counts(batch, config.task, n_classes)
                epoch_counts = batch_counts if epoch_counts is None else epoch_counts + batch_counts
            bar.set_postfix(loss=f"{float(loss):.3f}")
        bar.close()
        totals = _all_sum(loss_sum.clone(), dist_info)
        if counts is None:
            counts = _all_sum(torch.from_numpy(epoch_counts), dist_info).numpy()
        _recalibrate_batchnorm(model, train_set, order, config=config, device=device, autocast=autocast)
        _sync_buffers(model, dist_info)
        pred = _predict(model, test_set, config=config, device=device, autocast=autocast)
        report = (_material_report(pred, counts, n_classes) if config.task == "material"
                  else _attribute_report(pred, counts))
        objects_seen = float(totals[2]) if config.task == "material" else float(totals[2]) / model.n_outputs
        row = {
            "epoch": epoch + 1,
            "train_loss": float(totals[0]) / max(objects_seen, 1.0),
            "train_accuracy": float(totals[1]) / max(float(totals[2]), 1.0),
            "test_accuracy": report["accuracy"],
            "chance": report["chance"],
            "majority": report["majority"],
            "lr": config.optim.lr,
            "epoch_s": time.perf_counter() - epoch_start,
            "elapsed_s": time.perf_counter() - start_time,
            "report": report,
        }
        history.append(row)
        if dist_info.main:
            _log_epoch(writer, row, config)
            atomic_write_bytes(state_path, _state_payload(model, optimizer, epoch + 1, history, counts, config))
            _write_csv(out / "log.csv", history)
            if config.task == "material":
                plot_confusion(report["confusion"], materials, out / "confusion" / f"epoch_{epoch + 1:03d}.png",
                               title=f"{config.name}, epoch {epoch + 1}: held-out confusion")
        if show:
            print(f"epoch {epoch + 1}/{config.optim.epochs}: train loss {row['train_loss']:.3f}, "
                  f"train acc {row['train_accuracy']:.3f}, held-out acc {row['test_accuracy']:.3f} "
                  f"(chance {row['chance']:.3f}, majority {row['majority']:.3f}), {row['epoch_s']:.1f} s",
                  file=sys.stderr, flush=True)

    digests = [weights_digest(model)]
    if dist_info.enabled:
        import torch.distributed as dist

        gathered: list[Any] = [None] * dist_info.world_size
        dist.all_gather_object(gathered, digests[0])
        digests = list(gathered)
    metrics = {
        "name": config.name,
        "task": config.task,
        "modality": config.modality,
        "accuracy": report.get("accuracy", float("nan")),
        "chance": report.get("chance", float("nan")),
        "majority": report.get("majority", float("nan")),
        "n_train": n_train,
        "n_test": n_test,
        "materials": list(materials),
        "attributes": list(ATTRIBUTE_NAMES),
        "epochs": config.optim.epochs,
        "device": str(device),
        "world_size": dist_info.world_size,
        "replica_weight_digests": digests,
        "replicas_identical": len(set(digests)) == 1,
        "seconds": time.perf_counter() - start_time,
        "report": report,
        "history": [{k: v for k, v in h.items() if k != "report"} for h in history],
        "config": config.to_dict(),
    }
    if dist_info.main:
        save_checkpoint(out / "checkpoint.pt", model, {"train_config": config.to_dict(), "materials": list(materials),
                                                       "attributes": list(ATTRIBUTE_NAMES),
                                                       "accuracy": _finite_or_none(metrics["accuracy"])})
        _atomic_text(out / "metrics.json", json.dumps(_json_safe(metrics), indent=1) + "\n")
        title = f"{config.name} ({config.modality}, {config.task})"
        if config.task == "material":
            plot_confusion(report["confusion"], materials, out / "confusion.png", title=f"{title}: held-out confusion")
        else:
            plot_attributes(report, out / "attributes.png", title=f"{title}: held-out accuracy per attribute")
        plot_curves(history, out / "curves.png", title=title)
        if writer is not None:
            writer.close()
    if dist_info.enabled:
        import torch.distributed as dist

        dist.barrier()
    return metrics


def _log_epoch(writer, row: dict, config: TrainConfig) -> None:
    step = row["epoch"]
    writer.add_scalar("loss/train", row["train_loss"], step)
    writer.add_scalar("accuracy/train", row["train_accuracy"], step)
    writer.add_scalar("accuracy/test", row["test_accuracy"], step)
    for slot, value in enumerate(row["report"]["accuracy_per_slot"]):
        if not math.isnan(value):
            writer.add_scalar(f"accuracy_per_slot/{slot}", value, step)
    if config.task == "attributes":
        for name, value in row["report"]["accuracy_per_attribute"].items():
            if not math.isnan(value):
                writer.add_scalar(f"accuracy_per_attribute/{name}", value, step)
    writer.flush()


def _finite_or_none(value: float) -> float | None:
    return None if value is None or not math.isfinite(value) else float(value)


def _json_safe(value: Any) -> Any:
    if isinstance(value, float):
        return _finite_or_none(value)
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    return value


# --- command line ----------------------------------------------------------------------------


def _cmd_train(args) -> int:
    overrides: dict[str, Any] = {"task": args.task, "modality": args.modality, "device": args.device,
                                 "seed": args.seed, "optim.epochs": args.epochs, "data.num_workers": args.workers,
                                 "data.n_clips": args.n_clips}
    if args.data is not None:
        overrides.update({"data.source": "folder", "data.folder": str(args.data)})
    elif args.on_the_fly:
        overrides["data.source"] = "on_the_fly"
    config = load_train_config(args.config, **overrides)
    out = Path(args.out) if args.out else Path("runs") / config.name
    metrics = train(config, out, resume=args.resume, show_progress=not args.quiet)
    if int(os.environ.get("RANK", "0")) == 0:
        line = (f"{config.name}: {config.task} from {config.modality}, held-out accuracy {metrics['accuracy']:.3f} "
                f"(chance {metrics['chance']:.3f}, majority class {metrics['majority']:.3f}); "
                f"{metrics['n_train']} training / {metrics['n_test']} test clips; {metrics['seconds']:.0f} s")
        print(line)
        print(f"  {out}/metrics.json, {out}/checkpoint.pt, {out}/curves.png, {out}/log.csv, {out}/tensorboard/")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("train", help="train a two-stream network (material or shape attributes)",
                              description="Train a two-stream network (audio, visual or both) on synthesized clips. "
                                          "Under torchrun, trains data-parallel over the processes.")
    p.add_argument("config", help="a training YAML or a bundled name (configs/train/): "
                   + ", ".join(sorted(q.stem for q in TRAIN_CONFIG_DIR.glob('*.yaml'))))
    p.add_argument("--modality", choices=MODALITIES, default=None, help="override the config's modality")
    p.add_argument("--task", choices=TASKS, default=None, help="override the config's task")
    source = p.add_mutually_exclusive_group()
    source.add_argument("--data", default=None, metavar="DIR", help="train on a generated folder")
    source.add_argument("--on-the-fly", action="store_true", help="synthesize the clips while training")
    p.add_argument("--device", choices=DEVICES, default=None, help="default: the config's (auto: CUDA when present)")
    p.add_argument("--out", default=None, metavar="RUNDIR", help="run folder (default: runs/<config name>)")
    p.add_argument("--epochs", type=int, default=None)
    p.add_argument("--seed", type=int, default=None, help="model initialization and batch order seed")
    p.add_argument("--n-clips", type=int, default=None, help="clips in the on-the-fly pool (train + test)")
    p.add_argument("--workers", type=int, default=None, help="DataLoader worker processes")
    p.add_argument("--resume", action="store_true", help="continue the run in RUNDIR from its last epoch")
    p.add_argument("--quiet", action="store_true", help="no progress bars or per-epoch lines")
    p.set_defaults(func=_cmd_train)
