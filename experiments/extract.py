"""``audible-shapes extract``: one fixed-length feature vector per clip (Zhang et al. 2017, Sec. 7.1).

    audible-shapes extract --checkpoint CKPT --layer conv7 --clips SOURCE -o FEATURES.npz
    audible-shapes extract --checkpoint CKPT --layer conv7 --random-weights --seed 0 --clips SOURCE -o RANDOM.npz
    audible-shapes extract --layer mfcc --clips SOURCE -o MFCC.npz

SOURCE is a generated folder (``manifest.jsonl``, :func:`synth.dataset.generate.generate_dataset`),
a real-clip CSV manifest (:mod:`recordings.realdata`), or a folder holding ``manifest.csv``
(what ``audible-shapes realdata fluidr3 -o DIR`` writes).

Features
--------
``convN`` / ``poolN`` (conv5, conv6 and conv7 in the paper)
    The SoundNet-8 auditory stream of the checkpoint (a ``soundnet8`` or a
    ``two_stream_net`` with modality 'audio' or 'av'), run in eval mode on each clip
    at its own length (22,050 Hz, peak-normalized as in training), that layer's
    ``(channels, time)`` output pooled over time: ``max`` (the network's own pooling
    by default: conv7 max-pooled is exactly the 1,024-d embedding it was trained
    with), ``mean``, or ``mean_max`` (both, ``[mean, max]``, twice the channels).
    conv5 gives 256 dims, conv6 512, conv7 1,024.
``random_convN``
    The same architecture freshly initialized (PyTorch's default initialization,
    ``torch.manual_seed(seed)``; BatchNorm with its initial statistics): what the
    features owe to the architecture alone, so the gap to ``convN`` is what
    training added.
``mfcc``
    MFCC statistics, the hand-designed baseline of Figures 8 and 9:
    :func:`av_models.features.mfcc_features` (13 coefficients, 40 mel bands, 25 ms
    Hann window, 10 ms hop; mean and standard deviation over time, 26 dims).

Labels are the manifest's ``label`` column, or for a generated folder the material
of the clip's first object. Groups are the manifest's ``group`` column (none for a
generated folder: its clips are distinct scenes).

The ``.npz`` file (``numpy.load`` without pickle) holds ``features`` (n, d) float32,
``labels`` (n,) int64 indexing ``label_names``, ``clip_ids``, ``groups`` (empty
strings when there are none), and the scalars ``feature``, ``description``,
``time_pooling``, ``checkpoint``, ``source`` and ``seed``.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np
import torch

from av_models.checkpoint import CheckpointError, check_state_dict_matches, read_checkpoint
from av_models.features import TIME_POOLINGS, extract_soundnet_layers, mfcc_description, mfcc_features
from av_models.soundnet import SAMPLE_RATE_HZ, SOUNDNET8_LAYER_NAMES, SoundNet8, soundnet8
from av_models.two_stream import two_stream_net
from synth.cache import atomic_save_npz
from synth.errors import ConfigError

__all__ = [
    "PAPER_LAYERS",
    "NETWORK_LAYERS",
    "FeatureError",
    "AudioNetwork",
    "ClipSet",
    "ClipFeatures",
    "load_audio_network",
    "random_audio_network",
    "open_clips",
    "extract_clip_features",
    "save_features",
    "load_features",
    "register",
]

#: The layers Zhang et al. (2017, Figs. 8 and 9) compare.
PAPER_LAYERS = ("conv5", "conv6", "conv7")

#: Every SoundNet-8 layer the auditory stream of a two-stream net has (conv8 heads excluded).
NETWORK_LAYERS = tuple(name for name in SOUNDNET8_LAYER_NAMES if not name.startswith("conv8"))

_DEFAULT_BATCH_SIZE = 16


class FeatureError(ConfigError):
    """A feature-extraction or transfer input is unusable; the message names the argument."""


# --- the network ----------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class AudioNetwork:
    """The SoundNet-8 auditory stream features are taken from.

    Attributes
    ----------
    model : SoundNet8
        In eval mode, on its device.
    model_name : str
        The checkpoint's model (``'soundnet8'`` or ``'two_stream_net'``).
    soundnet_kwargs : dict
        Constructor arguments of ``model`` (to rebuild it with random weights).
    checkpoint : Path or None
        None for a randomly initialized network.
    seed : int or None
        The initialization seed of a random network.
    description : str
    """

    model: SoundNet8
    model_name: str
    soundnet_kwargs: dict[str, Any]
    checkpoint: Path | None
    seed: int | None
    description: str

    @property
    def temporal_pooling(self) -> str:
        """How the network pools conv7 into its embedding (the default time pooling of its features)."""
        return self.model.temporal_pooling


def _bare_model_name(state_dict: dict[str, torch.Tensor], path: Path) -> str:
    if "conv1.conv.weight" in state_dict:
        return "soundnet8"
    if "head.weight" in state_dict:
        return "two_stream_net"
    raise CheckpointError(
        f"{path}: a bare state dict with neither SoundNet8 keys ('conv1.conv.weight') nor TwoStreamNet keys "
        f"('head.weight', 'audio_stream.*'); save it with av_models.checkpoint.save_checkpoint"
    )


def display_path(path: str | Path) -> str:
    """``path`` relative to the working directory when it lies inside it (for reports that get committed
    or shared), else absolute."""
    resolved = Path(path).resolve()
    try:
        return str(resolved.relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(resolved)


def load_audio_network(checkpoint: str | Path, *, device: str | torch.device = "cpu") -> AudioNetwork:
    """The auditory stream of a checkpoint, ready for :func:`extract_clip_features`.

    Parameters
    ----------
    checkpoint : path
        A :func:`~av_models.checkpoint.save_checkpoint` file of a ``soundnet8`` or a
        ``two_stream_net`` (modality 'audio' or 'av'), rebuilt with the stored
        constructor arguments and strictly checked keys and shapes
        (:func:`~av_models.checkpoint.build_with_weights`). A bare state dict is
        read too: a SoundNet8 one (conv8 heads if present), or a TwoStreamNet one,
        of which only the ``audio_stream.*`` weights are used, with the default
        input scale (256).
    device : str or torch.device, default='cpu'

    Raises
    ------
    CheckpointError
        Missing, unreadable or mismatched file.
    FeatureError
        A checkpoint of a model without an audio stream.
    """
    path = Path(checkpoint)
    stored = read_checkpoint(path)
    name = stored.model_name or _bare_model_name(stored.state_dict, path)
    if name == "soundnet8":
        kwargs = {} if stored.model_name else {"include_conv8": "conv8_objects.conv.weight" in stored.state_dict}
        net = soundnet8(weights=path, **kwargs)
        what = "SoundNet-8"
    elif name == "two_stream_net":
        if stored.model_name:
            full = two_stream_net(weights=path)
            if full.audio_stream is None:
                raise FeatureError(
                    f"{path} holds a TwoStreamNet with modality={full.modality!r}, which has no audio stream; "
                    "audio features need modality 'audio' or 'av'"
                )
            net = full.audio_stream
            what = f"audio stream of TwoStreamNet(modality={full.modality!r}, task={full.task!r})"
        else:
            prefix = "audio_stream."
            audio = {key[len(prefix):]: value for key, value in stored.state_dict.items() if key.startswith(prefix)}
            if not audio:
                raise FeatureError(f"{path}: a TwoStreamNet state dict without 'audio_stream.*' weights (no audio stream)")
            net = SoundNet8(include_conv8=False)
            check_state_dict_matches(net, audio, source=f"{path} (audio_stream.*)")
            net.load_state_dict(audio)
            what = "audio stream of a bare TwoStreamNet state dict (input scale 256 assumed)"
    else:
        raise FeatureError(
            f"{path} holds weights of model {name!r}; audio features need 'soundnet8' or 'two_stream_net'"
        )
    net.to(device).eval()
    return AudioNetwork(net, name, dict(net.model_kwargs), path, None, f"{what} from {display_path(path)}")


def random_audio_network(like: AudioNetwork, *, seed: int = 0, device: str | torch.device | None = None) -> AudioNetwork:
    """``like``'s architecture with fresh weights: PyTorch's default init after ``torch.manual_seed(seed)``.

    The global RNG state is restored afterwards, so building it changes nothing else.
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"'seed' must be an integer >= 0; got {seed!r}")
    device = next(like.model.parameters()).device if device is None else device
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(int(seed))
        net = SoundNet8(**like.soundnet_kwargs)
    net.to(device).eval()
    return AudioNetwork(
        net, like.model_name, dict(like.soundnet_kwargs), None, int(seed),
        f"same architecture, random weights (torch.manual_seed({int(seed)}))",
    )


