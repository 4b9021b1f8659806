"""The training engine: a two-stream network trained on clip sources, written into a run folder.

:func:`run_training` takes a training config (duck-typed: the attributes of
:class:`experiments.train.TrainConfig` -- ``name``, ``task``, ``modality``, ``seed``, ``device``,
``amp``, ``compile``, ``threads``, ``data``, ``optim`` and ``to_dict()``) and the clip sources, and
runs these steps, each a function of this module:

1. :func:`set_up_run` -- processes, device, threads, autocast;
2. :func:`build_data` -- the sources, synthesized once into memory when asked;
3. :func:`build_model_and_optimizer` -- the network (seeded), SGD and the learning-rate schedule
   (:func:`build_scheduler`);
4. :func:`restore_state` -- ``last.pt`` read back (``resume``) or guarded against overwriting;
5. :func:`distribute_model` -- DistributedDataParallel and ``torch.compile`` when asked;
6. :func:`open_logs` -- the run folder and TensorBoard;
7. per epoch: :func:`train_one_epoch`, :func:`recalibrate_batchnorm`, :func:`evaluate`,
   :func:`record_epoch` (``log.csv``, TensorBoard, ``last.pt``, the epoch's confusion);
8. :func:`finish_run` -- ``checkpoint.pt``, ``metrics.json`` and the plots.

The run folder
--------------
* ``checkpoint.pt`` -- final weights and the config (:func:`av_models.checkpoint.save_checkpoint`,
  readable with ``weights_only=True``);
* ``metrics.json`` -- held-out results: ``task``, ``modality``, ``accuracy`` (of the last
  epoch: mean over slots and, for attributes, over attributes), ``last_epoch``, ``best_epoch``
  and ``best_accuracy`` (the epoch with the highest held-out accuracy: reported, never used to
  pick the weights, which are the last epoch's), ``chance``, ``majority`` (the majority-class
  baseline on the same test clips), ``n_train``, ``n_test``, per-slot and per-attribute
  accuracies, the history per epoch and the run's timing;
* ``log.csv`` and ``tensorboard/`` -- metrics per epoch, with the learning rate of the epoch's
  first and last step (``lr``, ``lr_last``);
* ``confusion.png`` (material) or ``attributes.png`` (attributes), ``curves.png``;
* ``last.pt`` -- the training state after the latest epoch (weights, optimizer, scheduler), for
  ``--resume``.

Multi-process data parallel training runs under ``torchrun`` (gloo on CPU, NCCL on GPU):
every process takes its share of the training clips, DistributedDataParallel averages the
gradients, and rank 0 writes the outputs.
"""

from __future__ import annotations

import contextlib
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
from typing import Any, Callable, Sequence

import numpy as np
import torch
from torch import nn

from .checkpoint import CheckpointError, atomic_write_bytes, save_checkpoint
from .aux_targets import aux_losses
from .data import ATTRIBUTE_NAMES, OnTheFlyClips, ShardClips, TrainingError
from .losses import gather_slots, masked_attribute_accuracy, match_slots, view_consistency_loss
from .two_stream import TwoStreamNet

__all__ = [
    "STATE_FORMAT",
    "PRECISE_BN_CLIPS",
    "CSV_FIELDS",
    "TrainingError",
    "run_training",
    "set_up_run",
    "build_data",
    "build_model_and_optimizer",
    "build_scheduler",
    "restore_state",
    "distribute_model",
    "open_logs",
    "train_one_epoch",
    "recalibrate_batchnorm",
    "evaluate",
    "evaluate_model",
    "record_epoch",
    "finish_run",
    "plot_confusion",
    "plot_attributes",
    "plot_curves",
    "weights_digest",
    "SLOT_MATCHINGS",
]

#: ``TrainConfig.slot_matching``: slot j learns the j-th object (``fixed``), or the objects are matched to
#: the slots per clip by least loss (``hungarian``, :func:`av_models.losses.match_slots`).
SLOT_MATCHINGS = ("fixed", "hungarian")

STATE_FORMAT = "audible-shapes-train-state"
#: Training clips per epoch whose batch statistics replace the BatchNorm running averages before evaluation.
PRECISE_BN_CLIPS = 1024

#: ``sources()`` gives (train dataset, test dataset, materials).
Sources = Callable[[], tuple[Any, Any, Sequence[str]]]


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


def _sync_buffers(model: nn.Module, dist_info: _Dist) -> None:
    """Copy rank 0's buffers (BatchNorm running statistics) to every rank, as DDP does before each
    forward; after it the replicas are identical (the parameters already are: averaged gradients)."""
    if not dist_info.enabled:
        return
    import torch.distributed as dist

    for buffer in model.buffers():
        dist.broadcast(buffer.data, src=0)


def _wants_cuda(config) -> bool:
    return config.device == "cuda" or (config.device == "auto" and torch.cuda.is_available())


def _resolve_device(config, dist_info_local_rank: int = 0) -> torch.device:
    if _wants_cuda(config):
        if not torch.cuda.is_available():
            raise TrainingError("device 'cuda' was asked for, but torch finds no CUDA device here; use --device cpu")
        return torch.device("cuda", dist_info_local_rank % torch.cuda.device_count())
    return torch.device("cpu")


# --- data ----------------------------------------------------------------------------------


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
            b.frames_per_clip, b.overflow, b.slot_order, repr(b.chain), b.chain_draws, tuple(int(i) for i in indices),
            with_images, stream.synthesis)


