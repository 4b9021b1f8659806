"""Training of the two-stream networks for material and shape-attribute recognition: the command.

The paper's recipe (Zhang et al. 2017, Sec. 6.2 and 6.3): ResNet-18 on an image and/or
SoundNet-8 on raw audio, fused by concatenation, one k-way (material) or 9-bit
(attributes) output per object slot; SGD with learning rate 0.001, momentum 0.9,
batch 16, from scratch; 95 % of the scenes for training and 5 % for testing.

A run is described by a training config (``configs/train/*.yaml``, see
:class:`TrainConfig`); this module reads it, builds the clip sources it names and hands
both to the training engine, :func:`av_models.training.run_training`, which writes the run
folder (``checkpoint.pt``, ``metrics.json``, ``log.csv``, ``tensorboard/``, the plots and
``last.pt`` for ``--resume``; the :mod:`av_models.training` docstring describes each) and
trains data-parallel under ``torchrun``.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Any, Mapping, Sequence

from av_models.data import CHAIN_DRAWS, SLOT_ORDERS, SYNTHESIS_PLACES, ClipFolder, ManifestClips, OnTheFlyClips, ShardClips, TrainingError
from av_models.training import SLOT_MATCHINGS, run_training, weights_digest
from av_models.aux_targets import AUX_TARGETS
from av_models.two_stream import AUDIO_MODELS, MODALITIES, TASKS
from synth.config import CONFIG_DIR, bundled_config_path, check_int, check_range, from_mapping, load_yaml
from synth.errors import ConfigError

__all__ = ["TRAIN_CONFIG_DIR", "DataSpec", "OptimSpec", "ScheduleSpec", "ConsistencySpec", "TrainConfig", "load_train_config", "train",
           "TrainingError", "weights_digest"]

TRAIN_CONFIG_DIR = CONFIG_DIR / "train"
SOURCES = ("on_the_fly", "folder", "manifest", "shards")
DEVICES = ("auto", "cpu", "cuda")
SWITCHES = ("auto", "on", "off")
SCHEDULES = ("constant", "cosine", "step")


#: The dataset config's variety levers that a training config may switch off (``data.levers_off``).
DATASET_LEVERS = ("strike", "material_variation")


@dataclasses.dataclass(frozen=True)
class DataSpec:
    """Where the clips come from and how they become samples.

    ``source``: ``on_the_fly`` (clips synthesized from the dataset config ``dataset``, clip
    ``i`` a pure function of (dataset, ``seed``, ``i``) for ``i < n_clips``) or ``folder``
    (a folder written by ``audible-shapes generate``, path ``folder``) or ``shards`` (its webdataset
    export, ``audible-shapes export``, path ``folder``; streamed once into memory).  Either way the
    split is by scene seed (``test_fraction`` of the scenes held out).  ``manifest``: the real
    clips of a CSV manifest (path ``manifest``; :class:`av_models.data.ManifestClips`: label =
    material, optional video and attribute columns, one slot, split by ``group``).  With
    ``keep_in_memory`` (on-the-fly only) each clip is synthesized once per run and its
    tensors are reused by later epochs.  ``chain``: a recording chain (``configs/chains/NAME.yaml`` or a path,
    e.g. ``realistic``) applied to every synthetic clip's audio before it becomes a tensor, train and test
    split alike, seeded by the clip's scene seed (the same draws every epoch); None or ``off``: dry clips.
    ``levers_off``: variety levers of the dataset config switched off for this run (any of ``strike``,
    ``material_variation``), so that an ablation needs no copy of the recipe.
    ``scenarios``: the dataset config's scenarios replaced by these for this run (on-the-fly clips; for
    example only its single-object ones), likewise.
    ``appearance``: the rendered look of on-the-fly frames (``textured``, ``textureless``, ``silhouette``).
    ``silhouette`` gives the visual stream one input channel, for every source: rendered masks (on the fly),
    a folder generated with ``--appearance silhouette``, or real video through OpenCV background subtraction
    (``manifest``: MOG2, primed on the row's ``background`` plate when it has one).
    ``slot_order``: which object fills which of the ``n_slots`` slots: ``first_impact`` (default: by
    first impact, the order the audio can tell apart) or ``sampling`` (the order the scene drew the
    objects in, the only order before first-impact ordering existed; nothing in a clip reveals it).
    ``chain_draws``: ``per_clip`` (default: one draw of the chain per clip, as above) or ``per_epoch`` (on-the-fly
    clips kept in memory: the training clips are stored dry and heard through a chain drawn again every epoch,
    epoch 0's being the ``per_clip`` draw; the held-out clips keep theirs).
    ``synthesis`` (on-the-fly audio): ``workers`` (default: each data worker simulates and synthesizes its
    clips) or ``device`` (the workers only simulate; the training device synthesizes the sound of a batch
    of clips in one torch call, :mod:`av_models.batched_synthesis`; the same samples to float rounding).
    """

    source: str = "on_the_fly"
    dataset: str = "small"
    folder: str | None = None
    manifest: str | None = None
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
    chain: str | None = None
    levers_off: Sequence[str] = ()
    scenarios: Sequence[str] | None = None
    slot_order: str = "first_impact"
    synthesis: str = "workers"
    chain_draws: str = "per_clip"

    def __post_init__(self):
        owner = "TrainConfig.data"
        if self.synthesis not in SYNTHESIS_PLACES:
            raise ConfigError(f"'synthesis' of {owner} must be one of {SYNTHESIS_PLACES}; got {self.synthesis!r}")
        if self.synthesis == "device" and self.source != "on_the_fly":
            raise ConfigError(f"'synthesis: device' of {owner} is for on_the_fly clips (a {self.source} source "
                              f"holds synthesized audio already)")
        from synth.sound.chain import checked_chain_name, load_chain_config

        if isinstance(self.levers_off, str) or not all(v in DATASET_LEVERS for v in self.levers_off):
            raise ConfigError(f"'levers_off' of {owner} must be a list of {', '.join(DATASET_LEVERS)}; "
                              f"got {self.levers_off!r}")
        object.__setattr__(self, "levers_off", tuple(self.levers_off))

        object.__setattr__(self, "chain", checked_chain_name(self.chain, owner=owner))
        if self.chain_draws not in CHAIN_DRAWS:
            raise ConfigError(f"'chain_draws' of {owner} must be one of {CHAIN_DRAWS}; got {self.chain_draws!r}")
        if self.chain_draws == "per_epoch" and (self.source != "on_the_fly" or not self.keep_in_memory
                                                or self.chain is None or load_chain_config(self.chain).is_off):
            raise ConfigError(f"'chain_draws: per_epoch' of {owner} draws the chain again every epoch for on-the-fly "
                              f"clips kept in memory: it needs source 'on_the_fly', keep_in_memory and a chain (got "
                              f"source {self.source!r}, keep_in_memory {self.keep_in_memory}, chain {self.chain!r})")
        if self.slot_order not in SLOT_ORDERS:
            raise ConfigError(f"'slot_order' of {owner} must be one of {SLOT_ORDERS}; got {self.slot_order!r}")
        if self.appearance not in (None, "textured", "textureless", "silhouette"):
            raise ConfigError(f"'appearance' of {owner} must be textured, textureless or silhouette; "
                              f"got {self.appearance!r}")
        if self.source not in SOURCES:
            raise ConfigError(f"'source' of {owner} must be one of {SOURCES}; got {self.source!r}")
        if self.scenarios is not None:
            if isinstance(self.scenarios, str) or not self.scenarios or not all(isinstance(v, str) for v in self.scenarios):
                raise ConfigError(f"'scenarios' of {owner} must be a non-empty list of scenario names; "
                                  f"got {self.scenarios!r}")
            if self.source != "on_the_fly":
                raise ConfigError(f"'scenarios' of {owner}: only with source 'on_the_fly' (a {self.source}'s clips "
                                  f"are made)")
            object.__setattr__(self, "scenarios", tuple(self.scenarios))
        if self.source in ("folder", "shards") and self.levers_off:
            raise ConfigError(f"'levers_off' of {owner}: only with source 'on_the_fly' (a folder's clips are made)")
        if self.source in ("folder", "shards") and not self.folder:
            raise ConfigError(f"{owner}: source {self.source!r} needs 'folder' (a generated dataset folder, or "
                              f"for 'shards' a webdataset export of one)")
        if self.source == "manifest":
            if not self.manifest:
                raise ConfigError(f"{owner}: source 'manifest' needs 'manifest' (a CSV of real clips, docs/realdata.md)")
            if self.levers_off or self.chain:
                raise ConfigError(f"{owner}: source 'manifest' (real clips) takes neither 'levers_off' nor 'chain'")
            if self.n_slots != 1:
                raise ConfigError(f"{owner}: source 'manifest' has one object per clip; set n_slots: 1")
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
class ScheduleSpec:
    """The learning-rate schedule (:func:`av_models.training.build_scheduler`, torch's own schedulers).

    ``kind``: ``constant`` (default: ``lr`` throughout, today's behaviour), ``cosine``
    (``CosineAnnealingLR`` from ``lr`` down to ``min_lr`` at the end of the last epoch) or ``step``
    (``StepLR``: multiplied by ``gamma`` every ``step_epochs`` epochs).  ``warmup_epochs`` first
    raises the rate linearly (``LinearLR``) from ``warmup_start_factor * lr`` to ``lr`` over that
    many epochs (Goyal et al. 2017, "gradual warmup"); the decay then runs over the remaining
    epochs (a run no longer than its warm-up only warms up).  The scheduler steps after every
    optimizer step (once per batch).
    """

    kind: str = "constant"
    warmup_epochs: int = 0
    warmup_start_factor: float = 0.1
    min_lr: float = 0.0
    step_epochs: int = 1
    gamma: float = 0.1

    def __post_init__(self):
        owner = "TrainConfig.optim.schedule"
        if self.kind not in SCHEDULES:
            raise ConfigError(f"'kind' of {owner} must be one of {SCHEDULES}; got {self.kind!r}")
        check_int(owner, "warmup_epochs", self.warmup_epochs, low=0)
        check_range(owner, "warmup_start_factor", self.warmup_start_factor, low=0.0, high=1.0, low_inclusive=False)
        check_range(owner, "min_lr", self.min_lr, low=0.0)
        check_int(owner, "step_epochs", self.step_epochs, low=1)
        check_range(owner, "gamma", self.gamma, low=0.0, high=1.0, low_inclusive=False)

    @property
    def is_constant(self) -> bool:
        """No scheduler at all: the optimizer keeps ``lr`` (the behaviour before schedules existed)."""
        return self.kind == "constant" and self.warmup_epochs == 0


@dataclasses.dataclass(frozen=True)
class ConsistencySpec:
    """A consistency loss between two recording chains of the same clip (``TrainConfig.consistency``).

    Each training clip is heard through two chains drawn for the epoch (``data.chain_draws: per_epoch``; the
    first view is the one that epoch trains on without this loss, the second another draw,
    :func:`av_models.data.chain_draw_seed`), both views pass through the network in one batch, and
    ``weight`` times the NT-Xent loss between their fused embeddings
    (:func:`av_models.losses.view_consistency_loss`, at ``temperature``) is added to the task's loss, which
    (with the auxiliary heads) is computed on the first view alone.  What it asks of the features: the same
    clip through another room, microphone and noise floor should land next to itself and apart from the
    batch's other clips.
    """

    weight: float = 0.5
    temperature: float = 0.1

    def __post_init__(self):
        owner = "TrainConfig.consistency"
        check_range(owner, "weight", self.weight, low=0.0, low_inclusive=False)
        check_range(owner, "temperature", self.temperature, low=0.0, low_inclusive=False)


@dataclasses.dataclass(frozen=True)
class OptimSpec:
    """SGD settings (defaults: the paper's) and the learning-rate ``schedule`` (default constant)."""

    lr: float = 0.001
    momentum: float = 0.9
    weight_decay: float = 0.0
    batch_size: int = 16
    epochs: int = 10
    schedule: ScheduleSpec = dataclasses.field(default_factory=ScheduleSpec)

    def __post_init__(self):
        owner = "TrainConfig.optim"
        check_range(owner, "lr", self.lr, low=0.0, low_inclusive=False)
        check_range(owner, "momentum", self.momentum, low=0.0, high=1.0, high_inclusive=False)
        check_range(owner, "weight_decay", self.weight_decay, low=0.0)
        check_range(owner, "batch_size", self.batch_size, low=1)
        check_range(owner, "epochs", self.epochs, low=1)
        if isinstance(self.schedule, dict):
            object.__setattr__(self, "schedule", from_mapping(ScheduleSpec, self.schedule, path="optim.schedule"))
        if not isinstance(self.schedule, ScheduleSpec):
            raise ConfigError(f"'schedule' of {owner} must be a mapping; got {self.schedule!r}")
        if self.schedule.min_lr >= self.lr and self.schedule.kind == "cosine":
            raise ConfigError(f"'min_lr' of {owner}.schedule must be < lr ({self.lr}); got {self.schedule.min_lr}")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """A training run.

    ``device``: ``auto`` (CUDA when present, else CPU), ``cpu`` or ``cuda``.  ``amp``:
    ``auto`` uses bfloat16 autocast on CUDA and none on CPU (where it does not speed up
    these convolutions); ``compile``: ``auto`` leaves ``torch.compile`` off (its compile
    time outweighs the gain on the short runs this toolkit's configs make; turn it ``on``
    for long GPU runs).  ``threads``: intra-op threads per process (default: the cores
    divided among the local processes).

    ``audio_model``: the auditory stream, ``soundnet8`` (default, the paper's: 1-D convolutions on
    the waveform) or ``logmel_cnn`` (a 2-D CNN on a log-mel spectrogram,
    :class:`av_models.logmel.LogMelCNN`).  ``aux_heads``: auxiliary targets and their loss
    weights, added to the task's loss (default none: the task's loss alone), any of
    ``decay``, ``centroid`` (computed from each clip's audio, :mod:`av_models.aux_targets`) and
    ``attributes`` (the nine shape attributes the clip labels carry; material task only).
    ``slot_matching``: ``fixed`` (default: slot ``j`` is trained on the ``j``-th object in
    ``data.slot_order``) or ``hungarian`` (a permutation-invariant loss: per clip, the objects are
    matched to the slots by the assignment of least loss, scipy's ``linear_sum_assignment``, and
    trained and evaluated under that matching; Carion et al. 2020, DETR).
    ``consistency``: a consistency loss between two recording-chain draws of each training clip
    (:class:`ConsistencySpec`: ``weight``, ``temperature``; default none); it needs
    ``data.chain_draws: per_epoch`` and the audio modality.
    """

    name: str
    task: str = "material"
    modality: str = "av"
    audio_model: str = "soundnet8"
    aux_heads: Mapping[str, float] | None = None
    slot_matching: str = "fixed"
    consistency: ConsistencySpec | None = None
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
        if self.slot_matching not in SLOT_MATCHINGS:
            raise ConfigError(f"'slot_matching' of {owner} must be one of {SLOT_MATCHINGS}; got {self.slot_matching!r}")
        if self.audio_model not in AUDIO_MODELS:
            raise ConfigError(f"'audio_model' of {owner} must be one of {AUDIO_MODELS}; got {self.audio_model!r}")
        if self.aux_heads is not None:
            if not isinstance(self.aux_heads, Mapping):
                raise ConfigError(f"'aux_heads' of {owner} must be a mapping of target name to loss weight; "
                                  f"got {self.aux_heads!r}")
            unknown = sorted(set(self.aux_heads) - set(AUX_TARGETS))
            if unknown:
                raise ConfigError(f"unknown key(s) {', '.join(f'aux_heads.{k}' for k in unknown)}; "
                                  f"allowed keys: {', '.join(AUX_TARGETS)}")
            for key, weight in self.aux_heads.items():
                check_range(f"{owner}.aux_heads", key, weight, low=0.0, low_inclusive=False)
            if "attributes" in self.aux_heads and self.task == "attributes":
                raise ConfigError(f"'aux_heads.attributes' of {owner}: the attributes are already the task's "
                                  "targets (task 'attributes'); use it with task 'material'")
            object.__setattr__(self, "aux_heads", {k: float(self.aux_heads[k]) for k in AUX_TARGETS
                                                   if k in self.aux_heads} or None)
        if isinstance(self.data, dict):
            object.__setattr__(self, "data", from_mapping(DataSpec, self.data, path="data"))
        if isinstance(self.optim, dict):
            object.__setattr__(self, "optim", from_mapping(OptimSpec, self.optim, path="optim"))
        if isinstance(self.consistency, dict):
            object.__setattr__(self, "consistency", from_mapping(ConsistencySpec, self.consistency,
                                                                 path="consistency") if self.consistency else None)
        if self.consistency is not None:
            if not isinstance(self.consistency, ConsistencySpec):
                raise ConfigError(f"'consistency' of {owner} must be a mapping (weight, temperature); "
                                  f"got {self.consistency!r}")
            if self.data.chain_draws != "per_epoch" or self.modality != "audio":
                raise ConfigError(f"'consistency' of {owner} compares two recording-chain draws of each clip: it "
                                  f"needs data.chain_draws 'per_epoch' and modality 'audio' (got "
                                  f"{self.data.chain_draws!r} and {self.modality!r})")

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        for key in ("materials", "video_resolution", "scenarios"):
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


# --- data ----------------------------------------------------------------------------------


def _dataset_config(config: TrainConfig):
    from synth.dataset.generate import load_dataset_config

    data = config.data
    overrides = {}
    if data.video_resolution is not None:
        overrides["video_resolution"] = list(data.video_resolution)
    if data.appearance is not None:
        overrides["appearance"] = data.appearance
    loaded = load_dataset_config(data.dataset, **overrides)
    if data.levers_off:
        loaded = dataclasses.replace(loaded, **{lever: None for lever in data.levers_off})
    if data.scenarios is not None:
        loaded = dataclasses.replace(loaded, scenarios=tuple(data.scenarios))
    return loaded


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
                  frames_per_clip=data.frames_per_clip, overflow=data.overflow, chain=data.chain,
                  slot_order=data.slot_order)
    if data.source == "manifest":
        if not Path(data.manifest).is_file():
            raise TrainingError(f"manifest {data.manifest!r} does not exist (make one as docs/realdata.md says)")
        kwargs = dict(modality=config.modality, materials=data.materials, test_fraction=data.test_fraction,
                      duration_s=data.duration_s, frames_per_clip=data.frames_per_clip,
                      video_resolution=tuple(data.video_resolution or (224, 224)),
                      attributes_required=config.task == "attributes",
                      silhouettes="mog2" if data.appearance == "silhouette" else None)
        train_set = ManifestClips(data.manifest, split="train", **kwargs)
        return train_set, ManifestClips(data.manifest, split="test", **kwargs), train_set.materials
    if data.source == "shards":
        materials = _materials(config, None)
        if not Path(data.folder).is_dir():
            raise TrainingError(f"shard folder {data.folder!r} does not exist (make one with 'audible-shapes export')")
        channels = 1 if data.appearance == "silhouette" else 3
        kwargs = dict(test_fraction=data.test_fraction, materials=materials, image_channels=channels, **common)
        return ShardClips(data.folder, split="train", **kwargs), ShardClips(data.folder, split="test", **kwargs), materials
    if data.source == "folder":
        materials = _materials(config, None)
        if not Path(data.folder).is_dir():
            raise TrainingError(f"data folder {data.folder!r} does not exist (make one with 'audible-shapes generate')")
        channels = 1 if data.appearance == "silhouette" else 3
        train_set = ClipFolder(data.folder, split="train", test_fraction=data.test_fraction, materials=materials,
                               image_channels=channels, **common)
        test_set = ClipFolder(data.folder, split="test", test_fraction=data.test_fraction, materials=materials,
                              image_channels=channels, **common)
        return train_set, test_set, materials
    dataset_config = _dataset_config(config)
    materials = _materials(config, dataset_config)
    n_clips = data.n_clips or dataset_config.n_clips
    kwargs = dict(seed=data.seed, n_clips=n_clips, materials=materials, test_fraction=data.test_fraction,
                  synthesis=data.synthesis, **common)
    # the held-out clips keep one draw of the chain, so that their accuracy compares across epochs
    return (OnTheFlyClips(dataset_config, split="train", chain_draws=data.chain_draws, **kwargs),
            OnTheFlyClips(dataset_config, split="test", **kwargs), materials)


# --- the run -------------------------------------------------------------------------------


def train(config: TrainConfig, out_dir: str | Path, *, resume: bool = False, show_progress: bool = True) -> dict[str, Any]:
    """Train ``config``, write the run folder ``out_dir`` (see :mod:`av_models.training`), return the metrics.

    The sources are built once the engine has set up the processes and the device (so a missing
    CUDA device is reported before the data is looked at)."""
    return run_training(config, out_dir, lambda: _sources(config), resume=resume, show_progress=show_progress)


# --- command line ----------------------------------------------------------------------------


def _cmd_train(args) -> int:
    overrides: dict[str, Any] = {"task": args.task, "modality": args.modality, "device": args.device,
                                 "seed": args.seed, "optim.epochs": args.epochs, "data.num_workers": args.workers,
                                 "data.n_clips": args.n_clips, "data.chain": args.chain,
                                 "data.slot_order": args.slot_order, "slot_matching": args.slot_matching}
    if args.data is not None and str(args.data).startswith("manifest:"):
        overrides.update({"data.source": "manifest", "data.manifest": str(args.data)[len("manifest:"):],
                          "data.n_slots": 1, "data.levers_off": [],
                          "data.chain": False if args.chain is None else args.chain})  # real clips: no chain
    elif args.data is not None and str(args.data).startswith("shards:"):
        overrides.update({"data.source": "shards", "data.folder": str(args.data)[len("shards:"):]})
    elif args.data is not None:
        overrides.update({"data.source": "folder", "data.folder": str(args.data)})
    elif args.on_the_fly:
        overrides["data.source"] = "on_the_fly"
    config = load_train_config(args.config, **overrides)
    out = Path(args.out) if args.out else Path("runs") / config.name
    metrics = train(config, out, resume=args.resume, show_progress=not args.quiet)
    if int(os.environ.get("RANK", "0")) == 0:
        line = (f"{config.name}: {config.task} from {config.modality}, held-out accuracy {metrics['accuracy']:.3f} "
                f"at the last epoch ({metrics['last_epoch']}), best {metrics['best_accuracy']:.3f} at epoch "
                f"{metrics['best_epoch']} (chance {metrics['chance']:.3f}, majority class {metrics['majority']:.3f}); "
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
    source.add_argument("--data", default=None, metavar="DIR|shards:DIR|manifest:CSV",
                        help="train on a generated folder, on its webdataset export (shards:DIR, 'audible-shapes "
                             "export'), or on the real clips of a CSV manifest (manifest:PATH; label = material, "
                             "optional video and attribute columns: docs/realdata.md)")
    source.add_argument("--on-the-fly", action="store_true", help="synthesize the clips while training")
    p.add_argument("--device", choices=DEVICES, default=None, help="default: the config's (auto: CUDA when present)")
    p.add_argument("--out", default=None, metavar="RUNDIR", help="run folder (default: runs/<config name>)")
    p.add_argument("--epochs", type=int, default=None)
    p.add_argument("--seed", type=int, default=None, help="model initialization and batch order seed")
    p.add_argument("--n-clips", type=int, default=None, help="clips in the on-the-fly pool (train + test)")
    p.add_argument("--workers", type=int, default=None, help="DataLoader worker processes")
    p.add_argument("--chain", default=None, help="a recording chain (configs/chains: off, realistic, or a YAML) "
                   "applied to every synthetic clip before it becomes a tensor (overrides data.chain)")
    p.add_argument("--slot-order", choices=SLOT_ORDERS, default=None,
                   help="which object fills which slot (overrides data.slot_order; default first_impact)")
    p.add_argument("--slot-matching", choices=SLOT_MATCHINGS, default=None,
                   help="hungarian: a permutation-invariant loss, objects matched to slots per clip (overrides "
                        "slot_matching; default fixed)")
    p.add_argument("--resume", action="store_true", help="continue the run in RUNDIR from its last epoch")
    p.add_argument("--quiet", action="store_true", help="no progress bars or per-epoch lines")
    p.set_defaults(func=_cmd_train)