# --- the clips ------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class ClipSet:
    """Clips with labels, ready to extract.

    Attributes
    ----------
    dataset : ClipFolder or RealClipDataset
        Items hold ``audio`` (22,050 Hz, peak-normalized) and ``clip_id``.
    labels : ndarray of shape (n,) int64
        Indices into ``label_names``.
    label_names : tuple of str
    groups : ndarray of shape (n,) str, or None
        None when the source has no groups.
    clip_ids : ndarray of shape (n,) str
    source : Path
    kind : {'generated', 'manifest'}
    """

    dataset: Any
    labels: np.ndarray
    label_names: tuple[str, ...]
    groups: np.ndarray | None
    clip_ids: np.ndarray
    source: Path
    kind: str

    def __len__(self) -> int:
        return len(self.labels)


def _source_kind(source: Path) -> tuple[str, Path]:
    if source.is_dir():
        if (source / "manifest.jsonl").is_file():
            return "generated", source
        if (source / "manifest.csv").is_file():
            return "manifest", source / "manifest.csv"
        raise FeatureError(
            f"{source} is a folder with neither manifest.jsonl (a generated data set) nor manifest.csv (real clips)"
        )
    if source.is_file():
        if source.name == "manifest.jsonl":
            return "generated", source.parent
        if source.suffix.lower() == ".csv":
            return "manifest", source
        raise FeatureError(f"{source} is neither a CSV manifest nor a generated folder's manifest.jsonl")
    raise FileNotFoundError(f"clip source not found: {source}")