def _synthesize(stream: OnTheFlyClips, indices: Sequence[int], *, workers: int, desc: str, show: bool) -> _Materialized:
    """Synthesize the clips ``indices`` of ``stream`` once (in ``workers`` processes), sorted by index;
    clips this process already synthesized with the same settings are reused (:data:`_SAMPLE_MEMO`)."""
    with_images = stream.modality != "audio"
    for key in (_sample_key(stream, indices, with_images), _sample_key(stream, indices, True)):
        if key in _SAMPLE_MEMO:
            return _SAMPLE_MEMO[key]
    subset = _IndexStream(stream, list(indices))
    context = "spawn" if workers > 0 and stream.modality != "audio" else None
    loader = torch.utils.data.DataLoader(subset, batch_size=None, num_workers=workers,
                                         multiprocessing_context=context)
    # synthesis on the device: the workers yield plans, synthesized here in batches (in the loader's order,
    # which is the indices' order whatever the worker count)
    items = stream.finish_stream(loader) if stream.synthesis == "device" else loader
    materialized = _collect(items, total=len(indices), workers=workers, desc=desc, show=show)
    if len(_SAMPLE_MEMO) >= _SAMPLE_MEMO_SIZE:
        del _SAMPLE_MEMO[next(iter(_SAMPLE_MEMO))]
    _SAMPLE_MEMO[_sample_key(stream, indices, with_images)] = materialized
    return materialized


def _stream_into_memory(source: ShardClips, *, workers: int, desc: str, show: bool) -> _Materialized:
    """One streamed pass over the shards of ``source`` (every rank reads all of them), held in memory and
    sorted by clip index, so that the epochs' batches do not depend on the worker count."""
    source.split_by_node = False
    workers = min(workers, len(source.index["shards"]))
    loader = torch.utils.data.DataLoader(source, batch_size=None, num_workers=workers)
    return _collect(loader, total=len(source), workers=workers, desc=desc, show=show)


def _collect(loader, *, total: int, workers: int, desc: str, show: bool) -> _Materialized:
    """Every sample of a one-sample-per-item loader, in this process's memory, sorted by clip index."""
    from tqdm import tqdm

    samples = []
    for sample in tqdm(loader, total=total, desc=desc, unit="clip", disable=not _bar_wanted(show), file=sys.stderr,
                       mininterval=1.0):
        # a tensor from a worker lives in shared memory held open by a file descriptor: kept samples are copied
        # into this process's memory, or 10,000 clips exhaust the open-file limit (ulimit -n)
        samples.append({k: v.clone() if isinstance(v, torch.Tensor) and workers > 0 else v for k, v in sample.items()})
    samples.sort(key=lambda s: s["index"])
    return _Materialized(samples)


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
        planned = self.stream.synthesis == "device"
        for index in self.indices[worker::n_workers]:
            yield _clip_item(self.stream, index, planned)


class _IndexedClips(torch.utils.data.Dataset):
    """Clips of an :class:`OnTheFlyClips` by position, synthesized when a loader asks (map-style, so that the
    batches are the same whatever the worker count)."""

    def __init__(self, stream: OnTheFlyClips, indices: list[int], *, planned: bool = False):
        self.stream = stream
        self.indices = indices
        self.planned = planned

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, k: int):
        return _clip_item(self.stream, self.indices[k], self.planned)


def _clip_item(stream: OnTheFlyClips, index: int, planned: bool):
    """Clip ``index`` of the stream as a loader item: its sample, or with ``planned`` its plan (for the device)."""
    if torch.utils.data.get_worker_info() is not None:
        stream._check_fork_safe_rendering()
    return stream.plan(index) if planned else stream.sample(index)


def _subset(dataset, positions: list[int], *, planned: bool = False):
    """The items at ``positions`` of a training set: a ``Subset`` of a map-style set, or for on-the-fly clips
    not kept in memory (an iterable stream) those clips, synthesized as the loader asks (``planned``: only
    simulated and planned, for :func:`_batches` to synthesize on the device)."""
    if isinstance(dataset, OnTheFlyClips):
        indices = dataset.indices()
        return _IndexedClips(dataset, [indices[p] for p in positions], planned=planned)
    return torch.utils.data.Subset(dataset, positions)


class _EpochDraws(torch.utils.data.Dataset):
    """Dry training samples held in memory, each heard through the chain drawn for ``epoch``
    (``chain_draws='per_epoch'``; :meth:`OnTheFlyClips.wet`); with ``second_view``, also through a second
    draw of that epoch, as ``audio_view`` (the other view of the consistency loss)."""

    def __init__(self, samples, stream: OnTheFlyClips, epoch: int, *, second_view: bool = False):
        self.samples, self.stream, self.epoch, self.second_view = samples, stream, int(epoch), bool(second_view)

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, k: int):
        sample = self.stream.wet(self.samples[k], self.epoch)
        if self.second_view:
            sample["audio_view"] = self.stream.wet(self.samples[k], self.epoch, view=1)["audio"]
        return sample


def _training_items(run: _Run, epoch: int):
    """The training set as an epoch's loader indexes it."""
    if run.chain_stream is not None:
        return _EpochDraws(run.train_set, run.chain_stream, epoch,
                           second_view=getattr(run.config, "consistency", None) is not None)
    return run.train_set


def _epoch_loader(run: _Run, order: list[int], workers: int, epoch: int = 0):
    """The epoch's batches; for on-the-fly clips synthesized on the device, the workers' plans are
    synthesized here, a batch at a time, and collated as the other sources' samples are."""
    config, dataset = run.config, _training_items(run, epoch)
    context = "spawn" if config.modality != "audio" and workers else None
    if isinstance(dataset, OnTheFlyClips) and dataset.synthesis == "device":
        loader = torch.utils.data.DataLoader(_subset(dataset, order, planned=True), batch_size=config.optim.batch_size,
                                             shuffle=False, num_workers=workers, collate_fn=list,
                                             multiprocessing_context=context)
        return _Batches(loader, dataset)
    return torch.utils.data.DataLoader(_subset(dataset, order), batch_size=config.optim.batch_size, shuffle=False,
                                       num_workers=workers, multiprocessing_context=context)


class _Batches:
    """Collated batches of a loader of planned clips, synthesized on the stream's device."""

    def __init__(self, loader, stream: OnTheFlyClips):
        self.loader, self.stream = loader, stream

    def __len__(self) -> int:
        return len(self.loader)

    def __iter__(self):
        for planned in self.loader:
            yield torch.utils.data.default_collate(self.stream.finish(planned))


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


def _matched(config, logits: torch.Tensor, target: torch.Tensor, mask: torch.Tensor,
             batch: dict | None = None) -> tuple[torch.Tensor, torch.Tensor, dict | None]:
    """Under ``slot_matching: hungarian`` the targets, mask (and the batch's per-slot targets, for the
    auxiliary heads) reordered to each clip's least-loss assignment; else unchanged."""
    if getattr(config, "slot_matching", "fixed") != "hungarian":
        return target, mask, batch
    index = match_slots(logits.detach(), target, mask, task=config.task)
    if batch is not None:
        batch = {**batch, **{k: gather_slots(batch[k], index.to(batch[k].device))
                             for k in ("material", "attributes", "slot_mask") if k in batch}}
    return gather_slots(target, index), gather_slots(mask, index), batch


@torch.no_grad()
def _predict(model: nn.Module, dataset, *, config, device: torch.device, autocast) -> dict[str, torch.Tensor]:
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
    logits, targets, masks = torch.cat(logits), torch.cat(targets), torch.cat(masks)
    targets, masks, _ = _matched(config, logits, targets, masks)
    return {"logits": logits, "targets": targets, "mask": masks}


def _mean(values: Sequence[float]) -> float:
    """The mean of the values that are not NaN (NaN: an empty slot or attribute); NaN when none is."""
    finite = [v for v in values if not math.isnan(v)]
    return float(np.mean(finite)) if finite else float("nan")


def _material_report(pred: dict, counts: np.ndarray, n_classes: int) -> dict[str, Any]:
    from sklearn.metrics import accuracy_score, confusion_matrix

    logits, targets, mask = pred["logits"], pred["targets"], pred["mask"]
    guess = logits.argmax(dim=-1)
    # per slot over its present objects (float32, as torch gives it); NaN for a slot no test clip fills
    per_slot = [float((guess[mask[:, slot], slot] == targets[mask[:, slot], slot]).float().mean())
                if mask[:, slot].any() else float("nan") for slot in range(mask.shape[1])]
    truth, predicted = targets[mask].numpy(), guess[mask].numpy()
    if len(truth):
        confusion = confusion_matrix(truth, predicted, labels=range(n_classes))
    else:
        confusion = np.zeros((n_classes, n_classes), dtype=np.int64)
    majority_class = int(np.argmax(counts.sum(axis=0))) if counts.sum() else 0
    majority = float(accuracy_score(truth, np.full_like(truth, majority_class))) if len(truth) else float("nan")
    return {"accuracy": _mean(per_slot), "accuracy_per_slot": per_slot,
            "accuracy_pooled": float(accuracy_score(truth, predicted)) if len(truth) else float("nan"),
            "chance": 1.0 / n_classes, "majority": majority, "confusion": confusion.tolist(),
            "n_test_objects": int(len(truth))}


def _attribute_report(pred: dict, counts: np.ndarray) -> dict[str, Any]:
    from sklearn.metrics import accuracy_score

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
    if len(truth):
        majority_per_attribute = np.array([accuracy_score(truth[:, a], np.full(len(truth), majority_value[a]))
                                           for a in range(len(counts))])
    else:
        majority_per_attribute = np.full(len(counts), np.nan)
    return {"accuracy": _mean(per_slot), "accuracy_per_slot": per_slot,
            "accuracy_per_attribute": dict(zip(ATTRIBUTE_NAMES, per_attribute)),
            "mean_per_attribute": _mean(per_attribute), "chance": 0.5,
            "majority": float(np.mean(majority_per_attribute)),
            "majority_per_attribute": dict(zip(ATTRIBUTE_NAMES, [float(v) for v in majority_per_attribute])),
            "n_test_objects": int(len(truth))}


def _label_counts(batch: dict, task: str, n_classes: int) -> np.ndarray:
    """Training labels of a batch: (n_slots, n_classes) objects per material, or (n_attributes, 2) objects
    with each attribute absent / present."""
    mask = batch["slot_mask"]
    if task == "material":
        targets = batch["material"]
        return np.stack([np.bincount(targets[mask[:, slot], slot].numpy(), minlength=n_classes)
                         for slot in range(mask.shape[1])]).astype(np.int64)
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
    """Training loss and train / held-out accuracy per epoch, with the chance and majority lines, as a PNG."""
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


CSV_FIELDS = ("epoch", "train_loss", "train_accuracy", "test_accuracy", "chance", "majority", "lr", "lr_last", "epoch_s",
              "elapsed_s")