def open_clips(
    source: str | Path,
    *,
    duration_s: float | None = None,
    normalize: str = "peak",
    check_audio: bool = True,
) -> ClipSet:
    """Open a generated folder or a real-clip manifest as a :class:`ClipSet`.

    Parameters
    ----------
    source : path
        A folder with ``manifest.jsonl`` (generated) or ``manifest.csv``, a CSV
        manifest, or a ``manifest.jsonl`` file.
    duration_s : float > 0, optional
        Crop / zero-pad every clip to this length; default: each clip's own length.
    normalize : {'peak', 'none'}, default='peak'
        As :func:`av_models.data.prepare_audio` (peak is what the networks train on).
    check_audio : bool, default=True
        Open each real clip's header when the manifest is read.

    Raises
    ------
    FileNotFoundError
        ``source`` does not exist.
    FeatureError
        An unrecognized source, or one without clips.
    recordings.realdata.ManifestError, av_models.data.DataError
        A bad manifest row or record (the message names the row).
    """
    from av_models.data import ClipFolder, RealClipDataset
    from recordings.realdata import load_manifest

    kind, path = _source_kind(Path(source))
    if kind == "manifest":
        clips = load_manifest(path, check_audio=check_audio)
        if not clips:
            raise FeatureError(f"{path} holds no clips (a header without rows)")
        dataset = RealClipDataset(clips, normalize=normalize, duration_s=duration_s)
        lookup = {name: i for i, name in enumerate(dataset.labels)}
        labels = np.array([lookup[c.label] for c in clips], dtype=np.int64)
        names = [c.group or "" for c in clips]
        groups = None if not any(names) else np.array(
            [g if g else f"(no group) row {c.row}" for g, c in zip(names, clips)], dtype=str
        )
        ids = np.array([dataset._clip_id(c) for c in clips], dtype=str)
        return ClipSet(dataset, labels, tuple(dataset.labels), groups, ids, path, kind)

    from synth.dataset.generate import read_manifest

    records = read_manifest(path)
    if not records:
        raise FeatureError(f"{path} holds no complete clips (manifest.jsonl is empty)")
    missing = [r.get("index") for r in records if not r.get("objects")]
    if missing:
        raise FeatureError(f"{path}: clip(s) {missing[:8]} have no objects, so no material label")
    materials = tuple(sorted({r["objects"][0]["material"] for r in records}))
    dataset = ClipFolder(path, materials=tuple(sorted({o["material"] for r in records for o in r["objects"]})),
                         n_slots=1, overflow="truncate", normalize=normalize, duration_s=duration_s)
    lookup = {name: i for i, name in enumerate(materials)}
    labels = np.array([lookup[r["objects"][0]["material"]] for r in dataset.records], dtype=np.int64)
    ids = np.array([str(r["id"]) for r in dataset.records], dtype=str)
    return ClipSet(dataset, labels, materials, None, ids, path, kind)