def best_epoch(history: Sequence[dict]) -> dict | None:
    """The history row with the highest held-out accuracy (the first of equals; NaN never wins)."""
    rows = [h for h in history if not math.isnan(h["test_accuracy"])]
    return max(rows, key=lambda h: h["test_accuracy"]) if rows else None


def _write_csv(path: Path, history: list[dict]) -> None:
    buffer = io.StringIO()
    fields = CSV_FIELDS + tuple(k for k in (history[0] if history else {}) if k.startswith("aux_loss_"))
    writer = csv.DictWriter(buffer, fieldnames=fields, extrasaction="ignore")
    writer.writeheader()
    for row in history:
        writer.writerow({k: (f"{row[k]:.6g}" if isinstance(row[k], float) else row.get(k, "")) for k in fields})
    _atomic_text(path, buffer.getvalue())


def weights_digest(model: nn.Module) -> str:
    """sha256 over the model's parameters and buffers (names and bytes), for replica checks."""
    digest = hashlib.sha256()
    for name, tensor in sorted(model.state_dict().items()):
        digest.update(name.encode())
        digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    return digest.hexdigest()


def _log_epoch(writer, row: dict, config) -> None:
    step = row["epoch"]
    writer.add_scalar("loss/train", row["train_loss"], step)
    writer.add_scalar("accuracy/train", row["train_accuracy"], step)
    writer.add_scalar("accuracy/test", row["test_accuracy"], step)
    writer.add_scalar("lr/first_step", row["lr"], step)
    writer.add_scalar("lr/last_step", row["lr_last"], step)
    for key, value in row.items():
        if key.startswith("aux_loss_"):
            writer.add_scalar(f"aux_loss/{key[len('aux_loss_'):]}", value, step)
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


# --- the resumable state -------------------------------------------------------------------


def _state_payload(model, optimizer, epoch, history, counts, config, scheduler=None) -> bytes:
    buffer = io.BytesIO()
    torch.save({"format": STATE_FORMAT, "epoch": int(epoch), "model": model.state_dict(),
                "optimizer": optimizer.state_dict(), "history": history, "label_counts": torch.from_numpy(counts),
                "config": config.to_dict(), "scheduler": None if scheduler is None else scheduler.state_dict()},
               buffer)
    return buffer.getvalue()


#: Config keys added after runs were first written, with the value that means "as before" (dropped
#: before comparing, so that a state written before they existed resumes).
_ADDED_DEFAULTS = {"audio_model": "soundnet8", "aux_heads": None, "slot_matching": "fixed", "consistency": None}


def _comparable(config_dict: dict) -> dict:
    d = json.loads(json.dumps(config_dict))
    schedule = d["optim"].pop("schedule", None) or {}
    if schedule.get("kind", "constant") != "constant" or schedule.get("warmup_epochs", 0):
        d["optim"]["schedule"] = schedule  # a schedule spans the epochs: they must match too
    else:
        d["optim"].pop("epochs", None)  # a resumed run may train longer
    for key, default in _ADDED_DEFAULTS.items():
        if d.get(key, default) == default:
            d.pop(key, None)
    d.pop("device", None)
    d["data"].pop("num_workers", None)
    d["data"].setdefault("slot_order", "sampling")  # a run saved before slot_order existed used that order
    if d["data"].get("scenarios") is None:  # added later; None is the dataset config's own scenarios
        d["data"].pop("scenarios", None)
    return d


def _read_state(path: Path, config) -> dict:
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


# --- the run -------------------------------------------------------------------------------


@dataclasses.dataclass
class _Run:
    """What the steps of one run share; each step fills in its part."""

    config: Any
    out: Path
    start_time: float
    dist_info: _Dist
    device: torch.device
    show: bool
    use_amp: bool
    materials: tuple[str, ...] = ()
    image_channels: int = 3  # the visual stream's input channels: 1 for silhouettes
    train_set: Any = None
    test_set: Any = None
    sharded: bool = False  # each rank holds its own shard of the training clips in memory
    chain_stream: Any = None  # the OnTheFlyClips whose dry training samples get a new chain draw every epoch
    n_train: int = 0
    n_test: int = 0
    model: Any = None
    optimizer: Any = None
    scheduler: Any = None  # torch.optim.lr_scheduler, or None for a constant rate
    epoch_lrs: tuple[float, float] = (float("nan"), float("nan"))  # the rate of the epoch's first and last step
    epoch_aux: dict[str, float] = dataclasses.field(default_factory=dict)  # the epoch's mean auxiliary losses
    net: Any = None  # the model as trained: wrapped by DDP and / or compiled
    history: list[dict] = dataclasses.field(default_factory=list)
    counts: np.ndarray | None = None  # training labels (see _label_counts), counted in the first epoch
    first_epoch: int = 0
    writer: Any = None
    report: dict[str, Any] = dataclasses.field(default_factory=dict)

    @property
    def n_classes(self) -> int:
        return len(self.materials)

    @property
    def state_path(self) -> Path:
        return self.out / "last.pt"

    def autocast(self):
        return torch.autocast("cuda", dtype=torch.bfloat16) if self.use_amp else contextlib.nullcontext()


def _build_model(config, n_classes: int, image_channels: int = 3) -> TwoStreamNet:
    torch.manual_seed(config.seed)
    kwargs = dict(modality=config.modality, task=config.task, n_slots=config.data.n_slots)
    if config.modality != "audio" and image_channels != 3:
        kwargs["visual_in_channels"] = image_channels
    if config.task == "material":
        kwargs["n_classes"] = n_classes
    audio_model = getattr(config, "audio_model", "soundnet8")
    if audio_model != "soundnet8":
        kwargs["audio_model"] = audio_model
    aux_heads = getattr(config, "aux_heads", None)
    if aux_heads:
        kwargs["aux_heads"] = tuple(aux_heads)
    return TwoStreamNet(**kwargs)