# --- extraction -----------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class ClipFeatures:
    """Features of a :class:`ClipSet`, by name (``conv7``, ``random_conv7``, ``mfcc``, ...).

    Attributes
    ----------
    features : dict of str to ndarray of shape (n, d) float32
    descriptions : dict of str to str
        What each feature is (network, layer, time pooling; MFCC settings).
    labels, label_names, groups, clip_ids, source
        As :class:`ClipSet`.
    """

    features: dict[str, np.ndarray]
    descriptions: dict[str, str]
    labels: np.ndarray
    label_names: tuple[str, ...]
    groups: np.ndarray | None
    clip_ids: np.ndarray
    source: Path


def _equal_length_batches(dataset: Any, batch_size: int) -> Iterator[list[torch.Tensor]]:
    """Consecutive clips of equal length, at most ``batch_size`` at a time (padding would change means)."""
    batch: list[torch.Tensor] = []
    for k in range(len(dataset)):
        audio = dataset[k]["audio"]
        if batch and (len(batch) == batch_size or batch[0].shape[-1] != audio.shape[-1]):
            yield batch
            batch = []
        batch.append(audio)
    if batch:
        yield batch


def _progress_bar(total: int, *, enabled: bool, desc: str):
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover - tqdm is a dependency
        tqdm = None
    if tqdm is not None:
        return tqdm(total=total, desc=desc, unit="clip", file=sys.stderr, disable=not enabled, dynamic_ncols=True)

    class _Printer:  # pragma: no cover
        def __init__(self):
            self.n = 0

        def update(self, k):
            self.n += k
            if enabled and (self.n == total or self.n % 50 < k):
                print(f"{desc}: {self.n}/{total} clips", file=sys.stderr)

        def close(self):
            pass

    return _Printer()


def extract_clip_features(
    clips: ClipSet,
    *,
    network: AudioNetwork | None = None,
    layers: Sequence[str] = PAPER_LAYERS,
    random_network: AudioNetwork | None = None,
    mfcc: bool = False,
    time_pooling: str | None = None,
    batch_size: int = _DEFAULT_BATCH_SIZE,
    progress: bool = True,
) -> ClipFeatures:
    """Extract every requested feature in one pass over the clips (each clip decoded once).

    Parameters
    ----------
    clips : ClipSet
    network : AudioNetwork, optional
        Gives features ``layers`` (named as the layers).
    layers : sequence of str, default=('conv5', 'conv6', 'conv7')
        Layers of :data:`NETWORK_LAYERS`, for ``network`` and ``random_network``.
    random_network : AudioNetwork, optional
        Gives features ``'random_' + layer``.
    mfcc : bool, default=False
        Also the MFCC statistics, feature ``'mfcc'``.
    time_pooling : {'max', 'mean', 'mean_max'}, optional
        Pooling of conv layers over time; default: the network's own
        ``temporal_pooling`` ('max' unless it was trained with 'mean').
    batch_size : int >= 1, default=16
        Clips of equal length run together, up to this many.
    progress : bool, default=True
        A tqdm progress bar on stderr.

    Returns
    -------
    ClipFeatures
    """
    if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
        raise ValueError(f"'batch_size' must be an integer >= 1; got {batch_size!r}")
    layers = tuple(layers) if network is not None or random_network is not None else ()
    unknown = [name for name in layers if name not in NETWORK_LAYERS]
    if unknown:
        raise FeatureError(f"unknown layer(s) {unknown}; known layers: {', '.join(NETWORK_LAYERS)}")
    if network is None and random_network is None and not mfcc:
        raise FeatureError("nothing to extract: give a network, a random network or mfcc=True")
    reference = network or random_network
    if time_pooling is None and reference is not None:
        time_pooling = reference.temporal_pooling
    time_pooling = time_pooling or "max"
    if time_pooling not in TIME_POOLINGS:
        raise FeatureError(f"time pooling must be one of {TIME_POOLINGS}; got {time_pooling!r}")

    nets = [(prefix, net) for prefix, net in (("", network), ("random_", random_network)) if net is not None]
    rows: dict[str, list[np.ndarray]] = {f"{p}{layer}": [] for p, _ in nets for layer in layers}
    if mfcc:
        rows["mfcc"] = []
    bar = _progress_bar(len(clips), enabled=progress, desc=f"features of {clips.source.name}")
    try:
        for batch in _equal_length_batches(clips.dataset, batch_size):
            audio = torch.stack(batch)
            for prefix, net in nets:
                device = next(net.model.parameters()).device
                out = extract_soundnet_layers(net.model, audio.to(device), layers=layers, time_pooling=time_pooling)
                for layer in layers:
                    rows[prefix + layer].append(out[layer])
            if mfcc:
                rows["mfcc"].append(mfcc_features(audio, sample_rate_hz=SAMPLE_RATE_HZ))
            bar.update(len(batch))
    finally:
        bar.close()

    pooling = {"max": "max", "mean": "mean", "mean_max": "mean and max"}[time_pooling]
    descriptions = {}
    for prefix, net in nets:
        for layer in layers:
            descriptions[prefix + layer] = f"{layer} of the {net.description}, {pooling} over time"
    if mfcc:
        descriptions["mfcc"] = mfcc_description()
    return ClipFeatures(
        {name: np.concatenate(parts, axis=0).astype(np.float32, copy=False) for name, parts in rows.items()},
        descriptions, clips.labels, clips.label_names, clips.groups, clips.clip_ids, clips.source,
    )