def build_scheduler(optimizer: torch.optim.Optimizer, schedule, *, epochs: int, steps_per_epoch: int):
    """The learning-rate scheduler of ``schedule`` (a :class:`experiments.train.ScheduleSpec`), stepped
    after every optimizer step; None for a constant rate without warm-up (the rate stays ``lr``).

    torch's own schedulers: ``LinearLR`` from ``warmup_start_factor * lr`` up to ``lr`` over the first
    ``warmup_epochs * steps_per_epoch`` steps, then ``CosineAnnealingLR`` (``T_max`` the remaining
    steps, ``eta_min = min_lr``: the rate of step ``t >= W`` of ``T`` is
    ``min_lr + (lr - min_lr) (1 + cos(pi (t - W) / (T - W))) / 2``), ``StepLR`` (times ``gamma``
    every ``step_epochs`` epochs) or nothing (``constant``), chained by ``SequentialLR``.
    """
    if schedule.kind == "constant" and schedule.warmup_epochs == 0:
        return None
    from torch.optim import lr_scheduler

    if steps_per_epoch < 1:
        raise TrainingError(f"a learning-rate schedule needs at least one step per epoch; got {steps_per_epoch}")
    warmup = schedule.warmup_epochs * steps_per_epoch
    total = epochs * steps_per_epoch
    parts = []
    if warmup:
        parts.append(lr_scheduler.LinearLR(optimizer, start_factor=schedule.warmup_start_factor, end_factor=1.0,
                                           total_iters=warmup))
    if schedule.kind == "cosine":
        parts.append(lr_scheduler.CosineAnnealingLR(optimizer, T_max=max(total - warmup, 1), eta_min=schedule.min_lr))
    elif schedule.kind == "step":
        parts.append(lr_scheduler.StepLR(optimizer, step_size=schedule.step_epochs * steps_per_epoch,
                                         gamma=schedule.gamma))
    if len(parts) == 1:
        return parts[0]
    return lr_scheduler.SequentialLR(optimizer, parts, milestones=[warmup])


def _steps_per_epoch(run) -> int:
    """Optimizer steps in one epoch of this process (every epoch has the same number)."""
    n = len(run.train_set) if run.sharded else len(run.train_set) // run.dist_info.world_size
    return math.ceil(n / run.config.optim.batch_size)


def _schedule(config):
    """The config's schedule (a config without one: constant)."""
    from types import SimpleNamespace

    return getattr(config.optim, "schedule", None) or SimpleNamespace(kind="constant", warmup_epochs=0)