def save_features(
    path: str | Path,
    features: ClipFeatures,
    *,
    name: str,
    time_pooling: str = "",
    checkpoint: str | Path | None = None,
    seed: int | None = None,
) -> Path:
    """Write one feature of ``features`` to an ``.npz`` file atomically (see the module docstring)."""
    if name not in features.features:
        raise ValueError(f"'name' must be one of {sorted(features.features)}; got {name!r}")
    path = Path(path)
    groups = features.groups if features.groups is not None else np.full(len(features.labels), "", dtype=str)
    return atomic_save_npz(
        path,
        features=features.features[name],
        labels=features.labels.astype(np.int64),
        label_names=np.array(features.label_names, dtype=str),
        clip_ids=features.clip_ids.astype(str),
        groups=groups.astype(str),
        feature=np.array(name),
        description=np.array(features.descriptions[name]),
        time_pooling=np.array(time_pooling),
        checkpoint=np.array("" if checkpoint is None else str(checkpoint)),
        source=np.array(str(features.source)),
        seed=np.array(-1 if seed is None else int(seed), dtype=np.int64),
    )


def load_features(path: str | Path) -> dict[str, Any]:
    """Read a file of :func:`save_features`: arrays, and the scalars as Python values."""
    with np.load(Path(path), allow_pickle=False) as archive:
        data = {key: archive[key] for key in archive.files}
    return {key: (value.item() if value.ndim == 0 else value) for key, value in data.items()}


# --- command line ---------------------------------------------------------------------------


def resolve_device(device: str | None) -> str:
    """``--device``: None -> 'cuda' when a GPU is visible, else 'cpu'; a CUDA device must exist."""
    if device is None:
        return "cuda" if torch.cuda.is_available() else "cpu"
    try:
        parsed = torch.device(device)
    except (RuntimeError, ValueError) as exc:
        raise FeatureError(f"argument --device: not a torch device: {device!r} ({exc})") from None
    if parsed.type == "cuda" and not torch.cuda.is_available():
        raise FeatureError(f"argument --device: {device!r} asked for, but CUDA is not available here (use cpu)")
    return device


def argument_error(argument: str, exc: BaseException) -> FeatureError:
    """``exc`` re-raised as a FeatureError naming the command-line ``argument``."""
    return FeatureError(f"argument {argument}: {exc}")


def open_clips_arg(source: Path, argument: str = "--clips", **kwargs: Any) -> ClipSet:
    """:func:`open_clips`, with errors naming the command-line argument."""
    try:
        return open_clips(source, **kwargs)
    except (ConfigError, FileNotFoundError) as exc:
        raise argument_error(argument, exc) from None


def load_network_arg(checkpoint: Path | None, *, device: str | None, needed_for: str) -> AudioNetwork:
    """:func:`load_audio_network`, with errors naming ``--checkpoint``."""
    if checkpoint is None:
        raise FeatureError(f"argument --checkpoint: required for {needed_for}")
    device = resolve_device(device)
    try:
        return load_audio_network(checkpoint, device=device)
    except (CheckpointError, ConfigError) as exc:
        raise argument_error("--checkpoint", exc) from None