def set_up_run(config, out_dir: str | Path, *, show_progress: bool) -> _Run:
    """Join the processes (under torchrun), pick the device and the threads, check autocast."""
    start_time = time.perf_counter()
    dist_info = _init_distributed("cuda" if _wants_cuda(config) else "cpu")
    device = _resolve_device(config, dist_info.local_rank)
    threads = config.threads or max(1, (os.cpu_count() or 1) // dist_info.local_world_size)
    torch.set_num_threads(threads)
    use_amp = config.amp == "on" or (config.amp == "auto" and device.type == "cuda")
    if use_amp and device.type != "cuda":
        raise TrainingError("amp 'on' needs a CUDA device (bfloat16 autocast on CPU does not help these models)")
    return _Run(config=config, out=Path(out_dir), start_time=start_time, dist_info=dist_info, device=device,
                show=show_progress and dist_info.main, use_amp=use_amp)


def build_data(run: _Run, sources: Sources) -> None:
    """The training and test sets; on-the-fly clips kept in memory are synthesized here, once
    (each rank its own share of the training clips)."""
    config, dist_info = run.config, run.dist_info
    train_source, test_source, materials = sources()
    run.materials = tuple(materials)
    run.image_channels = int(getattr(train_source, "image_channels", 3))
    for source in (train_source, test_source):
        if isinstance(source, OnTheFlyClips) and source.synthesis == "device":
            source.synthesis_device = run.device  # the training device synthesizes (data.synthesis: device)
    if config.task == "material" and run.n_classes < 2:
        raise TrainingError(f"material recognition needs at least two materials; got {list(materials)}")
    if isinstance(train_source, ShardClips):
        run.train_set = _stream_into_memory(train_source, workers=config.data.num_workers,
                                            desc="reading training shards", show=run.show)
        run.test_set = _stream_into_memory(test_source, workers=config.data.num_workers,
                                           desc="reading test shards", show=run.show)
        run.sharded = False
    elif isinstance(train_source, OnTheFlyClips) and config.data.keep_in_memory:
        per_rank = len(train_source) // dist_info.world_size
        mine = train_source.indices()[dist_info.rank::dist_info.world_size][:per_rank]
        run.train_set = _synthesize(train_source, mine, workers=config.data.num_workers,
                                    desc="synthesizing training clips", show=run.show)
        run.test_set = _synthesize(test_source, test_source.indices(), workers=config.data.num_workers,
                                   desc="synthesizing test clips", show=run.show)
        run.sharded = True
    else:
        run.train_set, run.test_set, run.sharded = train_source, test_source, False
    if getattr(train_source, "chain_draws", "per_clip") == "per_epoch":
        if not isinstance(run.train_set, _Materialized):
            raise TrainingError("chain_draws 'per_epoch' is for on-the-fly clips kept in memory (data.keep_in_memory)")
        run.chain_stream = train_source
    run.n_train = len(train_source)
    run.n_test = len(run.test_set)
    if run.n_train == 0 or run.n_test == 0:
        raise TrainingError(f"split gives {run.n_train} training and {run.n_test} test clips: raise data.n_clips "
                            f"or change data.test_fraction ({config.data.test_fraction})")


def build_model_and_optimizer(run: _Run) -> None:
    """The network (initialized from ``config.seed``) on the device, its SGD optimizer and the
    learning-rate scheduler (:func:`build_scheduler`; None for a constant rate)."""
    optim = run.config.optim
    run.model = _build_model(run.config, run.n_classes, run.image_channels).to(run.device)
    run.optimizer = torch.optim.SGD(run.model.parameters(), lr=optim.lr, momentum=optim.momentum,
                                    weight_decay=optim.weight_decay)
    run.scheduler = build_scheduler(run.optimizer, _schedule(run.config), epochs=optim.epochs,
                                    steps_per_epoch=_steps_per_epoch(run))


def restore_state(run: _Run, *, resume: bool) -> None:
    """With ``resume``, load ``last.pt`` (weights, optimizer, history, label counts; the config must
    match); without, refuse a folder that already holds a run."""
    if resume:
        if not run.state_path.is_file():
            raise TrainingError(f"cannot resume: {run.state_path} does not exist (no earlier run in {run.out})")
        state = _read_state(run.state_path, run.config)
        run.model.load_state_dict(state["model"])
        run.optimizer.load_state_dict(state["optimizer"])
        if run.scheduler is not None:
            if state.get("scheduler") is None:
                raise TrainingError(f"cannot resume from {run.state_path}: it holds no learning-rate scheduler state")
            run.scheduler.load_state_dict(state["scheduler"])
        run.history = list(state["history"])
        run.counts = state["label_counts"].numpy()
        run.first_epoch = int(state["epoch"])
    elif run.dist_info.main and run.state_path.exists():
        raise TrainingError(f"{run.out} already holds a run (last.pt): pass --resume to continue it, or use another --out")
    run.report = run.history[-1]["report"] if run.history else {}


def distribute_model(run: _Run) -> None:
    """The model as trained: DistributedDataParallel over the processes, compiled when ``compile`` is on."""
    net: nn.Module = run.model
    if run.dist_info.enabled:
        device = run.device
        net = nn.parallel.DistributedDataParallel(run.model, device_ids=[device.index] if device.type == "cuda" else None)
    if run.config.compile == "on":
        net = torch.compile(net)
    run.net = net


def open_logs(run: _Run, *, resume: bool) -> None:
    """Rank 0: the run folder and its TensorBoard writer (a resumed run drops the steps after its state)."""
    if run.dist_info.main:
        run.out.mkdir(parents=True, exist_ok=True)
        from torch.utils.tensorboard import SummaryWriter

        run.writer = SummaryWriter(log_dir=str(run.out / "tensorboard"),
                                   purge_step=run.first_epoch + 1 if resume else None)


def train_one_epoch(run: _Run, epoch: int) -> tuple[list[int], torch.Tensor]:
    """One pass over this process's training clips; returns the epoch's order and the totals over all
    processes of (loss * objects, correct outputs, outputs)."""
    from tqdm import tqdm

    config, model, net = run.config, run.model, run.net
    net.train()
    # sharded: each rank holds its own shard already
    order = _epoch_order(len(run.train_set), config.seed, epoch, _Dist() if run.sharded else run.dist_info)
    # clips in memory need no workers, unless each epoch draws their chain again
    workers = 0 if run.sharded and run.chain_stream is None else config.data.num_workers
    loader = _epoch_loader(run, order, workers, epoch)
    epoch_counts = None
    loss_sum = torch.zeros(3, dtype=torch.float64)  # loss * objects, correct objects (material), objects
    aux_weights = dict(getattr(config, "aux_heads", None) or {})
    consistency = getattr(config, "consistency", None)
    logged = list(aux_weights) + (["consistency"] if consistency is not None else [])
    aux_sum = torch.zeros(len(logged), dtype=torch.float64)  # each auxiliary loss * clips
    n_clips = 0
    lrs = []
    bar = tqdm(loader, desc=f"epoch {epoch + 1}/{config.optim.epochs}", unit="batch", disable=not _bar_wanted(run.show),
               file=sys.stderr, mininterval=1.0)
    for batch in bar:
        target, mask = _targets(batch, config.task, run.device)
        with run.autocast():
            inputs = _model_inputs(batch, run.device, config.modality)
            if consistency is not None:
                n_batch = len(batch["audio"])
                inputs["audio"] = torch.cat([inputs["audio"], batch["audio_view"].to(run.device)])
                logits, aux_out, embedding = net(**inputs, with_aux=bool(aux_weights), with_embedding=True)
                logits, aux_out = logits[:n_batch], {k: v[:n_batch] for k, v in aux_out.items()}
                agreement = view_consistency_loss(embedding[:n_batch], embedding[n_batch:],
                                                  temperature=consistency.temperature)
            elif aux_weights:
                logits, aux_out = net(**inputs, with_aux=True)
            else:
                logits = net(**inputs)
            target, mask, batch = _matched(config, logits.float(), target, mask, batch)
            loss = model.loss(logits.float(), target, mask)
            total = loss
            if consistency is not None:
                value = float(agreement.detach())
                if not math.isfinite(value):
                    raise TrainingError(f"epoch {epoch + 1}: the consistency loss is {value} (training diverged); "
                                        f"lower consistency.weight ({consistency.weight}) or optim.lr")
                total = total + consistency.weight * agreement
                aux_sum[-1] += value * n_batch
            if aux_weights:
                aux = aux_losses({k: v.float() for k, v in aux_out.items()}, batch, device=run.device)
                for k, name in enumerate(aux_weights):
                    value = float(aux[name].detach())
                    if not math.isfinite(value):
                        raise TrainingError(f"epoch {epoch + 1}: the auxiliary '{name}' loss is {value} (training "
                                            f"diverged); lower aux_heads.{name} ({aux_weights[name]}) or optim.lr")
                    total = total + aux_weights[name] * aux[name]
                    aux_sum[k] += value * len(batch["audio"])
            if logged:
                n_clips += len(batch["audio"])
        run.optimizer.zero_grad(set_to_none=True)
        total.backward()
        lrs.append(float(run.optimizer.param_groups[0]["lr"]))
        run.optimizer.step()
        if run.scheduler is not None:
            run.scheduler.step()
        n_objects = int(mask.sum())
        with torch.no_grad():
            if config.task == "material":
                correct = float((logits.argmax(-1)[mask] == target[mask]).sum())
                denominator = n_objects
            else:
                correct = float(((logits[mask] >= 0) == (target[mask] >= 0.5)).float().sum())
                denominator = n_objects * logits.shape[-1]
        loss_sum += torch.tensor([float(loss.detach()) * n_objects, correct, denominator], dtype=torch.float64)
        if run.counts is None:
            batch_counts = _label_counts(batch, config.task, run.n_classes)
            epoch_counts = batch_counts if epoch_counts is None else epoch_counts + batch_counts
        bar.set_postfix(loss=f"{float(loss.detach()):.3f}")
    bar.close()
    totals = _all_sum(loss_sum.clone(), run.dist_info)
    if run.counts is None:
        run.counts = _all_sum(torch.from_numpy(epoch_counts), run.dist_info).numpy()
    run.epoch_lrs = (lrs[0], lrs[-1]) if lrs else (float("nan"), float("nan"))
    aux_totals = _all_sum(torch.cat([aux_sum, torch.tensor([float(n_clips)], dtype=torch.float64)]), run.dist_info)
    run.epoch_aux = {name: float(aux_totals[k]) / max(float(aux_totals[-1]), 1.0) for k, name in enumerate(logged)}
    return order, totals


@torch.no_grad()
def recalibrate_batchnorm(run: _Run, order: list[int], epoch: int = 0) -> None:
    """Replace the BatchNorm running statistics by exact averages over this epoch's training clips,
    then give every rank rank 0's.

    With few steps per epoch and a high learning rate, the exponential running averages lag
    far behind the weights and evaluation in ``eval()`` mode becomes erratic; one forward
    pass in training mode with cumulative averaging (momentum None) fixes the statistics
    to those of the final weights ("precise BN").  The weights do not change.  At most
    :data:`PRECISE_BN_CLIPS` clips are used (the first of this epoch's order, as ``epoch`` heard them).
    """
    model, config = run.model, run.config
    norms = [m for m in model.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)]
    if norms:
        momenta = [m.momentum for m in norms]
        for m in norms:
            m.reset_running_stats()
            m.momentum = None
        model.train()
        loader = torch.utils.data.DataLoader(_subset(_training_items(run, epoch), order[:PRECISE_BN_CLIPS]),
                                             batch_size=config.optim.batch_size, shuffle=False, num_workers=0)
        for batch in loader:
            with run.autocast():
                model(**_model_inputs(batch, run.device, config.modality))
        for m, momentum in zip(norms, momenta):
            m.momentum = momentum
    _sync_buffers(model, run.dist_info)


def evaluate(run: _Run) -> dict[str, Any]:
    """The held-out report (every process evaluates the whole test set with identical weights)."""
    pred = _predict(run.model, run.test_set, config=run.config, device=run.device, autocast=run.autocast)
    if run.config.task == "material":
        return _material_report(pred, run.counts, run.n_classes)
    return _attribute_report(pred, run.counts)


def evaluate_model(model: nn.Module, dataset, *, config, device: str | torch.device = "cpu",
                   n_classes: int | None = None) -> dict[str, Any]:
    """The report of a trained model on clips it was not trained on (``audible-shapes evaluate``).

    ``config`` is the model's training config (its task, modality, batch size and slot matching);
    ``dataset`` gives samples as the training sources do (e.g. :class:`av_models.data.ManifestClips`).  The
    report is the held-out report of training (per-attribute accuracy, or accuracy and the confusion), with
    the majority baseline taken from the evaluated clips' own labels: the best a constant guess can do there.
    """
    device = torch.device(device)
    pred = _predict(model.to(device), dataset, config=config, device=device, autocast=contextlib.nullcontext)
    if config.task == "material":
        n_classes = int(n_classes if n_classes is not None else pred["logits"].shape[-1])
        targets, mask = pred["targets"], pred["mask"]
        counts = np.stack([np.bincount(targets[mask[:, slot], slot].numpy(), minlength=n_classes)
                           for slot in range(mask.shape[1])]).astype(np.int64)
        return _material_report(pred, counts, n_classes)
    present = (pred["targets"][pred["mask"]] >= 0.5).numpy()
    counts = np.stack([(~present).sum(axis=0), present.sum(axis=0)], axis=1).astype(np.int64)
    return _attribute_report(pred, counts)