def parse_layers(text: str, argument: str) -> tuple[str, ...]:
    """``'conv5,conv6'`` -> ('conv5', 'conv6'); unknown names raise naming ``argument``."""
    names = tuple(name.strip() for name in text.split(",") if name.strip())
    unknown = [name for name in names if name not in NETWORK_LAYERS]
    if unknown:
        raise FeatureError(
            f"argument {argument}: unknown layer(s) {', '.join(map(repr, unknown))}; "
            f"choose from {', '.join(NETWORK_LAYERS)} (the paper compares conv5, conv6, conv7)"
        )
    if len(set(names)) != len(names):
        raise FeatureError(f"argument {argument}: a layer is named twice in {text!r}")
    return names


def _cmd_extract(args: argparse.Namespace) -> int:
    if args.layer == "mfcc":
        if args.random_weights:
            raise FeatureError("argument --random-weights: applies to network layers, not --layer mfcc")
        layers: tuple[str, ...] = ()
    else:
        layers = parse_layers(args.layer, "--layer")
        if len(layers) != 1:
            raise FeatureError(f"argument --layer: give one layer (or mfcc); got {args.layer!r}")
    network = None
    if layers:
        network = load_network_arg(args.checkpoint, device=args.device, needed_for=f"--layer {args.layer}")
    clips = open_clips_arg(args.clips, duration_s=args.duration_s)
    random_network = None
    if network is not None and args.random_weights:
        random_network, network = random_audio_network(network, seed=args.seed), None
    result = extract_clip_features(
        clips, network=network, layers=layers, random_network=random_network, mfcc=not layers,
        time_pooling=args.time_pooling, batch_size=args.batch_size, progress=not args.no_progress,
    )
    name = "mfcc" if not layers else ("random_" if random_network is not None else "") + layers[0]
    pooling = "" if not layers else (args.time_pooling or (random_network or network).temporal_pooling)
    save_features(args.output, result, name=name, time_pooling=pooling, checkpoint=args.checkpoint,
                  seed=args.seed if random_network is not None else None)
    matrix = result.features[name]
    print(f"{args.output}: {matrix.shape[0]} clips x {matrix.shape[1]} dims ({name}: {result.descriptions[name]}); "
          f"{len(result.label_names)} classes: {', '.join(result.label_names)}", file=sys.stderr)
    return 0


def add_common_arguments(parser: argparse.ArgumentParser) -> None:
    """Options shared by ``extract`` and ``transfer``."""
    parser.add_argument("--checkpoint", type=Path, default=None, metavar="CKPT",
                        help="checkpoint of a soundnet8 or an audio / av two_stream_net (save_checkpoint file)")
    parser.add_argument("--time-pooling", choices=TIME_POOLINGS, default=None,
                        help="pooling of conv layers over time: max, mean, or mean_max (both, [mean, max]); "
                             "default: the network's own (max unless trained with mean)")
    parser.add_argument("--duration-s", type=float, default=None, metavar="S",
                        help="crop / zero-pad every clip to S seconds (default: each clip's own length)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random-weights network (transfer: also of the folds and LinearSVC; default: 0)")
    parser.add_argument("--batch-size", type=int, default=_DEFAULT_BATCH_SIZE,
                        help=f"clips of equal length run together (default: {_DEFAULT_BATCH_SIZE})")
    parser.add_argument("--device", default=None, help="torch device (default: cuda if available, else cpu)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``extract`` parser to the main CLI."""
    parser = subparsers.add_parser(
        "extract",
        help="one feature vector per clip from a network layer (or MFCC) into an .npz",
        description=(
            "Extract one fixed-length vector per clip: a SoundNet-8 layer of a checkpoint pooled over time "
            "(or, with --random-weights, of the same architecture freshly initialized), or MFCC statistics "
            "(--layer mfcc). Writes features, labels, label_names, clip_ids and groups to an .npz file."
        ),
    )
    parser.add_argument("--clips", required=True, type=Path, metavar="SOURCE",
                        help="a generated folder (manifest.jsonl), a real-clip CSV manifest, or a folder with manifest.csv")
    parser.add_argument("--layer", required=True,
                        help=f"network layer ({', '.join(PAPER_LAYERS)} in the paper; any of {', '.join(NETWORK_LAYERS)}) "
                             "or mfcc (13 MFCCs, 25 ms window, 10 ms hop; mean and std over time)")
    parser.add_argument("-o", "--output", required=True, type=Path, metavar="FEATURES.npz", help="file to write")
    parser.add_argument("--random-weights", action="store_true",
                        help="the checkpoint's architecture with random weights (torch.manual_seed(--seed)) instead")
    add_common_arguments(parser)
    parser.set_defaults(func=_cmd_extract)