def record_epoch(run: _Run, epoch: int, totals: torch.Tensor, report: dict[str, Any], epoch_start: float) -> None:
    """Add the epoch to the history; rank 0 writes TensorBoard, ``last.pt``, ``log.csv`` and the epoch's
    confusion, and prints the epoch's line."""
    config = run.config
    run.report = report
    objects_seen = float(totals[2]) if config.task == "material" else float(totals[2]) / run.model.n_outputs
    row = {
        "epoch": epoch + 1,
        "train_loss": float(totals[0]) / max(objects_seen, 1.0),
        "train_accuracy": float(totals[1]) / max(float(totals[2]), 1.0),
        "test_accuracy": report["accuracy"],
        "chance": report["chance"],
        "majority": report["majority"],
        "lr": run.epoch_lrs[0],
        "lr_last": run.epoch_lrs[1],
        "epoch_s": time.perf_counter() - epoch_start,
        "elapsed_s": time.perf_counter() - run.start_time,
        "report": report,
    }
    for name, value in run.epoch_aux.items():
        row[f"aux_loss_{name}"] = value
    run.history.append(row)
    if run.dist_info.main:
        _log_epoch(run.writer, row, config)
        atomic_write_bytes(run.state_path, _state_payload(run.model, run.optimizer, epoch + 1, run.history, run.counts,
                                                          config, run.scheduler))
        _write_csv(run.out / "log.csv", run.history)
        if config.task == "material":
            plot_confusion(report["confusion"], run.materials, run.out / "confusion" / f"epoch_{epoch + 1:03d}.png",
                           title=f"{config.name}, epoch {epoch + 1}: held-out confusion")
    if run.show:
        print(f"epoch {epoch + 1}/{config.optim.epochs}: train loss {row['train_loss']:.3f}, "
              f"train acc {row['train_accuracy']:.3f}, held-out acc {row['test_accuracy']:.3f} "
              f"(chance {row['chance']:.3f}, majority {row['majority']:.3f}), lr {row['lr_last']:.3g}, "
              f"{row['epoch_s']:.1f} s",
              file=sys.stderr, flush=True)


def finish_run(run: _Run) -> dict[str, Any]:
    """The metrics (with every replica's weight digest); rank 0 writes ``checkpoint.pt``, ``metrics.json``
    and the final plots."""
    config, report, dist_info = run.config, run.report, run.dist_info
    digests = [weights_digest(run.model)]
    if dist_info.enabled:
        import torch.distributed as dist

        gathered: list[Any] = [None] * dist_info.world_size
        dist.all_gather_object(gathered, digests[0])
        digests = list(gathered)
    best = best_epoch(run.history)
    metrics = {
        "name": config.name,
        "task": config.task,
        "modality": config.modality,
        "accuracy": report.get("accuracy", float("nan")),
        "last_epoch": run.history[-1]["epoch"] if run.history else 0,
        "best_epoch": best["epoch"] if best else 0,
        "best_accuracy": best["test_accuracy"] if best else float("nan"),
        "chance": report.get("chance", float("nan")),
        "majority": report.get("majority", float("nan")),
        "n_train": run.n_train,
        "n_test": run.n_test,
        "materials": list(run.materials),
        "attributes": list(ATTRIBUTE_NAMES),
        "epochs": config.optim.epochs,
        "device": str(run.device),
        "world_size": dist_info.world_size,
        "replica_weight_digests": digests,
        "replicas_identical": len(set(digests)) == 1,
        "seconds": time.perf_counter() - run.start_time,
        "report": report,
        "history": [{k: v for k, v in h.items() if k != "report"} for h in run.history],
        "config": config.to_dict(),
    }
    if dist_info.main:
        out = run.out
        save_checkpoint(out / "checkpoint.pt", run.model, {"train_config": config.to_dict(),
                                                           "materials": list(run.materials),
                                                           "attributes": list(ATTRIBUTE_NAMES),
                                                           "accuracy": _finite_or_none(metrics["accuracy"])})
        _atomic_text(out / "metrics.json", json.dumps(_json_safe(metrics), indent=1) + "\n")
        title = f"{config.name} ({config.modality}, {config.task})"
        if config.task == "material":
            plot_confusion(report["confusion"], run.materials, out / "confusion.png", title=f"{title}: held-out confusion")
        else:
            plot_attributes(report, out / "attributes.png", title=f"{title}: held-out accuracy per attribute")
        plot_curves(run.history, out / "curves.png", title=title)
        if run.writer is not None:
            run.writer.close()
    if dist_info.enabled:
        import torch.distributed as dist

        dist.barrier()
    return metrics


def run_training(config, out_dir: str | Path, sources: Sources, *, resume: bool = False,
                 show_progress: bool = True) -> dict[str, Any]:
    """Train ``config`` on ``sources()`` (called once the processes and the device are set up), write the
    run folder ``out_dir`` (see the module docstring) and return the metrics."""
    run = set_up_run(config, out_dir, show_progress=show_progress)
    build_data(run, sources)
    build_model_and_optimizer(run)
    restore_state(run, resume=resume)
    distribute_model(run)
    open_logs(run, resume=resume)
    for epoch in range(run.first_epoch, config.optim.epochs):
        epoch_start = time.perf_counter()
        order, totals = train_one_epoch(run, epoch)
        recalibrate_batchnorm(run, order, epoch)
        report = evaluate(run)
        record_epoch(run, epoch, totals, report, epoch_start)
    return finish_run(run)
